"""The pose stage on simulated flights with known truth: exact poses, swaps, thresholds, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from samara_cli import posefit
from samara_cli.errors import InputError, StageError
from samara_cli.pose import PoseParams, distance_errors, marker_noise_estimate, noise_model, pose_stage, slerp
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE

V = DEFAULT_VEHICLE
NAMES = V.marker_names


def markers_table(log, segment=None, theta0=None) -> Table:
    n = log.n_frames
    cols = {"t": log.t_s, "frame": log.frame, "segment": np.zeros(n, np.int64) if segment is None else segment}
    for i, name in enumerate(log.names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = log.xyz_m[:, i, c]
    units = {"t": "s"}
    if theta0 is not None:
        cols["theta0"] = theta0
        units["theta0"] = "rad"
    return Table(cols, units, {"stage": "markers"})


@pytest.fixture(scope="module")
def clean():
    return simulate_flight(FlightSpec(measurement=Measurement.none(), seed=1), V)


@pytest.fixture(scope="module")
def noisy():
    return simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4), seed=2), V)


def quat_err(p, fr, idx=slice(None)):
    """Rotation angle between fitted and true orientation, rad (|q - q_t| = 2 sin(θ/4), either sign)."""
    a = np.column_stack([p[c][idx] for c in ("qw", "qx", "qy", "qz")])
    b = np.column_stack([fr[c][idx] for c in ("qw", "qx", "qy", "qz")])
    d = np.minimum(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))
    return 4 * np.arcsin(np.clip(d / 2, 0, 1))


def cg_err(p, fr, idx=slice(None)):
    return np.sqrt(sum((p[c][idx] - fr[c][idx]) ** 2 for c in "xyz"))


def test_noiseless_log_gives_the_true_pose(clean):
    p = pose_stage(markers_table(clean.log), V)
    fr = clean.frames
    assert p.stage == "pose" and p["valid"].all() and not p["filled"].any() and not p["swapped"].any()
    assert cg_err(p, fr).max() < 1e-9
    assert quat_err(p, fr).max() < 1e-9
    # the fitted quaternion is the truth's up to a global sign, and sign-continuous
    q = np.column_stack([p[c] for c in ("qw", "qx", "qy", "qz")])
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    assert np.nanmax(p["rms"]) < 1e-9
    assert p.names == ["t", "frame", "segment", "x", "y", "z", "qw", "qx", "qy", "qz", "rms", "n_markers",
                       "valid", "filled", "swapped", "two_marker", "root.res", "tip_le.res", "tip_te.res"]
    assert p.units["x"] == "m" and p.units["rms"] == "m" and p.units["root.res"] == "m"
    s = p.summary
    assert s["frames"] == clean.log.n_frames == s["valid"]
    assert s["dropped"] == {"missing_markers": 0, "collinear": 0, "residual": 0}


def test_columns_and_theta0_pass_through(clean):
    n = clean.log.n_frames
    th = np.linspace(0.1, 0.2, n)
    p = pose_stage(markers_table(clean.log, theta0=th), V)
    for c in ("t", "frame", "segment", "x", "y", "z", "qw", "qx", "qy", "qz", "rms", "n_markers", "valid",
              "filled", "swapped", "theta0", "root.res", "tip_le.res", "tip_te.res"):
        assert c in p
    np.testing.assert_array_equal(p["theta0"], th)
    assert p.units["theta0"] == "rad"
    assert p["n_markers"].dtype == np.int64 and p["valid"].dtype == bool
    assert p.parameters == {"residual_threshold_mm": 2.0, "max_gap_frames": 3, "swap_check_mm": 1.0,
                            "repair_swaps": True, "min_spread_mm": 1.0, "two_marker_max_gap_s": 0.2,
                            "two_marker_max_span_angle_deg": 20.0, "two_marker_cg": True,
                            "two_marker_cg_lever_mm": 20.0}


def test_noise_estimate_and_accuracy_with_noise(noisy):
    p = pose_stage(markers_table(noisy.log), V)
    s = p.summary
    assert abs(s["marker_noise_mm"] / 0.2 - 1) < 0.04
    # CG error per axis against the propagated figure (the pose stage's own noise model)
    err = np.column_stack([p[c] - noisy.frames[c] for c in "xyz"])
    g = noise_model(V)["cg_gain"]
    assert abs(np.sqrt(np.mean(err**2)) / (g * 2e-4) - 1) < 0.05
    assert 0.1 < s["rms_mm"]["median"] < 0.3


def test_label_swaps_are_repaired_and_flagged(noisy):
    log = noisy.log
    xyz = log.xyz_m.copy()
    xyz[100:110, [1, 2]] = xyz[100:110, [2, 1]]        # tip_le <-> tip_te (the hard one: 2.7 mm rms)
    xyz[500:504, [0, 1]] = xyz[500:504, [1, 0]]        # root <-> tip_le
    xyz[900, [0, 1, 2]] = xyz[900, [2, 0, 1]]          # a 3-cycle
    bad = type(log)(log.t_s, log.frame, log.names, xyz)
    p = pose_stage(markers_table(bad), V)
    expect = np.zeros(log.n_frames, bool)
    expect[100:110] = expect[500:504] = expect[900] = True
    np.testing.assert_array_equal(p["swapped"], expect)
    assert p.summary["swaps_repaired"] == 15
    assert p["valid"].all()
    assert cg_err(p, noisy.frames).max() < 2e-3 and quat_err(p, noisy.frames).max() < 0.03
    # without repair, the swapped frames exceed the threshold (or are filled as gaps)
    q = pose_stage(markers_table(bad), V, PoseParams(repair_swaps=False, max_gap_frames=0))
    assert not q["valid"][expect].any() and q.summary["dropped"]["residual"] == 15


def test_residual_threshold_and_short_gap_filling(clean):
    log = clean.log
    xyz = log.xyz_m.copy()
    xyz[300:302, 2] += 0.005                            # 2 frames with a 5 mm outlier
    xyz[600:603, 0] = np.nan                            # 3-frame gap: filled
    xyz[800:804, 1] = np.nan                            # 4-frame gap: stays
    bad = type(log)(log.t_s, log.frame, log.names, xyz)
    p = pose_stage(markers_table(bad), V, PoseParams(two_marker_max_gap_s=0))   # gaps only
    s = p.summary
    assert s["dropped"] == {"missing_markers": 7, "collinear": 0, "residual": 2}
    assert s["gaps_filled"] == {"gaps": 2, "frames": 5}
    filled = np.zeros(log.n_frames, bool)
    filled[300:302] = filled[600:603] = True
    np.testing.assert_array_equal(p["filled"], filled)
    assert not p["valid"][800:804].any() and np.isnan(p["x"][800:804]).all() and np.isnan(p["qw"][800:804]).all()
    assert p["valid"].sum() == log.n_frames - 4
    # interpolation: the CG moves smoothly, the wing turns ~0.1 rad per frame -> slerp errors are small
    idx = np.flatnonzero(filled)
    assert cg_err(p, clean.frames, idx).max() < 1e-5
    assert quat_err(p, clean.frames, idx).max() < 2e-3
    assert np.isnan(p["rms"][600:603]).all() and p["rms"][300] > 2e-3
    assert np.isnan(p["root.res"][600:603]).all()
    assert p["tip_te.res"][300] > 2e-3
    # no filling at all
    p0 = pose_stage(markers_table(bad), V, PoseParams(max_gap_frames=0, two_marker_max_gap_s=0))
    assert p0.summary["gaps_filled"]["frames"] == 0 and p0["valid"].sum() == log.n_frames - 9


def test_gaps_are_never_filled_across_a_segment_change(clean):
    log = clean.log
    xyz = log.xyz_m.copy()
    xyz[1000:1002, 0] = np.nan
    seg = np.zeros(log.n_frames, np.int64)
    seg[1001:] = 1                                       # the break falls inside the gap
    bad = type(log)(log.t_s, log.frame, log.names, xyz)
    p = pose_stage(markers_table(bad, segment=seg), V)
    assert not p["filled"].any() and not p["valid"][1000:1002].any()
    seg = np.zeros(log.n_frames, np.int64)
    seg[1002:] = 1                                       # the break right after the gap: the
    p = pose_stage(markers_table(bad, segment=seg), V)   # neighbours are in different segments
    assert not p["filled"].any()


def test_errors():
    t = np.arange(5) * 0.002
    cols = {"t": t, "frame": np.arange(5)}
    for name in NAMES[:2]:
        for ax in "xyz":
            cols[f"{name}.{ax}"] = np.zeros(5)
    with pytest.raises(InputError, match="tip_te.x"):
        pose_stage(Table(cols), V)
    for ax in "xyz":
        cols[f"tip_te.{ax}"] = np.full(5, np.nan)
    with pytest.raises(StageError, match="no frame"):
        pose_stage(Table(cols), V)
    good = dict(cols)
    P = np.tile(V.markers_body_m, (5, 1, 1))
    for i, name in enumerate(NAMES):
        for c, ax in enumerate("xyz"):
            good[f"{name}.{ax}"] = P[:, i, c]
    good["t"] = np.array([0, 0.002, 0.002, 0.006, 0.008])
    with pytest.raises(InputError, match="increasing") as e:
        pose_stage(Table(good), V)
    assert e.value.where == "frame 2"
    good["t"] = t
    with pytest.raises(InputError, match="max_gap_frames"):
        pose_stage(Table(good), V, PoseParams(max_gap_frames=-1))
    assert pose_stage(Table(good), V)["valid"].all()    # no segment column: one segment


def test_slerp_matches_scipy():
    r = Rotation.random(2, random_state=3)
    u = np.linspace(0, 1, 11)
    ref = Slerp([0, 1], r)(u).as_quat()
    ref = np.column_stack([ref[:, 3], ref[:, :3]])
    q = r.as_quat()
    q = np.column_stack([q[:, 3], q[:, :3]])
    out = slerp(np.tile(q[0], (11, 1)), np.tile(q[1], (11, 1)), u)
    sign = np.sign(np.sum(out * ref, axis=1))
    np.testing.assert_allclose(out * sign[:, None], ref, atol=1e-12)
    # identical ends: nlerp branch
    np.testing.assert_allclose(slerp(q[:1], q[:1], np.array([0.3])), q[:1], atol=1e-15)


def test_distances():
    r = Rotation.random(20, random_state=4)
    P = np.einsum("nab,mb->nma", r.as_matrix(), V.markers_body_m)
    P[3, 0] = np.nan
    cols = [[P[:, i, c] for c in range(3)] for i in range(3)]
    d, worst = distance_errors(V.markers_body_m, cols, chunk=7)
    assert d.dtype == np.float32 and np.nanmax(np.abs(d)) < 1e-7 and np.isnan(d[3, :2]).all() and np.isfinite(d[3, 2])
    P[5, 1] += [0.003, 0, 0]
    d, worst = distance_errors(V.markers_body_m, [[P[:, i, c] for c in range(3)] for i in range(3)])
    np.testing.assert_allclose(worst, np.nanmax(np.abs(d.astype(float)), axis=1), atol=1e-9)
    assert worst[5] > 2e-3


def test_marker_noise_estimate_dof():
    """E[rms²] = σ²(3m-6)/m: the estimate is unbiased for any marker count."""
    rng = np.random.default_rng(9)
    body = rng.normal(scale=0.05, size=(5, 3))
    n = 20000
    R = Rotation.random(n, random_state=5).as_matrix()
    P = np.einsum("nab,mb->nma", R, body) + rng.normal(scale=1e-3, size=(n, 5, 3))
    P[: n // 2, 4] = np.nan                              # half the frames with 4 markers
    f = posefit.fit_rigid(body, P)
    assert abs(marker_noise_estimate(f.rms_m, f.n_markers) / 1e-3 - 1) < 0.02


def test_simulated_measurement_events_noiseless():
    """The simulator's own swaps, bursts and dropouts (no noise): every swapped frame with its
    markers present is repaired and flagged, every fitted frame is exact."""
    fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=0.0, dropout_rate=0.01, burst_rate_hz=1.0,
                                                            swap_rate_hz=2.0), seed=4), V)
    p = pose_stage(markers_table(fl.log), V)
    truth_swapped = np.zeros(fl.log.n_frames, bool)
    for _i, _j, start, length in fl.truth["measurement_events"]["swaps"]:
        truth_swapped[start:start + length] = True
    have = np.isfinite(fl.log.xyz_m).all(axis=(1, 2))
    assert truth_swapped.sum() > 20
    np.testing.assert_array_equal(p["swapped"], truth_swapped & have)
    fitted = p["valid"] & ~p["filled"] & ~p["two_marker"]
    assert cg_err(p, fl.frames, fitted).max() < 1e-9 and quat_err(p, fl.frames, fitted).max() < 1e-9
    assert p.summary["swaps_repaired"] == int((truth_swapped & have).sum())
    assert p.summary["dropped"]["missing_markers"] == int((np.isfinite(fl.log.xyz_m).all(axis=2).sum(axis=1) < 3).sum())
