"""Parquet artifacts: zstd, float64/int64/bool columns, ``unit`` in field metadata and the
provenance as one JSON string under the schema metadata key ``samara``. Every data page carries
a CRC32 that the reader checks, so a damaged file is an error, never different numbers."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from samara_cli.atomic import atomic_path
from samara_cli.errors import FormatError
from samara_cli.provenance import check_provenance
from samara_cli.table import Table, canonical_json

META_KEY = b"samara"


def to_arrow(table: Table) -> pa.Table:
    fields, arrays = [], []
    for name in table.names:
        col = table.columns[name]
        arr = pa.array(col, from_pandas=False)  # NaN stays NaN (not null) for floats
        fields.append(pa.field(name, arr.type, nullable=False, metadata={b"unit": table.units[name].encode()}))
        arrays.append(arr)
    schema = pa.schema(fields, metadata={META_KEY: canonical_json(table.meta).encode()})
    return pa.Table.from_arrays(arrays, schema=schema)


def write_parquet(table: Table, path: str | os.PathLike[str]) -> None:
    """Write atomically with zstd; same table -> same bytes."""
    at = to_arrow(table)
    with atomic_path(path) as tmp:
        pq.write_table(at, tmp, compression="zstd", use_dictionary=False, write_statistics=True,
                       row_group_size=1 << 20, store_schema=True, write_page_checksum=True)


def from_arrow(at: pa.Table, path: str) -> Table:
    """The table of a samara artifact, or of a user's own Parquet table (DESIGN.md §3.1d).

    A file without the ``samara`` schema metadata (written by pandas, polars, DuckDB...) is
    read as a plain table: numeric and boolean columns (nulls become NaN, integer and boolean
    columns with nulls become float), text and other columns skipped, units from the fields'
    ``unit`` metadata where present, and no provenance (``stage`` None: the stages warn that
    the provenance is unknown and proceed).
    """
    meta_raw = (at.schema.metadata or {}).get(META_KEY)
    own = meta_raw is None
    meta: dict[str, object] = {}
    if meta_raw is not None:
        try:
            meta = json.loads(meta_raw)
        except ValueError:
            raise FormatError("corrupt 'samara' metadata (not JSON)", path) from None
        meta = check_provenance(meta, path)
    cols, units = {}, {}
    for i, field in enumerate(at.schema):
        chunked = at.column(i)
        t = field.type
        if pa.types.is_floating(t):
            col = chunked.to_numpy().astype(np.float64, copy=False)
            if chunked.null_count:
                col = chunked.fill_null(np.nan).to_numpy()
        elif pa.types.is_integer(t) or pa.types.is_boolean(t):
            if chunked.null_count:
                if not own:
                    raise FormatError(f"column {field.name!r} has nulls", path)
                col = np.array(chunked.to_pylist(), dtype=np.float64)      # None -> NaN
            else:
                col = chunked.to_numpy()
        elif own:
            continue   # a user's text or date column: not a signal any stage reads
        else:
            raise FormatError(f"column {field.name!r} has unsupported type {t}", path)
        cols[field.name] = col
        units[field.name] = (field.metadata or {}).get(b"unit", b"").decode()
    if own and not cols:
        raise FormatError("Parquet file has no 'samara' metadata and no numeric column: not a table any stage "
                          "reads", path)
    return Table(cols, units, meta)


def read_parquet(path: str | os.PathLike[str]) -> Table:
    p = os.fspath(path)
    try:
        # page CRCs checked: without them a damaged data page can decompress to other numbers.
        # ParquetFile, not pq.read_table: that goes through pyarrow.dataset, which imports
        # pandas when it is installed (~0.25 s per stage process)
        with pq.ParquetFile(p, page_checksum_verification=True) as pf:
            at = pf.read()
    except (pa.ArrowException, OSError, ValueError) as e:   # corrupt files raise any Arrow error
        raise FormatError(f"not a readable Parquet file ({' '.join(str(e).split())[:160]})", p) from None
    table = from_arrow(at, p)
    del at
    pa.default_memory_pool().release_unused()  # give the read buffers back (~200 MB for a one-hour log)
    return table
