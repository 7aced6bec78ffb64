"""Pose from two markers (samara_cli.posepair through the pose stage): exact geometry when the
bridged quantity is exact, β and ψ_w errors against the simulator's truth, revolutions kept on a
dropout flight, and a real Vicon export with a marker hidden against its own three-marker pose."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from samara_cli.errors import InputError
from samara_cli.pose import PoseParams, pose_stage
from samara_cli.posepair import METHOD_ANGLE, METHOD_CG, solve_two_marker_frames, span_angle_deg
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE

from support.vicon_box import BOX, vicon_box

V = DEFAULT_VEHICLE
B = np.asarray(V.markers_body_m, dtype=np.float64)
CG = np.asarray(V.cg_body_m, dtype=np.float64)


def table_of(t: np.ndarray, xyz: np.ndarray, names: tuple[str, ...]) -> Table:
    """A markers table from positions (n, m, 3), m."""
    cols: dict = {"t": t, "frame": np.arange(t.size, dtype=np.int64)}
    for i, name in enumerate(names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = np.ascontiguousarray(xyz[:, i, c])
    return Table(cols, {"t": "s"}, {"stage": "markers"})


def quats(p: Table) -> np.ndarray:
    return np.column_stack([np.asarray(p[c]) for c in ("qw", "qx", "qy", "qz")])


def rot_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Angle of the rotation between unit quaternions (either sign), rad."""
    return 2 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=1)), 0, 1))


def span_beta_psi(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """β = asin(e_s,z) and the azimuth of e_s = R[:, 0] (DESIGN.md §4), via scipy."""
    es = Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply([1.0, 0.0, 0.0])
    return np.arcsin(np.clip(es[:, 2], -1, 1)), np.arctan2(es[:, 1], es[:, 0])


def angle_about(R: Rotation, i: int, j: int, k: int) -> float:
    """The test's own definition: marker k's direction about the axis i -> j, measured from the
    vertical projected normal to that axis (right-handed about the axis)."""
    a_b = (B[j] - B[i]) / np.linalg.norm(B[j] - B[i])
    r = B[k] - B[i]
    u_b = r - (r @ a_b) * a_b
    a, u = R.apply(a_b), R.apply(u_b / np.linalg.norm(u_b))
    v = np.array([0.0, 0.0, 1.0]) - a[2] * a
    v /= np.linalg.norm(v)
    return math.atan2(float(np.cross(a, v) @ u), float(v @ u))


def about_axis(R: Rotation, i: int, j: int, angle: float) -> Rotation:
    """R turned by ``angle`` about its own (inertial) pair axis i -> j."""
    a = R.apply((B[j] - B[i]) / np.linalg.norm(B[j] - B[i]))
    return Rotation.from_rotvec(angle * a) * R


unit4 = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 0.2)


def rotation(q: tuple[float, ...]) -> Rotation:
    return Rotation.from_quat(np.asarray(q) / np.linalg.norm(q))


def pair_axis_tilt_ok(rots: list[Rotation], i: int, j: int) -> bool:
    """Every pair axis at least 25° from the vertical (the solver's reference needs 20°)."""
    a_b = (B[j] - B[i]) / np.linalg.norm(B[j] - B[i])
    return all(abs(r.apply(a_b)[2]) < math.cos(math.radians(25)) for r in rots)


@settings(max_examples=60, deadline=None)
@given(q1=unit4, q2=unit4, q3=unit4, delta=st.floats(-1.2, 1.2), hidden=st.sampled_from([1, 2]),
       cg0=st.tuples(*[st.floats(-2, 2)] * 3))
