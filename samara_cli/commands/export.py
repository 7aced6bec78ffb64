"""``samara export DIR -o flight.mcap``: one Foxglove-ready MCAP of a run folder (markers, body
frame, CG track, every signal and the model outputs, provenance as metadata)."""

from __future__ import annotations

import os

import click

from samara_cli.commands._common import json_option, print_json


@click.command("export", short_help="One Foxglove-ready MCAP of a run folder.")
@click.argument("folder", type=click.Path(file_okay=True, dir_okay=True))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="The MCAP file to write (.mcap).")
@click.option("--scene-rate", default=60.0, show_default=True, type=click.FloatRange(min=0.1, max=10000.0),
              help="Highest rate of the 3-D scene channels (markers, /tf, CG pose), Hz; signals stay at full rate.")
@click.option("--marker-size", default=0.012, show_default=True, type=click.FloatRange(min=1e-4, max=1.0),
              help="Diameter of the marker spheres, m.")
@json_option
def cmd(folder: str, output: str, scene_rate: float, marker_size: float, as_json: bool) -> None:
    """Write every artifact of FOLDER into one MCAP that opens in Foxglove: the 3D panel shows the
    wing spinning along its helix; every column is plot-able."""
    from samara_cli.errors import InputError
    from samara_cli.report.export import ExportParameters, write_export
    from samara_cli.runfolder import load_run

    if not os.path.isdir(folder):
        raise InputError("run folder not found" if not os.path.exists(folder) else
                         "not a folder (expected the output folder of `samara run`)", folder)
    if os.path.splitext(output)[1].lower() != ".mcap":
        raise InputError("export output must end in .mcap", output)
    out = os.path.abspath(output)
    if not os.path.isdir(os.path.dirname(out)):
        raise InputError("output folder does not exist", output)
    run = load_run(folder)
    inputs = {os.path.abspath(os.path.join(folder, f)) for f in run.files.values()}
    if out in inputs:
        raise InputError("output would overwrite an input", output)
    summary = write_export(run, output, ExportParameters(scene_rate_hz=scene_rate, marker_diameter_m=marker_size))
    size = os.path.getsize(output)
    if as_json:
        print_json({"output": output, "bytes": size, "channels": summary})
        return
    from rich.console import Console
    from rich.table import Table as RichTable

    t = RichTable(title=f"export → {output} ({size / 1e6:.2f} MB)", title_justify="left")
    for c in ("topic", "schema", "messages", "time [s]"):
        t.add_column(c, justify="right" if c == "messages" else "left", no_wrap=True)
    for topic, s in summary.items():
        span = (f"{s['first_ns'] / 1e9:.3f}–{s['last_ns'] / 1e9:.3f}" if s["first_ns"] is not None else "—")
        t.add_row(topic, s["schema"], str(s["messages"]), span)
    Console(soft_wrap=False, width=max(100, Console().width)).print(t)
