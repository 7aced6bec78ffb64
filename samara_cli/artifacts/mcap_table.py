"""MCAP artifacts: the table as channel ``/samara/<stage>`` of JSON messages (one per row,
NaN written as null) with a jsonschema schema; provenance and column list as metadata.

Layout:
- channel ``/samara/<stage>``, message encoding ``json``, schema ``samara.<stage>``
  (``jsonschema``; each property carries its ``unit``);
- metadata record ``samara``: ``{"provenance": <json>, "columns": <json [[name, dtype, unit], ...]>}``;
- extra Foxglove channels for some stages (pose frames...), added by
  :func:`samara_cli.report.foxglove.extra_channels` when that module is present;
- header ``library`` = ``samara <version>``; log_time = ``t`` in ns (row index when there is
  no ``t``), so Foxglove plots the table in the log's time base.

Written by :mod:`samara_cli.artifacts.mcap_writer` (whole blocks of rows per call, zstd chunks of
~1 MB, all channels merged in log-time order, each keeping its row order). Deterministic: no
wall-clock time is written; the same table gives the same bytes.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np

from samara_cli import __version__
from samara_cli.artifacts.provenance import check_provenance
from samara_cli.atomic import atomic_path
from samara_cli.errors import FormatError
from samara_cli.table import Table, canonical_json

LIBRARY = f"samara {__version__}"
_JSON_TYPES = {"f": ["number", "null"], "i": "integer", "b": "boolean"}
_DTYPES = {"f": "float64", "i": "int64", "b": "bool"}
ROW_BLOCK = 65536          # rows per block of messages built and written at once


def table_schema(table: Table, stage: str) -> dict[str, Any]:
    """The jsonschema describing one row message."""
    props = {
        n: {"type": _JSON_TYPES[table.columns[n].dtype.kind], "unit": table.units[n]} for n in table.names
    }
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"samara.{stage}",
            "type": "object", "properties": props, "required": table.names, "additionalProperties": False}


def _row_text(table: Table, a: int, b: int):
    """Rows ``a:b`` as compact JSON objects in one Arrow string array, built column-wise (no
    per-row Python formatting): floats in their shortest round-trip form, NaN and ±inf as null."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if len(table.names) == 0:
        return pa.array([b"{}"] * (b - a), type=pa.large_binary())
    parts: list = []
    for i, n in enumerate(table.names):
        c = table.columns[n][a:b]
        text = pc.cast(pa.array(c), pa.string())
        if c.dtype.kind == "f":
            text = pc.if_else(pa.array(~np.isfinite(c)), pa.scalar("null"), text)
        parts.append(pa.scalar(("{" if i == 0 else ",") + json.dumps(n) + ":"))
        parts.append(text)
    parts.append(pa.scalar("}"))
    return pc.binary_join_element_wise(*parts, "")


def _row_blocks(table: Table, ns: np.ndarray):
    from samara_cli.artifacts.mcap_writer import MessageBlock

    for a in range(0, table.n_rows, ROW_BLOCK):
        b = min(table.n_rows, a + ROW_BLOCK)
        yield MessageBlock.from_arrow(ns[a:b], _row_text(table, a, b))


def _list_blocks(messages):
    """(log_time_ns, bytes) pairs (a list or :class:`samara_cli.report.foxglove.Messages`) in blocks."""
    from samara_cli.artifacts.mcap_writer import MessageBlock

    if hasattr(messages, "times") and hasattr(messages, "data"):
        times, data = messages.times, messages.data
    else:
        pairs = list(messages)
        times, data = [p[0] for p in pairs], [p[1] for p in pairs]
    for a in range(0, len(times), ROW_BLOCK):
        yield MessageBlock.from_list(np.asarray(times[a:a + ROW_BLOCK], dtype=np.int64), data[a:a + ROW_BLOCK])


def log_times_ns(table: Table) -> np.ndarray:
    """Message log times: ``t`` in ns (the row index where t is absent, not finite or outside [0, 1e9) s)."""
    n = table.n_rows
    if "t" in table and table.columns["t"].dtype.kind == "f":
        t = table.columns["t"]
        ok = np.isfinite(t) & (t >= 0) & (t < 1e9)
        ns = np.where(ok, np.round(np.where(ok, t, 0.0) * 1e9), np.arange(n))
        return ns.astype(np.int64)
    return np.arange(n, dtype=np.int64)


def write_mcap(table: Table, path: str | os.PathLike) -> None:
    """Write ``table`` as an MCAP artifact (layout in the module docstring), atomically.

    Messages of all channels are merged in log-time order (each channel keeps its row order) and
    written by :class:`samara_cli.artifacts.mcap_writer.McapWriter` a block of rows at a time.
    """
    from samara_cli.artifacts.mcap_writer import McapWriter, write_streams

    stage = str(table.meta.get("stage") or "table")
    schema = canonical_json(table_schema(table, stage)).encode()
    columns = [[n, _DTYPES[table.columns[n].dtype.kind], table.units[n]] for n in table.names]
    try:
        from samara_cli.report.foxglove import extra_channels
    except ImportError:  # pragma: no cover - report package absent
        extra_channels = None  # type: ignore[assignment]
    extras = list(extra_channels(table)) if extra_channels is not None else []

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            w = McapWriter(f, library=LIBRARY)
            sid = w.add_schema(f"samara.{stage}", "jsonschema", schema)
            cid = w.add_channel(f"/samara/{stage}", "json", sid, {"unit_source": "schema"})
            streams = [(cid, _row_blocks(table, log_times_ns(table)))]
            for topic, schema_name, schema_data, messages in extras:
                xs = w.add_schema(schema_name, "jsonschema", schema_data)
                streams.append((w.add_channel(topic, "json", xs), _list_blocks(messages)))
            write_streams(w, streams)
            w.add_metadata("samara", {"provenance": canonical_json(table.meta),
                                      "columns": json.dumps(columns, separators=(",", ":"))})
            w.finish()


_DECODE_ERRORS = (ValueError, KeyError, struct.error, EOFError, IndexError, TypeError, OSError, AssertionError,
                  OverflowError)


def _decompression_errors() -> tuple[type[BaseException], ...]:
    """What the chunk decompressors raise on corrupt data (zstd; lz4 raises RuntimeError)."""
    errors: list[type[BaseException]] = [RuntimeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap depends on it
        pass
    return tuple(errors)


def read_mcap(path: str | os.PathLike, channel: str | None = None) -> Table:
    """Read the table channel back (``channel`` to choose when the file has several)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = os.fspath(path)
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
    except (McapError, *_DECODE_ERRORS, *_decompression_errors()) as e:
        raise FormatError(f"corrupt or truncated MCAP ({type(e).__name__}: {' '.join(str(e).split())[:120]})", p) from None
    if not isinstance(columns, list) or not all(isinstance(c, list) and len(c) == 3 and all(isinstance(x, str) for x in c)
                                                for c in columns):
        raise FormatError("MCAP column list is malformed", p)
    return Table(*_decode_rows(data, columns, p), meta)


def _decode_rows(data: list[bytes], columns: list, path: str) -> tuple[dict, dict]:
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
