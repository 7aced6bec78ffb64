"""The velocity stage against analytic derivatives, scipy's Savitzky–Golay filter and the
simulator's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_filter

from samara_cli.errors import InputError, StageError
from samara_cli.pose import pose_stage
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE
from samara_cli.velocity import (
    VelocityParams,
    central_derivatives,
    run_ids,
    savgol_derivatives,
    span_angles,
    unwrap_azimuth,
    velocity_stage,
)

V = DEFAULT_VEHICLE


def markers_table(log) -> Table:
    cols = {"t": log.t_s, "frame": log.frame, "segment": np.zeros(log.n_frames, np.int64)}
    for i, name in enumerate(log.names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = log.xyz_m[:, i, c]
    return Table(cols, {"t": "s"})


def f(t):
    return np.sin(3 * t) + 0.5 * np.cos(7 * t + 0.3)


def f1(t):
    return 3 * np.cos(3 * t) - 3.5 * np.sin(7 * t + 0.3)


def f2(t):
    return -9 * np.sin(3 * t) - 24.5 * np.cos(7 * t + 0.3)


F3_MAX = 27 + 0.5 * 343      # max |f'''|
F4_MAX = 81 + 0.5 * 2401


def test_central_differences_on_non_uniform_steps():
    """Error of the first derivative <= h1 h2 / 6 max|f'''| (+ the h^3 term), exact formula for
    non-uniform steps; second derivative within its truncation bound."""
    rng = np.random.default_rng(0)
    h = rng.uniform(0.001, 0.003, size=2000)
    t = np.r_[0.0, np.cumsum(h)]
    rid = np.zeros(t.size, np.int64)
    d1, d2 = central_derivatives(t, f(t), rid)
    assert np.isnan(d1[0]) and np.isnan(d1[-1]) and np.isnan(d2[0])
    h1, h2 = h[:-1], h[1:]
    e1 = np.abs(d1[1:-1] - f1(t[1:-1]))
    bound1 = h1 * h2 / 6 * F3_MAX + (h1**3 + h2**3) / (24 * (h1 + h2)) * F4_MAX + 1e-12
    assert np.all(e1 <= bound1)
    e2 = np.abs(d2[1:-1] - f2(t[1:-1]))
    bound2 = np.abs(h2 - h1) / 3 * F3_MAX + (h1**2 + h2**2) / 12 * F4_MAX + 1e-9
    assert np.all(e2 <= bound2)
    # uniform steps: the error is h²/6 f''' to leading order (second order, observed)
    tu = np.arange(0, 2, 0.002)
    a, _ = central_derivatives(tu, f(tu), np.zeros(tu.size, np.int64))
    b, _ = central_derivatives(tu[::2], f(tu[::2]), np.zeros(tu[::2].size, np.int64))
    ratio = np.nanmax(np.abs(b - f1(tu[::2]))) / np.nanmax(np.abs(a - f1(tu)))
    assert 3.9 < ratio < 4.1


def test_never_across_gaps_or_segments():
    t = np.arange(20) * 0.01
    x = t**2
    valid = np.ones(20, bool)
    valid[7] = False
    seg = np.zeros(20, np.int64)
    seg[13:] = 1
    rid = run_ids(valid, seg)
    assert list(rid) == [0] * 7 + [-1] + [1] * 5 + [2] * 7
    x_bad = x.copy()
    x_bad[7] = 1e9                                          # garbage in the invalid frame
    x_bad[13:] += 100.0                                     # a jump at the segment change
    d1, d2 = central_derivatives(t, x_bad, rid)
    nan_at = [0, 6, 7, 8, 12, 13, 19]
    assert np.isnan(d1[nan_at]).all() and np.isnan(d2[nan_at]).all()
    ok = np.setdiff1d(np.arange(20), nan_at)
    np.testing.assert_allclose(d1[ok], 2 * t[ok], atol=1e-12)
    np.testing.assert_allclose(d2[ok], 2.0, atol=1e-9)


