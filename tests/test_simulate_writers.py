"""Every simulator writer read back by an independent reader (pyarrow.csv, ezc3d, mcap, mcap_ros2),
the `samara simulate` command, and the sample logs."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pyarrow.csv as pc
import pytest

from samara_cli.simulate import writers as W
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight


@pytest.fixture(scope="module")
def flight():
    # short, with random and burst dropouts so that missing cells are exercised
    return simulate_flight(FlightSpec(trim_s=1.0, manoeuvre_s=1.0, seed=3,
                                      measurement=Measurement(noise_m=2e-4, dropout_rate=0.02, burst_rate_hz=1.0)))


def _from_y_up(X):
    """Inverse of the writers' z-up -> y-up rotation: x = X, y = -Z, z = Y."""
    return np.stack([X[..., 0], -X[..., 2], X[..., 1]], axis=-1)


def _columns(table, first: int, m: int) -> np.ndarray:
    """(n, m, 3) positions from 3m consecutive columns of a pyarrow table (nulls -> NaN)."""
    cols = [table.column(first + k).to_numpy(zero_copy_only=False).astype(np.float64) for k in range(3 * m)]
    return np.stack(cols, axis=1).reshape(-1, m, 3)


def _same_missing_and_close(got, want, tol):
    assert np.array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    assert np.abs(got[ok] - want[ok]).max() <= tol


def _no_temp_files(folder):
    assert not [p for p in os.listdir(folder) if p.endswith(".tmp")]


@pytest.mark.parametrize("unit,scale,tol", [("mm", 1000.0, 6e-10), ("m", 1.0, 6e-10)])
def test_motive_csv(flight, tmp_path, unit, scale, tol):
    p = tmp_path / "m.csv"
    W.write_motive_csv(flight.log, p, length_unit=unit, rigid_body_markers=True, parent_row=True)
    raw = p.read_bytes()
    assert raw.count(b"\r\n") == raw.count(b"\n")             # CRLF everywhere
    lines = raw.decode().split("\r\n")
    kv = lines[0].split(",")
    meta = dict(zip(kv[0::2], kv[1::2], strict=False))
    assert meta["Format Version"] == "1.23"
    assert float(meta["Export Frame Rate"]) == 500.0
    assert meta["Length Units"] == {"mm": "Millimeters", "m": "Meters"}[unit]
    types = lines[2].split(",")[2:]
    names = lines[3].split(",")[2:]
    assert lines[5].split(",")[:2] == ["", "Parent"]
    assert lines[7].startswith("Frame,Time (Seconds),X,Y,Z")
    marker_names = list(dict.fromkeys(n for n, t in zip(names, types, strict=False) if t == "Marker"))
    assert marker_names == [f"Samara:{n}" for n in flight.log.names]
    assert types.count("Rigid Body Marker") == 9
    t = pc.read_csv(p, read_options=pc.ReadOptions(skip_rows=8, autogenerate_column_names=True))
    assert t.num_rows == flight.log.n_frames
    assert t.column(0).to_numpy().tolist() == flight.log.frame.tolist()
    assert np.abs(t.column(1).to_numpy() - flight.log.t_s).max() < 1e-6
    xyz = _from_y_up(_columns(t, 2, 3)) / scale
    _same_missing_and_close(xyz, flight.log.xyz_m, tol)
    _no_temp_files(tmp_path)


@pytest.mark.parametrize("delim", [",", ";"])
def test_vicon_csv(flight, tmp_path, delim):
    p = tmp_path / "v.csv"
    W.write_vicon_csv(flight.log, p, delimiter=delim)
    lines = p.read_bytes().decode().split("\r\n")
    assert lines[0].split(delim)[0] == "Trajectories"
    assert float(lines[1].split(delim)[0]) == 500.0
    names = [c for c in lines[2].split(delim) if c]
    assert names == [f"Samara:{n}" for n in flight.log.names]
    assert lines[2].split(delim).index("Samara:tip_le") == 5          # every third column
    assert lines[3].split(delim)[:5] == ["Frame", "Sub Frame", "X", "Y", "Z"]
    assert set(c for c in lines[4].split(delim) if c) == {"mm"}
    t = pc.read_csv(p, read_options=pc.ReadOptions(skip_rows=5, autogenerate_column_names=True),
                    parse_options=pc.ParseOptions(delimiter=delim))
    assert t.num_rows == flight.log.n_frames
    assert t.column(0).to_numpy().tolist() == list(range(1, flight.log.n_frames + 1))
    _same_missing_and_close(_columns(t, 2, 3) / 1000.0, flight.log.xyz_m, 6e-9)


