"""A samara table stored in MCAP: the layout, and reading it back.

Layout (written by :func:`samara_cli.artifacts.mcap_table.write_mcap`):

- channel ``/samara/<stage>``, message encoding ``json``, schema ``samara.<stage>``
  (``jsonschema``; each property carries its ``unit``); one message per row, NaN as null;
- metadata record ``samara``: ``{"provenance": <json>, "columns": <json [[name, dtype, unit], ...]>}``;
- log_time = ``t`` in ns (row index when there is no ``t``).

This is the ground floor shared by the two file-I/O packages: :mod:`samara_cli.artifacts`
reads its MCAP artifacts with :func:`read_table_mcap`, and :mod:`samara_cli.formats` reads
a samara markers table recorded to MCAP with it, without either package importing the other.
"""

from __future__ import annotations

import json
import os
import struct

import numpy as np

from samara_cli.errors import FormatError
from samara_cli.provenance import check_provenance
from samara_cli.table import Table

#: what the mcap reader raises on damaged records (besides McapError and the decompressors')
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    ValueError, KeyError, struct.error, EOFError, IndexError, TypeError, OSError, AssertionError, OverflowError)


def decompression_errors() -> tuple[type[BaseException], ...]:
    """What the chunk decompressors raise on corrupt data (zstd; lz4 raises RuntimeError)."""
    errors: list[type[BaseException]] = [RuntimeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap depends on it
        pass
    return tuple(errors)


def read_table_mcap(path: str | os.PathLike[str], channel: str | None = None) -> Table:
    """Read a samara table from an MCAP file.

    Parameters
    ----------
    path : str or path-like
    channel : str, optional
        The topic holding the rows; ``/samara/<stage>`` (the stage named by the provenance)
        when omitted.

    Returns
    -------
    Table
        Columns, units and provenance as written.

    Raises
    ------
    FormatError
        No ``samara`` metadata record, damaged provenance or column list, corrupt or
        truncated file, rows that do not match the column list.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = os.fspath(path)
    failures: tuple[type[BaseException], ...] = (McapError, *DECODE_ERRORS, *decompression_errors())
    try:
        with open(p, "rb") as f:
            # chunk CRCs checked: a corrupted chunk may still decompress (zstd has no checksum here)
            reader = make_reader(f, validate_crcs=True)
            meta_rec = None
            for m in reader.iter_metadata():
                if m.name == "samara":
                    meta_rec = m.metadata
            if meta_rec is None:
                raise FormatError("MCAP file has no 'samara' metadata record: not a samara artifact"
                                  " (raw marker logs are read with `samara ingest`)", p)
            meta = check_provenance(json.loads(meta_rec["provenance"]), p)
            columns = json.loads(meta_rec["columns"])
            stage = str(meta.get("stage") or "table")
            topic = channel or f"/samara/{stage}"
            data: list[bytes] = [message.data for _s, _c, message in
                                 reader.iter_messages(topics=[topic], log_time_order=False)]
    except FormatError:
        raise
    except failures as e:
        raise FormatError(f"corrupt or truncated MCAP ({type(e).__name__}: {' '.join(str(e).split())[:120]})", p) from None
    if not isinstance(columns, list) or not all(isinstance(c, list) and len(c) == 3 and all(isinstance(x, str) for x in c)
                                                for c in columns):
        raise FormatError("MCAP column list is malformed", p)
    cols, units = _decode_rows(data, columns, p)
    return Table(cols, units, meta)


def _decode_rows(data: list[bytes], columns: list[list[str]], path: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Parse the row messages column-wise with Arrow's JSON reader (null -> NaN)."""
    import pyarrow as pa
    import pyarrow.json as pj

    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}
    for name, dtype, _unit in columns:
        if dtype not in types:
            raise FormatError(f"column {name!r} has unknown dtype {dtype!r}", path)
    schema = pa.schema([(name, types[dtype]) for name, dtype, _ in columns])
    cols: dict[str, np.ndarray] = {}
    units = {name: unit for name, _, unit in columns}
    if not data:
        return {name: np.zeros(0, dtype=types[d].to_pandas_dtype()) for name, d, _ in columns}, units
    try:
        at = pj.read_json(pa.py_buffer(b"\n".join(data)),
                          read_options=pj.ReadOptions(block_size=1 << 26, use_threads=True),
                          parse_options=pj.ParseOptions(explicit_schema=schema, unexpected_field_behavior="error"))
    except (pa.ArrowInvalid, ValueError) as e:
        raise FormatError(f"MCAP rows do not match the column list ({' '.join(str(e).split())[:120]})", path) from None
    if at.num_rows != len(data):
        raise FormatError("MCAP rows could not all be decoded", path)
    for name, dtype, _unit in columns:
        col = at.column(name)
        if dtype == "float64":
            cols[name] = col.fill_null(np.nan).to_numpy() if col.null_count else col.to_numpy()
        else:
            if col.null_count:
                raise FormatError(f"column {name!r} has nulls", path)
            cols[name] = col.to_numpy()
    return cols, units
