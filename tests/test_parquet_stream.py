"""The Parquet artifact writer and reader (samara_cli.artifacts.parquet): a table written in any
row blocks, or its columns first and its provenance last, gives the bytes pyarrow's own
``write_table`` gives the whole table; the layout (zstd, plain encoding, page CRCs,
units, ``samara`` metadata) is what plain pyarrow and pandas read; reading views the Arrow
buffers without a copy and without importing pandas."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import samara_cli.artifacts.parquet as pqmod
from samara_cli.artifacts import read_table, write_table
from samara_cli.artifacts.parquet import (
    ParquetStreamWriter,
    from_arrow,
    to_arrow,
    write_parquet,
    write_parquet_deferred,
)
from samara_cli.table import Table, canonical_json, stage_table

REALWORLD = Path(__file__).resolve().parents[2] / "shared" / "realworld"
SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _table(n: int, seed: int = 0) -> Table:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    x[rng.random(n) < 0.1] = np.nan
    return stage_table("pose", {"t": np.arange(n) * 0.002, "frame": np.arange(n, dtype=np.int64) + 7,
                                "x": x, "valid": rng.random(n) < 0.7, "n": rng.integers(-5, 5, n)},
                       {"t": "s", "x": "m"}, parameters={"a": 1.5}, summary={"frames": n, "note": "é"})


def _pyarrow_table(table: Table) -> pa.Table:
    """The Arrow table by pyarrow's own conversion (``pa.array``) and schema."""
    fields = [pa.field(c, pa.from_numpy_dtype(table[c].dtype), nullable=False,
                       metadata={b"unit": table.units[c].encode()}) for c in table.names]
    meta = {b"samara": canonical_json(table.meta).encode()}
    return pa.Table.from_arrays([pa.array(table[c], from_pandas=False) for c in table.names],
                                schema=pa.schema(fields, metadata=meta))


def _pyarrow_bytes(table: Table, path: Path) -> bytes:
    """The file pyarrow's one-shot writer makes of the whole table with the artifact options
    (the reference the streamed writer must reproduce)."""
    at = _pyarrow_table(table)
    first = {c: pqmod._arrow_array(table[c][:pqmod.ROW_GROUP_ROWS]) for c in table.names}
    compression, level = pqmod.column_codecs(first)
    pq.write_table(at, path, compression=compression, compression_level=level, use_dictionary=False, write_statistics=True,
                   store_schema=True, write_page_checksum=True, row_group_size=pqmod.ROW_GROUP_ROWS)
    return path.read_bytes()


