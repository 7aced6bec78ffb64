"""The spline fit of the flap harmonics (samara_cli.flap_spline): exact on coefficients that
are smooth plus the input's integral (closed form, built here without the simulator), and
against the simulator's revolution means on noise-free realistic manoeuvres, where the
per-revolution fit with neighbour rates is several times further off."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad

from samara_cli.flap import FlapParams, revolutions_table
from samara_cli.flap_spline import fit_revolutions_spline, input_integrals, integral_at

H = 1.0 / 500.0
T_REV = 0.125          # 8 rev/s
STEPS = ((1.3, 0.035), (1.8, -0.07), (2.3, 0.035), (2.95, 0.02))     # (time, jump) of the held input, rad
GAINS = (-2.3455, -21.0, 0.6)                                      # rad per (rad s)
POLY = ((0.15, 0.002, -0.001), (-0.1, 0.01, 0.003), (0.03, -0.004, 0.002))   # c_j = a + b t + c t²


def _theta_int(t: float) -> float:
    """∫ θ0 dt from 0 (θ0 = 0 before the first step): Σ jump (t − t_s)+, closed form."""
    return sum(d * max(t - ts, 0.0) for ts, d in STEPS)


def _coef(j: int, t: np.ndarray | float) -> np.ndarray | float:
    a, b, c = POLY[j]
    return a + b * t + c * t * t + GAINS[j] * np.vectorize(_theta_int)(t)


def _groups(t: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group of every sample (0 before the first crossing, r + 1 in revolution r, last group
    after the last crossing), first sample of every group, and the groups that are revolutions."""
    g = np.searchsorted(edges, t, side="right")
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], g])))
    gid = np.searchsorted(starts, np.arange(len(t)), side="right") - 1
    return gid, starts, np.arange(1, len(edges))


def test_input_integrals_exact_for_a_held_input():
    t = np.arange(0.0, 4.0, H)
    u = np.zeros_like(t)
    for ts, d in STEPS:
        u[t >= ts - 1e-12] += d
    ints = input_integrals(t, u, 2)
    ref = float(np.median(u))
    theta = np.array([_theta_int(x) for x in t]) - ref * t
    np.testing.assert_allclose(ints[1], theta, rtol=0, atol=1e-13)
    tq = np.array([0.7771, 1.3001, 2.9999, 3.5])
    want = [quad(lambda s: _theta_int(s) - ref * s, 0.0, x, points=[p for p, _ in STEPS if p < x], limit=200)[0]
            for x in tq]
    np.testing.assert_allclose(integral_at(t, ints, 2, tq), want, rtol=0, atol=1e-13)


def test_spline_fit_exact_on_smooth_coefficients_plus_input_integral():
    """β = Σ c_j(t) x_j(ψ) with c_j a quadratic in time plus g_j ∫θ0 (kinks at the input's
    steps, inside revolutions): the revolution means come back to 2e-8 rad (the ridge), where the
    plain per-revolution fit is off by millirad."""
    t = np.arange(0.0, 4.0, H)
    psi = 2 * math.pi * t / T_REV + 0.3
    u = np.zeros_like(t)
    for ts, d in STEPS:
        u[t >= ts - 1e-12] += d
    C = np.stack([_coef(j, t) for j in range(3)], axis=1)
    beta = C[:, 0] + C[:, 1] * np.sin(psi) + C[:, 2] * np.cos(psi)
    edges = np.arange(0.1, 3.9, T_REV) + 0.0013           # crossings between samples
    group, starts, sel = _groups(t, edges)
    ts_, te_ = edges[:-1], edges[1:]
    coef, ok, resid = fit_revolutions_spline(t, beta, psi, group, starts, sel, np.ones(len(sel), bool), ts_, te_, u)
    assert ok.all()
    want = np.array([[quad(lambda s, j=j: float(_coef(j, s)), a, b, points=[p for p, _ in STEPS if a < p < b])[0]
                      / (b - a) for j in range(3)] for a, b in zip(ts_, te_, strict=True)])
    assert np.max(np.abs(coef - want)) < 2e-8          # the 1e-10 ridge; the coefficients are ~0.1 rad
    # the plain constant fit on the same samples is off where the coefficients change
    plain = []
    for r in range(len(sel)):
        m = group == sel[r]
        X = np.stack([np.ones(m.sum()), np.sin(psi[m]), np.cos(psi[m])], 1)
        plain.append(np.linalg.lstsq(X, beta[m], rcond=None)[0])
    assert np.max(np.abs(np.array(plain)[:, 0] - want[:, 0])) > 1e-3


