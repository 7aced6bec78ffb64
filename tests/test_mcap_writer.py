"""The vectorised MCAP writer against the ``mcap`` package: files it writes read back through
``mcap``'s readers (CRCs validated) exactly like the same content written by ``mcap.writer.Writer``."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from samara_cli.artifacts.mcap_writer import McapWriter, MessageBlock, write_streams

SCHEMAS = [("s.a", "jsonschema", b'{"type":"object"}'), ("s.b", "jsonschema", b"{}")]


@st.composite
def contents(draw):
    n_ch = draw(st.integers(1, 5))
    chans = []
    for i in range(n_ch):
        n = draw(st.integers(0, 40))
        sizes = draw(st.lists(st.sampled_from([0, 1, 3, 30, 200, 1500]), min_size=n, max_size=n))
        sorted_times = draw(st.booleans())
        times = draw(st.lists(st.integers(0, 10**12) if draw(st.booleans()) else st.integers(0, 20),
                              min_size=n, max_size=n))
        if sorted_times:
            times = sorted(times)
        data = [bytes([(i * 7 + k) % 256]) * s for k, s in enumerate(sizes)]
        pub = [t + k for k, t in enumerate(times)]
        n_splits = draw(st.integers(0, 3))
        cuts = sorted(draw(st.lists(st.integers(0, n), min_size=n_splits, max_size=n_splits)))
        chans.append({"topic": f"/t{i}", "schema": draw(st.integers(0, len(SCHEMAS))), "times": times,
                      "pub": pub, "data": data, "cuts": [0, *cuts, n],
                      "meta": {"k": str(i)} if i % 2 else {}})
    return {"chans": chans, "chunk_size": draw(st.sampled_from([1, 64, 1000, 1 << 20])),
            "compression": draw(st.sampled_from(["zstd", ""])), "metadata": draw(st.integers(0, 3)),
            "streams": draw(st.booleans())}


def _blocks(c):
    for a, b in zip(c["cuts"][:-1], c["cuts"][1:], strict=True):
        yield MessageBlock.from_list(c["times"][a:b], c["data"][a:b], publish_time=np.array(c["pub"][a:b], np.int64))


def ours(content, threads: int = 0, prefetch: bool = False) -> bytes:
    f = io.BytesIO()
    w = McapWriter(f, library="lib", profile="p", chunk_size=content["chunk_size"], compression=content["compression"],
                   threads=threads)
    sids = [w.add_schema(*s) for s in SCHEMAS]
    cids = [w.add_channel(c["topic"], "json", sids[c["schema"] - 1] if c["schema"] else 0, c["meta"])
            for c in content["chans"]]
    if content["streams"]:
        write_streams(w, [(cid, _blocks(c)) for cid, c in zip(cids, content["chans"], strict=True)], prefetch=prefetch)
    else:
        w.write_blocks([(cid, MessageBlock.from_list(c["times"], c["data"], publish_time=np.array(c["pub"], np.int64)))
                        for cid, c in zip(cids, content["chans"], strict=True)])
    for k in range(content["metadata"]):
        w.add_metadata(f"m{k}", {"a": "x" * k, "b": "ü"})
    w.finish()
    return f.getvalue()


def reference(content) -> bytes:
    """The same content through mcap's own Writer, in the documented merge order computed in Python:
    running maximum of each channel's log times, ties by channel then position."""
    f = io.BytesIO()
    w = Writer(f, compression=CompressionType.ZSTD)
    w.start(profile="p", library="lib")
    sids = [w.register_schema(name=n, encoding=e, data=d) for n, e, d in SCHEMAS]
    cids = [w.register_channel(c["topic"], "json", sids[c["schema"] - 1] if c["schema"] else 0, c["meta"])
            for c in content["chans"]]
    rows = []
    for j, c in enumerate(content["chans"]):
        run = 0
        for k, t in enumerate(c["times"]):
            run = max(run, t)
            rows.append((run, j, k))
    for _key, j, k in sorted(rows):
        c = content["chans"][j]
        w.add_message(cids[j], c["times"][k], c["data"][k], c["pub"][k], sequence=k)
    for k in range(content["metadata"]):
        w.add_metadata(f"m{k}", {"a": "x" * k, "b": "ü"})
    w.finish()
    return f.getvalue()