def test_trc(flight, tmp_path):
    p = tmp_path / "x.trc"
    W.write_trc(flight.log, p)
    lines = p.read_text().split("\n")
    head = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=False))
    assert float(head["DataRate"]) == 500.0 and int(head["NumMarkers"]) == 3 and head["Units"] == "mm"
    assert int(head["NumFrames"]) == flight.log.n_frames
    assert [c for c in lines[3].split("\t")[2:] if c] == list(flight.log.names)
    assert lines[5] == ""
    t = pc.read_csv(p, read_options=pc.ReadOptions(skip_rows=6, autogenerate_column_names=True),
                    parse_options=pc.ParseOptions(delimiter="\t"))
    assert t.num_rows == flight.log.n_frames
    assert np.abs(t.column(1).to_numpy() - flight.log.t_s).max() < 1e-6
    _same_missing_and_close(_from_y_up(_columns(t, 2, 3)) / 1000.0, flight.log.xyz_m, 6e-10)


def test_plain_csv(flight, tmp_path):
    p = tmp_path / "p.csv"
    W.write_plain_csv(flight.log, p)
    t = pc.read_csv(p)
    assert t.column_names[:5] == ["t", "frame", "root.x", "root.y", "root.z"]
    assert t.num_columns == 2 + 9
    xyz = np.stack([t.column(f"{n}.{a}").to_numpy(zero_copy_only=False).astype(float)
                    for n in flight.log.names for a in "xyz"], 1).reshape(-1, 3, 3)
    _same_missing_and_close(xyz, flight.log.xyz_m, 6e-10)
    assert np.abs(t.column("t").to_numpy() - flight.log.t_s).max() < 1e-6


def test_c3d_with_analog_theta0(flight, tmp_path):
    import ezc3d

    p = tmp_path / "c.c3d"
    W.write_c3d(flight.log, p, theta0=(flight.inputs_t_s, flight.theta0_rad), analog_per_frame=2)
    c = ezc3d.c3d(str(p))
    par = c["parameters"]
    assert par["POINT"]["RATE"]["value"][0] == 500.0
    assert list(par["POINT"]["LABELS"]["value"]) == list(flight.log.names)
    assert par["POINT"]["UNITS"]["value"][0] == "mm"
    assert par["POINT"]["Y_SCREEN"]["value"][0] == "+Z"
    pts = c["data"]["points"]
    res = c["data"]["meta_points"]["residuals"][0].T
    assert pts.shape == (4, 3, flight.log.n_frames)
    missing = np.isnan(flight.log.xyz_m[:, :, 0])
    assert np.array_equal(res < 0, missing)
    want_res = flight.log.residual_m * 1000.0
    assert np.abs(res[~missing] - want_res[~missing]).max() < 0.006   # 0.01 mm steps
    xyz = pts[:3].transpose(2, 1, 0) / 1000.0
    xyz[res < 0] = np.nan
    _same_missing_and_close(xyz, flight.log.xyz_m, 2e-7)              # float32 storage
    assert par["ANALOG"]["RATE"]["value"][0] == 1000.0
    assert list(par["ANALOG"]["LABELS"]["value"]) == ["theta0"]
    assert par["ANALOG"]["UNITS"]["value"][0] == "deg"
    a = c["data"]["analogs"][0, 0]
    assert a.size == 2 * flight.log.n_frames
    ta = np.arange(a.size) / 1000.0
    k = np.searchsorted(flight.inputs_t_s, ta + 1e-9, side="right") - 1
    assert np.abs(a - np.degrees(flight.theta0_rad[k])).max() < 1e-5


def test_project_markers_mcap(flight, tmp_path):
    from mcap.reader import make_reader

    from samara_cli.artifacts import read_table

    p = tmp_path / "m.mcap"
    W.write_markers_mcap(flight.log, p, theta0=(flight.inputs_t_s, flight.theta0_rad))
    rows = []
    with open(p, "rb") as f:
        r = make_reader(f)
        topics = {c.topic for c in r.get_summary().channels.values()}
        for _s, _c, m in r.iter_messages(topics=["/samara/markers"]):
            rows.append(json.loads(m.data))
    assert "/samara/markers" in topics
    assert len(rows) == flight.log.n_frames
    got = np.array([[[np.nan if r[f"{n}.{a}"] is None else r[f"{n}.{a}"] for a in "xyz"] for n in flight.log.names]
                    for r in rows])
    _same_missing_and_close(got, flight.log.xyz_m, 0.0)
    assert [r["frame"] for r in rows] == flight.log.frame.tolist()
    tab = read_table(p)
    assert tab.stage == "markers" and tab.units["root.x"] == "m" and tab.units["theta0"] == "rad"
    assert np.array_equal(tab["tip_te.z"], flight.log.xyz_m[:, 2, 2], equal_nan=True)