def test_savgol_matches_scipy_and_is_exact_on_polynomials():
    t = np.arange(400) * 0.002
    rng = np.random.default_rng(1)
    x = f(t) + rng.normal(scale=1e-3, size=t.size)
    rid = np.zeros(t.size, np.int64)
    d1, d2 = savgol_derivatives(t, x, rid, 15, 3)
    ref1 = savgol_filter(x, 15, 3, deriv=1, delta=0.002, mode="interp")
    ref2 = savgol_filter(x, 15, 3, deriv=2, delta=0.002, mode="interp")
    np.testing.assert_allclose(d1, ref1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(d2, ref2, rtol=1e-9, atol=1e-7)
    # a cubic: exact everywhere in every run, edges included; a run shorter than the window
    # falls back to central differences (exact for the first derivative of a quadratic)
    p = 1 + 2 * t - 3 * t**2 + 0.5 * t**3
    valid = np.ones(t.size, bool)
    valid[100] = valid[110] = False
    rid = run_ids(valid, np.zeros(t.size, np.int64))
    d1, d2 = savgol_derivatives(t, np.column_stack([p, p]), rid, 15, 3)
    long = (rid >= 0) & ~((t > t[100]) & (t < t[110]))
    np.testing.assert_allclose(d1[long, 0], 2 - 6 * t[long] + 1.5 * t[long] ** 2, atol=1e-8)
    np.testing.assert_allclose(d2[long, 1], -6 + 3 * t[long], atol=1e-5)
    c1, _ = central_derivatives(t, p, rid)
    np.testing.assert_array_equal(d1[101:110, 0], c1[101:110])
    assert np.isnan(d1[[100, 101, 109, 110], 0]).all()


def test_unwrap_stitches_across_gaps():
    """A 60 rad/s spin with a 40-frame gap (4.8 rad: np.unwrap would lose a turn)."""
    t = np.arange(1000) * 0.002
    psi_true = 0.2 + 60 * t + 0.05 * np.sin(3 * t)
    raw = np.angle(np.exp(1j * psi_true))
    valid = np.ones(1000, bool)
    valid[300:340] = False
    seg = np.zeros(1000, np.int64)
    rid = run_ids(valid, seg)
    psi, info = unwrap_azimuth(t, raw, rid, seg)
    np.testing.assert_allclose(psi[valid], psi_true[valid] - (psi_true[0] - raw[0]), atol=1e-9)
    assert np.isnan(psi[300:340]).all()
    assert info["stitched_gaps"] == 1 and math.isclose(info["longest_stitched_gap_s"], 0.082)
    naive = np.unwrap(raw[valid])
    assert np.abs(naive - psi[valid]).max() > 6                 # the naive one is a turn off
    # clockwise, too
    raw_cw = np.angle(np.exp(-1j * psi_true))
    psi_cw, _ = unwrap_azimuth(t, raw_cw, rid, seg)
    np.testing.assert_allclose(psi_cw[valid], -psi_true[valid] + (psi_true[0] + raw_cw[0]), atol=1e-9)


def test_span_angles():
    # body x along (cos ψ cos β, sin ψ cos β, sin β): rotation Rz(ψ) Ry(-β)
    from scipy.spatial.transform import Rotation

    psi, beta = 2.5, 0.3
    r = Rotation.from_euler("ZY", [psi, -beta])
    xyzw = r.as_quat()
    a, b = span_angles(xyzw[3], xyzw[0], xyzw[1], xyzw[2])
    assert math.isclose(a, psi, abs_tol=1e-12) and math.isclose(b, beta, abs_tol=1e-12)


@pytest.fixture(scope="module")
def smooth():
    """A steady helical turn (no input): a smooth path, so central differences reach their
    truncation error."""
    fl = simulate_flight(FlightSpec(measurement=Measurement.none(), input="none", duration_s=2.0, seed=1), V)
    return fl, pose_stage(markers_table(fl.log), V)


def test_noiseless_simulated_flight_matches_the_truth(smooth):
    fl, pose = smooth
    k = velocity_stage(pose)
    fr = fl.frames
    h = 1.0 / fl.spec.rate_hz
    assert k.stage == "kinematics"
    for c in "xyz":
        jerk = np.gradient(fr["a" + c], h)
        bound = h * h / 6 * np.abs(jerk).max() * 1.01 + 1e-10
        err = np.abs(k["v" + c] - fr["v" + c])
        assert np.nanmax(err) <= bound
        assert np.isnan(err[[0, -1]]).all() and np.isfinite(err[1:-1]).all()
        snap = np.gradient(jerk, h)
        assert np.nanmax(np.abs(k["a" + c] - fr["a" + c])) <= h * h / 12 * np.abs(snap).max() * 1.05 + 1e-8
    np.testing.assert_allclose(k["psi_w"], fr["psi_w"], atol=1e-9)
    np.testing.assert_allclose(k["beta"], fr["beta"], atol=1e-9)
    np.testing.assert_allclose(k["omega"][1:-1], fr["omega"][1:-1], atol=1e-6)
    assert k.summary["spin"] == "ccw" and k.summary["warnings"] == []
    for c in pose.names:
        np.testing.assert_array_equal(k[c], pose[c])
    assert k.units["vx"] == "m/s" and k.units["ax"] == "m/s^2" and k.units["omega"] == "rad/s"


def test_savgol_option_on_the_smooth_flight(smooth):
    fl, pose = smooth
    k = velocity_stage(pose, VelocityParams(method="savgol", savgol_window=9, savgol_order=4))
    assert np.nanmax(np.abs(k["vx"] - fl.frames["vx"])) < 1e-6
    assert k.summary["savgol"] == {"window": 9, "order": 4}
    assert k.parameters["method"] == "savgol"


def test_spin_sense_and_warning():
    fl = simulate_flight(FlightSpec(measurement=Measurement.none(), input="none", duration_s=0.5, spin="cw"), V)
    pose = pose_stage(markers_table(fl.log), V)
    k = velocity_stage(pose, expected_spin="ccw")
    assert k.summary["spin"] == "cw" and k.summary["mean_dpsi_dt_rad_s"] < 0
    assert any("spin" in w for w in k.summary["warnings"])
    np.testing.assert_allclose(k["psi_w"], fl.frames["psi_w"], atol=1e-9)
    assert velocity_stage(pose, expected_spin="cw").summary["warnings"] == []


@pytest.mark.parametrize("method", ["central", "savgol"])
def test_noise_figures_expected_vs_measured(method):
    fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4), duration_s=4.0, seed=5), V)
    pose = pose_stage(markers_table(fl.log), V)
    k = velocity_stage(pose, VelocityParams(method=method))
    noise = k.summary["noise"]
    assert abs(noise["marker_noise_m"] / 2e-4 - 1) < 0.05
    for key in ("position_m", "velocity_m_s", "acceleration_m_s2", "psi_w_rad", "omega_rad_s", "beta_rad"):
        e, m = noise[key]["expected"], noise[key]["measured"]
        assert abs(m / e - 1) < 0.12, (key, e, m)
    # the expected figures are the closed forms for central differences
    if method == "central":
        h = noise["step_s"]
        sp = noise["position_m"]["expected"]
        assert math.isclose(noise["velocity_m_s"]["expected"], sp * math.sqrt(0.5) / h, rel_tol=1e-12)
        assert math.isclose(noise["acceleration_m_s2"]["expected"], sp * math.sqrt(6) / h**2, rel_tol=1e-12)
    # and they describe the actual errors against the truth
    err = k["vx"] - fl.frames["vx"]
    assert abs(np.nanstd(err) / noise["velocity_m_s"]["expected"] - 1) < 0.15


