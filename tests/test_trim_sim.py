"""flap + trim on the simulator's flights (samara_cli.simulate.truth), both spin senses and
both turn directions: noiseless truth through the kinematics definitions, then a noisy
flight through the real pose and velocity stages."""

from __future__ import annotations

import math

import numpy as np
import pytest

import samara_cli.simulate.truth as truth_mod
from samara_cli.flap import compute_revolutions
from samara_cli.trim import compute_trim

from support.helix import kinematics_from_pose, match

COMBOS = [("ccw", "left"), ("ccw", "right"), ("cw", "left"), ("cw", "right")]


def noiseless(spin, turn, **kw):
    from scipy.spatial.transform import Rotation

    spec = truth_mod.FlightSpec(spin=spin, turn=turn, measurement=truth_mod.Measurement.none(), **kw)
    f = truth_mod.simulate_flight(spec)
    fr = f.frames
    R = Rotation.from_quat(np.column_stack([fr["qx"], fr["qy"], fr["qz"], fr["qw"]])).as_matrix()
    kin = kinematics_from_pose(fr["t"], np.column_stack([fr["x"], fr["y"], fr["z"]]), R, fr["theta0"])
    return f, kin


def nb(v, k=2):
    """Largest value within ±k neighbours."""
    p = np.pad(v, k, mode="edge")
    return np.max([p[s:s + len(v)] for s in range(2 * k + 1)], axis=0)


@pytest.fixture(scope="module", params=COMBOS, ids=["-".join(c) for c in COMBOS])
def flight(request):
    spin, turn = request.param
    f, kin = noiseless(spin, turn)
    revs, fs = compute_revolutions(kin)
    out, ts = compute_trim(revs)
    return f, kin, revs, fs, out, ts


def test_revolutions_equal_truth(flight):
    f, kin, revs, fs, out, ts = flight
    tr, spec = f.revolutions, f.spec
    i, j = match(revs["t"], tr["t"], 1e-3)
    assert len(i) == len(tr["t"]) == fs["revolutions"]
    assert fs["spin"] == spec.spin
    h = 1.0 / spec.rate_hz
    fr = f.frames
    steady = tr["t_end"][j] < spec.trim_s - 2 * tr["period"][j]  # not touched by the stencils
    eps = (abs(f.truth["trim"]["psi_cg_dot"]) * h) ** 2
    b1 = np.hypot(tr["beta1s"], tr["beta1c"])
    # steady turn: numerical precision (sampling error of the per-revolution means). The
    # harmonics are one spline fit per run, so the manoeuvre reaches back, falling about 1.6x
    # per revolution (corrected_bound): keep 14 away
    quiet = tr["t_end"][j] < spec.trim_s - 14 * tr["period"][j]
    for k in ("beta0", "beta1s", "beta1c"):
        assert np.max(np.abs(revs[k][i] - tr[k][j])[quiet]) < b1.max() * eps + 1e-10, k
    assert np.max(np.abs(revs["omega"][i] - tr["omega"][j])[steady]) < 1e-9 * spec.omega0_rad_s
    for k in ("vx", "vy"):
        assert np.max(np.abs(revs[k][i] - tr[k][j])[steady]) < spec.u0_m_s * eps
    for k, kt in (("x", "x_mean"), ("y", "y_mean")):
        assert np.max(np.abs(revs[k][i] - tr[kt][j])[steady]) < spec.r_turn_m * eps
    # whole flight, manoeuvre included.
    # crossings: the local cubic's remainder, (m h)^3 max|Ω̈| / (6 Ω) with m = 10 samples
    om = fr["omega"]
    om_dd = np.max(np.abs(np.diff(om, 2))) / h**2
    dt_c = (10 * h) ** 3 * om_dd / (6 * spec.omega0_rad_s) + 1e-12
    assert np.max(np.abs(revs["t_start"][i] - tr["t_start"][j])) < dt_c
    assert np.max(np.abs(revs["omega"][i] - tr["omega"][j]) / tr["omega"][j]) < 2 * dt_c / tr["period"].min() + 1e-12
    # mean velocity: central differences + trapezoid, error below h * (change of acceleration per frame)
    tol = vbar_tol(f, j)
    for k in ("vx", "vy", "vz"):
        assert np.all(np.abs(revs[k][i] - tr[k][j]) < tol), k
    assert np.all(np.abs(np.angle(np.exp(1j * (revs["psi_cg"][i] - tr["psi_cg"][j])))) < tol / tr["u"][j])
    assert np.allclose(revs["theta0"][i], tr["theta0"][j], atol=1e-12 + np.abs(np.diff(f.theta0_rad)).max() * h / tr["period"].min())
    # harmonics through the manoeuvre, against their revolution means: within a tenth of the
    # largest change from one revolution to the next, carried to the neighbours (the reach of
    # the spline fit, corrected_bound), and over the flight at most 0.3 of the RMS error of the plain Eq. 11
    # fit with constant coefficients (which leaks their change within a revolution)
    from samara_cli.flap import FlapParams

    plain, _ = compute_revolutions(kin, FlapParams(drift_passes=0))
    bound = corrected_bound(tr)
    for k in ("beta0", "beta1s", "beta1c"):
        err = np.abs(revs[k][i] - tr[k][j])
        assert np.all(err < bound[j]), k
        assert np.sqrt(np.mean(err**2)) < 0.3 * np.sqrt(np.mean((plain[k][i] - tr[k][j]) ** 2)), k


