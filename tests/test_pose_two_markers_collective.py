"""Two-marker window fits with the logged collective (samara_cli.posepair ``collective``).

On a wing the angle the root pairs leave free is the feathering, which follows the collective
θ0 at once, and the CG's acceleration follows θ0 too (the thrust). A θ0 step inside a long gap's
window but outside the gap (a manoeuvre's pulse edge, a stabilising loop's correction) bent the
window fit off the gap: 0.6° mean in φ (0.2° in β) on a 3-2-1-1 flight, a CG 0.27 mm low (β
0.22° high) over a 1.5-revolution gap of a multisine flight. The logs here are closed-form
spinning wings written with scipy's rotations (not the simulator): R = Rz(ψ_w) Ry(−β) Rx(θ_f),
the feathering θ_f and the CG's vertical acceleration driven by a held θ0 signal with a step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from samara_cli.pose import pose_stage
from samara_cli.posepair import METHOD_ANGLE, METHOD_CG, collective_double_integral, solve_two_marker_frames
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE

V = DEFAULT_VEHICLE
B = np.asarray(V.markers_body_m, dtype=np.float64)
CG = np.asarray(V.cg_body_m, dtype=np.float64)
RATE = 500.0


def held_collective(n: int, step_at: int, step_rad: float, seed: int) -> np.ndarray:
    """θ0 (rad): 8° plus a step of ``step_rad`` at frame ``step_at`` and a stabilising loop's
    small corrections (±0.05°, new every 5 frames), held between updates."""
    rng = np.random.default_rng(seed)
    loop = np.repeat(rng.uniform(-1, 1, n // 5 + 1) * math.radians(0.05), 5)[:n]
    return math.radians(8.0) + loop + np.where(np.arange(n) >= step_at, step_rad, 0.0)


def wing(t: np.ndarray, spin_hz: float, theta0: np.ndarray, psi0: float) -> Rotation:
    """A CCW wing: coning, a tilted tip-path plane, feathering 0.14 rad + (θ0 − 8°)."""
    psi = 2 * math.pi * spin_hz * t + psi0
    beta = 0.15 + 0.03 * np.cos(psi) + 0.1 * np.sin(psi)
    feather = 0.14 + theta0 - math.radians(8.0)
    return Rotation.from_euler("ZYX", np.column_stack([psi, -beta, feather]))


def double_integral(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """∬ u dt² of a held signal, written here on its own: exact per interval (u constant on
    [t_k, t_k+1): velocity grows by u h, position by v h + u h²/2)."""
    v = np.zeros(t.size)
    x = np.zeros(t.size)
    for k in range(t.size - 1):
        h = t[k + 1] - t[k]
        x[k + 1] = x[k] + v[k] * h + 0.5 * u[k] * h * h
        v[k + 1] = v[k] + u[k] * h
    return x


def markers(R: Rotation, cg: np.ndarray) -> np.ndarray:
    return cg[:, None, :] + np.stack([R.apply(B[k] - CG) for k in range(3)], axis=1)


def solve(R: Rotation, cg: np.ndarray, t: np.ndarray, hidden: int, g0: int, length: int,
          collective: np.ndarray | None):
    n = t.size
    xyz = markers(R, cg)
    gap = np.arange(g0, g0 + length)
    xyz[gap, hidden] = np.nan
    fitted = np.ones(n, bool)
    fitted[gap] = False
    q = R.as_quat()[:, [3, 0, 1, 2]].T.copy()
    track = cg.T.copy()
    q[:, gap] = track[:, gap] = np.nan
    cols = [[np.ascontiguousarray(xyz[:, i, c]) for c in range(3)] for i in range(3)]
    return solve_two_marker_frames(B, cols, t, np.zeros(n, np.int64), q, track, fitted, gap, CG, threshold_m=2e-3,
                                   max_gap_s=0.2, max_span_angle_deg=20.0, cg_min_lever_m=0.02,
                                   collective=collective)


def beta_of(q_wxyz: np.ndarray) -> np.ndarray:
    es = Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]]).apply([1.0, 0.0, 0.0])
    return np.arcsin(np.clip(es[:, 2], -1, 1))


def test_double_integral_of_a_held_input():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.0015, 0.0025, 400))
    u = np.repeat(rng.normal(0.1, 0.02, 80), 5)
    got = collective_double_integral(t, u)
    want = double_integral(t, u - np.median(u))
    np.testing.assert_allclose(got, want, atol=1e-15)
    u[:7] = np.nan                                    # unknown values: held at the median
    want = double_integral(t, np.where(np.isfinite(u), u - np.nanmedian(u), 0.0))
    np.testing.assert_allclose(collective_double_integral(t, u), want, atol=1e-15)


@settings(max_examples=20, deadline=None)
@given(hidden=st.sampled_from([1, 2]), spin=st.floats(7.0, 12.0), step_deg=st.floats(1.0, 3.0) | st.floats(-3.0, -1.0),
       before=st.booleans(), length=st.integers(25, 45), seed=st.integers(0, 2 ** 16))
def test_angle_method_follows_a_collective_step_outside_the_gap(hidden, spin, step_deg, before, length, seed):
    """Root + a tip, the other tip hidden for half a revolution and more; a 1-3° θ0 step in the
    window a few frames before or after the gap: with the collective the hidden angle's fit
    follows the feathering (β of the gap frames within 0.03°); without it, the line through the
    step is off by several tenths of a degree in φ."""
    n, g0 = 420, 200
    t = np.arange(n) / RATE
    step_at = g0 - 12 if before else g0 + length + 12
    th = held_collective(n, step_at, math.radians(step_deg), seed)
    R = wing(t, spin, th, float(np.random.default_rng(seed).uniform(0, 2 * math.pi)))
    cg = np.column_stack([0.3 + 1.2 * t, -0.2 + 0.1 * t ** 2, 1.0 - 0.4 * t])
    sol = solve(R, cg, t, hidden, g0, length, th)
    assert sol.frames.tolist() == list(range(g0, g0 + length)) and np.all(sol.method == METHOD_ANGLE)
    err = beta_of(sol.quat_wxyz.T) - beta_of(R.as_quat()[g0:g0 + length][:, [3, 0, 1, 2]])
    assert np.degrees(np.abs(err)).max() < 0.03, np.degrees(np.abs(err)).max()
    old = solve(R, cg, t, hidden, g0, length, None)
    err_old = beta_of(old.quat_wxyz.T) - beta_of(R.as_quat()[g0:g0 + length][:, [3, 0, 1, 2]])
    assert np.degrees(np.abs(err_old)).max() > 2 * np.degrees(np.abs(err)).max()


@settings(max_examples=20, deadline=None)
@given(spin=st.floats(7.0, 12.0), step_deg=st.floats(1.0, 3.0) | st.floats(-3.0, -1.0), gain=st.floats(-5.0, -1.0),
       before=st.booleans(), length=st.integers(40, 90), seed=st.integers(0, 2 ** 16))
def test_cg_method_follows_the_collective_in_the_cg_acceleration(spin, step_deg, gain, before, length, seed):
    """The root hidden up to 1.5 revolutions; the CG's vertical acceleration changes with θ0
    (``gain`` m/s² per rad, a thrust gain), a 1-3° step in the window outside the gap: the
    CG is a cubic plus ``gain`` ∬(θ0 − θ0_ref), which the window fit with the collective
    reproduces exactly (rotation within 1e-6 rad, CG within 1e-8 m)."""
    n, g0 = 480, 200
    t = np.arange(n) / RATE
    step_at = g0 - 15 if before else g0 + length + 15
    th = held_collective(n, step_at, math.radians(step_deg), seed)
    R = wing(t, spin, th, float(np.random.default_rng(seed).uniform(0, 2 * math.pi)))
    z = 1.0 - 0.4 * t + gain * double_integral(t, th - math.radians(8.0))
    cg = np.column_stack([0.3 + 1.2 * t - 0.3 * t ** 2, -0.2 + 0.1 * t ** 2, z])
    sol = solve(R, cg, t, 0, g0, length, th)
    assert sol.frames.tolist() == list(range(g0, g0 + length)) and np.all(sol.method == METHOD_CG)
    truth = R.as_quat()[g0:g0 + length][:, [3, 0, 1, 2]]
    ang = 2 * np.arccos(np.clip(np.abs(np.sum(sol.quat_wxyz.T * truth, axis=1)), 0, 1))
    assert ang.max() < 1e-6
    np.testing.assert_allclose(sol.track_m, cg[g0:g0 + length].T, atol=1e-8)


def test_a_constant_collective_changes_nothing():
    """θ0 constant (or unknown) in the window: the extra regressor has nothing to fit, the
    frames are solved and the poses are those of the fit without it."""
    n, g0, length = 420, 200, 60
    t = np.arange(n) / RATE
    th = np.full(n, math.radians(8.0))
    R = wing(t, 9.0, th, 0.4)
    cg = np.column_stack([0.3 + 1.2 * t, -0.2 + 0.1 * t ** 2, 1.0 - 0.4 * t])
    for hidden in (0, 1):
        base = solve(R, cg, t, hidden, g0, length, None)
        for coll in (th, np.full(n, np.nan)):
            got = solve(R, cg, t, hidden, g0, length, coll)
            assert got.frames.tolist() == base.frames.tolist() == list(range(g0, g0 + length))
            np.testing.assert_allclose(got.quat_wxyz, base.quat_wxyz, atol=1e-9)


@pytest.mark.parametrize("hidden", [1, 2])
def test_pose_stage_uses_the_theta0_column(hidden):
    """Through the pose stage, with 0.2 mm marker noise (per-frame β noise about 0.17°), a tip
    hidden for 0.4 revolution and a 2.5° θ0 step 15 frames after the gap: with the ``theta0``
    column the gap frames' mean β error (the part that does not average out over the
    revolution) is under 0.06° on each of three noise draws (0.03° at most here); the same
    tables without the column are off by 0.11-0.26° (the line fitted through the step)."""
    n, g0, length = 600, 260, 40
    t = np.arange(n) / RATE
    th = held_collective(n, g0 + length + 15, math.radians(2.5), 5)
    R = wing(t, 10.0, th, 1.1)
    cg = np.column_stack([0.3 + 1.2 * t, -0.2 + 0.1 * t ** 2, 1.0 - 0.4 * t])
    truth = beta_of(R.as_quat()[:, [3, 0, 1, 2]])
    bias: dict[bool, list[float]] = {True: [], False: []}
    for seed in (11, 12, 13):
        xyz = markers(R, cg) + np.random.default_rng(seed).normal(0, 2e-4, (n, 3, 3))
        xyz[g0:g0 + length, hidden] = np.nan
        cols: dict = {"t": t, "frame": np.arange(n, dtype=np.int64)}
        for i, name in enumerate(V.marker_names):
            for c, ax in enumerate("xyz"):
                cols[f"{name}.{ax}"] = np.ascontiguousarray(xyz[:, i, c])
        for with_theta0 in (True, False):
            tab = Table({**cols, "theta0": th} if with_theta0 else cols, {"t": "s"}, {"stage": "markers"})
            p = pose_stage(tab, V)
            two = np.asarray(p["two_marker"])
            assert two[g0:g0 + length].all() and two.sum() == length
            q = np.column_stack([np.asarray(p[c]) for c in ("qw", "qx", "qy", "qz")])[two]
            bias[with_theta0].append(float(np.degrees(np.mean(beta_of(q) - truth[two]))))
    assert np.all(np.abs(bias[True]) < 0.06), bias
    assert np.mean(np.abs(bias[False])) > max(0.1, 3 * np.max(np.abs(bias[True]))), bias