@pytest.mark.parametrize("rows_per_group", [5, 64, pqmod.ROW_GROUP_ROWS])
@SETTINGS
@given(n=st.integers(0, 150), cuts=st.lists(st.integers(0, 150), max_size=6))
def test_any_row_blocks_give_the_bytes_of_pyarrow_write_table(tmp_path, monkeypatch, rows_per_group, n, cuts):
    monkeypatch.setattr(pqmod, "ROW_GROUP_ROWS", rows_per_group)
    table = _table(n)
    ref = _pyarrow_bytes(table, tmp_path / "ref.parquet")
    write_parquet(table, tmp_path / "one.parquet")
    assert (tmp_path / "one.parquet").read_bytes() == ref
    edges = [0, *sorted(c for c in cuts if c <= n), n]
    with ParquetStreamWriter(tmp_path / "blocks.parquet", table.names, table.units,
                             [table[c].dtype for c in table.names]) as w:
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            w.write({c: table[c][a:b] for c in table.names})
        w.close(table.meta)
    assert (tmp_path / "blocks.parquet").read_bytes() == ref
    back = read_table(tmp_path / "blocks.parquet")
    assert back.equals(table) and back.meta == table.meta
    md = pq.ParquetFile(tmp_path / "blocks.parquet").metadata
    assert md.num_row_groups == max(1, -(-n // rows_per_group))   # an empty table: one empty group


@SETTINGS
@given(n=st.integers(0, 70), step=st.integers(1, 3))
def test_to_arrow_is_pyarrows_own_conversion(n, step):
    """Booleans of any length (partial last byte), strided columns, NaN kept (not null)."""
    base = _table(n * step, seed=n)
    table = Table({c: base[c][::step] for c in base.names}, base.units, base.meta)
    at, ref = to_arrow(table), _pyarrow_table(table)
    assert at.schema.equals(ref.schema, check_metadata=True)
    for c in table.names:
        a, b = at.column(c).to_numpy(), ref.column(c).to_numpy()
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), c      # NaN bits too
        assert at.column(c).null_count == 0


def test_deferred_provenance_gives_the_same_bytes(tmp_path):
    table = _table(1000, seed=3)
    write_parquet(table, tmp_path / "a.parquet")
    write_parquet_deferred(table.columns, table.units, tmp_path / "b.parquet", lambda: table.meta)
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_deferred_write_encodes_the_columns_before_waiting_for_the_provenance(tmp_path, monkeypatch):
    """The point of the deferred write: the columns are encoded and written while ``meta()``
    waits (on the caller's other thread), not buffered until it returns."""
    events = []
    plain = pq.ParquetWriter.write_table

    def write_table(self, *a, **k):
        events.append("columns")
        return plain(self, *a, **k)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", write_table)
    cols = {"t": np.arange(1000.0), "x": np.sin(np.arange(1000.0))}

    def meta():
        events.append("meta")
        return {"stage": "test"}

    pqmod.write_parquet_deferred(cols, {"t": "s", "x": "m"}, tmp_path / "a.parquet", meta)
    assert events == ["columns", "meta"]
    monkeypatch.undo()
    pqmod.write_parquet(Table(cols, {"t": "s", "x": "m"}, {"stage": "test"}), tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_a_failing_provenance_or_write_leaves_the_previous_file(tmp_path, monkeypatch):
    p = tmp_path / "a.parquet"
    write_table(_table(50), p)
    before = p.read_bytes()

    def meta() -> dict:
        raise RuntimeError("summary failed")

    with pytest.raises(RuntimeError, match="summary failed"):
        write_parquet_deferred(_table(60).columns, {}, p, meta)
    assert p.read_bytes() == before
    w = ParquetStreamWriter(p, ["x"], {}, [np.dtype(np.float64)])
    w.write({"x": np.arange(3.0)})
    w.abort()
    with pytest.raises(RuntimeError, match="without close"), ParquetStreamWriter(p, ["x"], {}, [np.dtype(float)]):
        pass
    with pytest.raises(ValueError, match="same length"), ParquetStreamWriter(p, ["x", "y"], {}, [np.dtype(float)] * 2) as w:
        w.write({"x": np.arange(3.0), "y": np.arange(2.0)})
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.parquet"]


def test_layout_read_by_plain_pyarrow_and_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    table = _table(3000, seed=5)
    p = tmp_path / "a.parquet"
    write_table(table, p)
    md = pq.ParquetFile(p).metadata
    cols = {md.schema.column(i).name: md.row_group(0).column(i) for i in range(md.num_columns)}
    # zstd where it makes the column smaller (a regular clock, small integers), none on noise
    # (x, noise with 10 % NaN: zstd saves on the repeated NaN words; see the test below)
    assert {k: c.compression for k, c in cols.items() if k != "x"} == {"t": "ZSTD", "frame": "ZSTD", "n": "ZSTD",
                                                                      "valid": "UNCOMPRESSED"}
    # every column PLAIN (RLE only for the levels): the encoding every reader knows
    assert all(set(c.encodings) <= {"PLAIN", "RLE"} for c in cols.values()), {k: c.encodings for k, c in cols.items()}
    for read in (lambda: pq.read_schema(p), lambda: pq.read_table(p).schema, lambda: pq.ParquetFile(p).schema_arrow):
        schema = read()
        assert json.loads(schema.metadata[b"samara"]) == json.loads(json.dumps(table.meta))
        assert schema.field("x").metadata[b"unit"] == b"m"
    df = pd.read_parquet(p)
    for c in table.names:
        np.testing.assert_array_equal(df[c].to_numpy(), table[c])


def test_codecs_follow_what_zstd_does_to_the_whole_column(tmp_path):
    """The probe (a few slices of each column) decides as zstd on the whole column would: a
    column is compressed exactly when zstd saves at least MIN_SAVING of all of it; and skipping
    zstd on noise costs no bytes."""
    rng = np.random.default_rng(11)
    n = 600_000
    noise = rng.normal(size=n)
    cols = {"t": np.arange(n) * 0.002, "noise": noise, "quantised": np.round(noise, 3),
            "const": np.full(n, 0.25), "mostly_nan": np.where(rng.random(n) < 0.9, np.nan, noise),
            "half": np.where(np.arange(n) < n // 2, 0.0, noise), "flag": rng.random(n) < 0.5,
            "count": rng.integers(0, 4, n)}
    table = Table(cols, {}, {"stage": "test"})
    p = tmp_path / "a.parquet"
    write_table(table, p)
    md = pq.ParquetFile(p).metadata
    got = {md.schema.column(i).name: md.row_group(0).column(i).compression for i in range(md.num_columns)}
    codec = pa.Codec("zstd", pqmod.ZSTD_LEVEL)
    for c, v in cols.items():
        raw = np.packbits(v, bitorder="little").tobytes() if v.dtype == bool else v.tobytes()
        saves = 1.0 - len(codec.compress(raw, asbytes=True)) / len(raw)
        assert got[c] == ("ZSTD" if saves >= pqmod.MIN_SAVING else "UNCOMPRESSED"), (c, saves)
    assert got["noise"] == "UNCOMPRESSED" and got["t"] == "ZSTD" and got["const"] == "ZSTD"
    # the file is within 1 % of the one zstd on every column gives
    ref = tmp_path / "all_zstd.parquet"
    pq.write_table(to_arrow(table), ref, compression="zstd", compression_level=pqmod.ZSTD_LEVEL,
                   row_group_size=pqmod.ROW_GROUP_ROWS, **pqmod.WRITER_OPTIONS)
    assert p.stat().st_size <= 1.01 * ref.stat().st_size
    assert read_table(p).equals(table)


def test_tables_without_columns_or_without_a_compressible_one(tmp_path):
    """The codecs are chosen when the first row group is written: a table of no columns (no
    row group to choose on) and one of noise only (no compressed column) are written too."""
    empty = Table({}, {}, {"stage": "test"})
    write_table(empty, tmp_path / "none.parquet")
    assert read_table(tmp_path / "none.parquet").names == [] and read_table(tmp_path / "none.parquet").meta == empty.meta
    noise = Table({"x": np.random.default_rng(0).normal(size=5000)}, {"x": "m"}, {"stage": "test"})
    write_table(noise, tmp_path / "noise.parquet")
    md = pq.ParquetFile(tmp_path / "noise.parquet").metadata
    assert md.row_group(0).column(0).compression == "UNCOMPRESSED"
    assert read_table(tmp_path / "noise.parquet").equals(noise)


def test_columns_are_read_only_views_of_one_row_group(tmp_path):
    table = _table(20_000, seed=1)
    p = tmp_path / "a.parquet"
    write_table(table, p)
    back = read_table(p)
    for c in table.names:
        assert not back[c].flags.writeable
        assert back[c].dtype == table[c].dtype
    with pytest.raises(ValueError):
        back["x"][0] = 1.0


def test_sliced_and_chunked_arrow_columns_read_as_numpy():
    """Chunks with offsets (booleans not on a byte boundary), several chunks, none."""
    rng = np.random.default_rng(2)
    b = rng.random(101) < 0.5
    f = rng.normal(size=101)
    i = rng.integers(-9, 9, 102).astype(np.int32)
    at = pa.table({"b": pa.chunked_array([pa.array(b[:13]), pa.array(b)[13:]]),
                   "f": pa.chunked_array([pa.array(f)[3:50], pa.array(f)[50:], pa.array(f)[:3]]),
                   "i": pa.chunked_array([pa.array(i)[1:]])})
    t = from_arrow(at, "x")
    np.testing.assert_array_equal(t["b"], b)
    np.testing.assert_array_equal(t["f"], np.concatenate([f[3:], f[:3]]))
    np.testing.assert_array_equal(t["i"], i[1:])
    assert t["i"].dtype == np.int64 and t["b"].dtype == np.bool_
    empty = from_arrow(pa.table({"f": pa.chunked_array([], pa.float64()), "b": pa.chunked_array([], pa.bool_())}),
                       "x")
    assert empty.n_rows == 0 and empty["f"].dtype == np.float64 and empty["b"].dtype == np.bool_


def test_reading_and_writing_do_not_import_pandas(tmp_path):
    p = tmp_path / "a.parquet"
    write_table(_table(500), p)
    code = ("import sys; from samara_cli.artifacts import read_table, write_table; t = read_table(sys.argv[1]); "
            "write_table(t, sys.argv[1] + '.2.parquet'); "
            "assert 'pandas' not in sys.modules, 'pandas imported'; print(t.n_rows)")
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "500"


def test_a_real_export_round_trips(tmp_path):
    """A Vicon Nexus export (another program's numbers: mm, gaps) parsed by ingest, written
    and read back: the same columns as pandas reads from the file."""
    pd = pytest.importorskip("pandas")
    src = REALWORLD / "vicon-nexus-trajectories-51-mm-100hz.csv"
    if not src.is_file():
        pytest.skip("../shared/realworld is absent (the real exports are not in the repo)")
    from support.clihelp import run_cli

    out = tmp_path / "markers.parquet"
    code, _, err = run_cli(["ingest", str(src), "-o", str(out)])
    assert code == 0, err
    t = read_table(out)
    df = pd.read_parquet(out)
    assert list(df.columns) == t.names
    for c in t.names:
        np.testing.assert_array_equal(df[c].to_numpy(), t[c])
    write_table(t, tmp_path / "again.parquet")
    assert (tmp_path / "again.parquet").read_bytes() == out.read_bytes()