def test_trim_states_and_segment_equal_truth(flight):
    f, kin, revs, fs, out, ts = flight
    tr, spec, tt = f.revolutions, f.spec, f.truth["trim"]
    i, j = match(out["t"], tr["t"], 1e-3)
    h = 1.0 / spec.rate_hz
    eps = (abs(tt["psi_cg_dot"]) * h) ** 2
    T = float(np.median(tr["period"]))
    steady = tr["t_end"][j] < spec.trim_s - 2 * tr["period"][j]
    # u, w per revolution: the truth's chord definition, to the sampling error everywhere
    assert np.max(np.abs(out["u"][i] - tr["u"][j])) < 1e-5
    assert np.max(np.abs(out["w"][i] - tr["w"][j])) < 1e-5
    assert np.max(np.abs(out["u"][i] - tr["u"][j])[steady]) < spec.u0_m_s * eps
    # the turn in the steady part: the model radius and rate
    assert np.max(np.abs(out["psi_cg_dot"][i] - tr["psi_cg_dot"][j])[steady]) < eps / T
    st = steady & (tr["t_end"][j] < spec.trim_s - 6 * T)  # circle window of 11 revolutions inside the trim
    assert np.max(np.abs(out["r_turn"][i] - tr["r_turn"][j])[st]) < 2 * spec.r_turn_m * eps
    for k in ("p", "q", "r"):
        assert np.max(np.abs(out[k][i] - tr[k][j])[steady]) < eps / T + 1e-9, k
    # through the manoeuvre: the heading rate is the central difference of the revolution headings
    # and r_turn an 11-revolution circle fit: both equal the same operators on the truth
    from samara_cli.turn import central_difference

    cd = central_difference(tr["t"], np.unwrap(tr["psi_cg"]))
    head_tol = nb(vbar_tol(f, j) / tr["u"][j], 1)
    assert np.all(np.abs(out["psi_cg_dot"][i] - cd[j]) < head_tol / tr["period"][j])
    # steady segment where the simulator put it (trim before the manoeuvre), to one revolution
    # at the end (the heading reference reaches one revolution ahead)
    seg = ts["segments"][0]
    first, last = tt["segment"]["rev_first"], tt["segment"]["rev_last"]
    ri = dict(zip(out["rev"][i], j, strict=True))
    # (noiseless, the floors of 1e-7 rad see the manoeuvre through the harmonics' spline fit
    # up to seven revolutions ahead with its second input integral; with marker noise it is one,
    # see below)
    assert ri[seg["rev_start"]] == first and last - 7 <= ri[seg["rev_end"]] <= last
    trim = seg["trim"]
    # a segment mean is off by at most the mean of its revolutions' bounds (the last ones may
    # see the manoeuvre through the heading reference and the harmonics' rates)
    rows = np.array([ri[r] for r in out["rev"][i] if seg["rev_start"] <= r <= seg["rev_end"]])
    hb = float(np.mean(corrected_bound(tr)[rows])) + 1e-9
    for k, want, tol in (("u", tt["u_per_rev"], spec.u0_m_s * eps), ("w", tt["w"], 1e-9), ("omega", tt["omega"], 1e-9),
                         ("beta0", tt["beta0"], hb), ("beta1s", tt["beta1s"], hb), ("beta1c", tt["beta1c"], hb),
                         ("theta0", tt["theta0"], 1e-12), ("psi_cg_dot", tt["psi_cg_dot"], eps / T),
                         ("r_turn", tt["r_turn"], 2 * spec.r_turn_m * eps)):
        assert trim[k]["value"] == pytest.approx(want, abs=tol), k
    # Eq. 21 check and perturbations against the truth's own per-revolution values
    assert seg["eq21"]["g_sin_beta1c0"] == pytest.approx(9.80665 * math.sin(trim["beta1c"]["value"]), rel=1e-12)
    for k in ("omega", "beta0", "beta1c"):
        ref = np.mean(tr[k][first:last + 1])
        tol = 1e-9 if k == "omega" else 0
        d = out[f"d_{k}"][i] - (tr[k][j] - ref)
        bound = nb(np.abs(np.concatenate([[0], np.diff(tr[k])]))) + 1e-8 + tol
        if k == "omega":
            bound = 2 * dt_bound(f) * tr["omega"][j] / tr["period"][j] + 1e-8
        else:
            bound = corrected_bound(tr)[j] + hb + 1e-8
        assert np.all(np.abs(d) < bound), k
    assert np.all(np.isfinite(out["d_u"])) and np.all(out["segment"][: seg["rev_end"] - seg["rev_start"] + 1] == 0)
    # coordinated-turn check: the simulator banks by atan(u psi_dot / g)
    assert abs(ts["checks"]["beta1s_vs_atan_u_psidot_over_g_deg"]["median"]) < 0.01


