"""The vectorised ROS 2 Markers decoder (samara_cli.formats.ros2_cdr) against mcap_ros2.

Every file is decoded twice, by ``ros2_mcap._read_ros2(..., decoder="numpy")`` and by the
reference ``decoder="mcap_ros2"`` (mcap_ros2's DecoderFactory, one message at a time), and
the MarkerLogs must be identical bit for bit (names, times, frames, xyz, meta but the
decoder's name). Files are written by ``samara_cli.simulate.writers``, by mcap_ros2's writer
from several message definitions (mocap4r2 now, ``uint32 marker_index``, the older
``int64 index``, the REP draft with a header per marker, float32 points), and raw with
``mcap.writer`` (big-endian payloads, corrupt payloads, other container options).
"""

from __future__ import annotations

import io
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from samara_cli.errors import FormatError
from samara_cli.formats import mcap_payloads, ros2_cdr, ros2_mcap
from samara_cli.formats.detect import read_marker_log
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.simulate.writers import MOCAP4R2_MARKERS_MSGDEF, write_ros2_mcap

SAMPLE = Path(__file__).resolve().parents[1] / "sample_logs" / "impulse_left_cw.mcap"
NAME = "mocap4r2_msgs/msg/Markers"
SEP = "=" * 80 + "\n"
COMMON = (SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + SEP +
          "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n" + SEP +
          "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n")
TOP = "std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/Marker[] markers\n"


def marker_def(body: str) -> str:
    return TOP + COMMON + SEP + "MSG: mocap4r2_msgs/Marker\n" + body


SCHEMAS = {
    "now": MOCAP4R2_MARKERS_MSGDEF,
    "uint": marker_def("int8 id_type\nuint32 marker_index\nstring marker_name\ngeometry_msgs/Point translation\n"),
    "old": marker_def("int64 index\ngeometry_msgs/Point translation\n"),
    "rep": marker_def("# REP draft: a header in each marker\nstd_msgs/Header header\nint8 USE_NAME=0\n"
                      "int8 USE_INDEX = 1\nint8 id_type   # how it is identified\nint32 marker_index\n"
                      "string marker_name\ngeometry_msgs/Point translation\n"),
    "f32": marker_def("int8 id_type\nint32 marker_index\nstring marker_name\ngeometry_msgs/Point32 translation\n")
    + SEP + "MSG: geometry_msgs/Point32\nfloat32 x\nfloat32 y\nfloat32 z\n",
}
OTHER = marker_def("int8 id_type\nint32 marker_index\nstring marker_name\ngeometry_msgs/Point translation\n"
                   "float64[9] covariance\n")


# -- writing ----------------------------------------------------------------------------------

def ros_msg(kind: str, fr: dict) -> dict:
    """A message dict for mcap_ros2's writer; ``fr["markers"]`` = [(id_type, index, name, (x, y, z))]."""
    stamp = {"sec": fr["sec"], "nanosec": fr["nsec"]}
    mks = []
    for id_type, idx, name, p in fr["markers"]:
        tr = {"x": p[0], "y": p[1], "z": p[2]}
        mk = {"index": idx, "translation": tr} if kind == "old" else {
            "id_type": id_type, "marker_index": idx, "marker_name": name, "translation": tr}
        if kind == "rep":
            mk["header"] = {"stamp": stamp, "frame_id": "cam"}
        mks.append(mk)
    return {"header": {"stamp": stamp, "frame_id": "world"}, "frame_number": fr["frame_number"], "markers": mks}


def write_ros2(path, kind: str, frames: list[dict], log_times=None, chunk_size=1024 * 1024, topic="/markers"):
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        schema = w.register_msgdef(NAME, SCHEMAS[kind])
        for i, fr in enumerate(frames):
            lt = i * 1000 if log_times is None else log_times[i]
            w.write_message(topic, schema, ros_msg(kind, fr), log_time=lt, publish_time=lt, sequence=i)
        w.finish()
    return str(path)


def payloads(kind: str, frames: list[dict]) -> list[bytes]:
    """The CDR payloads mcap_ros2 writes for ``frames``."""
    from mcap.reader import make_reader
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()

    w = Writer(buf)
    schema = w.register_msgdef(NAME, SCHEMAS[kind])
    for i, fr in enumerate(frames):
        w.write_message("/m", schema, ros_msg(kind, fr), log_time=i, publish_time=i, sequence=i)
    w.finish()
    buf.seek(0)
    return [m.data for _s, _c, m in make_reader(buf).iter_messages(log_time_order=True)]


