"""Artifact round trips: any table -> Parquet / MCAP -> the same table, same bytes twice."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from samara_cli.artifacts import read_table, write_table
from samara_cli.errors import FormatError, InputError
from samara_cli.table import Table, stage_table

NAMES = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), min_size=1, max_size=12)


@st.composite
def tables(draw):
    n = draw(st.integers(0, 40))
    names = draw(st.lists(NAMES, min_size=1, max_size=6, unique=True))
    cols, units = {}, {}
    for name in names:
        kind = draw(st.sampled_from(["f", "i", "b"]))
        if kind == "f":
            cols[name] = draw(hnp.arrays(np.float64, n, elements=st.floats(allow_infinity=False, width=64)))
        elif kind == "i":
            cols[name] = draw(hnp.arrays(np.int64, n, elements=st.integers(-(2**53), 2**53)))
        else:
            cols[name] = draw(hnp.arrays(np.bool_, n))
        units[name] = draw(st.sampled_from(["", "m", "rad", "m/s", "s", "°"]))
    summary = {"count": n, "note": draw(NAMES), "nested": {"x": [1.5, None, 2]}}
    return stage_table(draw(st.sampled_from(["pose", "trim", "markers"])), cols, units,
                       parameters={"threshold_m": 0.002}, summary=summary)


@pytest.mark.parametrize("ext", ["parquet", "mcap"])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(table=tables())
def test_round_trip_identical(tmp_path, ext, table):
    path = tmp_path / f"t.{ext}"
    write_table(table, path)
    first = path.read_bytes()
    back = read_table(path)
    assert back.equals(table)
    assert back.names == table.names
    assert dict(back.units) == dict(table.units)
    for n in table.names:
        assert back[n].dtype == table[n].dtype
        np.testing.assert_array_equal(back[n], table[n])
    write_table(table, path)
    assert path.read_bytes() == first, "writing the same table twice must give the same bytes"


def _example() -> Table:
    t = np.arange(100) * 0.002
    return stage_table("pose", {"t": t, "frame": np.arange(100), "x": np.where(t > 0.1, np.nan, t),
                                "valid": t < 0.15}, {"t": "s", "x": "m"}, summary={"frames": 100})


def test_parquet_layout(tmp_path):
    import pyarrow.parquet as pq

    p = tmp_path / "a.parquet"
    write_table(_example(), p)
    md = pq.ParquetFile(p).metadata
    assert md.row_group(0).column(0).compression == "ZSTD"
    schema = pq.read_schema(p)
    meta = json.loads(schema.metadata[b"samara"])
    assert meta["stage"] == "pose" and meta["summary"]["frames"] == 100
    assert schema.field("x").metadata[b"unit"] == b"m"
    assert schema.field("t").type == "double" and schema.field("frame").type == "int64"


def test_mcap_layout(tmp_path):
    from mcap.reader import make_reader

    p = tmp_path / "a.mcap"
    write_table(_example(), p)
    with open(p, "rb") as f:
        r = make_reader(f)
        assert r.get_header().library.startswith("samara ")
        summary = r.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert "/samara/pose" in topics
        msgs = [json.loads(m.data) for _, c, m in r.iter_messages(topics=["/samara/pose"])]
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert len(msgs) == 100
    assert msgs[-1]["x"] is None  # NaN written as null
    schema = [s for s in summary.schemas.values() if s.name == "samara.pose"][0]
    js = json.loads(schema.data)
    assert js["properties"]["x"]["unit"] == "m"
    assert json.loads(meta["samara"]["provenance"])["stage"] == "pose"


def test_mcap_messages_validate_against_schema(tmp_path):
    import jsonschema
    from mcap.reader import make_reader

    p = tmp_path / "a.mcap"
    write_table(_example(), p)
    with open(p, "rb") as f:
        for schema, _ch, msg in make_reader(f).iter_messages(topics=["/samara/pose"]):
            jsonschema.validate(json.loads(msg.data), json.loads(schema.data))


@pytest.mark.parametrize("ext", ["parquet", "mcap"])
@pytest.mark.parametrize("cut", [0, 7, 0.5, -12])
def test_truncated_files_give_format_error(tmp_path, ext, cut):
    p = tmp_path / f"a.{ext}"
    write_table(_example(), p)
    data = p.read_bytes()
    n = int(len(data) * cut) if isinstance(cut, float) else (cut if cut >= 0 else len(data) + cut)
    p.write_bytes(data[:n])
    with pytest.raises(FormatError) as e:
        read_table(p)
    assert str(p) in e.value.one_line()


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_table(tmp_path / "none.parquet")


def test_failed_write_leaves_previous_file(tmp_path, monkeypatch):
    import samara_cli.artifacts.parquet as pqmod

    p = tmp_path / "a.parquet"
    write_table(_example(), p)
    before = p.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(pqmod.pq.ParquetWriter, "write_table", boom)
    with pytest.raises(RuntimeError):
        write_table(_example(), p)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.parquet"]


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_get_the_umask_mode_not_mkstemps_0600(tmp_path, umask):
    import os

    from samara_cli.atomic import write_text_atomic

    old = os.umask(umask)
    try:
        t = stage_table("pose", {"t": np.arange(3.0)}, {"t": "s"})
        for name in ("a.parquet", "a.mcap"):
            write_table(t, tmp_path / name)
        write_text_atomic(tmp_path / "model.json", "{}\n")
    finally:
        os.umask(old)
    for name in ("a.parquet", "a.mcap", "model.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name