def harmonic_bound(tr):
    """Resolution of per-revolution harmonics in a manoeuvre: the largest change of any
    harmonic from one revolution to the next, plus |β1| times the change of the heading rate
    over a period, within ±2 revolutions (the reach of the heading reference)."""
    d1 = np.max([np.abs(np.diff(tr[c])) for c in ("beta0", "beta1s", "beta1c")], axis=0)
    d1 = np.maximum(np.concatenate([[0], d1]), np.concatenate([d1, [0]]))
    dpsi = np.abs(np.diff(tr["psi_cg_dot"]))
    dpsi = np.maximum(np.concatenate([[0], dpsi]), np.concatenate([dpsi, [0]]))
    return nb(d1) + np.hypot(tr["beta1s"], tr["beta1c"]) * nb(dpsi) * tr["period"]


#: how far the spline fit of the harmonics (samara_cli.flap_spline) carries a revolution's
#: model error to its neighbours: it falls by this factor per revolution (measured 1.6)
REACH_DECAY = 1.45


def corrected_bound(tr):
    """Resolution of the spline-fitted harmonics: a tenth of :func:`harmonic_bound`, carried to
    the neighbours falling by :data:`REACH_DECAY` per revolution, plus 1e-8 rad."""
    hb = harmonic_bound(tr)
    d = np.abs(np.arange(len(hb))[:, None] - np.arange(len(hb))[None, :])
    return 0.1 * np.max(hb[None, :] * REACH_DECAY ** (-d.astype(float)), axis=1) + 1e-8


def vbar_tol(f, j):
    """Bound on the error of a revolution's mean central-difference velocity: h times the
    largest change of the acceleration from one frame to the next around the revolution."""
    fr, tr, h = f.frames, f.revolutions, 1.0 / f.spec.rate_hz
    da = np.max([np.abs(np.diff(fr[k])) for k in ("ax", "ay", "az")], axis=0)
    lo = np.searchsorted(fr["t"][1:], tr["t_start"][j] - 2 * h)
    hi = np.searchsorted(fr["t"][1:], tr["t_end"][j] + 2 * h)
    return np.maximum.reduceat(da, np.column_stack([lo, hi]).ravel())[::2] * h + 1e-9


def dt_bound(f):
    h = 1.0 / f.spec.rate_hz
    om_dd = np.max(np.abs(np.diff(f.frames["omega"], 2))) / h**2
    return (10 * h) ** 3 * om_dd / (6 * f.spec.omega0_rad_s) + 1e-12


def test_noisy_flight_through_pose_and_velocity():
    """0.2 mm markers through the project's own pose and velocity stages: the steady segment
    where the simulator put it, trim values within their standard errors of the truth."""
    import samara_cli.pose as pose_mod
    import samara_cli.velocity as vel_mod
    from samara_cli.table import Table
    from samara_cli.vehicle import DEFAULT_VEHICLE

    spec = truth_mod.FlightSpec(spin="cw", turn="right", trim_s=6.0, manoeuvre_s=2.0, seed=3)
    f = truth_mod.simulate_flight(spec)
    log = f.log
    cols = {"t": log.t_s, "frame": log.frame}
    for k, name in enumerate(log.names):
        for a, c in enumerate("xyz"):
            cols[f"{name}.{c}"] = log.xyz_m[:, k, a]
    idx = np.searchsorted(f.inputs_t_s, log.t_s, side="right") - 1
    cols["theta0"] = f.theta0_rad[np.clip(idx, 0, None)]
    markers = Table(cols, meta={"stage": "ingest"})
    pose = pose_mod.pose_stage(markers, DEFAULT_VEHICLE)
    kin = vel_mod.velocity_stage(pose)
    revs, fs = compute_revolutions(kin.columns)
    out, ts = compute_trim(revs)
    tt, tr = f.truth["trim"], f.revolutions
    seg = ts["segments"][0]
    i, j = match(out["t"], tr["t"], 0.01)
    ri = dict(zip(out["rev"][i], j, strict=True))
    first, last = tt["segment"]["rev_first"], tt["segment"]["rev_last"]
    assert ri[seg["rev_start"]] <= first + 1 and last - 2 <= ri[seg["rev_end"]] <= last
    z = {}
    for k, want in (("u", tt["u_per_rev"]), ("w", tt["w"]), ("omega", tt["omega"]), ("beta0", tt["beta0"]),
                    ("beta1s", tt["beta1s"]), ("beta1c", tt["beta1c"]), ("psi_cg_dot", tt["psi_cg_dot"]),
                    ("r_turn", tt["r_turn"])):
        v = seg["trim"][k]
        z[k] = (v["value"] - want) / v["se"]
    print({k: round(v, 2) for k, v in z.items()})
    assert all(abs(v) < 3.5 for v in z.values()), z