def write_raw(path, text: str, datas: list[bytes], log_times=None, topic="/markers", channels=1, **options):
    """Raw payloads with mcap.writer (options: compression, chunk_size, use_chunking, index_types...)."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, **options)
        w.start(profile="ros2")
        sid = w.register_schema(NAME, "ros2msg", text.encode())
        cids = [w.register_channel(topic, "cdr", sid) for _ in range(channels)]
        theta = w.register_channel("/theta0", "cdr", w.register_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data"))
        for i, d in enumerate(datas):
            lt = i * 1000 if log_times is None else log_times[i]
            w.add_message(cids[i % channels], lt, d, lt, i)
            w.add_message(theta, lt + 1, b"\x00\x01\x00\x00" + struct.pack("<d", 0.1 * i), lt + 1, i)
        w.finish()
    return str(path)


def encode(fr: dict, order: str = "<") -> bytes:
    """A ``now``-schema payload encoded here with struct (little- or big-endian CDR)."""
    b = bytearray(b"\x00\x01\x00\x00" if order == "<" else b"\x00\x00\x00\x00")

    def put(fmt, v):
        b.extend(b"\0" * (-(len(b) - 4) % struct.calcsize(fmt)))
        b.extend(struct.pack(order + fmt, v))

    def text(s):
        raw = s.encode() + b"\0"
        put("I", len(raw))
        b.extend(raw)

    put("i", fr["sec"])
    put("I", fr["nsec"])
    text("world")
    put("I", fr["frame_number"])
    put("I", len(fr["markers"]))
    for id_type, idx, name, p in fr["markers"]:
        put("b", id_type)
        put("i", idx)
        text(name)
        for v in p:
            put("d", v)
    return bytes(b)


def frames_of(xyz: np.ndarray, names, t0_s=1_700_000_000, id_type=0) -> list[dict]:
    out = []
    for i in range(xyz.shape[0]):
        mks = [(id_type, j, names[j], tuple(xyz[i, j])) for j in range(xyz.shape[1]) if not np.isnan(xyz[i, j]).any()]
        out.append({"sec": t0_s + i // 500, "nsec": (i % 500) * 2_000_000, "frame_number": i, "markers": mks})
    return out


# -- comparing --------------------------------------------------------------------------------

def decode_both(p, topic="/markers", fast="numpy"):
    _, origin = ros2_mcap.scan(p)
    out = []
    for dec in (fast, "mcap_ros2"):
        try:
            out.append(ros2_mcap._read_ros2(p, topic, origin, decoder=dec))
        except FormatError as e:
            out.append(e)
    return out


def assert_same(a: MarkerLog, b: MarkerLog, fast: bool = True) -> None:
    assert isinstance(a, MarkerLog) and isinstance(b, MarkerLog), (a, b)
    assert a.names == b.names
    assert a.t_s.tobytes() == b.t_s.tobytes() and a.frame.tobytes() == b.frame.tobytes()
    assert a.frame.dtype == b.frame.dtype == np.int64
    assert a.xyz_m.shape == b.xyz_m.shape and a.xyz_m.tobytes() == b.xyz_m.tobytes()
    assert a.residual_m is None and b.residual_m is None and a.rate_hz is None and b.rate_hz is None
    assert {k: v for k, v in a.meta.items() if k != "decoder"} == {k: v for k, v in b.meta.items() if k != "decoder"}
    assert a.meta["decoder"].startswith("vectorised") or not fast
    assert b.meta["decoder"] == "mcap_ros2"


def same_or_both_fail(p) -> None:
    """The default path ("auto": vectorised, else mcap_ros2) equals mcap_ros2, or both fail."""
    fast, slow = decode_both(p, fast="auto")
    event("both fail" if isinstance(slow, FormatError) else
          "fast fails" if isinstance(fast, FormatError) else f"decoded by {fast.meta['decoder'].split()[0]}")
    if isinstance(slow, FormatError) or isinstance(fast, FormatError):
        assert isinstance(fast, FormatError) and isinstance(slow, FormatError), (fast, slow)
        assert "\n" not in fast.one_line() and fast.path == p
    else:
        assert_same(fast, slow, fast=False)


# -- the sample log and simulated logs --------------------------------------------------------

def test_sample_log_fast_path_equals_mcap_ros2():
    log = read_marker_log(str(SAMPLE))
    assert log.meta["decoder"].startswith("vectorised")
    fast, slow = decode_both(str(SAMPLE))
    assert_same(fast, slow)
    assert fast.names == ("root", "tip_le", "tip_te") and fast.n_frames == 2801


def test_simulated_log_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    n = 400
    xyz = rng.normal(0, 1, (n, 4, 3))
    xyz[rng.random((n, 4)) < 0.2] = np.nan
    xyz[:5, 2] = np.nan                                   # "c" first seen after "d"
    log = MarkerLog(t_s=np.arange(n) / 500.0, frame=np.arange(n) + 7, names=("a", "b", "c", "d"), xyz_m=xyz)
    p = str(tmp_path / "sim.mcap")
    write_ros2_mcap(log, p)
    fast, slow = decode_both(p)
    assert_same(fast, slow)
    order = sorted(range(4), key=lambda j: np.flatnonzero(~np.isnan(xyz[:, j, 0]))[0] * 4 + j)
    assert fast.names == tuple(log.names[j] for j in order)
    np.testing.assert_array_equal(fast.xyz_m, xyz[:, order])
    np.testing.assert_array_equal(fast.frame, log.frame)
    np.testing.assert_allclose(fast.t_s - fast.t_s[0], log.t_s, atol=1e-12)


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_every_layout_is_compiled(kind):
    layout = ros2_cdr.markers_layout(NAME, SCHEMAS[kind])
    assert layout is not None
    assert layout.name == (kind != "old") and layout.index == (("index",) if kind == "old" else ("marker_index",))


# -- property tests ---------------------------------------------------------------------------

FLOATS = st.floats(width=32, allow_nan=True, allow_infinity=True)
NAMES = st.one_of(st.text(max_size=6), st.sampled_from(["", "marker_1", "marker_0", "ü\x00é", "tip_le"]))


@st.composite
def recordings(draw):
    kind = draw(st.sampled_from(sorted(SCHEMAS)))
    pool = draw(st.lists(NAMES, min_size=1, max_size=4))
    marker = st.tuples(st.one_of(st.sampled_from([0, 1, 2]), st.integers(-128, 127)),
                       st.one_of(st.integers(0, 3), st.integers(0, 2**31 - 1)),
                       st.sampled_from(pool), st.tuples(FLOATS, FLOATS, FLOATS))
    n = draw(st.integers(1, 12))
    zero = draw(st.booleans())
    const = draw(st.booleans())
    frames = [{"sec": 0 if zero else draw(st.integers(-2**31, 2**31 - 1)),
               "nsec": 0 if zero else draw(st.integers(0, 2**32 - 1)),
               "frame_number": 5 if const else draw(st.integers(0, 2**32 - 1)),
               "markers": draw(st.lists(marker, max_size=5))} for _ in range(n)]
    if not any(fr["markers"] for fr in frames):
        frames[0]["markers"] = [draw(marker)]
    log_times = draw(st.one_of(st.none(), st.lists(st.integers(0, 6), min_size=n, max_size=n)))
    return kind, frames, log_times, draw(st.sampled_from([64, 300, 1 << 20]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(recordings())
def test_property_random_messages_equal_mcap_ros2(rec):
    kind, frames, log_times, chunk = rec
    with tempfile.TemporaryDirectory() as d:
        p = write_ros2(Path(d) / "r.mcap", kind, frames, log_times, chunk_size=chunk)
        fast, slow = decode_both(p)
        assert_same(fast, slow)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(names=st.lists(st.text(max_size=5).filter(lambda s: not s.startswith("marker_")), min_size=1, max_size=4,
                      unique=True),
       data=st.data())
def test_property_writers_visible_subsets(names, data):
    n = data.draw(st.integers(1, 15))
    seen = np.array(data.draw(st.lists(st.lists(st.booleans(), min_size=len(names), max_size=len(names)),
                                       min_size=n, max_size=n)))
    if not seen.any():
        seen[0, 0] = True
    xyz = np.random.default_rng(n).normal(0, 1, (n, len(names), 3))
    xyz[~seen] = np.nan
    log = MarkerLog(t_s=np.arange(n) / 500.0, frame=np.arange(n), names=tuple(names), xyz_m=xyz)
    with tempfile.TemporaryDirectory() as d:
        p = str(Path(d) / "w.mcap")
        write_ros2_mcap(log, p)
        fast, slow = decode_both(p)
    assert_same(fast, slow)
    label = [nm if nm else f"marker_{j}" for j, nm in enumerate(names)]
    order = sorted(np.flatnonzero(seen.any(axis=0)), key=lambda j: np.flatnonzero(seen[:, j])[0] * 8 + j)
    assert fast.names == tuple(label[j] for j in order)
    np.testing.assert_array_equal(fast.xyz_m, xyz[:, order])


# -- endianness, other layouts, other containers ----------------------------------------------

def sample_frames(n=6, m=3, t0=1_700_000_000):
    xyz = np.random.default_rng(1).normal(0, 1, (n, m, 3))
    xyz[2, 1] = np.nan
    return frames_of(xyz, ["root", "tip_le", "tip_te"][:m], t0), xyz


def test_struct_encoder_matches_mcap_ros2():
    frames, _ = sample_frames()
    assert [encode(fr) for fr in frames] == payloads("now", frames)


def test_big_endian_and_mixed_payloads(tmp_path):
    frames, xyz = sample_frames()
    for name, order in (("be", ">" * 6), ("mixed", "<><<>>")):
        p = write_raw(tmp_path / f"{name}.mcap", SCHEMAS["now"], [encode(fr, o) for fr, o in zip(frames, order, strict=True)])
        fast, slow = decode_both(p)
        assert_same(fast, slow)
        np.testing.assert_array_equal(fast.xyz_m, xyz)
        assert fast.frame.tolist() == list(range(6))


def test_other_layout_falls_back_to_mcap_ros2(tmp_path):
    from mcap_ros2.writer import Writer

    p = str(tmp_path / "cov.mcap")
    with open(p, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef(NAME, OTHER)
        for i, fr in enumerate(sample_frames()[0]):
            msg = ros_msg("now", fr)
            for mk in msg["markers"]:
                mk["covariance"] = [float(i)] * 9
            w.write_message("/markers", s, msg, log_time=i, publish_time=i, sequence=i)
        w.finish()
    assert ros2_cdr.markers_layout(NAME, OTHER) is None
    log = read_marker_log(p)
    assert log.meta["decoder"] == "mcap_ros2" and log.names == ("root", "tip_le", "tip_te")
    with pytest.raises(FormatError, match="not a layout"):
        ros2_mcap._read_ros2(p, "/markers", ros2_mcap.scan(p)[1], decoder="numpy")


def test_other_encapsulation_falls_back(tmp_path):
    frames, _ = sample_frames()
    datas = [b"\x00\x03" + d[2:] for d in payloads("now", frames)]      # PL_CDR_LE: mcap_ros2 reads it as CDR
    p = write_raw(tmp_path / "pl.mcap", SCHEMAS["now"], datas)
    fast, slow = decode_both(p)
    assert isinstance(fast, FormatError) and "encapsulation" in fast.message
    log = read_marker_log(p)
    assert log.meta["decoder"] == "mcap_ros2"
    assert log.xyz_m.tobytes() == slow.xyz_m.tobytes()


@pytest.mark.parametrize("options", [
    {"compression": "zstd", "chunk_size": 200}, {"compression": "lz4", "chunk_size": 500},
    {"compression": "none"}, {"use_chunking": False}, {"index_types": "none"}, {"use_statistics": False},
    {"use_summary_offsets": False, "chunk_size": 300}, {"channels": 2, "chunk_size": 250},
])
def test_containers(tmp_path, options):
    from mcap.writer import CompressionType, IndexType

    opts = dict(options)
    if "compression" in opts:
        opts["compression"] = CompressionType[opts["compression"].upper()]
    if "index_types" in opts:
        opts["index_types"] = IndexType.NONE
    frames, _ = sample_frames(40)
    log_times = [(i * 7919) % 13 for i in range(40)]           # out of order, with ties, across chunks
    p = write_raw(tmp_path / "c.mcap", SCHEMAS["now"], [encode(fr) for fr in frames], log_times, **opts)
    fast, slow = decode_both(p)
    assert_same(fast, slow)


def test_batches_and_overlapping_chunks(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    n = 300
    xyz = rng.normal(0, 1, (n, 5, 3))
    xyz[:150, 4] = np.nan                                      # "e" first seen in a later batch
    xyz[rng.random((n, 5)) < 0.3] = np.nan
    frames = frames_of(xyz, list("abcde"))
    log_times = list(range(n))
    log_times[40], log_times[200] = log_times[200], log_times[40]   # chunks overlapping in time
    monkeypatch.setattr(mcap_payloads, "BATCH_BYTES", 2000)
    p = write_raw(tmp_path / "b.mcap", SCHEMAS["now"], [encode(fr) for fr in frames], log_times, chunk_size=1500)
    fast, slow = decode_both(p)
    assert_same(fast, slow)


# -- corrupt payloads -------------------------------------------------------------------------

def corrupt_cases():
    fr = sample_frames(3)[0][0]
    good = encode(fr)
    name_len = 4 + 8 + 4 + 6 + 2 + 4 + 4 + 4 + 4          # offset of the first marker_name length
    bad_utf8 = encode({**fr, "markers": [(0, 0, "ab", (1.0, 2.0, 3.0))]}).replace(b"ab\x00", b"\xff\xfe\x00")
    return {
        "empty": b"", "short": good[:3], "header only": good[:4], "truncated mid-name": good[:name_len + 6],
        "truncated mid-xyz": good[:-5], "truncated by one": good[:-1],
        "string too long": good[:name_len] + struct.pack("<I", 0xFFFFFFF0) + good[name_len + 4:],
        "count too large": good[:28] + struct.pack("<I", 10**9) + good[32:],
        "frame_id too long": good[:12] + struct.pack("<I", 10**6) + good[16:],
        "name not utf-8": bad_utf8,
    }


@pytest.mark.parametrize("case", sorted(corrupt_cases()))
def test_corrupt_payload_is_one_line_format_error(tmp_path, case):
    frames, _ = sample_frames(6)
    datas = [encode(fr) for fr in frames]
    datas[3] = corrupt_cases()[case]
    p = write_raw(tmp_path / "bad.mcap", SCHEMAS["now"], datas)
    fast, slow = decode_both(p)
    assert isinstance(fast, FormatError) and isinstance(slow, FormatError), (fast, slow)
    assert fast.path == p and fast.where == "message 3" and "\n" not in fast.one_line()
    with pytest.raises(FormatError):
        read_marker_log(p)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_mutated_payloads_never_crash(data):
    frames, _ = sample_frames(5)
    datas = [bytearray(encode(fr)) for fr in frames]
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, 4))
        how = data.draw(st.sampled_from(["cut", "u32", "byte"]))
        if how == "cut":
            datas[k] = datas[k][:data.draw(st.integers(0, len(datas[k])))]
        elif len(datas[k]) >= 4:
            at = data.draw(st.integers(0, len(datas[k]) - (4 if how == "u32" else 1)))
            if how == "u32":
                datas[k][at:at + 4] = struct.pack("<I", data.draw(st.one_of(st.integers(0, 64),
                                                                            st.integers(0, 2**32 - 1))))
            else:
                datas[k][at] = data.draw(st.integers(0, 255))
    with tempfile.TemporaryDirectory() as d:
        p = write_raw(Path(d) / "m.mcap", SCHEMAS["now"], [bytes(x) for x in datas])
        same_or_both_fail(p)


def test_corrupt_chunk_is_format_error(tmp_path):
    frames, _ = sample_frames(30)
    p = write_raw(tmp_path / "z.mcap", SCHEMAS["now"], [encode(fr) for fr in frames])
    raw = bytearray(Path(p).read_bytes())
    at = raw.index(b"zstd") + 20                              # inside the compressed records
    raw[at] ^= 0xFF
    Path(p).write_bytes(bytes(raw))
    fast, slow = decode_both(p)
    assert isinstance(fast, FormatError) and isinstance(slow, FormatError)
    assert "\n" not in fast.one_line()
