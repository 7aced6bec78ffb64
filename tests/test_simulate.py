"""The simulator checked against independent computations: rigid-body fits of its markers, circle
fits of its path, numpy harmonic fits of its flap angle, scipy.signal on its linear model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import InputError
from samara_cli.simulate import dynamics as M
from samara_cli.simulate.geometry import body_rotation, quaternion_from_matrix
from samara_cli.simulate.inputs import input_shape, multisine_frequencies
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.vehicle import DEFAULT_VEHICLE

G = 9.80665
NOISELESS = Measurement.none()


@pytest.fixture(scope="module")
def base():
    return simulate_flight(FlightSpec(measurement=NOISELESS))


def kabsch(body: np.ndarray, pts: np.ndarray):
    """Independent rigid fit: rotation R and translation p with pts ≈ R body + p (per frame)."""
    bc = body.mean(axis=0)
    pc = pts.mean(axis=1)
    H = np.einsum("mi,nmj->nij", body - bc, pts - pc[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", U, Vt)))
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("nji,njk,nlk->nil", Vt, D, U)
    return R, pc - np.einsum("nij,j->ni", R, bc)


def quat_to_matrix(q):
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


# --- markers and pose -----------------------------------------------------------------------

def test_markers_keep_rigid_distances_noiseless_and_noisy(base):
    body = DEFAULT_VEHICLE.markers_body_m
    i, j = np.triu_indices(len(body), 1)
    d_body = np.linalg.norm(body[i] - body[j], axis=1)
    d = np.linalg.norm(base.log.xyz_m[:, i] - base.log.xyz_m[:, j], axis=2)
    assert np.abs(d - d_body).max() < 1e-12
    noisy = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4)))
    dn = np.linalg.norm(noisy.log.xyz_m[:, i] - noisy.log.xyz_m[:, j], axis=2) - d_body
    # difference of two noisy points projected on the line: std = sqrt(2) * sigma
    assert abs(dn.mean()) < 2e-5
    assert dn.std() == pytest.approx(math.sqrt(2) * 2e-4, rel=0.05)


def test_pose_truth_matches_rigid_fit_of_markers(base):
    fr = base.frames
    R, p = kabsch(DEFAULT_VEHICLE.markers_body_m, base.log.xyz_m)
    cg = p + np.einsum("nij,j->ni", R, DEFAULT_VEHICLE.cg_body_m)
    assert np.abs(cg - np.stack([fr["x"], fr["y"], fr["z"]], 1)).max() < 1e-10
    Rq = quat_to_matrix(np.stack([fr["qw"], fr["qx"], fr["qy"], fr["qz"]], 1))
    assert np.abs(Rq - R).max() < 1e-9
    es = R[:, :, 0]
    assert np.abs(np.unwrap(np.arctan2(es[:, 1], es[:, 0])) - fr["psi_w"]).max() < 1e-9
    assert np.abs(np.arcsin(es[:, 2]) - fr["beta"]).max() < 1e-9


# --- CG path ----------------------------------------------------------------------------------

@pytest.mark.parametrize("turn,radius,speed,climb", [("left", 1.5, 1.2, 0.0), ("right", 0.8, 0.9, 0.07)])
def test_noiseless_cg_path_has_requested_radius_speed_climb(turn, radius, speed, climb):
    from scipy.optimize import least_squares

    spec = FlightSpec(turn=turn, r_turn_m=radius, u0_m_s=speed, climb_m_s=climb, center_m=(0.3, -0.2),
                      input="none", duration_s=6.0, measurement=NOISELESS)
    f = simulate_flight(spec)
    fr = f.frames
    # CG from the markers (independent of the truth frames)
    R, p = kabsch(DEFAULT_VEHICLE.markers_body_m, f.log.xyz_m)
    cg = p + np.einsum("nij,j->ni", R, DEFAULT_VEHICLE.cg_body_m)
    x, y, z = cg.T

    def res(c):
        return np.hypot(x - c[0], y - c[1]) - c[2]
    fit = least_squares(res, x0=[0.0, 0.0, 1.0])
    assert fit.x[2] == pytest.approx(radius, abs=1e-8)
    assert fit.x[:2] == pytest.approx([0.3, -0.2], abs=1e-8)
    t = fr["t"]
    h = t[1] - t[0]
    vxy = np.hypot(np.diff(x), np.diff(y)) / h      # chord speed: u * sinc(psi_dot h / 2)
    dpsi = speed / radius * h
    assert vxy == pytest.approx(speed * math.sin(dpsi / 2) / (dpsi / 2), rel=1e-9)
    assert np.polyfit(t, z, 1)[0] == pytest.approx(climb, abs=1e-10)
    # truth velocities and accelerations agree with central differences of the truth positions
    vx_fd = (x[2:] - x[:-2]) / (2 * h)
    assert np.abs(vx_fd - fr["vx"][1:-1]).max() < 1e-5
    ax_fd = (fr["vx"][2:] - fr["vx"][:-2]) / (2 * h)
    assert np.abs(ax_fd - fr["ax"][1:-1]).max() < 1e-5 * speed**2 / radius + 1e-9
    heading = np.unwrap(np.arctan2(fr["vy"], fr["vx"]))
    assert np.abs(heading - fr["psi_cg"]).max() < 1e-9
    sign = 1 if turn == "left" else -1
    assert np.diff(fr["psi_cg"]).mean() / h == pytest.approx(sign * speed / radius, rel=1e-9)


# --- flap harmonics and revolutions -----------------------------------------------------------

def test_harmonic_fit_of_noiseless_beta_gives_back_the_truth(base):
    from scipy.interpolate import CubicSpline

    fr, rv = base.frames, base.revolutions
    R, _ = kabsch(DEFAULT_VEHICLE.markers_body_m, base.log.xyz_m)
    beta = np.arcsin(R[:, 2, 0])
    psi = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0])) - fr["psi_cg"]
    t = fr["t"]
    beta_s, psi_s = CubicSpline(t, beta), CubicSpline(t, psi)
    steady = rv["t_end"] <= base.spec.trim_s
    for k in range(len(rv["rev"])):
        want = [rv["eq11_beta0"][k], rv["eq11_beta1s"][k], rv["eq11_beta1c"][k]]
        # frames inside the revolution (what the flap stage sees, noiseless)
        sel = (t >= rv["t_start"][k]) & (t < rv["t_end"][k])
        X = np.column_stack([np.ones(sel.sum()), np.sin(psi[sel]), np.cos(psi[sel])])
        c, *_ = np.linalg.lstsq(X, beta[sel], rcond=None)
        assert c == pytest.approx(want, abs=1e-9 if steady[k] else 3e-4)
        # the definition itself: 64 samples uniform in time (midpoints), spline of the marker-derived beta
        tq = rv["t_start"][k] + rv["period"][k] * (np.arange(64) + 0.5) / 64
        pq = psi_s(tq)
        c, *_ = np.linalg.lstsq(np.column_stack([np.ones(64), np.sin(pq), np.cos(pq)]), beta_s(tq), rcond=None)
        assert c == pytest.approx(want, abs=1e-7 if steady[k] else 2e-6)  # spline error at input kinks
    # beta0, beta1s, beta1c: revolution means of the frames' harmonics (trapezoid, to O(h²))
    for name in ("beta0", "beta1s", "beta1c"):
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (fr[name][1:] + fr[name][:-1]) * np.diff(t))])
        area = np.interp(rv["t_end"], t, cum) - np.interp(rv["t_start"], t, cum)
        step = np.max(np.abs(np.diff(fr[name])))
        assert rv[name] == pytest.approx(area / rv["period"], abs=step * 1e-2 + 1e-12), name
        assert rv[name][steady] == pytest.approx(rv["eq11_" + name][steady], abs=1e-12)
    # the steady revolutions carry the trim and the coordinated-turn relation
    tr = base.truth["trim"]
    assert rv["beta1s"][steady] == pytest.approx(math.atan(-1.2 * (1.2 / 1.5) / G), abs=1e-12)
    assert tr["beta1s"] == pytest.approx(math.atan(1.2 * tr["psi_cg_dot_cw"] / G))
    assert rv["beta0"][steady] == pytest.approx(base.spec.beta0_rad, abs=1e-12)
    assert rv["beta1c"][steady] == pytest.approx(base.spec.beta1c_rad, abs=1e-12)


def test_revolution_boundaries_and_mean_velocity(base):
    fr, rv = base.frames, base.revolutions
    t = fr["t"]
    psi_at = np.interp(rv["t_start"], t, fr["psi_w"])
    assert np.abs(psi_at / (2 * np.pi) - np.round(psi_at / (2 * np.pi))).max() < 1e-4
    assert np.allclose(rv["t_end"][:-1], rv["t_start"][1:])
    assert rv["omega"] == pytest.approx(2 * np.pi / rv["period"])
    # v̄ from (linearly interpolated) truth positions: error ~ a h^2 / (8 T)
    for c, v in (("x", "vx"), ("y", "vy"), ("z", "vz")):
        vbar = (np.interp(rv["t_end"], t, fr[c]) - np.interp(rv["t_start"], t, fr[c])) / rv["period"]
        assert np.abs(vbar - rv[v]).max() < 5e-5
    assert rv["u"] == pytest.approx(np.hypot(rv["vx"], rv["vy"]))
    assert rv["psi_cg"] == pytest.approx(np.unwrap(np.arctan2(rv["vy"], rv["vx"])) + 0.0, abs=1e-12)
    # steady turn: u*|psi_dot| ... u = |psi_dot| r_turn up to the chord/arc factor
    steady = rv["t_end"] <= base.spec.trim_s
    assert rv["r_turn"][steady] == pytest.approx(1.5, rel=1e-12)
    assert rv["u"][steady] == pytest.approx(base.truth["trim"]["u_per_rev"], rel=1e-9)
    assert base.truth["trim"]["segment"]["n_revs"] == steady.sum() >= 15


@pytest.mark.parametrize("turn", ["left", "right"])
@pytest.mark.parametrize("spin", ["ccw", "cw"])
def test_spin_and_turn_senses_give_the_right_signs(turn, spin):
    f = simulate_flight(FlightSpec(turn=turn, spin=spin, input="doublet", measurement=NOISELESS))
    fr, rv = f.frames, f.revolutions
    h = 1.0 / f.spec.rate_hz
    s_spin, s_turn = (1 if spin == "ccw" else -1), (1 if turn == "left" else -1)
    assert np.sign(np.diff(fr["psi_w"]).mean()) == s_spin
    assert np.sign(np.diff(fr["psi_cg"]).mean()) == s_turn
    assert np.all(np.sign(rv["beta1s"]) == -s_turn)           # banked into the turn
    assert np.all(rv["omega"] > 0)
    cw_rate = -np.diff(fr["psi_cg"]) / h
    assert np.sign(cw_rate.mean()) == -s_turn                 # aerospace rate: right turn positive
    # independent geometry: the outer tip (right of the velocity in a left turn) rides higher
    steady = fr["t"] < f.spec.trim_s
    rel = (fr["psi_w"] - fr["psi_cg"])[steady]
    tip = f.log.xyz_m[steady, 1, 2] - fr["z"][steady]
    right = np.cos(rel + np.pi / 2) > 0.95
    left = np.cos(rel - np.pi / 2) > 0.95
    assert np.sign(tip[right].mean() - tip[left].mean()) == s_turn
    # the leading-edge marker leads: body y points along the tip's motion
    R = quat_to_matrix(np.stack([fr["qw"], fr["qx"], fr["qy"], fr["qz"]], 1))
    vtip = np.gradient(f.log.xyz_m[:, 1], h, axis=0) - np.stack([fr["vx"], fr["vy"], fr["vz"]], 1)
    assert np.mean(np.einsum("ni,ni->n", R[:, :, 1], vtip) > 0) > 0.999
    # coordinated turn per revolution: beta1s = atan(u psi_dot_cw / g) to the chord/arc factor
    assert rv["beta1s"] == pytest.approx(np.arctan(rv["model_u"] * rv["psi_cg_dot_cw"] / G), abs=2e-3)


# --- the linear model ----------------------------------------------------------------------

@pytest.mark.parametrize("shape,loop", [("doublet", "open"), ("3211", "open"), ("multisine", "stabilised"),
                                        ("step", "stabilised")])
def test_perturbations_match_scipy_signal(shape, loop):
    from scipy.signal import cont2discrete, dlsim

    spec = FlightSpec(input=shape, loop=loop, manoeuvre_s=5.0 if loop == "stabilised" else 2.0,
                      amplitude_rad=math.radians(0.3 if loop == "stabilised" else 0.1), measurement=NOISELESS)
    f = simulate_flight(spec)
    A, B = np.array(spec.A), np.array(spec.B).reshape(5, 1)
    dt = 1.0 / spec.input_rate_hz
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(5), np.zeros((5, 1))), dt, method="zoh")
    u = f.theta0_rad - spec.theta0_rad                       # the applied (logged) input
    _, y, _ = dlsim((Ad, Bd, np.eye(5), np.zeros((5, 1)), dt), u)
    r = int(spec.rate_hz / spec.input_rate_hz)
    fr = f.frames
    sim = np.column_stack([fr["u"] - spec.u0_m_s, fr["w"] + spec.climb_m_s, fr["omega"] - spec.omega0_rad_s,
                           fr["beta0"] - spec.beta0_rad, fr["beta1c"] - spec.beta1c_rad])[::r][: len(u)]
    scale = np.abs(y).max(axis=0) + 1e-12
    assert np.abs(sim - y).max(axis=0) / scale == pytest.approx(np.zeros(5), abs=1e-8)
    # per-frame θ0 is the zero-order hold of the applied input
    assert np.array_equal(fr["theta0"][::r][: len(u)], f.theta0_rad)
    if loop == "stabilised":
        K = np.array(f.truth["model"]["loop_gain"])
        assert np.all(np.abs(np.linalg.eigvals(Ad - Bd @ K[None])) < 1.0)


def test_lti_recursion_matches_a_plain_loop():
    rng = np.random.default_rng(0)
    for J, block in ((1, 64), (63, 8), (200, 64), (129, 16)):
        F = rng.normal(size=(4, 4)) * 0.4
        G = rng.normal(size=4)
        v = rng.normal(size=J)
        x0 = rng.normal(size=4)
        want = [x0]
        for j in range(J):
            want.append(F @ want[-1] + G * v[j])
        assert np.allclose(M.lti_recursion(F, G, v, x0, block=block), np.array(want), atol=1e-12)


def test_turn_relation_step_changes_the_radius():
    spec = FlightSpec(input="step", amplitude_rad=math.radians(0.04), manoeuvre_s=2.0, turn_lag_s=0.0,
                      measurement=NOISELESS)
    f = simulate_flight(spec)
    fr = f.frames
    after = fr["t"] > spec.trim_s + 0.01
    r_turn = fr["u"] / np.abs(fr["psi_cg_dot"])
    k = 1.0 / spec.theta0_rad
    f_eff = fr["theta0"] - spec.theta0_rad
    want = spec.r_turn_m * fr["u"] / (fr["u"] + spec.u0_m_s * k * f_eff)
    assert r_turn == pytest.approx(want, rel=1e-12)
    assert r_turn[after].max() < spec.r_turn_m                # more collective: tighter turn
    assert "inversely proportional" in f.truth["turn_relation"]


# --- inputs, measurement, determinism --------------------------------------------------------

def test_input_shapes():
    t = np.arange(0, 6, 0.01)
    a = 0.01
    step = input_shape(t, "step", a, 1.0)
    assert step[t < 1.0 - 1e-9].max() == 0 and np.all(step[t >= 1.0 - 1e-9] == a)
    imp = input_shape(t, "impulse", a, 1.0, 0.1)
    assert np.count_nonzero(imp) == 10
    d = input_shape(t, "doublet", a, 1.0, 0.4)
    assert d.sum() == pytest.approx(0.0) and np.count_nonzero(d) == 80
    s = input_shape(t, "3211", a, 1.0, 0.2)
    changes = np.flatnonzero(np.diff(np.sign(s)))
    assert np.diff(changes).tolist() == [60, 40, 20, 20]
    ms = input_shape(t, "multisine", a, 1.0, length_s=4.0, f_min_hz=0.5, f_max_hz=2.0)
    assert np.abs(ms).max() <= a * (1 + 1e-12)
    seg = ms[(t >= 1.0 - 1e-9) & (t < 5.0 - 1e-9)]
    spec = np.abs(np.fft.rfft(seg))
    freqs = np.fft.rfftfreq(seg.size, 0.01)
    band = (freqs >= 0.5 - 1e-9) & (freqs <= 2.0 + 1e-9)
    assert np.allclose(freqs[band], multisine_frequencies(4.0, 0.5, 2.0))
    assert spec[~band].max() < 1e-9 * spec[band].max()
    assert spec[band].std() / spec[band].mean() < 1e-9           # flat spectrum
    with pytest.raises(ValueError):
        input_shape(t, "sawtooth", a, 1.0)


def test_input_log_delay_and_zero_order_hold():
    spec = FlightSpec(measurement=Measurement(noise_m=0.0, input_delay_s=0.013))
    f = simulate_flight(spec)
    fr = f.frames
    # applied(t) = logged(t - delay): the sample stamped at or before t - delay
    k = np.searchsorted(f.inputs_t_s, fr["t"] - 0.013 + 1e-9, side="right") - 1
    assert np.array_equal(f.theta0_rad[k], fr["theta0"])
    assert f.inputs_t_s[0] == pytest.approx(-0.013)
    assert np.diff(f.inputs_t_s) == pytest.approx(np.full(f.inputs_t_s.size - 1, 0.01))


def test_measurement_effects():
    clean = simulate_flight(FlightSpec(measurement=NOISELESS, duration_s=20.0, input="none"))
    meas = Measurement(noise_m=3e-4, dropout_rate=0.02, burst_rate_hz=0.5, burst_mean_s=0.05,
                       swap_rate_hz=0.5, swap_mean_s=0.02)
    f = simulate_flight(FlightSpec(measurement=meas, duration_s=20.0, input="none"))
    ev = f.truth["measurement_events"]
    missing = np.isnan(f.log.xyz_m[:, :, 0])
    assert np.array_equal(missing, np.isnan(f.log.xyz_m).any(axis=2))
    assert missing.mean() == pytest.approx(ev["missing_fraction"])
    assert ev["n_random_dropouts"] == pytest.approx(0.02 * missing.size, rel=0.1)
    assert len(ev["bursts"]) > 0 and len(ev["swaps"]) > 0
    swapped = np.zeros(missing.shape, bool)
    for i, j, s, n in ev["swaps"]:
        swapped[s:s + n, i] = swapped[s:s + n, j] = True
        ok = ~np.isnan(f.log.xyz_m[s:s + n, i, 0])
        assert np.abs(f.log.xyz_m[s:s + n, i][ok] - clean.log.xyz_m[s:s + n, j][ok]).max() < 5e-3
    err = (f.log.xyz_m - clean.log.xyz_m)[~missing & ~swapped]
    assert err.std() == pytest.approx(3e-4, rel=0.03)
    assert abs(err.mean()) < 2e-5
    for k, s, n in ev["bursts"]:
        assert missing[s:s + n, k].all()
    # effects use separate random streams: the noise does not change when dropouts are switched off
    g = simulate_flight(FlightSpec(measurement=Measurement(noise_m=3e-4), duration_s=20.0, input="none"))
    both = ~missing & ~swapped
    assert np.array_equal(g.log.xyz_m[both], f.log.xyz_m[both])


def test_deterministic_under_seed():
    spec = FlightSpec(measurement=Measurement.realistic(), seed=7)
    a, b = simulate_flight(spec), simulate_flight(spec)
    assert np.array_equal(a.log.xyz_m, b.log.xyz_m, equal_nan=True)
    assert a.truth == b.truth
    c = simulate_flight(spec.replace(seed=8))
    assert not np.array_equal(a.log.xyz_m, c.log.xyz_m, equal_nan=True)
    assert a.revolutions["beta0"] == pytest.approx(c.revolutions["beta0"])  # truth does not depend on seed


def test_bad_specs_raise_one_line_errors():
    for kw in ({"turn": "up"}, {"spin": "x"}, {"input": "saw"}, {"rate_hz": 500.0, "input_rate_hz": 300.0},
               {"u0_m_s": -1.0}, {"omega0_rad_s": 2000.0}, {"loop": "closed"}):
        with pytest.raises(InputError):
            simulate_flight(FlightSpec(**kw))
    with pytest.raises(InputError, match="far outside"):
        simulate_flight(FlightSpec(input="step", amplitude_rad=math.radians(1.0), manoeuvre_s=6.0))


def test_truth_document_is_strict_json(base):
    import json

    text = json.dumps(base.truth, allow_nan=False)
    doc = json.loads(text)
    assert doc["format"] == "samara-truth" and doc["synthetic"] is True
    assert len(doc["revolutions"]["beta0"]) == doc["n_revolutions"] == len(base.revolutions["rev"])
    assert np.array(doc["model"]["A"]) == pytest.approx(np.array(M.TABLE2_OE_A))
    ev = np.array(doc["model"]["eigenvalues"])
    assert ev[:, 0].max() == pytest.approx(0.8978)
    for key in ("spec", "trim", "turn_relation", "definitions", "units", "vehicle"):
        assert key in doc


@settings(max_examples=40, deadline=None)
@given(st.floats(-50, 50), st.floats(-1.2, 1.2), st.floats(-0.6, 0.6), st.sampled_from([1, -1]))
def test_body_rotation_is_a_rotation_with_the_requested_span(psi, beta, feather, spin):
    R = body_rotation(np.array([psi]), np.array([beta]), np.array([feather]), spin)
    assert R[0].T @ R[0] == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(R[0]) == pytest.approx(1.0)
    es = R[0][:, 0]
    assert math.atan2(es[1], es[0]) == pytest.approx(math.atan2(math.sin(psi), math.cos(psi)), abs=1e-9)
    assert math.asin(es[2]) == pytest.approx(beta, abs=1e-9)
    # feathering raises the leading edge: chord's upward component = sin(feather) cos(beta)
    assert R[0][2, 1] == pytest.approx(math.sin(feather) * math.cos(beta), abs=1e-12)
    q = quaternion_from_matrix(R)
    assert quat_to_matrix(q)[0] == pytest.approx(R[0], abs=1e-12)


def _multisine_by_hand(tau: np.ndarray, length_s: float, f_min: float, f_max: float, grid: int) -> np.ndarray:
    """The Schroeder-phased multisine summed term by term, over its peak on ``grid`` points."""
    f = multisine_frequencies(length_s, f_min, f_max)
    h = np.arange(1, f.size + 1)
    ph = -np.pi * h * (h - 1) / f.size
    tg = np.arange(grid) * length_s / grid
    peak = np.max(np.abs(np.cos(2 * np.pi * f[None] * tg[:, None] + ph).sum(axis=1)))
    inside = (tau >= -1e-9) & (tau < length_s - 1e-9)
    out = np.zeros_like(tau)
    out[inside] = np.cos(2 * np.pi * f[None] * np.clip(tau[inside], 0, None)[:, None] + ph).sum(axis=1) / peak
    return out


@pytest.mark.parametrize("offset", [0.0, 0.003])
def test_long_multisine_is_the_sum_of_its_harmonics(offset):
    """A multisine too long to sum in one array (2.5 minutes, 406 harmonics, 15 000 samples) is
    computed by inverse FFT on the controller's grid, or in chunks off it: the same values as
    the term-by-term sum (its peak on the 64 k_max grid)."""
    t = np.arange(0, 200.0, 0.01) + offset
    got = input_shape(t, "multisine", 1.0, 3.0, length_s=150.0, f_min_hz=0.3, f_max_hz=3.0)
    want = _multisine_by_hand(t - 3.0, 150.0, 0.3, 3.0, 64 * 450)
    assert np.max(np.abs(got - want)) < 1e-11


def test_hour_long_multisine_fits_in_memory():
    """An hour-long multisine (10 770 harmonics at 100 Hz: 3.9e9 terms, which one array cannot
    hold) takes a fraction of a second, reaches the amplitude (between samples the peak may
    lie 0.4 % higher) and is zero outside the manoeuvre."""
    import time

    t = np.arange(0, 3600.0, 0.01)
    t0 = time.perf_counter()
    x = input_shape(t, "multisine", 0.5, 3.0, length_s=3590.0, f_min_hz=0.3, f_max_hz=3.0)
    assert time.perf_counter() - t0 < 5.0
    assert 0.495 < np.max(np.abs(x)) <= 0.5 * (1 + 1e-4)
    assert np.all(x[t < 3.0] == 0) and np.all(x[t >= 3593.0 - 1e-9] == 0)