def test_angle_method_recovers_the_truth_when_the_angle_interpolates_exactly(q1, q2, q3, delta, hidden, cg0):
    """Root + one tip visible, the other tip hidden in the middle frame; the brackets (random
    rotations) are turned about their own pair axis so that the missing marker's angle at the
    middle is exactly the mean of theirs: the recovered pose is the truth."""
    i, j = 0, 3 - hidden                       # the visible pair: root and the other tip
    R2 = rotation(q2)
    phi2 = angle_about(R2, i, j, hidden)
    R1, R3 = rotation(q1), rotation(q3)
    R1 = about_axis(R1, i, j, phi2 + delta - angle_about(R1, i, j, hidden))
    R3 = about_axis(R3, i, j, phi2 - delta - angle_about(R3, i, j, hidden))
    rots = [R1, R1, R2, R3, R3]
    assume(pair_axis_tilt_ok(rots, i, j))
    xyz = np.stack([np.asarray(cg0) + 0.1 * k + r.apply(B - CG) for k, r in enumerate(rots)])
    xyz[2, hidden] = np.nan
    sol = solve(rots, xyz)
    assert sol.frames.tolist() == [2] and sol.method.tolist() == [METHOD_ANGLE]
    assert rot_angle(sol.quat_wxyz.T, wxyz(R2))[0] < 1e-7
    np.testing.assert_allclose(sol.track_m[:, 0], np.asarray(cg0) + 0.2, atol=1e-9)
    assert np.isnan(sol.residual_m[hidden, 0]) and sol.rms_m[0] < 1e-12


def wxyz(R: Rotation) -> np.ndarray:
    return np.atleast_2d(R.as_quat())[:, [3, 0, 1, 2]]


def solve(rots: list[Rotation], xyz: np.ndarray):
    """posepair on five frames 0.01 s apart, frame 2 the two-marker one, the others fitted with
    their true rotation (as the rigid fit gives them) and their true CG; every gap bridged between
    its two brackets (the short-gap method: ``short_gap_revs = inf``)."""
    t = np.arange(5) * 0.01
    q = np.concatenate([wxyz(r) for r in rots]).T.copy()
    cg = np.stack([xyz[k, 0] - r.apply(B[0] - CG) if np.isfinite(xyz[k, 0]).all()
                   else xyz[k, 1] - r.apply(B[1] - CG) for k, r in enumerate(rots)]).T.copy()
    fitted = np.array([True, True, False, True, True])
    q[:, 2] = np.nan
    cg[:, 2] = np.nan
    cols = [[np.ascontiguousarray(xyz[:, i, c]) for c in range(3)] for i in range(3)]
    return solve_two_marker_frames(B, cols, t, np.zeros(5, np.int64), q, cg, fitted, np.array([2]), CG,
                                   threshold_m=2e-3, max_gap_s=0.2, max_span_angle_deg=20.0, cg_min_lever_m=0.02,
                                   short_gap_revs=math.inf)


@settings(max_examples=60, deadline=None)
@given(qs=st.lists(unit4, min_size=5, max_size=5), vel=st.tuples(*[st.floats(-3, 3)] * 3))
def test_cg_method_recovers_the_truth_when_the_cg_moves_on_a_line(qs, vel):
    """The two tips visible, the root hidden in the middle frame; the CG moves at constant
    velocity, so its Hermite interpolation is exact and so is the recovered pose."""
    rots = [rotation(q) for q in qs]
    assume(pair_axis_tilt_ok(rots[2:3], 1, 2))
    t = np.arange(5) * 0.01
    cg = np.array([0.3, -0.2, 1.0]) + np.outer(t, vel)
    xyz = np.stack([cg[k] + r.apply(B - CG) for k, r in enumerate(rots)])
    xyz[2, 0] = np.nan
    sol = solve(rots, xyz)
    assert sol.frames.tolist() == [2] and sol.method.tolist() == [METHOD_CG]
    assert rot_angle(sol.quat_wxyz.T, wxyz(rots[2]))[0] < 1e-7
    np.testing.assert_allclose(sol.track_m[:, 0], cg[2], atol=1e-9)


RATE = 500.0