def test_errors():
    t = np.arange(5) * 0.002
    with pytest.raises(InputError, match="qw"):
        velocity_stage(Table({"t": t, "x": t, "y": t, "z": t, "valid": np.ones(5, bool)}))
    base = {"t": t, "x": t, "y": t, "z": t, "qw": np.ones(5), "qx": t * 0, "qy": t * 0, "qz": t * 0,
            "valid": np.array([True, True, False, True, True])}
    with pytest.raises(StageError, match="3 consecutive"):
        velocity_stage(Table(base))
    with pytest.raises(InputError, match="method"):
        velocity_stage(Table(base), VelocityParams(method="spline"))
    with pytest.raises(InputError, match="savgol_window"):
        VelocityParams(method="savgol", savgol_window=10).validate()
    bad = dict(base, valid=np.ones(5, bool), t=np.array([0, 0.002, 0.001, 0.003, 0.004]), frame=np.arange(5))
    with pytest.raises(InputError, match="increasing") as e:
        velocity_stage(Table(bad))
    assert e.value.where == "frame 2"


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(1e-4, 1e-2), min_size=3, max_size=40), st.floats(-5, 5), st.floats(-5, 5),
       st.floats(-5, 5))
def test_central_differences_exact_on_quadratics(steps, a, b, c):
    """The non-uniform three-point formulas are exact for any quadratic on any grid."""
    t = np.r_[0.0, np.cumsum(steps)]
    x = a + b * t + c * t**2
    d1, d2 = central_derivatives(t, x, np.zeros(t.size, np.int64))
    scale = 1 + abs(a) + abs(b) + abs(c)
    hmin = min(steps)
    np.testing.assert_allclose(d1[1:-1], b + 2 * c * t[1:-1], atol=1e-12 * scale / hmin)
    np.testing.assert_allclose(d2[1:-1], 2 * c, atol=1e-12 * scale / hmin**2)


@settings(max_examples=100, deadline=None)
@given(st.floats(-150, 150).filter(lambda w: abs(w) > 1), st.floats(-3, 3), st.integers(1, 60), st.integers(20, 200))
def test_unwrap_recovers_any_spin_across_a_gap(omega, psi0, gap, start):
    t = np.arange(400) * 0.002
    psi_true = psi0 + omega * t
    raw = np.angle(np.exp(1j * psi_true))
    valid = np.ones(400, bool)
    valid[start:start + gap] = False
    seg = np.zeros(400, np.int64)
    psi, _ = unwrap_azimuth(t, raw, run_ids(valid, seg), seg)
    np.testing.assert_allclose(psi[valid] - psi[valid][0], psi_true[valid] - psi_true[valid][0], atol=1e-9)
