"""What every command shares: reading inputs, writing outputs with provenance,
printing results (stdout) and warnings/progress (stderr). Imports stay light here;
numpy/pyarrow come in through the functions that need them."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.table import Table

#: the options every stage shares
output_option = click.option(
    "-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
    help="Output file; the format follows the extension (.parquet or .mcap).")
json_option = click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout.")


def load_table(path: str) -> Table:
    """Read a Parquet or MCAP artifact (errors name the file)."""
    from samara_cli.artifacts import read_table

    return read_table(path)


def read_tables(paths: Iterable[str]) -> list[Table]:
    """The tables of sysid-like commands: .parquet/.mcap/.csv (:func:`samara_cli.artifacts.read_table`),
    or a plain CSV named .txt; an error names the file it is about."""
    from samara_cli.artifacts import read_table
    from samara_cli.artifacts.csv_table import read_csv_table
    from samara_cli.errors import SamaraError

    out = []
    for p in paths:
        try:
            out.append(read_csv_table(p) if os.path.splitext(p)[1].lower() == ".txt" else read_table(p))
        except SamaraError as e:
            raise e.with_path(p) from None
    return out


def save_table(table: Table, output: str, inputs: Iterable[str]) -> Table:
    """Add input records and versions to the provenance, write atomically by extension."""
    from samara_cli.steps import write_artifact

    return write_artifact(table, output, list(inputs))


def warn(message: str) -> None:
    """One warning line on stderr."""
    click.echo(f"samara: warning: {message}", err=True)


def emit_warnings(summary: dict) -> None:
    for w in summary.get("warnings", []) or []:
        warn(str(w))


def stderr_is_tty() -> bool:
    return sys.stderr.isatty()


def print_json(obj: Any) -> None:
    import json

    from samara_cli.table import jsonable

    click.echo(json.dumps(jsonable(obj), indent=2, sort_keys=False, allow_nan=False))


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)) and len(v) > 8:
        return f"[{len(v)} items]"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    return str(v)


def print_summary(title: str, summary: dict, as_json: bool, output: str | None = None) -> None:
    """The stage summary: a two-column rich table on stdout, or JSON with ``--json``."""
    if as_json:
        print_json({"output": output, "summary": summary} if output else summary)
        return
    from rich.console import Console
    from rich.table import Table as RichTable

    console = Console(soft_wrap=False)
    t = RichTable(title=title + (f" → {output}" if output else ""), show_header=False, title_justify="left")
    t.add_column("key", style="bold")
    t.add_column("value")
    for k, v in summary.items():
        if k == "warnings":
            continue
        t.add_row(str(k), _fmt(v))
    console.print(t)


def check_output_path(output: str, inputs: Iterable[str] = ()) -> None:
    """Refuse to overwrite an input and check the extension before doing any work."""
    from samara_cli.errors import InputError

    ext = os.path.splitext(output)[1].lower()
    if ext not in (".parquet", ".mcap"):
        raise InputError(f"output extension {ext or '(none)'} not supported: use .parquet or .mcap", output)
    out = os.path.abspath(output)
    for p in inputs:
        if os.path.abspath(p) == out:
            raise InputError("output would overwrite an input", output)
    # a missing output folder is created when the result is written (as `samara run -o` does),
    # so a failing stage leaves nothing behind; a file in the way is refused now
    anc = os.path.dirname(out)
    while not os.path.exists(anc):
        anc = os.path.dirname(anc)
    if not os.path.isdir(anc):
        raise InputError(f"cannot create the output folder: {anc} is a file", output)


def trim_option_problem(n_sigma: float | None, scatter_sigma: float | None, trim_from: float | None,
                        trim_to: float | None) -> str | None:
    """What is wrong with trim's steadiness options as given on a command line (``samara trim``,
    ``samara run``, a campaign's ``.args``), in one line, or None (None for an option not given)."""
    import math

    for flag, v in (("--n-sigma", n_sigma), ("--scatter-sigma", scatter_sigma)):
        if v is not None and not (math.isfinite(v) and v > 0):
            return f"{flag} must be a finite number above 0"
    if (trim_from is None) != (trim_to is None):
        return "give both --trim-from and --trim-to, or neither"
    if trim_from is not None and trim_to is not None and not (
            math.isfinite(trim_from) and math.isfinite(trim_to) and trim_to > trim_from):
        return "--trim-to must be a finite time after --trim-from"
    return None
