"""MCAP marker logs (samara's /samara/markers channel, ROS 2 mocap4r2_msgs/msg/Markers) and
θ0 from MCAP topics. ROS 2 files are written here with mcap_ros2's writer from the message
definitions of the MOCAP4ROS2 project (the current one and the older ``int64 index`` one)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from samara_cli.errors import FormatError
from samara_cli.formats.detect import detect_format, read_inputs, read_marker_log
from samara_cli.ingest import ingest

HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""
MARKERS_NOW = ("std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/Marker[] markers\n" + HEADER +
               "================================================================================\n"
               "MSG: mocap4r2_msgs/Marker\nint8 USE_NAME=0\nint8 USE_INDEX=1\nint8 USE_BOTH=2\nint8 id_type\n"
               "int32 marker_index\nstring marker_name\ngeometry_msgs/Point translation\n")
MARKERS_OLD = ("std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/Marker[] markers\n" + HEADER +
               "================================================================================\n"
               "MSG: mocap4r2_msgs/Marker\nint64 index\ngeometry_msgs/Point translation\n")


def ros2_file(path, xyz, t0_ns=1_700_000_000_000_000_000, dt_ns=2_000_000, old=False, names=("a", "b"),
              frame_numbers=None, theta=None, zero_stamps=False):
    from mcap_ros2.writer import Writer

    n, m, _ = xyz.shape
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("mocap4r2_msgs/msg/Markers", MARKERS_OLD if old else MARKERS_NOW)
        for i in range(n):
            ns = t0_ns + i * dt_ns
            mk = []
            for j in range(m):
                if np.isnan(xyz[i, j]).any():
                    continue
                tr = {"x": xyz[i, j, 0], "y": xyz[i, j, 1], "z": xyz[i, j, 2]}
                mk.append({"index": j, "translation": tr} if old else
                          {"id_type": 0, "marker_index": j, "marker_name": names[j], "translation": tr})
            stamp = {"sec": 0, "nanosec": 0} if zero_stamps else {"sec": ns // 10**9, "nanosec": ns % 10**9}
            fn = i if frame_numbers is None else frame_numbers[i]
            w.write_message("/mocap/markers", schema, {"header": {"stamp": stamp, "frame_id": "world"},
                                                       "frame_number": fn, "markers": mk},
                            log_time=ns, publish_time=ns, sequence=i)
        if theta is not None:
            fs = w.register_msgdef("std_msgs/msg/Float64", "float64 data\n")
            for k, (tk, v) in enumerate(theta):
                w.write_message("/theta0", fs, {"data": v}, log_time=tk, publish_time=tk, sequence=k)
        w.finish()
    return str(path)


def sample(n=30, m=2):
    rng = np.random.default_rng(5)
    xyz = rng.normal(0, 1, (n, m, 3))
    xyz[4, 1] = np.nan
    return xyz


def test_ros2_markers(tmp_path):
    xyz = sample()
    p = ros2_file(tmp_path / "r.mcap", xyz)
    assert detect_format(p) == "mcap"
    log = read_marker_log(p)
    assert log.names == ("a", "b") and log.up_axis == "z" and log.rate_hz is None
    assert log.meta["format"] == "ros2-mcap" and log.meta["time_source"] == "header.stamp"
    np.testing.assert_array_equal(log.xyz_m, xyz)
    assert log.frame.tolist() == list(range(30))
    np.testing.assert_allclose(np.diff(log.t_s), 0.002, rtol=1e-6)
    t = ingest(log)
    assert t.summary["rate_measured_hz"] == pytest.approx(500, rel=1e-6)
    assert t["t"][0] == 0 and t["t"][-1] == pytest.approx(29 * 0.002, abs=1e-6)


def test_ros2_old_definition_and_fallbacks(tmp_path):
    xyz = sample(10, 3)
    p = ros2_file(tmp_path / "o.mcap", xyz, old=True, frame_numbers=[0] * 10, zero_stamps=True)
    log = read_marker_log(p)
    assert log.names == ("marker_0", "marker_1", "marker_2")
    assert log.meta["time_source"] == "log_time" and "constant" in log.meta["frame_source"]
    np.testing.assert_array_equal(log.xyz_m, xyz)
    assert log.frame.tolist() == list(range(10))


def test_ros2_theta0_topic(tmp_path):
    xyz = sample(20)
    t0 = 1_700_000_000_000_000_000
    theta = [(t0 - 10**7 + k * 10**7, 0.1 + 0.01 * k) for k in range(6)]   # 100 Hz, from 10 ms before
    p = ros2_file(tmp_path / "t.mcap", xyz, t0_ns=t0, theta=theta)
    ctrl = read_inputs(p)
    assert ctrl.time_base == "file" and ctrl.source.endswith(":/theta0")
    np.testing.assert_allclose(ctrl.theta0_rad, [v for _, v in theta])       # ROS: radians
    table = ingest(read_marker_log(p), control=ctrl)
    k = np.floor((table["t"] + 0.01) / 0.01 + 1e-9).astype(int)
    np.testing.assert_allclose(table["theta0"], 0.1 + 0.01 * k)


def test_own_markers_channel_and_parquet_round_trip(tmp_path):
    from samara_cli.artifacts import write_table

    xyz = sample(15, 2)
    from samara_cli.formats.markerlog import MarkerLog

    log = MarkerLog(np.arange(15) * 0.01, np.arange(15), ("S:a", "S:b"), xyz, rate_hz=100.0)
    table = ingest(log)
    for ext in (".mcap", ".parquet"):
        p = tmp_path / f"m{ext}"
        write_table(table, p)
        back = read_marker_log(str(p))
        assert back.names == ("a", "b") and back.rate_hz is None or back.rate_hz == 100.0
        np.testing.assert_array_equal(back.xyz_m, table_xyz(table, ("a", "b")))
        again = ingest(back)
        for name in table.names:
            np.testing.assert_array_equal(again[name], table[name])


def table_xyz(table, names):
    return np.stack([np.stack([table[f"{n}.{a}"] for a in "xyz"], axis=1) for n in names], axis=1)


def test_json_theta_topic_and_errors(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "j.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("theta", "jsonschema", b"{}")
        cid = w.register_channel("/ctrl/theta0_deg", "json", sid)
        for k in range(5):
            w.add_message(cid, log_time=k * 10**7, data=json.dumps({"t": k * 0.01, "theta0_deg": 5.0 + k}).encode(),
                          publish_time=k * 10**7)
        cid2 = w.register_channel("/other", "json", sid)
        w.add_message(cid2, log_time=0, data=b"{}", publish_time=0)
        w.finish()
    ctrl = read_inputs(str(p))
    assert ctrl.time_base == "log"
    np.testing.assert_allclose(ctrl.theta0_rad, np.radians(5.0 + np.arange(5)))
    with pytest.raises(FormatError, match="no topic '/x'"):
        read_inputs(str(p), "/x")
    with pytest.raises(FormatError, match="no θ0 field"):
        read_inputs(str(p), "/other")
    with pytest.raises(FormatError, match=r"no markers channel.*channels: /ctrl/theta0_deg, /other"):
        read_marker_log(str(p))


@pytest.mark.parametrize("cut", [8, 40, 300, -20])
def test_corrupt_mcap(tmp_path, cut):
    p = ros2_file(tmp_path / "r.mcap", sample(30))
    data = open(p, "rb").read()
    q = tmp_path / "c.mcap"
    q.write_bytes(data[:cut])
    with pytest.raises(FormatError):
        read_marker_log(str(q))
    garbled = bytearray(data)
    garbled[len(data) // 2:len(data) // 2 + 64] = b"\xff" * 64
    q.write_bytes(bytes(garbled))
    # 64 bytes of 0xff in the middle of the (zstd-compressed) chunk: the chunk no longer
    # decompresses, and the reader says so for the file rather than returning partial frames
    with pytest.raises(FormatError, match=r"corrupt") as e:
        read_marker_log(str(q))
    assert str(q) in str(e.value) and "\n" not in str(e.value)
