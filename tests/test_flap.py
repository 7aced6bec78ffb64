"""flap stage: revolutions of closed-form helical flights, drop reasons, vectorised fits
against per-revolution loops, boundaries against a brute-force scan, the TPP check."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import InputError, StageError
from samara_cli.flap import FlapParams, compute_revolutions, revolutions_table
from samara_cli.harmonics import smooth_harmonics
from samara_cli.revsplit import find_revolutions, turn_numbers
from samara_cli.table import Table

from support.helix import TWO_PI, Helix, helix_kinematics, match

COMBOS = [(1, 1), (1, -1), (-1, 1), (-1, -1)]


def wrap(d):
    return np.angle(np.exp(1j * d))


@pytest.mark.parametrize("spin,turn", COMBOS)
def test_noiseless_helix_equals_closed_form(spin, turn):
    h = Helix(spin=spin, turn=turn, u=1.1, r=0.9, vz=-0.08)
    kin, tr = helix_kinematics(h)
    out, summ = compute_revolutions(kin)
    assert summ["spin"] == ("ccw" if spin > 0 else "cw")
    assert summ["revolutions"] == len(tr["t"]) and sum(summ["dropped"].values()) == 0
    i, j = match(out["t"], tr["t"], 1e-6)
    assert len(i) == len(tr["t"])
    dt = 1.0 / h.rate_hz
    eps = (abs(h.psi_dot) * dt) ** 2  # relative sampling error of central differences + trapezoid
    b1 = math.hypot(h.beta1s, h.beta1c)
    for k in ("t_start", "t_end", "t"):
        assert np.max(np.abs(out[k][i] - tr[k][j])) < 1e-11
    assert np.max(np.abs(out["omega"][i] - h.omega)) < 1e-9 * h.omega
    for k in ("beta0", "beta1s", "beta1c"):
        assert np.max(np.abs(out[k][i] - tr[k][j])) < b1 * eps + 1e-11, k
    for k in ("vx", "vy"):
        assert np.max(np.abs(out[k][i] - tr[k][j])) < h.u * eps
    assert np.max(np.abs(out["vz"][i] - h.vz)) < 1e-12
    for k in ("x", "y"):
        assert np.max(np.abs(out[k][i] - tr[k][j])) < h.r * eps
    assert np.max(np.abs(wrap(out["psi_cg"][i] - tr["psi_cg"][j]))) < eps
    assert np.max(np.abs(np.diff(out["psi_cg"]))) < math.pi  # unwrapped
    assert np.allclose(out["theta0"], h.theta0)
    spr = h.rate_hz * TWO_PI / h.omega
    assert np.all(np.abs(out["n"] - spr) <= 1)
    assert np.all(out["coverage"] >= TWO_PI - 1.01 * h.omega * dt)
    # the tip-path plane agrees with beta1c/beta1s to third order in the flap angles
    assert summ["tpp_check"]["max_diff_deg"] < math.degrees(b1**3 + h.beta0**2 * b1)
    assert np.all(np.diff(out["rev"]) == 1)


def _invalidate(kin, frames):
    """Invalid frames as the velocity stage leaves them: no pose, no angles, and no central
    difference at the frame or its two neighbours (written here, not by the stage)."""
    kin = {k: np.array(v) for k, v in kin.items()}
    frames = np.asarray(frames)
    kin["valid"][frames] = False
    for c in ("x", "y", "z", "qw", "qx", "qy", "qz", "psi_w", "beta", "omega"):
        kin[c][frames] = np.nan
    near = np.unique(np.clip(np.concatenate([frames - 1, frames, frames + 1]), 0, len(kin["t"]) - 1))
    for c in ("vx", "vy", "vz"):
        kin[c][near] = np.nan
    return kin


def test_drop_reasons_are_counted():
    """DESIGN.md §4 (issue 14): an invalid frame, a NaN velocity or a row missing from the series
    no longer drops a revolution (the old rule dropped all three as "gap"); a crossing that falls
    on an invalid frame does, as "crossing"; a bad fit still does."""
    h = Helix(duration_s=4.0)
    kin0, tr = helix_kinematics(h)
    ref, _ = compute_revolutions(kin0)
    n = len(kin0["t"])
    r5 = np.flatnonzero((kin0["t"] > tr["t_start"][5]) & (kin0["t"] < tr["t_end"][5]))
    r9 = np.flatnonzero((kin0["t"] > tr["t_start"][9]) & (kin0["t"] < tr["t_end"][9]))
    # an invalid frame inside the 5th complete revolution, a NaN velocity in the 9th, the
    # frame just after the crossing that starts the 7th (timed across the hole: kept), and a
    # hole from mid-revolution 11 to a fifth into 13 (turn 12 is never seen: 11 and 13 lose a
    # crossing and 12 is no revolution)
    first7 = int(np.searchsorted(kin0["t"], tr["t_start"][7]))
    T = tr["t_end"][0] - tr["t_start"][0]
    hole = np.flatnonzero((kin0["t"] > tr["t_start"][11] + 0.5 * T) & (kin0["t"] < tr["t_start"][13] + 0.2 * T))
    kin = _invalidate(kin0, np.concatenate([[r5[10], first7], hole]))
    kin["vx"][r9[3]] = np.nan
    # a 2/rev flapping burst (2 deg) in revolutions 14-15: bad fit
    sel = (kin["t"] > tr["t_start"][14]) & (kin["t"] < tr["t_end"][15])
    kin["beta"] = kin["beta"] + np.where(sel, math.radians(2.0) * np.sin(2 * kin["psi_w"]), 0.0)
    out, summ = compute_revolutions(kin)
    d = summ["dropped"]
    assert d == {"crossing": 2, "few_samples": 0, "low_coverage": 0, "bad_fit": 2}
    lost = summ["dropped_revolutions"]
    # numbered as turns of the wing: the interval across the hole spans turns 11 and 12 (one
    # number for two turns), the next one (13) lost its first crossing, the bad fits are 14, 15
    assert sorted(zip(lost["rev"], lost["reason"], strict=True)) == [(11, "crossing"), (13, "crossing"), (14, "bad_fit"), (15, "bad_fit")]
    assert summ["revolutions"] + sum(d.values()) == summ["complete_revolutions"] == len(tr["t"]) - 1
    kept_t = out["t"]
    i, j = match(kept_t, tr["t"], 1e-6)
    assert len(i) == len(kept_t) and set(np.arange(len(tr["t"]))) - set(j) == {11, 12, 13, 14, 15}
    assert np.array_equal(out["rev"][i], j)       # a kept revolution's number is its turn of the wing
    # the kept revolutions with a hole: one sample fewer, the same numbers (noiseless helix)
    assert summ["kept_with_missing_samples"] == {"revolutions": 2, "samples": 2}   # revs 5 and 7 (9 has all its samples)
    k5, k9 = int(np.flatnonzero(j == 5)[0]), int(np.flatnonzero(j == 9)[0])
    assert out["n"][k5] == ref["n"][5] - 1 and out["n"][k9] == ref["n"][9]
    for r in (6, 7):   # the crossing timed across the invalid frame (cubic phase: exact)
        k = int(np.flatnonzero(j == r)[0])
        assert abs(out["t_start"][k] - tr["t_start"][r]) < 1e-11 and abs(out["t_end"][k] - tr["t_end"][r]) < 1e-11
    # the position mean bridges the hole by a chord: off by a (2h)³/(12 T) with a = u²/r (4e-8 m);
    # the velocity mean adds the displacement across it: exact to round-off
    hdt = 1.0 / h.rate_hz
    tol_x = 2 * (h.u**2 / h.r) * (2 * hdt) ** 3 / (12 * ref["period"][5])
    # the harmonics: both within b1 (ψ̇_cg h)² of the truth (the heading reference's sampling error)
    tol_b = 2 * math.hypot(h.beta1s, h.beta1c) * (abs(h.psi_dot) * hdt) ** 2
    tol = {"x": tol_x, "y": tol_x, "beta0": tol_b, "beta1s": tol_b, "beta1c": tol_b}
    for k, r in ((k5, 5), (k9, 9)):
        for c in ("beta0", "beta1s", "beta1c", "omega", "vx", "vy", "vz", "x", "y"):
            assert out[c][k] == pytest.approx(ref[c][r], abs=tol[c] if c in tol else 1e-9), c
    # a frame missing from the time series is a hole too, not a reason to drop
    keep = np.ones(n, bool)
    keep[r5[20]] = False
    kin2 = {k: v[keep] for k, v in kin0.items()}
    kin2["vx"][r5[20] - 1:r5[20] + 1] = np.nan        # no central difference across the missing row
    out2, s2 = compute_revolutions(kin2)
    assert sum(s2["dropped"].values()) == 0 and s2["kept_with_missing_samples"]["samples"] == 1
    assert out2["vx"][5] == pytest.approx(ref["vx"][5], abs=1e-9)


@pytest.mark.parametrize("hidden_turns", [1, 2, 3, 5])
def test_revolution_numbers_count_the_turns_a_hole_hides(hidden_turns):
    """A pose hole over whole turns leaves one crossing interval spanning several; the numbers of
    the revolutions after it still count every turn of the wing (the closed-form helix's own
    revolution index), so trim's lags and the lost-revolution list see the true gap."""
    h = Helix(duration_s=4.0)
    kin0, tr = helix_kinematics(h)
    T = tr["t_end"][0] - tr["t_start"][0]
    hole = np.flatnonzero((kin0["t"] > tr["t_start"][11] + 0.5 * T)
                          & (kin0["t"] < tr["t_start"][12 + hidden_turns] + 0.2 * T))
    out, summ = compute_revolutions(_invalidate(kin0, hole))
    i, j = match(out["t"], tr["t"], 1e-6)
    assert len(i) == len(out["t"]) and np.array_equal(out["rev"][i], j)
    assert set(np.arange(len(tr["t"]))) - set(j) == set(range(11, 13 + hidden_turns))
    assert summ["dropped_revolutions"]["rev"] == [11, 12 + hidden_turns]
    # the revolutions table's numbers go on to the trim stage unchanged
    assert np.all(np.diff(out["rev"]) >= 1) and out["rev"][-1] == len(tr["t"]) - 1


