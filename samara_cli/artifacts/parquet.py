"""Parquet artifacts: zstd where it helps, float64/int64/bool columns, ``unit`` in field metadata and the
provenance as one JSON string under the schema metadata key ``samara``. Every data page carries
a CRC32 that the reader checks, so a damaged file is an error, never different numbers.

Layout (the same table gives the same bytes, whichever way it is written):

- every column PLAIN-encoded, then zstd (level :data:`ZSTD_LEVEL`) where zstd makes it smaller
  (:func:`column_codecs`): the encoding every Parquet reader knows. Measured noise (positions,
  quaternions, residuals, velocities) does not compress at all at that level -- zstd stores its
  blocks raw after trying -- so those columns are stored uncompressed: the same file size (a
  one-hour pose table 166.5 MB either way) for 45 % less CPU in its write (0.21 against 0.39 s).
  Not BYTE_STREAM_SPLIT either for the floats, although it makes a one-hour pose table
  18 % smaller (136 against 166 MB) and its write 16 % faster (0.48 against 0.57 s): fastparquet
  2026.11 (dask's engine, pandas' other one) refuses such a file ("NotImplementedError: Encoding
  9"), as did polars, cuDF and DuckDB until 2023-2024 and as do the Parquet readers built into
  older analysis tools. Reading is as fast either way at this level (0.082 s PLAIN, 0.094 s
  BYTE_STREAM_SPLIT for the one-hour pose table): zstd −1 stores the noise bytes of a measured
  signal almost as they are;
- row groups of :data:`ROW_GROUP_ROWS` rows: a one-hour 500 Hz log is one row group, so each
  column reads back as one Arrow buffer that the table views without a copy;
- the footer's key-value metadata (the ``samara`` JSON, and the Arrow schema with it under
  ``ARROW:schema``, as pyarrow stores it) is added when the file is closed
  (:class:`ParquetStreamWriter`): the columns of a table can be written while its provenance is
  still being computed, and the file has the bytes ``pyarrow.parquet.write_table`` gives the
  whole table with these options.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from samara_cli.atomic import atomic_path
from samara_cli.errors import FormatError
from samara_cli.provenance import check_provenance
from samara_cli.table import Table, canonical_json

META_KEY = b"samara"

#: rows per row group (a one-hour 500 Hz log is 1.8 M rows: one row group)
ROW_GROUP_ROWS = 1 << 22

#: zstd level of the compressed columns: a one-hour pose table's write takes 0.29 s CPU at -1
#: against 0.30 s at 1 (pyarrow's default), for 166.5 against 163.2 MB (231 MB uncompressed)
ZSTD_LEVEL = -1


def _arrow_array(col: np.ndarray) -> pa.Array:
    """The Arrow array of a float64/int64/bool column: floats and integers a view of the numpy
    buffer, booleans packed; no nulls (NaN stays NaN). Not ``pa.array``: that imports pandas
    when it is installed (0.3 s of every stage command)."""
    col = np.ascontiguousarray(col)
    if col.dtype == np.bool_:
        data = pa.py_buffer(np.packbits(col, bitorder="little"))   # Arrow: 8 to a byte, LSB first
        return pa.Array.from_buffers(pa.bool_(), len(col), [None, data])
    return pa.Array.from_buffers(pa.from_numpy_dtype(col.dtype), len(col), [None, pa.py_buffer(col)])


def _schema(names: Sequence[str], units: Mapping[str, str], types: Sequence[pa.DataType],
            meta: Mapping[str, Any] | None) -> pa.Schema:
    fields = [pa.field(name, t, nullable=False, metadata={b"unit": units.get(name, "").encode()})
              for name, t in zip(names, types, strict=True)]
    return pa.schema(fields, metadata=None if meta is None else {META_KEY: canonical_json(meta).encode()})


def to_arrow(table: Table) -> pa.Table:
    """The Arrow table of ``table``: the same columns (float columns without a copy), units in
    field metadata, the provenance under the schema metadata key ``samara``."""
    arrays = [_arrow_array(table.columns[name]) for name in table.names]
    schema = _schema(table.names, table.units, [a.type for a in arrays], table.meta)
    return pa.Table.from_arrays(arrays, schema=schema)


#: the writer's options besides the codecs (every column PLAIN, see the module docstring)
WRITER_OPTIONS: dict[str, Any] = {"use_dictionary": False, "write_statistics": True, "write_page_checksum": True}

#: a column is compressed when zstd makes its probe at least this much smaller (a fraction)
MIN_SAVING = 0.05
#: the probe: this many slices of :data:`PROBE_BYTES` bytes spread evenly over the column
PROBE_SLICES = 8
PROBE_BYTES = 1 << 16


def _probe(data: memoryview) -> bytes:
    n = len(data)
    if n <= PROBE_SLICES * PROBE_BYTES:
        return bytes(data)
    starts = [i * (n - PROBE_BYTES) // (PROBE_SLICES - 1) for i in range(PROBE_SLICES)]
    return b"".join(data[a:a + PROBE_BYTES] for a in starts)


def column_codecs(arrays: Mapping[str, pa.Array]) -> tuple[dict[str, str], dict[str, int]]:
    """Per column, ``(compression, compression_level)`` options of :class:`pyarrow.parquet.ParquetWriter`:
    zstd at :data:`ZSTD_LEVEL` where it saves at least :data:`MIN_SAVING` of a probe of the
    column's data buffer (:data:`PROBE_SLICES` slices spread over it, 0.5 MB in all), else none.

    A function of the values only, so the same table gives the same file: those of the first
    row group (:class:`ParquetStreamWriter` opens the file when it writes it), which decide for
    the later ones too (a table of more than :data:`ROW_GROUP_ROWS` rows whose column changes
    character later costs size or time, never values). An empty column is compressed (nothing
    to decide on).
    """
    codec = pa.Codec("zstd", ZSTD_LEVEL)
    compression: dict[str, str] = {}
    for name, arr in arrays.items():
        buf = arr.buffers()[1]            # (the arrays of _arrow_array: exactly the values, booleans packed)
        probe = b"" if buf is None else _probe(memoryview(buf))
        keep = not probe or len(codec.compress(probe, asbytes=True)) <= (1.0 - MIN_SAVING) * len(probe)
        compression[name] = "zstd" if keep else "none"
    return compression, {n: ZSTD_LEVEL for n, c in compression.items() if c == "zstd"}


def _footer_metadata(schema: pa.Schema, meta: Mapping[str, Any]) -> dict[bytes, bytes]:
    """The key-value metadata ``write_table(..., store_schema=True)`` writes for ``schema`` with
    ``meta``: the schema's own metadata, then the IPC-serialised schema, base64, under
    ``ARROW:schema`` (pyarrow restores field metadata, the units, from it)."""
    full = schema.with_metadata({META_KEY: canonical_json(dict(meta)).encode()})
    return {META_KEY: full.metadata[META_KEY],
            b"ARROW:schema": base64.b64encode(full.serialize().to_pybytes())}


class ParquetStreamWriter:
    """Write a table to Parquet by row blocks, its provenance last; atomically.

    The columns go in by :meth:`write` (any number of rows per call: rows are gathered into row
    groups of :data:`ROW_GROUP_ROWS`, so the file has the same bytes however the rows were cut
    -- the same as :func:`write_parquet` of the whole table), the provenance by :meth:`close`.
    pyarrow releases the GIL while it encodes and compresses: a thread can write the rows of a
    table while another computes the rest of it, or its summary.

    Parameters
    ----------
    path : path
        The target; a temporary file beside it replaces it at :meth:`close` (nothing is left
        behind on an error or :meth:`abort`).
    names : sequence of str
        Column names, in order.
    units : mapping
        Column name -> unit (missing: ``""``).
    dtypes : sequence of numpy dtype
        float64, int64 or bool (the table's column dtypes).

    Use as a context manager, or call :meth:`close` / :meth:`abort`.
    """

    def __init__(self, path: str | os.PathLike[str], names: Sequence[str], units: Mapping[str, str],
                 dtypes: Sequence[np.dtype[Any]]) -> None:
        self._names = list(names)
        types = [pa.from_numpy_dtype(np.dtype(d)) for d in dtypes]
        self._schema = _schema(self._names, units, types, None)
        self._atomic = atomic_path(path)
        self._tmp = self._atomic.__enter__()
        # (opened at the first row group, whose values choose the codecs: column_codecs)
        self._writer: pq.ParquetWriter | None = None
        self._pending: list[dict[str, np.ndarray]] = []
        self._pending_rows = 0
        self._rows = 0
        self._done = False

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append rows: ``columns[name]`` for every column, all the same length."""
        block = {n: np.asarray(columns[n]) for n in self._names}
        k = len(block[self._names[0]]) if self._names else 0
        if any(len(c) != k for c in block.values()):
            raise ValueError("columns of a row block must have the same length")
        self._rows += k
        start = 0
        while start < k:   # fill the current row group; write it when full
            take = min(k - start, ROW_GROUP_ROWS - self._pending_rows)
            self._pending.append({n: c[start:start + take] for n, c in block.items()})
            self._pending_rows += take
            start += take
            if self._pending_rows == ROW_GROUP_ROWS:
                self._flush()

    def flush(self) -> None:
        """Encode and write the rows given so far now, as the last row group: for a writer that
        has all its rows but waits for the provenance (:func:`write_parquet_deferred`). Rows
        written after it start a new row group (the file then differs from one-shot's)."""
        if self._pending:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            if self._rows or not self._names:
                return
            # no rows at all: one empty row group, as write_table writes for an empty table
            self._pending.append({n: np.empty(0, _dtype(t)) for n, t in zip(self._names, self._schema.types,
                                                                             strict=True)})
        parts, self._pending, self._pending_rows = self._pending, [], 0
        arrays = []
        for n in self._names:
            # one contiguous array per column and row group: pages cut the same as one-shot
            col = parts[0][n] if len(parts) == 1 else np.concatenate([p[n] for p in parts])
            arrays.append(_arrow_array(col))
        if self._writer is None:
            self._open(dict(zip(self._names, arrays, strict=True)))
        assert self._writer is not None
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self._schema), row_group_size=ROW_GROUP_ROWS)

    def _open(self, first: Mapping[str, pa.Array]) -> pq.ParquetWriter:
        """Open the file, the codecs chosen on the first row group's columns ``first``."""
        compression, level = column_codecs(first)
        # store_schema=False: the schema with the provenance goes in at close()
        self._writer = pq.ParquetWriter(self._tmp, self._schema, store_schema=False, compression=compression or "zstd",
                                        compression_level=level or None, **WRITER_OPTIONS)
        return self._writer

    def close(self, meta: Mapping[str, Any]) -> None:
        """Write the last rows and the provenance ``meta`` (the table's ``meta``), then put the
        file in place."""
        try:
            self._flush()
            # (no columns at all: no row group, nothing for the codecs to decide on)
            writer = self._open({}) if self._writer is None else self._writer
            writer.add_key_value_metadata(_footer_metadata(self._schema, meta))
            writer.close()
        except BaseException as e:
            self.abort(e)
            raise
        self._done = True
        self._atomic.__exit__(None, None, None)

    def abort(self, exc: BaseException | None = None) -> None:
        """Drop the file (the target is left as it was)."""
        if self._done:
            return
        self._done = True
        try:
            if self._writer is not None:
                self._writer.close()
        finally:
            err = exc or RuntimeError("Parquet write aborted")
            try:
                self._atomic.__exit__(type(err), err, err.__traceback__)
            except BaseException as raised:   # atomic_path re-raises what it was given
                if raised is not err:
                    raise

    def __enter__(self) -> ParquetStreamWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: object) -> None:
        if e is not None:
            self.abort(e)
        elif not self._done:
            self.abort()
            raise RuntimeError("ParquetStreamWriter left without close(meta)")


