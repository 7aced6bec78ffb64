"""Artifact I/O: one :class:`~samara_cli.table.Table` per file, format by extension.

``.parquet`` (default between stages) and ``.mcap`` both round-trip a table exactly:
columns and their dtypes, units and provenance. Writers are atomic and deterministic.
"""

from __future__ import annotations

import os

from samara_cli.errors import InputError
from samara_cli.table import Table

FORMATS = (".parquet", ".mcap")


def _ext(path: str | os.PathLike[str]) -> str:
    return os.path.splitext(os.fspath(path))[1].lower()


def write_table(table: Table, path: str | os.PathLike[str]) -> None:
    """Write ``table`` to ``path`` (.parquet or .mcap), atomically."""
    ext = _ext(path)
    if ext == ".parquet":
        from samara_cli.artifacts.parquet import write_parquet

        write_parquet(table, path)
    elif ext == ".mcap":
        from samara_cli.artifacts.mcap_table import write_mcap

        write_mcap(table, path)
    else:
        raise InputError(f"unsupported artifact extension {ext or '(none)'}: use .parquet or .mcap", os.fspath(path))


def read_table(path: str | os.PathLike[str], channel: str | None = None) -> Table:
    """Read a table written by :func:`write_table` (errors are one-line, naming the file)."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise InputError("file not found", p)
    if os.path.isdir(p):
        raise InputError("is a directory, expected a .parquet or .mcap file", p)
    ext = _ext(p)
    if ext == ".parquet":
        from samara_cli.artifacts.parquet import read_parquet

        return read_parquet(p)
    if ext == ".mcap":
        from samara_cli.mcap_rows import read_table_mcap

        return read_table_mcap(p, channel=channel)
    if ext == ".csv":               # a plain CSV with named columns (numeric columns only)
        from samara_cli.artifacts.csv_table import read_csv_table

        return read_csv_table(p)
    # sniff: parquet starts with PAR1, mcap with \x89MCAP
    with open(p, "rb") as f:
        head = f.read(8)
    if head[:4] == b"PAR1":
        from samara_cli.artifacts.parquet import read_parquet

        return read_parquet(p)
    if head[:5] == b"\x89MCAP":
        from samara_cli.mcap_rows import read_table_mcap

        return read_table_mcap(p, channel=channel)
    raise InputError(f"not a samara artifact (extension {ext or '(none)'}; expected .parquet or .mcap)", p)
