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

Deterministic: no wall-clock time is written; the same table gives the same bytes.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any, Iterable

import numpy as np

from samara_cli import __version__
from samara_cli.atomic import atomic_path
from samara_cli.errors import FormatError
from samara_cli.table import Table, canonical_json

LIBRARY = f"samara {__version__}"
_JSON_TYPES = {"f": ["number", "null"], "i": "integer", "b": "boolean"}
_DTYPES = {"f": "float64", "i": "int64", "b": "bool"}


def table_schema(table: Table, stage: str) -> dict[str, Any]:
    """The jsonschema describing one row message."""
    props = {
        n: {"type": _JSON_TYPES[table.columns[n].dtype.kind], "unit": table.units[n]} for n in table.names
    }
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"samara.{stage}",
            "type": "object", "properties": props, "required": table.names, "additionalProperties": False}


def _row_messages(table: Table) -> Iterable[bytes]:
    names = table.names
    # Python lists of native values: repr(float) round-trips exactly, NaN -> None -> null
    lists = []
    for n in names:
        c = table.columns[n]
        if c.dtype.kind == "f":
            vals = c.tolist()
            if np.isnan(c).any():
                vals = [None if v != v else v for v in vals]
            lists.append(vals)
        else:
            lists.append(c.tolist())
    keys = [json.dumps(n) for n in names]
    dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode
    for row in zip(*lists):
        yield ("{" + ",".join(f"{k}:{dumps(v)}" for k, v in zip(keys, row)) + "}").encode()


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
    from mcap.writer import CompressionType, Writer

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
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start(profile="", library=LIBRARY)
            sid = w.register_schema(name=f"samara.{stage}", encoding="jsonschema", data=schema)
            cid = w.register_channel(topic=f"/samara/{stage}", message_encoding="json", schema_id=sid,
                                     metadata={"unit_source": "schema"})
            for i, (ts, msg) in enumerate(zip(log_times_ns(table).tolist(), _row_messages(table))):
                w.add_message(channel_id=cid, log_time=ts, data=msg, publish_time=ts, sequence=i)
            for topic, schema_name, schema_data, messages in extras:
                xs = w.register_schema(name=schema_name, encoding="jsonschema", data=schema_data)
                xc = w.register_channel(topic=topic, message_encoding="json", schema_id=xs)
                for i, (ts, msg) in enumerate(messages):
                    w.add_message(channel_id=xc, log_time=int(ts), data=msg, publish_time=int(ts), sequence=i)
            w.add_metadata("samara", {"provenance": canonical_json(table.meta),
                                      "columns": json.dumps(columns, separators=(",", ":"))})
            w.finish()


_DECODE_ERRORS = (ValueError, KeyError, struct.error, EOFError, IndexError, TypeError, OSError, AssertionError)


def read_mcap(path: str | os.PathLike, channel: str | None = None) -> Table:
    """Read the table channel back (``channel`` to choose when the file has several)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = os.fspath(path)
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            meta_rec = None
            for m in reader.iter_metadata():
                if m.name == "samara":
                    meta_rec = m.metadata
            if meta_rec is None:
                raise FormatError("MCAP file has no 'samara' metadata record: not a samara artifact"
                                  " (raw marker logs are read with `samara ingest`)", p)
            meta = json.loads(meta_rec["provenance"])
            columns = json.loads(meta_rec["columns"])
            stage = str(meta.get("stage") or "table")
            topic = channel or f"/samara/{stage}"
            names = [c[0] for c in columns]
            rows: list[dict] = []
            for _schema, ch, message in reader.iter_messages(topics=[topic], log_time_order=False):
                rows.append(json.loads(message.data))
    except FormatError:
        raise
    except (McapError, *_DECODE_ERRORS) as e:
        raise FormatError(f"corrupt or truncated MCAP ({type(e).__name__}: {' '.join(str(e).split())[:120]})", p) from None

    cols: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    try:
        for name, dtype, unit in columns:
            vals = [r[name] for r in rows]
            if dtype == "float64":
                cols[name] = np.array([np.nan if v is None else v for v in vals], dtype=np.float64)
            elif dtype == "int64":
                cols[name] = np.array(vals, dtype=np.int64)
            elif dtype == "bool":
                cols[name] = np.array(vals, dtype=np.bool_)
            else:
                raise FormatError(f"column {name!r} has unknown dtype {dtype!r}", p)
            units[name] = unit
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(f"MCAP rows do not match the column list ({type(e).__name__}: {e})", p) from None
    if not names and rows:
        raise FormatError("MCAP column list is empty", p)
    return Table(cols, units, meta)