def write_parquet(table: Table, path: str | os.PathLike[str]) -> None:
    """Write atomically; same table -> same bytes (the layout of the module docstring)."""
    w = ParquetStreamWriter(path, table.names, table.units, [table.columns[n].dtype for n in table.names])
    try:
        w.write(table.columns)
    except BaseException as e:
        w.abort(e)
        raise
    w.close(table.meta)


def write_parquet_deferred(columns: Mapping[str, np.ndarray], units: Mapping[str, str],
                           path: str | os.PathLike[str], meta: Callable[[], Mapping[str, Any]]) -> None:
    """Write ``columns`` now and ``meta()`` last -- the bytes of :func:`write_parquet` of
    ``Table(columns, units, meta())``. Meant for a writer thread: ``meta`` may wait for the
    provenance computed meanwhile (an exception from it drops the file)."""
    names = list(columns)
    w = ParquetStreamWriter(path, names, units, [np.asarray(columns[n]).dtype for n in names])
    try:
        w.write(columns)
        w.flush()                      # encoded and written while meta() is computed elsewhere
        m = meta()
    except BaseException as e:
        w.abort(e)
        raise
    w.close(m)


def _dtype(t: pa.DataType) -> np.dtype[Any]:
    if pa.types.is_boolean(t):
        return np.dtype(np.bool_)
    kind = "f" if pa.types.is_floating(t) else "i" if pa.types.is_signed_integer(t) else "u"
    return np.dtype(f"{kind}{t.bit_width // 8}")