def test_turn_numbers_without_holes_are_consecutive_and_round_the_span():
    t0 = np.cumsum(np.r_[0.0, np.full(30, 0.1)])
    ts, te = t0[:-1], t0[1:].copy()
    assert np.array_equal(turn_numbers(ts, te), np.arange(30))
    # a 2.6-period interval (three turns by rounding) and a 1.4-period one (one turn), NaN times
    te[10] = ts[10] + 0.26
    ts[11:], te[11:] = ts[11:] + 0.16, te[11:] + 0.16
    te[20] = ts[20] + 0.14
    ts[25] = np.nan
    rev = turn_numbers(ts, te)
    assert rev[10] == 10 and rev[11] == 13 and rev[21] == 23 and np.all(np.diff(rev)[11:] == 1)


def test_few_samples_and_low_coverage():
    h = Helix(duration_s=2.0, rate_hz=400.0)  # 40 samples per revolution, 9 degrees apart
    kin, tr = helix_kinematics(h)
    with pytest.raises(StageError, match="few_samples"):
        compute_revolutions(kin, FlapParams(min_samples=45))
    with pytest.raises(StageError, match="low_coverage"):
        compute_revolutions(kin, FlapParams(min_coverage_deg=352.0))
    out, summ = compute_revolutions(kin, FlapParams(min_coverage_deg=350.0))
    assert summ["dropped"]["low_coverage"] == 0 and np.all(out["coverage"] > math.radians(350.9))