@pytest.mark.parametrize("name, limit", [("real_doublet_2deg", 2.5e-4), ("real_multisine_1deg", 1.5e-4)])
def test_noise_free_realistic_flights_beta0_against_simulator_truth(name, limit):
    """Noise-free 2° doublet and 1° multisine with the logged stabilising loop: the default
    (spline) β0 against the simulator's exact revolution means, and the neighbour-rate fit
    (the previous default) on the same kinematics."""
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC
    from samara_cli.simulate.truth import simulate_flight

    sample = next(s for s in REALISTIC if s.name == name)
    fl = simulate_flight(dataclasses.replace(sample.spec, measurement=Measurement(noise_m=0.0)))
    kin = stage_tables(fl)["kinematics"]
    R = fl.revolutions
    err = {}
    for how in ("spline", "rates"):
        rv = revolutions_table(kin, FlapParams(harmonics=how))
        i = np.array([int(np.argmin(np.abs(R["t"] - x))) for x in rv["t"]])
        assert np.max(np.abs(R["t"][i] - np.asarray(rv["t"]))) < 1e-6
        err[how] = float(np.sqrt(np.mean((np.asarray(rv["beta0"]) - R["beta0"][i]) ** 2)))
    assert err["spline"] < limit
    assert err["spline"] < 0.4 * err["rates"]


def test_long_runs_fit_in_pieces_as_one_fit_over_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    """A long run is fitted in overlapping pieces (bounded memory on one-hour logs): on a 50-s
    1° multisine with noise, pieces of 128 revolutions stay within a few percent of the
    per-revolution noise of one fit over the whole run, and as close to the simulator's truth."""
    import samara_cli.flap_spline as FS
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC
    from samara_cli.simulate.truth import simulate_flight

    sample = next(s for s in REALISTIC if s.name == "real_multisine_1deg")
    fl = simulate_flight(dataclasses.replace(sample.spec, manoeuvre_s=50.0))
    kin = stage_tables(fl)["kinematics"]
    monkeypatch.setattr(FS, "PIECE_REVOLUTIONS", 10**9)
    whole = revolutions_table(kin, FlapParams())
    monkeypatch.setattr(FS, "PIECE_REVOLUTIONS", 128)
    pieces = revolutions_table(kin, FlapParams())
    R = fl.revolutions
    i = np.array([int(np.argmin(np.abs(R["t"] - x))) for x in whole["t"]])
    assert len(whole["t"]) > 4 * 128
    err = {k: float(np.sqrt(np.nanmean((np.asarray(v["beta0"]) - R["beta0"][i]) ** 2)))
           for k, v in (("whole", whole), ("pieces", pieces))}
    for c in ("beta0", "beta1s", "beta1c"):
        d = np.asarray(pieces[c]) - np.asarray(whole[c])
        assert np.sqrt(np.nanmean(d * d)) < 0.1 * err["whole"], c
        assert np.nanmax(np.abs(d)) < 0.5 * err["whole"], c
    assert err["pieces"] == pytest.approx(err["whole"], rel=0.02)


#: a flight of 46 revolutions with missing ones: 10-12 (three turns: bridged), 15 and 17-18 (a
#: piece of one and one of two revolutions between bridged gaps), 23-27 (five: a new piece) -- and
#: the held input's last step inside the last revolution, where that piece alone cannot tell its gains
GAP_STEPS = STEPS + ((5.78, 0.03),)
GAP_MISSING = (10, 11, 12, 15, 17, 18, 23, 24, 25, 26, 27)


def _gap_flight(noise_rad: float, draws: int, seed: int = 1, input_until: float = math.inf):
    """Closed-form β = Σ c_j(t) x_j(ψ), c_j quadratic in time plus g_j ∫θ0 (GAP_STEPS), 8 rev/s
    at 500 Hz, ``draws`` noise draws: the spline's revolution means minus the exact ones (quad),
    shape (draws, k, 3)."""
    def theta_int(x: float) -> float:
        return sum(d * max(x - s, 0.0) for s, d in GAP_STEPS)

    def cj(j: int, x):
        a, b, c = POLY[j]
        return a + b * x + c * x * x + GAINS[j] * np.vectorize(theta_int)(x)

    t = np.arange(0.0, 6.0, H)
    psi = 2 * math.pi * t / T_REV + 0.3
    u = np.zeros_like(t)
    for s, d in GAP_STEPS:
        u[t >= s - 1e-12] += d
    u[t > input_until] = np.nan                                  # the input log stops
    clean = cj(0, t) + cj(1, t) * np.sin(psi) + cj(2, t) * np.cos(psi)
    edges = np.arange(0.1, 5.9, T_REV) + 0.0013
    group, starts, sel = _groups(t, edges)
    ts_, te_ = edges[:-1], edges[1:]
    want = np.array([[quad(lambda x, j=j: float(cj(j, x)), a, b, points=[p for p, _ in GAP_STEPS if a < p < b])[0]
                      / (b - a) for j in range(3)] for a, b in zip(ts_, te_, strict=True)])
    fit = np.ones(len(sel), bool)
    fit[list(GAP_MISSING)] = False
    rng = np.random.default_rng(seed)
    err = []
    for _ in range(draws):
        beta = clean + (rng.normal(0.0, noise_rad, len(t)) if noise_rad else 0.0)
        coef, ok, _ = fit_revolutions_spline(t, beta, psi, group, starts, sel, fit, ts_, te_, u)
        assert np.array_equal(ok, fit)
        err.append(coef - want)
    return np.array(err)