def spinning_wing(n: int, spin_hz: float, seed: int) -> Rotation:
    """A wing spinning CCW at ``spin_hz`` with coning, a tilted tip-path plane and feathering:
    R = Rz(ψ_w) Ry(−β) Rx(θ_f), β = 0.15 + 0.03 cos ψ_w + 0.1 sin ψ_w (rad), n frames at 500 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    psi = 2 * math.pi * spin_hz * t + rng.uniform(0, 2 * math.pi)
    beta = 0.15 + 0.03 * np.cos(psi) + 0.1 * np.sin(psi)
    return Rotation.from_euler("ZYX", np.column_stack([psi, -beta, np.full(n, 0.14)]))


def pair_azimuth(R: Rotation, i: int, j: int) -> np.ndarray:
    a = R.apply((B[j] - B[i]) / np.linalg.norm(B[j] - B[i]))
    return np.arctan2(a[:, 1], a[:, 0])


def solve_window(R: Rotation, cg: np.ndarray, hidden: int, g0: int, length: int):
    """posepair on a spinning log: marker ``hidden`` missing in frames [g0, g0 + length), every
    other frame fitted with its true rotation and CG; the gap is long (bridged on the window)."""
    n = len(R)
    xyz = cg[:, None, :] + np.stack([R.apply(B[k] - CG) for k in range(3)], axis=1)
    gap = np.arange(g0, g0 + length)
    xyz[gap, hidden] = np.nan
    fitted = np.ones(n, bool)
    fitted[gap] = False
    q = R.as_quat()[:, [3, 0, 1, 2]].T.copy()
    track = cg.T.copy()
    q[:, gap] = track[:, gap] = np.nan
    cols = [[np.ascontiguousarray(xyz[:, i, c]) for c in range(3)] for i in range(3)]
    t = np.arange(n) / RATE
    return solve_two_marker_frames(B, cols, t, np.zeros(n, np.int64), q, track, fitted, gap, CG, threshold_m=2e-3,
                                   max_gap_s=0.2, max_span_angle_deg=20.0, cg_min_lever_m=0.02)


@settings(max_examples=25, deadline=None)
@given(coef=st.tuples(*[st.floats(-0.05, 0.05)] * 3), hidden=st.sampled_from([1, 2]), spin=st.floats(6.0, 14.0),
       g0=st.integers(120, 200), length=st.integers(10, 45), seed=st.integers(0, 2 ** 16))
def test_angle_method_on_a_long_gap_recovers_the_truth_when_the_angle_fits_the_model(coef, hidden, spin, g0, length,
                                                                                    seed):
    """A long gap (up to half a revolution and more) on a spinning wing: where the hidden marker's
    angle about the visible pair's line is exactly ``φ0 + c1 t + c2 sin ψ + c3 cos ψ`` (ψ the
    pair line's azimuth; the test turns each frame about its own pair axis to make it so), the
    window fit reproduces it and the pose is the truth."""
    i, j = 0, 3 - hidden
    n = 360
    R = spinning_wing(n, spin, seed)
    t = np.arange(n) / RATE
    psi = pair_azimuth(R, i, j)
    want = 1.2 + coef[0] * t + coef[1] * np.sin(psi) + coef[2] * np.cos(psi)
    have = np.array([angle_about(R[k], i, j, hidden) for k in range(n)])
    a = R.apply((B[j] - B[i]) / np.linalg.norm(B[j] - B[i]))
    R = Rotation.from_rotvec((want - have)[:, None] * a) * R
    cg = np.column_stack([0.3 + 1.2 * t, -0.2 + 0.1 * t ** 2, 1.0 - 0.4 * t])
    sol = solve_window(R, cg, hidden, g0, length)
    assert sol.frames.tolist() == list(range(g0, g0 + length)) and np.all(sol.method == METHOD_ANGLE)
    truth = R.as_quat()[g0:g0 + length][:, [3, 0, 1, 2]]
    assert rot_angle(sol.quat_wxyz.T, truth).max() < 1e-6
    np.testing.assert_allclose(sol.track_m, cg[g0:g0 + length].T, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(poly=st.lists(st.tuples(*[st.floats(-2, 2)] * 3), min_size=4, max_size=4),
       orbit=st.tuples(*[st.floats(-0.005, 0.005)] * 6), spin=st.floats(6.0, 14.0), g0=st.integers(120, 200),
       length=st.integers(10, 45), seed=st.integers(0, 2 ** 16))
def test_cg_method_on_a_long_gap_recovers_the_truth_when_the_cg_fits_the_model(poly, orbit, spin, g0, length, seed):
    """The root hidden over a long gap; the CG's path is a cubic in time plus a once-per-revolution
    orbit of up to 7 mm (a body point off the spin axis; ψ the tip pair's azimuth): the window fit
    reproduces it and the pose is the truth."""
    n = 360
    R = spinning_wing(n, spin, seed)
    t = np.arange(n) / RATE - 0.36
    psi = pair_azimuth(R, 1, 2)
    c = np.asarray(poly)
    cg = (np.array([0.3, -0.2, 1.0]) + c[0] * t[:, None] + c[1] * t[:, None] ** 2 + c[2] * t[:, None] ** 3 / 3
          + np.outer(np.sin(psi), orbit[:3]) + np.outer(np.cos(psi), orbit[3:]))
    sol = solve_window(R, cg, 0, g0, length)
    assert sol.frames.tolist() == list(range(g0, g0 + length)) and np.all(sol.method == METHOD_CG)
    truth = R.as_quat()[g0:g0 + length][:, [3, 0, 1, 2]]
    assert rot_angle(sol.quat_wxyz.T, truth).max() < 1e-6
    np.testing.assert_allclose(sol.track_m, cg[g0:g0 + length].T, atol=1e-8)


def test_pair_geometry_of_the_default_vehicle():
    """The root pairs are within 20° of the span (angle method), the tip pair is not (CG method)."""
    assert span_angle_deg(B, 0, 1) == pytest.approx(math.degrees(math.atan2(0.012, 0.085)))
    assert span_angle_deg(B, 0, 2) == pytest.approx(math.degrees(math.atan2(0.02, 0.08)))
    assert span_angle_deg(B, 1, 2) > 80


@pytest.fixture(scope="module")
def bursty():
    """A flight with many bursts (1/s per marker, 50 ms), and the same without noise."""
    out = {}
    for noise in (0.0, 2e-4):
        fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=noise, burst_rate_hz=1.0, burst_mean_s=0.05),
                                        seed=7), V)
        t = np.asarray(fl.log.t_s)
        out[noise] = (fl, pose_stage(table_of(t, fl.log.xyz_m, fl.log.names), V))
    return out


def _errors(fl, p, mask):
    b, psi = span_beta_psi(quats(p)[mask])
    bt, psit = span_beta_psi(np.column_stack([fl.frames[c] for c in ("qw", "qx", "qy", "qz")])[mask])
    db = np.degrees(b - bt)
    dpsi = np.degrees(np.angle(np.exp(1j * (psi - psit))))
    return db, dpsi


@pytest.mark.parametrize("noise", [0.0, 2e-4])
def test_two_marker_frames_against_the_simulator_truth(bursty, noise):
    """β and ψ_w of two-marker frames against the truth, per pair (degrees). Noiseless: only the
    bridging error (angle pairs: sin α · δφ; tips: the CG's interpolation over a lever of 7 cm);
    with 0.2 mm noise: within about twice the full fits' error."""
    fl, p = bursty[noise]
    two = np.asarray(p["two_marker"])
    vis = np.isfinite(fl.log.xyz_m[:, :, 0])
    s = p.summary["two_marker"]
    assert s["frames"] == two.sum() > 150 and s["by_method"]["angle"] > 50 and s["by_method"]["cg"] > 50
    assert np.all(p["valid"][two]) and np.all(p["n_markers"][two] == 2) and not p["filled"][two].any()
    full = np.asarray(p["valid"]) & ~two & ~np.asarray(p["filled"])
    fb, fpsi = _errors(fl, p, full)
    for name, mask, (b_rms, b_max, psi_max) in (
            ("root-tip_le", two & vis[:, 0] & vis[:, 1], (0.3, 0.6, 0.1) if noise == 0 else (0.45, 1.2, 0.8)),
            ("root-tip_te", two & vis[:, 0] & vis[:, 2], (0.3, 0.6, 0.1) if noise == 0 else (0.45, 1.2, 0.8)),
            ("tip_le-tip_te", two & ~vis[:, 0], (0.05, 0.1, 0.02) if noise == 0 else (0.9, 2.0, 1.6))):
        assert mask.sum() > 15, name
        db, dpsi = _errors(fl, p, mask)
        assert np.sqrt(np.mean(db ** 2)) < b_rms and np.abs(db).max() < b_max, name
        assert np.abs(dpsi).max() < psi_max, name
    if noise:
        assert np.sqrt(np.mean(fb ** 2)) < 0.2 and np.sqrt(np.mean(fpsi ** 2)) < 0.2
    else:
        assert np.abs(fb).max() < 1e-6
    # CG of the two-marker frames
    cg_err = np.sqrt(sum((np.asarray(p[c])[two] - fl.frames[c][two]) ** 2 for c in "xyz"))
    assert cg_err.max() < (1e-3 if noise == 0 else 3e-3)


def test_frames_off_limits_stay_invalid(bursty):
    """Off: every two-marker frame is invalid as before; a tiny gap limit solves fewer; without
    the CG method the tip pair is not solved."""
    fl, p = bursty[2e-4]
    t = np.asarray(fl.log.t_s)
    tab = table_of(t, fl.log.xyz_m, fl.log.names)
    off = pose_stage(tab, V, PoseParams(two_marker_max_gap_s=0))
    so = off.summary["two_marker"]
    assert not off["two_marker"].any() and so["frames"] == 0
    assert so["not_solved"] == {"disabled": so["candidates"]} and so["candidates"] == p.summary["two_marker"]["candidates"]
    fitted = np.asarray(off["valid"]) & ~np.asarray(off["filled"])
    assert rot_angle(quats(off)[fitted], quats(p)[fitted]).max() < 1e-6       # the full fits do not change (arccos: ~1e-8)
    short = pose_stage(tab, V, PoseParams(two_marker_max_gap_s=0.03))
    assert 0 < short.summary["two_marker"]["frames"] < p.summary["two_marker"]["frames"]
    assert short.summary["two_marker"]["not_solved"]["gap_too_long"] > 0
    nocg = pose_stage(tab, V, PoseParams(two_marker_cg=False))
    s, s_all = nocg.summary["two_marker"], p.summary["two_marker"]
    assert s["by_method"]["cg"] == 0 and s["by_method"]["angle"] == s_all["by_method"]["angle"]
    assert s["not_solved"]["pair_not_accepted"] >= s_all["by_method"]["cg"] > 0
    q = quats(p)[np.asarray(p["valid"])]
    run = np.flatnonzero(np.diff(np.flatnonzero(np.asarray(p["valid"]))) == 1)
    assert np.all(np.sum(q[run + 1] * q[run], axis=1) > 0)                         # signs continuous


def test_parameters_are_validated():
    bads: tuple[dict[str, Any], ...] = (dict(two_marker_max_gap_s=-1.0), dict(two_marker_max_gap_s=float("nan")),
                                        dict(two_marker_max_span_angle_deg=95.0), dict(two_marker_cg_lever_mm=0.0))
    for bad in bads:
        with pytest.raises(InputError):
            PoseParams(**bad).validate()


def test_a_dropout_flight_keeps_its_revolutions():
    """One 1 % burst-dropout flight of the end-to-end Monte Carlo (3° step; it lost 4 of its 41
    revolutions to dropouts): with two-marker frames flap keeps every revolution."""
    from samara_cli.flap import FlapParams, revolutions_table
    from samara_cli.simulate.montecarlo import markers_from_flight
    from samara_cli.simulate.samples import REALISTIC
    from samara_cli.velocity import VelocityParams, velocity_stage

    s = next(s for s in REALISTIC if s.name == "real_step_3deg_dropouts")
    fl = simulate_flight(dataclasses.replace(s.spec, seed=13005), V)
    kept = {}
    with np.errstate(all="ignore"):
        m = markers_from_flight(fl, V, s.spec.measurement.input_delay_s)
        for gap in (0.0, 0.2):
            p = pose_stage(m, V, PoseParams(two_marker_max_gap_s=gap))
            kin = velocity_stage(p, VelocityParams(), expected_spin="auto")
            kept[gap] = revolutions_table(kin, FlapParams()).n_rows
    n = fl.truth["n_revolutions"]
    assert kept[0.0] <= n - 3 and kept[0.2] >= n - 1


HARMONICS = ("beta0", "beta1c", "beta1s")


def revolution_errors(sample, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A flight through ingest, pose, velocity and flap with the defaults: per revolution kept,
    flap's β0, β1c, β1s minus the simulator's revolution means of its flap harmonics (``beta0``,
    ``beta1c``, ``beta1s``: what flap estimates, its harmonics corrected for their change within
    the revolution; not ``eq11_*``, the plain least squares of the true β over the revolution,
    5-12 mrad off the means where θ0 moves within it), rad, shape (k, 3); and whether it holds
    two-marker frames."""
    from samara_cli.flap import FlapParams, revolutions_table
    from samara_cli.simulate.montecarlo import markers_from_flight
    from samara_cli.velocity import VelocityParams, velocity_stage

    fl = simulate_flight(dataclasses.replace(sample.spec, seed=seed), V)
    with np.errstate(all="ignore"):
        p = pose_stage(markers_from_flight(fl, V, sample.spec.measurement.input_delay_s), V)
        rv = revolutions_table(velocity_stage(p, VelocityParams(), expected_spin="auto"), FlapParams())
    tr = fl.revolutions
    ts = np.asarray(rv["t_start"])
    k = np.argmin(np.abs(tr["t_start"][None, :] - ts[:, None]), axis=1)
    assert np.all(np.abs(tr["t_start"][k] - ts) < 0.1 * tr["period"][k])
    err = np.column_stack([np.asarray(rv[h]) - tr[h][k] for h in HARMONICS])
    n2 = np.concatenate([[0], np.cumsum(np.asarray(p["two_marker"]))])
    t = np.asarray(p["t"])
    return err, (n2[np.searchsorted(t, np.asarray(rv["t_end"]))] - n2[np.searchsorted(t, ts)]) > 0


def test_revolutions_with_two_marker_frames_are_as_good_as_the_others():
    """Revolution level, against the simulator's truth (revolution means), on the sample flight
    3211_right_ccw (burst dropouts) and 8 flights of the realistic Monte Carlo with 1 % burst
    dropouts. Measured (window fit, the default): RMS of the revolutions with two-marker frames
    0.55, 0.70, 0.64 mrad (β0, β1c, β1s), 1.36, 1.27, 1.13 times the others' 0.41, 0.56, 0.56;
    3211_right_ccw's four bridged revolutions 1.5-1.8 times the RMS of its others and at most
    1.9 mrad off. Bridging every gap between its brackets (the hidden marker's angle linear in
    time; ``short_gap_revs = inf``, the method before the window fit) gives 2.3, 1.6, 2.5 mrad
    (5.6, 2.8, 4.4 times), on 3211_right_ccw 6.1-7.3 times and up to 6.4 mrad. Each bound below
    is 1.28-1.40 times what the window fit gives (the ratio 1.5: 1.10 times; on three other sets
    of 8 seeds it was 1.06-1.34) and under half of what bracketing gives in at least one
    harmonic."""
    from samara_cli.simulate.montecarlo import flight_seed
    from samara_cli.simulate.samples import REALISTIC, SAMPLES

    everything = [*SAMPLES, *REALISTIC]
    s3211 = next(s for s in SAMPLES if s.name == "3211_right_ccw")
    runs = [(s3211, s3211.spec.seed)] + [(s, flight_seed(everything.index(s), k))
                                         for s in REALISTIC if s.name.endswith("_dropouts") for k in range(2)]
    got = [revolution_errors(s, seed) for s, seed in runs]
    err = np.concatenate([e for e, _ in got])
    two = np.concatenate([w for _, w in got])
    assert two.sum() >= 20 and (~two).sum() >= 300
    rms_two, rms_normal = np.sqrt(np.mean(err[two] ** 2, axis=0)), np.sqrt(np.mean(err[~two] ** 2, axis=0))
    assert np.all(rms_normal < 0.75e-3), rms_normal                # (the plain least squares: 0.9-1.5 mrad)
    assert np.all(rms_two < 0.9e-3), rms_two
    assert np.all(rms_two <= 1.5 * rms_normal), (rms_two, rms_normal)
    e, w = got[0]                                    # 3211_right_ccw alone: its four bridged revolutions
    assert w.sum() >= 3
    rms_w, rms_o = np.sqrt(np.mean(e[w] ** 2, axis=0)), np.sqrt(np.mean(e[~w] ** 2, axis=0))
    assert np.all(rms_w <= 2.5 * rms_o), (rms_w, rms_o)
    assert np.abs(e[w]).max() < 2.5e-3, e[w]


# -- real data: a Vicon export, a rigid box's markers, one hidden -------------------------------

@pytest.fixture(scope="module")
def box():
    tab, X, veh = vicon_box()
    return np.asarray(tab["t"], float), X, veh


def test_real_vicon_box_with_a_marker_hidden(box):
    """A box carried by hand in a Vicon Nexus export (100 Hz, mm): its third marker hidden for
    15 frames (0.15 s) every 40; the two-marker poses against the three-marker poses of the same
    frames. The pair is the box's 'span': its direction is measured (within 0.2° of the three-marker fit); the angle about it
    is bridged (the box turns up to 1.3° per frame): within 3° and the CG within 3 mm."""
    t, X, veh = box
    ref = pose_stage(table_of(t, X, BOX), veh, PoseParams(max_gap_frames=0))
    hid = X.copy()
    for s0 in range(20, t.size - 20, 40):
        hid[s0:s0 + 15, 2] = np.nan
    p = pose_stage(table_of(t, hid, BOX), veh, PoseParams(max_gap_frames=0))
    cmp = np.asarray(p["two_marker"]) & np.asarray(ref["valid"]) & ~np.asarray(ref["two_marker"])
    assert cmp.sum() > 150 and p.summary["two_marker"]["by_pair"].get("gauche_ext-droite_ext", 0) > 150
    qa, qb = quats(ref)[cmp], quats(p)[cmp]
    ang = np.degrees(rot_angle(qa, qb))
    assert np.sqrt(np.mean(ang ** 2)) < 1.0 and ang.max() < 3.0
    xa = Rotation.from_quat(qa[:, [1, 2, 3, 0]]).apply([1.0, 0, 0])
    xb = Rotation.from_quat(qb[:, [1, 2, 3, 0]]).apply([1.0, 0, 0])
    assert np.degrees(np.arccos(np.clip(np.sum(xa * xb, axis=1), -1, 1))).max() < 0.2
    dcg = np.sqrt(sum((np.asarray(ref[c])[cmp] - np.asarray(p[c])[cmp]) ** 2 for c in "xyz"))
    assert dcg.max() < 3e-3


def test_cli_option_and_the_written_table(tmp_path):
    """`samara pose --two-marker-max-gap-s`: the column and the summary survive the Parquet file;
    0 turns the two-marker frames off."""
    import json

    from samara_cli.artifacts import read_table, write_table
    from samara_cli.vehicle import vehicle_toml

    from support.clihelp import run_cli

    fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4, burst_rate_hz=2.0), duration_s=2.0,
                                    seed=5), V)
    markers, vehicle = tmp_path / "markers.parquet", tmp_path / "vehicle.toml"
    write_table(table_of(np.asarray(fl.log.t_s), fl.log.xyz_m, fl.log.names), markers)
    vehicle.write_text(vehicle_toml(V))
    out = {}
    for gap in ("0.2", "0"):
        pose = tmp_path / f"pose{gap}.parquet"
        code, text, err = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(pose), "--json",
                                   "--two-marker-max-gap-s", gap])
        assert code == 0, err
        out[gap] = (json.loads(text)["summary"]["two_marker"], read_table(pose))
    s, t = out["0.2"]
    assert s["frames"] == int(np.sum(t["two_marker"])) > 0 and t["two_marker"].dtype == bool
    assert np.all(t["valid"][t["two_marker"]]) and np.all(t["n_markers"][t["two_marker"]] == 2)
    s0, t0 = out["0"]
    assert s0["frames"] == 0 and not t0["two_marker"].any() and s0["not_solved"] == {"disabled": s["candidates"]}
    assert t0.parameters["two_marker_max_gap_s"] == 0.0
