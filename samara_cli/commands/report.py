"""``samara report DIR``: the run folder's report.html with the note's figures (Figs. 7-9),
Table 2, data-quality plots and every warning the stages raised."""

from __future__ import annotations

import os

import click

from samara_cli.commands._common import json_option, print_json


@click.command("report", short_help="HTML report with the note's figures for a run folder.")
@click.argument("folder", type=click.Path(file_okay=True, dir_okay=True))
@click.option("-o", "--output", default=None, type=click.Path(dir_okay=False),
              help="The HTML file (default FOLDER/report.html); PNG figures go to figures/ beside it.")
@click.option("--embed", is_flag=True, help="Embed the figures in the HTML (one self-contained file, no figures/).")
@click.option("--dpi", default=110, show_default=True, type=click.IntRange(50, 400), help="Figure resolution.")
@click.option("--max-points", default=4000, show_default=True, type=click.IntRange(100, 10_000_000),
              help="Per-sample series longer than this are drawn as per-bin envelopes.")
@json_option
def cmd(folder: str, output: str | None, embed: bool, dpi: int, max_points: int, as_json: bool) -> None:
    """Write FOLDER/report.html for the artifacts of `samara run` in FOLDER.

    A figure whose artifact is missing is replaced by a note in the page. The page needs no
    network and no script.
    """
    from samara_cli.commands._common import warn
    from samara_cli.errors import InputError
    from samara_cli.report.html import ReportParameters, build_report
    from samara_cli.runfolder import artifact_path, load_run

    if not os.path.isdir(folder):
        raise InputError("run folder not found" if not os.path.exists(folder) else
                         "not a folder (expected the output folder of `samara run`)", folder)
    output = output or artifact_path(folder, "report")
    if os.path.splitext(output)[1].lower() not in (".html", ".htm"):
        raise InputError("report output must end in .html", output)
    parent = os.path.dirname(os.path.abspath(output))
    if not os.path.isdir(parent):
        raise InputError("output folder does not exist", output)
    run = load_run(folder)
    res = build_report(run, output, ReportParameters(embed=embed, dpi=dpi, max_points=max_points))
    drawn = [f for f in res.figures if f.png is not None]
    if as_json:
        print_json({"output": output, "figures": {f.key: f.file or ("embedded" if f.png else None)
                                                  for f in res.figures},
                    "notes": res.notes, "warnings": [f"{s}: {m}" for s, m in res.warnings]})
        return
    for n in res.notes:
        warn(n)
    click.echo(f"report: {output} ({len(drawn)} of {len(res.figures)} figures, {len(res.warnings)} stage warnings)")