def test_segments_split_revolutions():
    h = Helix(duration_s=3.0)
    kin, tr = helix_kinematics(h)
    seg = (kin["t"] > 1.234).astype(np.int64)
    kin = dict(kin, segment=seg)
    # velocities are NaN at segment ends, as the velocity stage leaves them
    k = np.flatnonzero(np.diff(seg))[0]
    for c in ("vx", "vy", "vz"):
        kin[c] = kin[c].copy()
        kin[c][k:k + 2] = np.nan
    out, summ = compute_revolutions(kin)
    assert summ["partial_turns_at_segment_ends"] == 4
    assert np.all((out["t_end"] <= 1.234) | (out["t_start"] > 1.234))
    assert set(np.unique(out["segment"])) == {0, 1}
    i, j = match(out["t"], tr["t"], 1e-6)
    assert len(i) == summ["revolutions"] and np.max(np.abs(out["beta0"][i] - h.beta0)) < 1e-10


def _brute_force_groups(t, phi):
    """Reference: a plain loop over samples, a new group whenever floor(phi/2π) changes."""
    groups, cur, lev = [], [0], math.floor(phi[0] / TWO_PI)
    for i in range(1, len(t)):
        level = math.floor(phi[i] / TWO_PI)
        if level != lev:
            groups.append((cur[0], i, lev))
            cur, lev = [i], level
    groups.append((cur[0], len(t), lev))
    return groups[1:-1]  # the partial first and last turns are not revolutions