def _chunk_numpy(arr: pa.Array) -> np.ndarray:
    """One chunk without nulls as numpy: a view of its data buffer (booleans unpacked)."""
    dt = _dtype(arr.type)
    n = len(arr)
    data = arr.buffers()[1]
    if n == 0 or data is None:
        return np.empty(0, dt)
    if dt.kind == "b":                       # Arrow packs booleans 8 to a byte, LSB first
        bits = np.unpackbits(np.frombuffer(data, np.uint8), count=arr.offset + n, bitorder="little")
        return bits[arr.offset:].view(np.bool_)
    return np.frombuffer(data, dtype=dt, count=n, offset=arr.offset * dt.itemsize)


def _numpy(chunked: pa.ChunkedArray) -> np.ndarray:
    """A column without nulls as a read-only numpy array: a view of the Arrow buffer where it is
    one chunk of a fixed-width type. Not ``to_numpy``: that copies a chunked array even of one
    chunk, and imports pandas when it is installed (0.25 s of a stage command)."""
    parts = [_chunk_numpy(c) for c in chunked.iterchunks()]
    col = (parts[0] if len(parts) == 1 else np.concatenate(parts) if parts
           else np.empty(0, _dtype(chunked.type)))
    col.flags.writeable = False
    return col


def _iter_fields(at: pa.Table) -> Iterator[tuple[pa.Field, pa.ChunkedArray]]:
    for i, field in enumerate(at.schema):
        yield field, at.column(i)