def test_spline_fit_exact_across_gaps_and_pieces():
    """The gaps change nothing on coefficients the model holds (a quadratic in time plus the
    input's integral): every piece, the short ones too, comes back to the ridge's 2e-8 rad, with
    the gains of the last step shared from the other piece."""
    err = _gap_flight(0.0, 1)[0]
    assert np.nanmax(np.abs(err)) < 2e-8


def test_a_piece_without_input_gets_no_input_term():
    """The input log stops before the last piece: that piece is fitted without the input's
    terms (its revolution means finite, off by the unmodelled step), the other pieces, which
    alone inform the shared gains, are exact as before."""
    err = _gap_flight(0.0, 1, input_until=3.6)[0]
    assert np.all(np.isfinite(err[[r for r in range(46) if r not in GAP_MISSING]]))
    assert np.nanmax(np.abs(err[:23])) < 2e-8


def test_end_revolutions_as_good_as_interior_ones(monkeypatch: pytest.MonkeyPatch):
    """Issue 14: the revolutions at the ends of a piece (the log's ends, beside a gap) were
    noisier than interior ones -- the spline's last coefficient had only the end revolution to go
    on -- and a piece cut by a long gap estimated the input gains alone. With 3e-3 rad of noise per
    sample on the closed-form flight (independent of the simulator), 40 draws, against the exact
    revolution means: the log ends' rms error over the interior's stays within 1.3, the
    revolutions beside the gaps (the short pieces among them) within 1.8, and nothing is off by
    more than 5 interior rms. The previous layout (no end conditions, gains per piece) on the same
    draws: the piece after the long gap, whose only step is in its last revolution, is off by
    170-420 interior rms there (β0 at the log's ends 2.0-2.2 × on simulated flights without that)."""
    import samara_cli.flap_spline as FS

    k = 46
    log_ends, beside = [0, k - 1], [9, 13, 14, 16, 19, 22, 28]
    off = np.array([*GAP_MISSING, -1, k])                       # missing revolutions and the log's ends
    interior = [r for r in range(k) if np.min(np.abs(r - off)) >= 3]

    def ratios(err: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        def rms(rows: list[int]) -> np.ndarray:
            return np.sqrt(np.mean(err[:, rows] ** 2, axis=(0, 1)))

        ri = rms(interior)
        return rms(log_ends) / ri, rms(beside) / ri, np.nanmax(np.abs(err), axis=(0, 1)) / ri

    ends, side, worst = ratios(_gap_flight(3e-3, 40))        # measured 0.92-1.18, 1.04-1.18, < 4
    assert np.all(ends < 1.3) and np.all(side < 1.8) and np.all(worst < 5)
    monkeypatch.setattr(FS, "CONSTRAINT", 0.0)
    monkeypatch.setattr(FS, "SHARE_GAINS", False)
    ends0, side0, worst0 = ratios(_gap_flight(3e-3, 40))     # measured 51-135, 1.2-1.6, 170-420
    assert ends0[0] > 1.6 and worst0.max() > 20


def test_revolution_before_a_long_dropout_is_no_outlier():
    """The Monte Carlo flight that showed it (issue 14: real_step_3deg_dropouts, seed 13012): a
    0.30 s marker dropout loses three turns, so the revolution before it ends a piece of five.
    Its β0, β1s, β1c against the simulator's exact revolution means are within 2.5 of the other
    revolutions' rms error (they were 6.4, 6.6 and 3.2 × before the end conditions)."""
    from samara_cli.simulate.montecarlo import stage_tables
    from samara_cli.simulate.samples import REALISTIC
    from samara_cli.simulate.truth import simulate_flight

    sample = next(s for s in REALISTIC if s.name == "real_step_3deg_dropouts")
    fl = simulate_flight(dataclasses.replace(sample.spec, seed=13012))
    rv = stage_tables(fl, sample.spec.measurement.input_delay_s)["revolutions"]
    t0, t1 = np.asarray(rv["t_start"]), np.asarray(rv["t_end"])
    pause = t0[1:] - t1[:-1]
    end = int(np.argmax(pause))                          # the revolution before the gap
    assert pause[end] > 3.0 * float(np.median(rv["period"]))
    R = fl.revolutions
    i = np.array([int(np.argmin(np.abs(R["t"] - x))) for x in rv["t"]])
    others = np.ones(len(i), bool)
    others[[0, end, end + 1, len(i) - 1]] = False        # the log's ends and the gap's sides
    for c in ("beta0", "beta1s", "beta1c"):
        err = np.asarray(rv[c]) - R[c][i]
        assert abs(err[end]) < 2.5 * np.sqrt(np.mean(err[others] ** 2)), c