@pytest.mark.parametrize("name", ["real_doublet_2deg", "real_step_3deg"])
def test_d_u_is_the_revolution_mean_speed(name):
    """A realistic manoeuvre (2° doublet, 3° step with the logged loop) changes the turn rate:
    d_u is the perturbation of the revolution-mean speed (the interval mean of Eq. 25's u),
    not of the chord speed |v̄_xy|, whose sinc(ψ̇_cg T/2) changes with it. Against the
    simulator's exact time means of u(t) = |v(t)| (trapezoid on its 500 Hz frames)."""
    import dataclasses

    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC

    sample = next(s for s in REALISTIC if s.name == name)
    f = truth_mod.simulate_flight(dataclasses.replace(sample.spec, measurement=truth_mod.Measurement.none()))
    tr = stage_tables(f)["trim"]
    t, u = f.frames["t"], f.frames["u"]
    cu = np.concatenate([[0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) * np.diff(t))])
    ts, te = np.asarray(tr["t_start"]), np.asarray(tr["t_end"])
    mean_u = (np.interp(te, t, cu) - np.interp(ts, t, cu)) / (te - ts)
    seg = tr.summary["segments"][0]
    rows = (np.asarray(tr["rev"]) >= seg["rev_start"]) & (np.asarray(tr["rev"]) <= seg["rev_end"])
    want = mean_u - mean_u[rows].mean()
    err = np.asarray(tr["d_u"]) - want
    chord = np.asarray(tr["u"])                     # |v̄_xy|
    err_chord = chord - chord[rows].mean() - want
    assert np.sqrt(np.mean(err**2)) < 4e-5 < 0.4 * np.sqrt(np.mean(err_chord**2))


@pytest.mark.parametrize("name", ["real_doublet_2deg", "real_3211_1.5deg", "real_step_3deg"])
def test_d_beta1c_is_the_revolution_mean_tpp_pitch(name, monkeypatch):
    """Realistic manoeuvres with the logged loop, noise-free: d_beta1c is the perturbation of the
    revolution mean of the model's β1c(t), against the simulator's exact time means
    (``REVOLUTION_DEFINITION``), referenced to the steady segment as trim does. β1c's rate has no
    θ0 term (Eq. 25), so a step of θ0 bends it only through β0, as a jump of its second
    derivative inside the revolution: flap's spline carries it with the input's second integral
    (``flap_spline.INPUT_ORDERS = 2``). With the first integral only, the column is off by
    2.1–2.4e-4 rad rms (1.5 mrad at a doublet's switch), which biased output error's β1c_u by
    −0.8 to −1.2 sd in the Monte Carlo (issue 14)."""
    import dataclasses

    import samara_cli.flap_spline as fs
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC

    sample = next(s for s in REALISTIC if s.name == name)
    f = truth_mod.simulate_flight(dataclasses.replace(sample.spec, measurement=truth_mod.Measurement.none()))
    rt = np.asarray(f.revolutions["t"])

    def column_error():
        tr = stage_tables(f)["trim"]
        idx = np.searchsorted(rt, np.asarray(tr["t"]) - 1e-6)
        np.testing.assert_allclose(rt[idx], tr["t"], atol=1e-6)          # the same revolutions
        seg = tr.summary["segments"][0]
        rows = (np.asarray(tr["rev"]) >= seg["rev_start"]) & (np.asarray(tr["rev"]) <= seg["rev_end"])
        b1c = np.asarray(f.revolutions["beta1c"])[idx]
        return np.asarray(tr["d_beta1c"]) - (b1c - b1c[rows].mean())

    err = column_error()
    assert np.sqrt(np.mean(err**2)) < 1e-4 and np.abs(err).max() < 4e-4
    monkeypatch.setattr(fs, "INPUT_ORDERS", 1)                             # the curvature kink not carried
    err1 = column_error()
    assert np.sqrt(np.mean(err1**2)) > 1.5e-4 > 1.5 * np.sqrt(np.mean(err**2))
