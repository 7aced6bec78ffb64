"""Writing MCAP artifacts: the table as channel ``/samara/<stage>`` of JSON messages (one per
row, NaN written as null) with a jsonschema schema; provenance and column list as metadata.
Read back by :func:`samara_cli.mcap_rows.read_table_mcap` (beside the layout's definition).

Layout:
- channel ``/samara/<stage>``, message encoding ``json``, schema ``samara.<stage>``
  (``jsonschema``; each property carries its ``unit``);
- metadata record ``samara``: ``{"provenance": <json>, "columns": <json [[name, dtype, unit], ...]>}``;
- extra Foxglove channels for some stages (pose frames...), from
  :func:`samara_cli.artifacts.foxglove.extra_channels`;
- header ``library`` = ``samara <version>``; log_time = ``t`` in ns (row index when there is
  no ``t``), so Foxglove plots the table in the log's time base.

Written by :mod:`samara_cli.artifacts.mcap_writer` (whole blocks of rows per call, zstd chunks of
~1 MB, all channels merged in log-time order, each keeping its row order). Deterministic: no
wall-clock time is written; the same table gives the same bytes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from samara_cli import __version__
from samara_cli.atomic import atomic_path
from samara_cli.table import Table, canonical_json

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.artifacts.foxglove import Messages
    from samara_cli.artifacts.mcap_writer import MessageBlock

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


def _row_text(table: Table, a: int, b: int) -> Any:
    """Rows ``a:b`` as compact JSON objects in one Arrow string array, built column-wise (no
    per-row Python formatting): floats in their shortest round-trip form, NaN and ±inf as null."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if len(table.names) == 0:
        return pa.array([b"{}"] * (b - a), type=pa.large_binary())
    parts: list[Any] = []
    for i, n in enumerate(table.names):
        c = table.columns[n][a:b]
        text = pc.cast(pa.array(c), pa.string())
        if c.dtype.kind == "f":
            text = pc.if_else(pa.array(~np.isfinite(c)), pa.scalar("null"), text)
        parts.append(pa.scalar(("{" if i == 0 else ",") + json.dumps(n) + ":"))
        parts.append(text)
    parts.append(pa.scalar("}"))
    return pc.binary_join_element_wise(*parts, "")


def _row_blocks(table: Table, ns: np.ndarray) -> Iterator[MessageBlock]:
    from samara_cli.artifacts.mcap_writer import MessageBlock

    for a in range(0, table.n_rows, ROW_BLOCK):
        b = min(table.n_rows, a + ROW_BLOCK)
        yield MessageBlock.from_arrow(ns[a:b], _row_text(table, a, b))


def _list_blocks(messages: Messages) -> Iterator[MessageBlock]:
    """:class:`samara_cli.artifacts.foxglove.Messages` in blocks of :data:`ROW_BLOCK`."""
    from samara_cli.artifacts.mcap_writer import MessageBlock

    times, data = messages.times, messages.data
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


def write_mcap(table: Table, path: str | os.PathLike[str]) -> None:
    """Write ``table`` as an MCAP artifact (layout in the module docstring), atomically.

    Messages of all channels are merged in log-time order (each channel keeps its row order) and
    written by :class:`samara_cli.artifacts.mcap_writer.McapWriter` a block of rows at a time.
    """
    from samara_cli.artifacts.foxglove import extra_channels
    from samara_cli.artifacts.mcap_writer import McapWriter, write_streams

    stage = str(table.meta.get("stage") or "table")
    schema = canonical_json(table_schema(table, stage)).encode()
    columns = [[n, _DTYPES[table.columns[n].dtype.kind], table.units[n]] for n in table.names]
    extras = extra_channels(table)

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