def test_ros2_mocap4r2_markers_mcap(flight, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    p = tmp_path / "r.mcap"
    W.write_ros2_mcap(flight.log, p)
    got = np.full(flight.log.xyz_m.shape, np.nan)
    n = 0
    with open(p, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in r.iter_decoded_messages():
            assert schema.name == "mocap4r2_msgs/msg/Markers" and channel.message_encoding == "cdr"
            assert channel.topic == "/markers"
            i = msg.frame_number
            assert message.log_time == round(flight.log.t_s[i] * 1e9)
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == message.log_time
            for mk in msg.markers:
                assert mk.marker_name == flight.log.names[mk.marker_index]
                got[i, mk.marker_index] = [mk.translation.x, mk.translation.y, mk.translation.z]
            n += 1
    assert n == flight.log.n_frames
    _same_missing_and_close(got, flight.log.xyz_m, 0.0)


def test_inputs_csv_and_truth_json(flight, tmp_path):
    W.write_inputs_csv(flight.inputs_t_s, flight.theta0_rad, tmp_path / "in.csv")
    t = pc.read_csv(tmp_path / "in.csv")
    assert t.column_names == ["t", "theta0_deg"]
    assert np.abs(t.column("theta0_deg").to_numpy() - np.degrees(flight.theta0_rad)).max() < 1e-9
    assert np.abs(t.column("t").to_numpy() - flight.inputs_t_s).max() < 1e-6
    W.write_inputs_csv(flight.inputs_t_s, flight.theta0_rad, tmp_path / "rad.csv", unit="rad")
    assert pc.read_csv(tmp_path / "rad.csv").column_names == ["t", "theta0_rad"]

    def no_nan(x):
        raise AssertionError(f"non-JSON constant {x}")
    W.write_truth_json(flight, tmp_path / "t.json", frames=True)
    doc = json.loads((tmp_path / "t.json").read_text(), parse_constant=no_nan)
    assert len(doc["frames"]["t"]) == flight.log.n_frames
    assert len(doc["revolutions"]["t"]) == doc["n_revolutions"]
    assert doc["frames"]["qw"] == pytest.approx(flight.frames["qw"].tolist())
    W.write_truth_json(flight, tmp_path / "t2.json")
    assert "frames" not in json.loads((tmp_path / "t2.json").read_text())
    _no_temp_files(tmp_path)


def test_writers_are_deterministic_and_atomic(flight, tmp_path):
    for fmt in W.FORMATS:
        a, b = tmp_path / f"a{W.EXTENSIONS[fmt]}", tmp_path / f"b{W.EXTENSIONS[fmt]}"
        W.write_marker_log(flight.log, a, fmt, theta0=(flight.inputs_t_s, flight.theta0_rad))
        W.write_marker_log(flight.log, b, fmt, theta0=(flight.inputs_t_s, flight.theta0_rad))
        if fmt != "trc":  # the TRC header names its own file
            assert a.read_bytes() == b.read_bytes(), fmt
    _no_temp_files(tmp_path)
    with pytest.raises(OSError):
        W.write_plain_csv(flight.log, tmp_path / "missing-folder" / "x.csv")
    with pytest.raises(ValueError):
        W.format_from_path("x.txt")


# --- the command -----------------------------------------------------------------------------

def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "samara_cli", "simulate", *args], capture_output=True, text=True,
                          cwd=cwd)


def test_simulate_command_writes_log_inputs_and_truth(tmp_path):
    import ezc3d

    out = tmp_path / "f.c3d"
    r = _run("-o", str(out), "--input", "multisine", "--loop", "stabilised", "--manoeuvre", "3", "--trim", "2",
             "--dropouts", "0.01", "--turn", "right", "--spin", "cw", "--seed", "4", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["format"] == "c3d"
    assert (tmp_path / "f.inputs.csv").exists() and (tmp_path / "f.truth.json").exists()
    truth = json.loads((tmp_path / "f.truth.json").read_text())
    assert truth["spec"]["spin"] == "cw" and truth["spec"]["turn"] == "right" and truth["spec"]["seed"] == 4
    assert ezc3d.c3d(str(out))["parameters"]["ANALOG"]["LABELS"]["value"] == ["theta0"]
    # --format vicon with its own paths
    r = _run("-o", str(tmp_path / "v.csv"), "--format", "vicon", "--inputs-out", str(tmp_path / "i.csv"),
             "--truth-out", str(tmp_path / "t.json"), "--input", "doublet", "--noise-mm", "0")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "v.csv").read_text().startswith("Trajectories")
    assert (tmp_path / "i.csv").read_text().startswith("t,theta0_deg\n")