def _messages(blob: bytes, log_time_order: bool):
    r = make_reader(io.BytesIO(blob), validate_crcs=True)
    return [(s.id if s else 0, c.topic, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
            for s, c, m in r.iter_messages(log_time_order=log_time_order)]


def _streamed(blob: bytes):
    """Linear read with chunk and data-section CRCs checked."""
    out = []
    for rec in StreamReader(io.BytesIO(blob), validate_crcs=True).records:
        name = type(rec).__name__
        if name == "Message":
            out.append(("M", rec.channel_id, rec.log_time, rec.publish_time, rec.sequence, rec.data))
        elif name == "Metadata":
            out.append(("D", rec.name, rec.metadata))
    return out


def _summary(blob: bytes):
    s = make_reader(io.BytesIO(blob), validate_crcs=True).get_summary()
    st_ = s.statistics
    return (s.schemas, s.channels, [i.name for i in s.metadata_indexes],
            (st_.message_count, st_.schema_count, st_.channel_count, st_.attachment_count, st_.metadata_count,
             st_.message_start_time, st_.message_end_time, dict(st_.channel_message_counts)))


def _check_footer_crc(blob: bytes) -> None:
    footer = blob[-8 - 29:-8]
    op, length, summary_start, summary_offset_start, crc = struct.unpack("<BQQQI", footer)
    assert (op, length) == (0x02, 20) and blob[-8:] == b"\x89MCAP0\r\n"
    assert crc == zlib.crc32(blob[summary_start:-8 - 4])
    assert summary_start < summary_offset_start < len(blob) - 37


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(content=contents())
def test_same_as_mcap_writer(content):
    got, ref = ours(content), reference(content)
    for order in (False, True):
        assert _messages(got, order) == _messages(ref, order)
    ms = [x for x in _streamed(got) if x[0] == "M"]
    assert ms == [x for x in _streamed(ref) if x[0] == "M"]
    assert sorted(x[1:] for x in _streamed(got) if x[0] == "D") == sorted(x[1:] for x in _streamed(ref) if x[0] == "D")
    assert [(m.name, m.metadata) for m in make_reader(io.BytesIO(got)).iter_metadata()] == \
        [(m.name, m.metadata) for m in make_reader(io.BytesIO(ref)).iter_metadata()]
    assert _summary(got) == _summary(ref)
    h = make_reader(io.BytesIO(got)).get_header()
    assert (h.profile, h.library) == ("p", "lib")
    _check_footer_crc(got)
    s = make_reader(io.BytesIO(got)).get_summary()
    assert all(ci.compression == content["compression"] for ci in s.chunk_indexes)
    assert s.statistics.chunk_count == len(s.chunk_indexes)
    assert ours(content) == got, "same input, same bytes"


@settings(max_examples=40, deadline=None)
@given(content=contents())
def test_streams_equal_one_call(content):
    """write_streams (block by block) gives the bytes of one write_blocks call on everything."""
    assert ours({**content, "streams": True}) == ours({**content, "streams": False})


@settings(max_examples=30, deadline=None)
@given(content=contents())
def test_threads_and_prefetch_give_the_same_bytes(content):
    """Compressing on worker threads and building each stream on its own thread change no byte."""
    ref = ours(content)
    assert ours(content, threads=2) == ref
    if content["streams"]:
        assert ours(content, threads=1, prefetch=True) == ref


def test_prefetch_raises_the_producers_error():
    def bad():
        yield MessageBlock.from_list(np.array([1, 2]), [b"a", b"b"])
        raise RuntimeError("producer failed")

    w = McapWriter(io.BytesIO(), library="lib", threads=1)
    cid = w.add_channel("/a", "json", w.add_schema(*SCHEMAS[0]))
    with pytest.raises(RuntimeError, match="producer failed"):
        write_streams(w, [(cid, bad())], prefetch=True)


def test_chunks_sized_and_indexed():
    n = 20000
    data = [b"%d" % i * 5 for i in range(n)]
    f = io.BytesIO()
    w = McapWriter(f, library="x")
    c = w.add_channel("/a", "json", 0)
    w.write_blocks([(c, MessageBlock.from_list(np.arange(n) * 1000, data))])
    w.finish()
    s = make_reader(io.BytesIO(f.getvalue())).get_summary()
    assert len(s.chunk_indexes) > 1
    for ci in s.chunk_indexes[:-1]:
        assert 1 << 20 < ci.uncompressed_size < (1 << 20) + 200
    assert sum(len(m[6]) for m in _messages(f.getvalue(), True)) == sum(map(len, data))


def test_from_buffer_matches_from_list():
    msgs = [b"", b"abc", b"", b"x" * 1000]
    buf = b"".join(msgs)
    off = np.concatenate([[0], np.cumsum([len(m) for m in msgs])])
    a = MessageBlock.from_buffer(np.arange(4), buf, off)
    b = MessageBlock.from_list(np.arange(4), msgs)
    assert a.data.to_pylist() == b.data.to_pylist() == msgs


def test_corrupt_chunk_is_detected():
    f = io.BytesIO()
    w = McapWriter(f, library="x")
    c = w.add_channel("/a", "json", 0)
    w.write_blocks([(c, MessageBlock.from_list(np.arange(100), [b'{"v":%d}' % i for i in range(100)]))])
    w.finish()
    blob = bytearray(f.getvalue())
    ci = make_reader(io.BytesIO(bytes(blob))).get_summary().chunk_indexes[0]
    blob[ci.chunk_start_offset + ci.chunk_length - 3] ^= 0x01
    with pytest.raises((McapError, ValueError, zstandard.ZstdError)):   # CRCValidationError is a ValueError
        _messages(bytes(blob), False)
    f = io.BytesIO()
    raw = McapWriter(f, library="x", compression="")
    c = raw.add_channel("/a", "json", 0)
    raw.write_blocks([(c, MessageBlock.from_list(np.arange(100), [b'{"v":%d}' % i for i in range(100)]))])
    raw.finish()
    blob = bytearray(f.getvalue())
    ci = make_reader(io.BytesIO(bytes(blob))).get_summary().chunk_indexes[0]
    blob[ci.chunk_start_offset + ci.chunk_length - 3] ^= 0x01    # uncompressed: only the CRC can tell
    with pytest.raises(ValueError, match="crc"):
        _messages(bytes(blob), False)


def test_bad_inputs_rejected():
    w = McapWriter(io.BytesIO(), library="x")
    c = w.add_channel("/a", "json", 0)
    with pytest.raises(ValueError):
        w.write_blocks([(c + 1, MessageBlock.from_list([0], [b""]))])
    with pytest.raises(ValueError):
        w.write_blocks([(c, MessageBlock.from_list([-1], [b""]))])
    with pytest.raises(ValueError):
        McapWriter(io.BytesIO(), library="x", compression="lz4")


def test_artifact_rows_keep_their_order(tmp_path):
    """Channels are merged by running-maximum log time: a table with unsorted / NaN times reads back
    row for row (pose stage: /tf and /samara/cg_pose merged in as well)."""
    from samara_cli.artifacts import read_table, write_table
    from samara_cli.table import Table

    rng = np.random.default_rng(3)
    n = 3000
    t = rng.uniform(0, 5, n)
    t[::97] = np.nan
    q = rng.normal(size=(n, 4))
    cols = {"t": t, "x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n),
            "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3], "k": np.arange(n, dtype=np.int64),
            "ok": rng.random(n) > 0.5}
    table = Table(cols, {c: "" for c in cols}, {"stage": "pose"})
    p = tmp_path / "pose.mcap"
    write_table(table, p)
    back = read_table(p)
    assert back.names == table.names
    for c in table.names:
        assert np.array_equal(back[c], table[c], equal_nan=True), c
    blob = p.read_bytes()
    topics = {m[1] for m in _streamed(blob) if m[0] == "M"}
    assert len(topics) == 3       # table + /tf + /samara/cg_pose, all CRCs checked on a linear read
    _check_footer_crc(blob)