def from_arrow(at: pa.Table, path: str) -> Table:
    """The table of a samara artifact, or of a user's own Parquet table (DESIGN.md §3.1d).

    A file without the ``samara`` schema metadata (written by pandas, polars, DuckDB...) is
    read as a plain table: numeric and boolean columns (nulls become NaN, integer and boolean
    columns with nulls become float), text and other columns skipped, units from the fields'
    ``unit`` metadata where present, and no provenance (``stage`` None: the stages warn that
    the provenance is unknown and proceed).

    Columns are read-only numpy arrays (views of the Arrow buffers where possible).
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
    for field, chunked in _iter_fields(at):
        t = field.type
        if pa.types.is_floating(t):
            if chunked.null_count:
                col = chunked.fill_null(np.nan).to_numpy().astype(np.float64, copy=False)
            else:
                col = _numpy(chunked).astype(np.float64, copy=False)
        elif pa.types.is_integer(t) or pa.types.is_boolean(t):
            if chunked.null_count:
                if not own:
                    raise FormatError(f"column {field.name!r} has nulls", path)
                col = np.array(chunked.to_pylist(), dtype=np.float64)      # None -> NaN
            else:
                col = _numpy(chunked)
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
        # pandas when it is installed (~0.25 s per stage process). Memory-mapped: the pages are
        # decoded from the page cache, not copied into fresh buffers first (the columns are
        # decoded into buffers of their own)
        with pq.ParquetFile(p, page_checksum_verification=True, memory_map=True) as pf:
            at = pf.read()
    except (pa.ArrowException, OSError, ValueError) as e:   # corrupt files raise any Arrow error
        raise FormatError(f"not a readable Parquet file ({' '.join(str(e).split())[:160]})", p) from None
    table = from_arrow(at, p)
    del at
    pa.default_memory_pool().release_unused()  # give the read buffers back (the compressed pages)
    return table