@settings(max_examples=60, deadline=None)
@given(omega=st.floats(20, 100), phase=st.floats(-3.1, 3.1), spin=st.sampled_from([1, -1]),
       rate=st.sampled_from([200.0, 360.0, 500.0]), wobble=st.floats(0, 0.3), seed=st.integers(0, 10**6))
def test_boundaries_match_brute_force_scan(omega, phase, spin, rate, wobble, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(int(rate * 1.5)) / rate
    psi = phase + spin * (omega * t + wobble * np.sin(3.1 * t + rng.uniform(0, 6)))
    idx = find_revolutions(t, psi, half_window=0)
    assert idx.spin == spin
    want = _brute_force_groups(t, spin * psi)
    got = [(int(a), int(b), int(lv)) for a, b, lv, c in zip(idx.start, idx.stop, idx.level, idx.candidate, strict=True) if c]
    assert got == want
    # crossing times: linear interpolation between the samples around each boundary
    for a, _, lv in want:
        p0, p1 = spin * psi[a - 1], spin * psi[a]
        tc = t[a - 1] + (TWO_PI * lv - p0) / (p1 - p0) * (t[a] - t[a - 1])
        g = int(np.flatnonzero(idx.start == a)[0])
        assert idx.t_start[g] == pytest.approx(tc, abs=1e-12)


def test_refined_crossings_are_exact_for_a_cubic_phase():
    t = np.arange(600) / 500.0
    psi = 0.2 + 60 * t + 8 * t**2 - 3 * t**3
    idx = find_revolutions(t, psi, half_window=10)
    from scipy.optimize import brentq

    for g in np.flatnonzero(idx.candidate):
        tc = brentq(lambda x, lv=idx.level[g]: 0.2 + 60 * x + 8 * x**2 - 3 * x**3 - TWO_PI * lv, t[0], t[-1])
        assert idx.t_start[g] == pytest.approx(tc, abs=1e-12)
        assert t[idx.start[g]] >= tc > t[idx.start[g] - 1]


def test_harmonic_fit_matches_per_revolution_lstsq():
    """Straight flight: the reference heading is the (constant) direction of motion, so
    each revolution's plain Eq. 11 fit can be redone with numpy lstsq on its own samples."""
    h = Helix(duration_s=3.0, r=1e7, u=0.8, theta_p0=-math.pi / 2)  # r huge: straight along +x
    kin, tr = helix_kinematics(h)
    rng = np.random.default_rng(4)
    kin = dict(kin, beta=kin["beta"] + rng.normal(0, 0.003, len(kin["t"])))
    out, _ = compute_revolutions(kin, FlapParams(drift_passes=0))
    for k in range(len(out["t"])):
        sel = (kin["t"] >= out["t_start"][k]) & (kin["t"] < out["t_end"][k])
        psi = kin["psi_w"][sel] - out["psi_cg"][k]
        X = np.column_stack([np.ones(sel.sum()), np.sin(psi), np.cos(psi)])
        c, res, *_ = np.linalg.lstsq(X, kin["beta"][sel], rcond=None)
        assert np.allclose([out["beta0"][k], out["beta1s"][k], out["beta1c"][k]], c, atol=1e-9)
        assert out["n"][k] == sel.sum()
        assert out["fit_rms"][k] == pytest.approx(math.sqrt(res[0] / (sel.sum() - 3)), rel=1e-6)


def test_tpp_plane_matches_independent_plane_fit():
    h = Helix(duration_s=2.0)
    kin, _ = helix_kinematics(h)
    out, summ = compute_revolutions(kin)
    qw, qx, qy, qz = (kin[c] for c in ("qw", "qx", "qy", "qz"))
    from scipy.spatial.transform import Rotation

    es = Rotation.from_quat(np.column_stack([qx, qy, qz, qw])).as_matrix()[:, :, 0]
    k = 3
    sel = (kin["t"] >= out["t_start"][k]) & (kin["t"] < out["t_end"][k])
    # total least squares plane through the tips (smallest principal axis) in the heading
    # frame, heading linear in time between the revolutions' headings (steady turn: exact)
    hd = np.interp(kin["t"][sel], out["t"], out["psi_cg"])
    ch, sh = np.cos(hd), np.sin(hd)
    p = np.column_stack([es[sel, 0] * ch + es[sel, 1] * sh, -es[sel, 0] * sh + es[sel, 1] * ch, es[sel, 2]])
    nrm = np.linalg.svd(p - p.mean(0))[2][-1]
    nrm = nrm * np.sign(nrm[2])
    pitch = math.atan2(-nrm[0], nrm[2])
    roll = math.atan2(-nrm[1], nrm[2])
    b1 = math.hypot(h.beta1s, h.beta1c)
    # LS and TLS planes of the same points differ at third order in the flap angles
    assert out["tpp_pitch"][k] == pytest.approx(pitch, abs=b1**3)
    assert out["tpp_roll"][k] == pytest.approx(roll, abs=b1**3)
    assert abs(pitch - h.beta1c) < b1**3 + h.beta0**2 * b1 and abs(roll - h.beta1s) < b1**3 + h.beta0**2 * b1
    assert summ["tpp_check"]["max_diff_deg"] == pytest.approx(math.degrees(max(
        np.max(np.abs(out["tpp_pitch"] - out["beta1c"])), np.max(np.abs(out["tpp_roll"] - out["beta1s"])))))


@pytest.mark.parametrize("spin", [1, -1])
def test_linearly_drifting_harmonics_are_exact_at_mid_revolution(spin):
    """Harmonics changing linearly in time (a manoeuvre, straight flight): the rate-corrected
    fit gives each revolution's mid-time values (= revolution means) to round-off, with a
    dropped revolution in the middle (one-sided rates beside it); the plain Eq. 11 fit is off
    by about a sixth of a revolution's change (the leakage the correction removes)."""
    h = Helix(duration_s=3.0, r=1e7, u=0.8, theta_p0=-math.pi / 2, spin=spin)
    kin, tr = helix_kinematics(h)
    t = kin["t"]
    psi = kin["psi_w"] - (h.theta_p0 + h.psi_dot * t + math.pi / 2)  # the (nearly constant) heading
    rates = np.array([0.02, -0.05, 0.03])  # rad/s: 2-5 mrad per revolution at 10 Hz
    c0 = np.array([h.beta0, 0.01, h.beta1c])
    beta = (c0[0] + rates[0] * t) + (c0[1] + rates[1] * t) * np.sin(psi) + (c0[2] + rates[2] * t) * np.cos(psi)
    beta[np.searchsorted(t, tr["t"][13])] = np.nan  # one missing sample (dropped the revolution before issue 14)
    kin = dict(kin, beta=beta)
    out, summ = compute_revolutions(kin)
    assert sum(summ["dropped"].values()) == 0 and summ["revolutions"] == len(tr["t"])
    assert summ["kept_with_missing_samples"]["revolutions"] == 1
    plain, _ = compute_revolutions(kin, FlapParams(drift_passes=0))
    for k, name in enumerate(("beta0", "beta1s", "beta1c")):
        want = c0[k] + rates[k] * out["t"]
        assert np.max(np.abs(out[name] - want)) < 1e-8, name  # heading reference ~1e-8; plain: ~1e-3
        if name == "beta0":  # leakage of the plain fit: |Δβ1| cos(phase) / 2π, Δ over one revolution
            assert np.max(np.abs(plain[name] - want)) > 0.1 * abs(rates[1]) * out["period"].mean()
    assert np.max(out["fit_rms"]) < 1e-8


def test_smooth_harmonics_recovers_constants():
    h = Helix(duration_s=2.0, turn=-1, spin=-1)
    kin, _ = helix_kinematics(h)
    out, _ = compute_revolutions(kin)
    sm = smooth_harmonics(kin["t"], kin["psi_w"], kin["beta"], out["t"], out["psi_cg"], kin["segment"])
    ok = np.isfinite(sm["beta0"])
    assert ok.mean() > 0.85 and not ok[:10].any() and not ok[-10:].any()
    eps = (abs(h.psi_dot) / h.rate_hz) ** 2
    b1 = math.hypot(h.beta1s, h.beta1c)
    for k, v in (("beta0", h.beta0), ("beta1s", h.beta1s), ("beta1c", h.beta1c)):
        assert np.nanmax(np.abs(sm[k] - v)) < b1 * eps + 1e-11, k


def test_errors():
    h = Helix(duration_s=1.0)
    kin, _ = helix_kinematics(h)
    with pytest.raises(InputError, match="psi_w"):
        compute_revolutions({k: v for k, v in kin.items() if k != "psi_w"})
    bad = dict(kin, t=kin["t"][::-1].copy())
    with pytest.raises(InputError, match="increasing"):
        compute_revolutions(bad)
    with pytest.raises(StageError, match="no net rotation"):
        compute_revolutions(dict(kin, psi_w=np.zeros_like(kin["t"])))
    with pytest.raises(InputError, match="pose table"):
        revolutions_table(Table({"t": kin["t"]}, meta={"stage": "pose"}))
    with pytest.raises(ValueError):
        FlapParams(min_samples=2)


def test_table_and_spin_warning():
    h = Helix(duration_s=1.5, spin=-1)
    kin, _ = helix_kinematics(h)
    tab = revolutions_table(Table(kin, meta={"stage": "velocity"}), replace(FlapParams(), spin="ccw"))
    assert tab.stage == "revolutions" and tab.units["omega"] == "rad/s" and tab["rev"].dtype == np.int64
    assert any("spins cw" in w for w in tab.summary["warnings"])
    assert tab.parameters["min_samples"] == 8   # DESIGN.md §4 (was 20 before issue 14)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.05, 2.95), st.floats(-0.01, 0.01), st.integers(0, 2**31 - 1))
def test_held_theta0_moments_equal_dense_quadrature(t_step, height, seed):
    """θ0 held from frame to frame (as ingest attaches it): per revolution, its mean and
    shifted-Legendre coefficients equal a dense quadrature of the held signal; a single step
    at σ_s of height h gives a1 = 3 h σ_s (1 − σ_s)."""
    h = Helix(duration_s=3.0)
    kin, tr = helix_kinematics(h)
    t = kin["t"]
    rng = np.random.default_rng(seed)
    th = h.theta0 + np.where(t >= t_step, height, 0.0) + rng.normal(0, 1e-4) * (t > 1.7)
    out, _ = compute_revolutions(dict(kin, theta0=th))
    for k in range(0, len(out["t"]), 4):
        s = (np.arange(20000) + 0.5) / 20000
        tq = out["t_start"][k] + s * out["period"][k]
        held = th[np.searchsorted(t, tq, side="right") - 1]
        for name, L, c in (("theta0", np.ones_like(s), 1), ("theta0_l1", 2 * s - 1, 3),
                           ("theta0_l2", 6 * s * s - 6 * s + 1, 5)):
            assert out[name][k] == pytest.approx(c * np.mean(held * L), abs=2e-4 * max(abs(height), 1e-4) + 1e-12), name
    t_sw = t[min(np.searchsorted(t, t_step), len(t) - 1)]  # the held signal switches at the first frame at or after t_step
    k = int(np.searchsorted(out["t_end"], t_sw))
    # (the revolution must end before the noise step at 1.7 s, a second change of the held signal)
    if k < len(out["t"]) and out["t_end"][k] <= 1.7 and out["t_start"][k] < t_sw:
        ss = (t_sw - out["t_start"][k]) / out["period"][k]
        assert out["theta0_l1"][k] == pytest.approx(3 * height * ss * (1 - ss), abs=1e-12)
