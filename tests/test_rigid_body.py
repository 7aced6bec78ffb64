"""Rigid-body pose logs (DESIGN.md §3.1b): simulator -> every format -> ingest -> pose.

Truth: the simulator's per-frame CG and body quaternion; an independent rotation library
(scipy.spatial.transform.Rotation) checks the tracker-frame algebra.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.formats.rigidbody import read_rigid_body_log, sniff_rigid_body
from samara_cli.ingest import IngestParameters
from samara_cli.rigidingest import ingest_rigid_body
from samara_cli.simulate.rigid import RB_EXTENSIONS, decoy, rigid_body_log, tracker_rotation, write_rigid_body_log
from samara_cli.vehicle import parse_vehicle

C_T = np.array([0.012, -0.006, 0.004])          # tracker origin -> CG, tracker axes, m


@pytest.fixture(scope="module", params=["ccw", "cw"])
def flight(request):
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.truth import FlightSpec, simulate_flight

    spec = FlightSpec(rate_hz=250.0, input_rate_hz=50.0, spin=request.param, trim_s=2.5, manoeuvre_s=0.5,
                      seed=3, measurement=Measurement.none())
    return simulate_flight(spec)


def vehicle(q_tb, c_t):
    return parse_vehicle({"vehicle": {"name": "rb", "mass": 0.04},
                          "rigid_body": {"rotation": [float(v) for v in q_tb],
                                         "origin_to_cg": c_t if isinstance(c_t, str) else [float(v) for v in c_t]}})


def test_tracker_frame_algebra_against_scipy(flight):
    from scipy.spatial.transform import Rotation

    q_tb = tracker_rotation()
    rb = rigid_body_log(flight.frames, q_tb, C_T)
    fr = flight.frames
    R_wb = Rotation.from_quat(np.stack([fr["qx"], fr["qy"], fr["qz"], fr["qw"]], axis=1))
    R_tb = Rotation.from_quat([q_tb[1], q_tb[2], q_tb[3], q_tb[0]])
    R_wt = Rotation.from_quat(rb.quat_wxyz[:, [1, 2, 3, 0]])
    np.testing.assert_allclose((R_wt * (R_wb * R_tb).inv()).magnitude(), 0.0, atol=1e-12)
    cg = np.stack([fr["x"], fr["y"], fr["z"]], axis=1)
    np.testing.assert_allclose(rb.position_m + R_wt.apply(C_T), cg, atol=1e-12)


@pytest.mark.parametrize("fmt", ["rb-csv", "rb-parquet", "rb-motive", "rb-ros2", "rb-tf", "rb-mocap4r2"])
def test_pose_equals_the_simulator(flight, fmt, tmp_path):
    from samara_cli.pose import pose_stage

    q_tb = tracker_rotation()
    rb = rigid_body_log(flight.frames, q_tb, C_T)
    path = str(tmp_path / ("log" + RB_EXTENSIONS[fmt]))
    write_rigid_body_log([rb, decoy(rb)], path, fmt, rate_hz=250.0)
    kind = sniff_rigid_body(path)
    assert kind is not None
    with pytest.raises(Exception, match="wand"):
        read_rigid_body_log(path, kind)                      # two bodies: the error lists them
    name = {"rb-ros2": "/samara/pose"}.get(fmt, "samara")
    log = read_rigid_body_log(path, kind, name)
    markers = ingest_rigid_body(log, IngestParameters())
    assert markers.summary["segments"] == 1
    pose = pose_stage(markers, vehicle(q_tb, C_T))
    fr = flight.frames
    assert pose.n_rows == fr["t"].size
    np.testing.assert_allclose(pose["t"], fr["t"] - fr["t"][0], atol=1e-9)
    for k in "xyz":
        np.testing.assert_allclose(pose[k], fr[k], atol=1e-9)
    q = np.stack([pose[k] for k in ("qw", "qx", "qy", "qz")], axis=1)
    qt = np.stack([fr[k] for k in ("qw", "qx", "qy", "qz")], axis=1)
    sign = np.sign(np.einsum("ij,ij->i", q, qt))
    np.testing.assert_allclose(q * sign[:, None], qt, atol=1e-9)
    assert np.all(pose["n_markers"] == -1) and np.all(pose["valid"])
    s = pose.summary
    assert s["spin_sense"] == flight.spec.spin and s["spin_axis_tilt_deg"] < 30


def test_spin_axis_and_implied_coning(flight):
    from samara_cli.pose import pose_stage

    rb = rigid_body_log(flight.frames, np.array([1.0, 0, 0, 0]), np.zeros(3))
    pose = pose_stage(ingest_rigid_body(rb), vehicle([1.0, 0, 0, 0], [0, 0, 0]))
    b0 = float(np.mean(flight.frames["beta0"]))
    assert pose.summary["implied_beta0_rad"] == pytest.approx(b0, abs=0.01)


def test_origin_to_cg_estimate(flight):
    from samara_cli.pose import pose_stage

    q_tb = tracker_rotation()
    rb = rigid_body_log(flight.frames, q_tb, C_T)
    pose = pose_stage(ingest_rigid_body(rb), vehicle(q_tb, "estimate"))
    est = pose.summary["origin_to_cg"]
    a_t = np.asarray(q_rot(q_tb)).T @ np.asarray(pose.summary["spin_axis_body"])
    c_est = np.asarray(est["estimated_m"])
    normal_err = (c_est - C_T) - ((c_est - C_T) @ a_t) * a_t
    assert np.linalg.norm(normal_err) < 1e-3                 # 1 mm, noiseless, helix curvature only


def q_rot(q):
    from samara_cli.vehicle import quaternion_rotation

    return quaternion_rotation(q)


def test_y_up_flight_ingested_as_z_up_fails_at_pose_with_the_hint(flight, tmp_path):
    from samara_cli.errors import StageError
    from samara_cli.pose import pose_stage

    rb = rigid_body_log(flight.frames, np.array([1.0, 0, 0, 0]), np.zeros(3))
    path = str(tmp_path / "m.csv")
    write_rigid_body_log([rb], path, "rb-motive", rate_hz=250.0)
    markers = ingest_rigid_body(read_rigid_body_log(path), IngestParameters(up="z"))
    with pytest.raises(StageError, match="--up y"):
        pose_stage(markers, vehicle([1.0, 0, 0, 0], [0, 0, 0]))


def test_host_clock_rigid_body_log_has_one_segment(flight, tmp_path):
    from samara_cli.simulate.hostclock import HostClock
    from samara_cli.simulate.rigid import with_host_clock

    rb = rigid_body_log(flight.frames, tracker_rotation(), C_T)
    host, truth = with_host_clock(rb, HostClock(), np.random.SeedSequence(2))
    path = str(tmp_path / "h.csv")
    write_rigid_body_log([host], path, "rb-csv", rate_hz=250.0)
    markers = ingest_rigid_body(read_rigid_body_log(path))
    ck = markers.summary["clock"]
    assert ck["method"] == "fitted" and ck["lost_frames"] == 0 and markers.summary["segments"] == 1
    assert ck["duplicates_dropped"] == truth["duplicates"]
    np.testing.assert_allclose(markers["t"], flight.frames["t"], atol=1e-5)     # 0.25 % of a period, 3 s log


def test_origin_to_cg_estimate_coverage():
    """Within 2 s.e. of the truth in 95 % ± 3 % of 100 seeded noisy flights (both spin senses)."""
    import dataclasses

    from samara_cli.pose import pose_stage
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.rigid import quat_mul
    from samara_cli.simulate.truth import FlightSpec, simulate_flight

    q_tb = tracker_rotation()
    veh = vehicle(q_tb, "estimate")
    hits = []
    for seed in range(100):
        fl = simulate_flight(FlightSpec(rate_hz=250.0, input_rate_hz=50.0, trim_s=4.0, manoeuvre_s=1.0, seed=seed,
                                        spin="ccw" if seed % 2 else "cw", measurement=Measurement.none()))
        rb = rigid_body_log(fl.frames, q_tb, C_T)
        rng = np.random.default_rng(seed)
        dq = np.concatenate([np.ones((rb.n_frames, 1)), rng.normal(0, 0.5e-3, (rb.n_frames, 3))], axis=1)
        dq /= np.linalg.norm(dq, axis=1, keepdims=True)
        rb = dataclasses.replace(rb, position_m=rb.position_m + rng.normal(0, 2e-4, rb.position_m.shape),
                                 quat_wxyz=quat_mul(rb.quat_wxyz, dq))
        est = pose_stage(ingest_rigid_body(rb), veh).summary["origin_to_cg"]
        d = np.asarray(est["basis"]) @ (np.asarray(est["estimated_m"]) - C_T)
        hits += list(np.abs(d[:2]) < 2 * np.asarray(est["se_m"][:2]))
    assert 0.92 <= np.mean(hits) <= 0.98


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 40), st.integers(0, 2**31), st.booleans(), st.integers(0, 2))
def test_plain_rigid_body_csv_round_trip(n, seed, counter, decoys):
    """Any poses written by the simulator's plain writer read back (12 decimals)."""
    import dataclasses
    import tempfile

    from samara_cli.formats.rigidbody import RigidBodyLog

    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    log = RigidBodyLog(np.arange(n) * 0.004, np.arange(n) + 7, "body", rng.uniform(-3, 3, (n, 3)), q,
                       frame_counter=counter)
    logs = [log] + [dataclasses.replace(decoy(log, f"w{k}"), name=f"w{k}") for k in range(decoys)]
    with tempfile.TemporaryDirectory() as d:
        path = f"{d}/p.csv"
        write_rigid_body_log(logs, path, "rb-csv", rate_hz=250.0)
        back = read_rigid_body_log(path, "plain", "body" if decoys else None)
    np.testing.assert_allclose(back.position_m, log.position_m, atol=1e-12)
    np.testing.assert_allclose(back.quat_wxyz, q, atol=1e-12)
    assert back.frame_counter == counter
    if counter:
        assert back.frame.tolist() == log.frame.tolist()
