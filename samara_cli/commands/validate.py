"""``samara validate MODEL.json TABLE... [-o DIR] [--json]``: predict other flights with an
identified model held fixed (:func:`samara_cli.sysid.validate.validate`).

Writes ``DIR/validation.json`` atomically (when ``-o`` is given) and prints, per record and
output, R², the fit percentage, Theil's U, the residual autocorrelation outside its 95 % band
and the verdict, then the re-estimated biases with their standard errors; ``--json`` prints the
JSON instead.
"""

from __future__ import annotations

import os

import click

from samara_cli.commands._common import json_option


@click.command("validate", help="Predict other flights with an identified model held fixed: per output R², "
                                "fit %, Theil's U, residual autocorrelation, a verdict; biases with s.e.")
@click.argument("model_json", metavar="MODEL.json", type=click.Path(dir_okay=False))
@click.argument("inputs", nargs=-1, required=True, metavar="TABLE...")
@click.option("-o", "--output", "output", type=click.Path(file_okay=False), default=None,
              help="Folder to write validation.json into (created).")
@json_option
@click.option("--min-fit", type=float, default=50.0, show_default=True,
              help="Smallest fit percentage (MATLAB compare) of an output the model predicts, %.")
@click.option("--max-theil", type=float, default=0.3, show_default=True,
              help="Largest Theil inequality coefficient of an output the model predicts.")
@click.option("--max-lag", type=int, default=20, show_default=True, help="Residual autocorrelation lags, samples.")
def cmd(model_json, inputs, output, as_json, min_fit, max_theil, max_lag):
    import json

    from samara_cli.atomic import write_text_atomic
    from samara_cli.commands.sysid import _read_any
    from samara_cli.errors import InputError, SamaraError
    from samara_cli.runfolder import read_identification
    from samara_cli.sysid.validate import ValidateOptions, validate

    try:
        options = ValidateOptions(min_fit_percent=min_fit, max_theil=max_theil, max_lag=max_lag)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    if output is not None and os.path.exists(output) and not os.path.isdir(output):
        raise InputError("output folder is a file", output)
    result = read_identification(model_json)
    tables = []
    for p in inputs:
        try:
            tables.append(_read_any(p))
        except SamaraError as e:
            raise e.with_path(p) from None
    val = validate(result, tables, [os.path.basename(p) for p in inputs], options)
    text = json.dumps(val.to_dict(), indent=1, sort_keys=True, allow_nan=False) + "\n"
    if output is not None:
        os.makedirs(output, exist_ok=True)
        write_text_atomic(os.path.join(output, "validation.json"), text)
    for w in val.warnings:
        click.echo(f"samara: warning: {w}", err=True)
    if as_json:
        click.echo(text, nl=False)
        return
    _print(val, None if output is None else os.path.join(output, "validation.json"))


def _num(x, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def _print(val, path) -> None:
    from rich.console import Console
    from rich.table import Table as RichTable

    console = Console(soft_wrap=False)
    for rec in val.records:
        t = RichTable(title=f"{rec.name}: {val.model} predicted ({val.method}, {rec.n} samples, "
                            f"{rec.segments} segment(s))" + (f" → {path}" if path else ""), title_justify="left")
        for c in ("output", "R²", "fit %", "Theil U", "rms error", "acf outside ±1.96/√n", "verdict"):
            t.add_column(c, justify="left" if c in ("output", "verdict") else "right")
        for k, o in rec.outputs.items():
            t.add_row(k, _num(o.r2, ".4f"), _num(o.fit_percent, ".1f"), _num(o.theil, ".3f"), _num(o.rms_error, ".4g"),
                      f"{o.outside_band}/{len(o.autocorrelation) - 1 if o.autocorrelation else 0}",
                      ("[green]predicts[/green]" if o.verdict == "predicts" else "[red]does not[/red]"))
        console.print(t)
        if rec.biases or rec.initial_states:
            b = RichTable(title=f"{rec.name}: re-estimated", title_justify="left")
            for c in ("bias", "estimate", "s.e. (Cramér–Rao)", "s.e. (colored)", "on the identification data"):
                b.add_column(c, justify="left" if c == "bias" else "right")
            for x in (*rec.biases, *rec.initial_states):
                b.add_row(x.name, f"{x.estimate:.6g}", _num(x.se, ".3g"), _num(x.se_corrected, ".3g"),
                          _num(x.identified, ".6g"))
            console.print(b)
    console.print(f"verdict {val.criterion}: " + ", ".join(f"{k} {v}" for k, v in val.verdicts.items()))
    console.print(f"estimated {val.estimated}")