@pytest.mark.parametrize("args,message", [
    (["-o", "x.txt"], "extension"),
    (["-o", "x.c3d", "--format", "vicon"], ".csv file"),
    (["-o", "nofolder/x.csv"], "folder does not exist"),
    (["-o", "x.csv", "--input", "step", "--manoeuvre", "6", "--amplitude-deg", "1"], "far outside"),
    (["-o", "x.csv", "--rate", "500", "--input-rate", "300"], "input_rate_hz"),
])
def test_simulate_command_errors_are_one_line(tmp_path, args, message):
    r = _run(*args, cwd=tmp_path)
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("samara: error:") and message in r.stderr


# --- sample logs -----------------------------------------------------------------------------

def test_sample_logs_regenerate(tmp_path):
    from samara_cli.simulate.samples import SAMPLES, write_samples

    paths = write_samples(str(tmp_path))
    assert sum(os.path.getsize(p) for p in paths) < 10e6
    assert (tmp_path / "vehicle.toml").exists() and "synthetic" in (tmp_path / "README.md").read_text()
    assert {s.fmt for s in SAMPLES} >= {"motive", "vicon", "c3d"} and len(SAMPLES) >= 3
    for s in SAMPLES:
        doc = json.loads((tmp_path / f"{s.name}.truth.json").read_text())
        assert doc["trim"]["segment"]["n_revs"] >= 15
        assert 2.0 <= s.spec.manoeuvre_s <= 6.0
        assert (tmp_path / f"{s.name}{s.ext}").exists() and (tmp_path / f"{s.name}.inputs.csv").exists()
    from samara_cli.vehicle import load_vehicle

    assert load_vehicle(tmp_path / "vehicle.toml").marker_names == ("root", "tip_le", "tip_te")
    shipped = os.path.join(os.path.dirname(__file__), "..", "sample_logs")
    if os.path.isdir(shipped):   # the shipped copies are what the code makes now (to rounding: BLAS may differ)
        for p in paths:
            q = os.path.join(shipped, os.path.basename(p))
            assert os.path.exists(q), f"{q} missing: run `make sample-logs`"
            if p.endswith(".truth.json"):
                new, old = json.loads(open(p).read()), json.loads(open(q).read())
                assert new["spec"] == old["spec"], f"{q} is stale: run `make sample-logs`"
                for k, v in new["revolutions"].items():
                    assert old["revolutions"][k] == pytest.approx(v, rel=1e-9, abs=1e-12), f"{q} stale ({k})"


def test_multisine_sample_excites_every_state():
    from samara_cli.simulate.samples import SAMPLES

    s = next(s for s in SAMPLES if s.spec.input == "multisine")
    f = simulate_flight(s.spec)
    rv = f.revolutions
    man = rv["t_start"] >= s.spec.trim_s
    for k in ("d_u", "d_w", "d_omega", "d_beta0", "d_beta1c", "d_theta0"):
        assert np.std(rv[k][man]) > 0, k
    assert math.degrees(np.abs(rv["d_theta0"][man]).max()) > 0.1


@pytest.mark.parametrize("fmt", W.FORMATS)
def test_project_readers_read_what_the_writers_write(flight, tmp_path, fmt):
    """Integration with the ingest readers (samara_cli.formats): every format the simulator
    writes has a reader, and it reads back the simulated markers."""
    from samara_cli.formats.detect import read_marker_log

    p = tmp_path / f"x{W.EXTENSIONS[fmt]}"
    W.write_marker_log(flight.log, p, fmt, theta0=(flight.inputs_t_s, flight.theta0_rad))
    log = read_marker_log(str(p))
    x = log.xyz_m
    if log.up_axis == "y":
        x = _from_y_up(x)
    assert [n.split(":")[-1] for n in log.names] == list(flight.log.names)
    _same_missing_and_close(x, flight.log.xyz_m, 2e-7)
