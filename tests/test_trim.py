"""trim stage: closed-form helical turns (every state known), synthetic revolution series
for the steady-segment logic, and the statistics against statsmodels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.errors import InputError, StageError
from samara_cli.flap import compute_revolutions
from samara_cli.table import Table
from samara_cli.trim import TrimParams, compute_trim, trim_table
from samara_cli.trim_steady import linear_fit, newey_west_se, noise_scale, unsteady_reason, window_tests

from support.helix import G, Helix, helix_kinematics, match

COMBOS = [(1, 1), (1, -1), (-1, 1), (-1, -1)]


@pytest.mark.parametrize("spin,turn", COMBOS)
def test_noiseless_helix_states_equal_closed_form(spin, turn):
    h = Helix(spin=spin, turn=turn, duration_s=5.0, u=1.1, r=0.9, vz=0.06)
    kin, tr = helix_kinematics(h)
    revs, _ = compute_revolutions(kin)
    out, summ = compute_trim(revs)
    i, j = match(out["t"], tr["t"], 1e-6)
    assert len(i) == len(tr["t"])
    eps = (abs(h.psi_dot) / h.rate_hz) ** 2  # relative sampling error of the per-revolution means
    T = float(np.mean(tr["period"]))
    assert np.max(np.abs(out["u"][i] - tr["u"][j])) < h.u * eps
    assert np.allclose(out["w"], -h.vz, atol=1e-12)
    assert np.allclose(out["V"], np.hypot(out["u"], out["w"])) and np.allclose(out["gamma"], np.arctan2(h.vz, out["u"]))
    assert np.max(np.abs(out["psi_cg_dot"] - h.psi_dot)) < eps / T
    assert np.max(np.abs(out["r_turn"] - h.r)) < 2 * h.r * eps
    # Eqs. 14-16 with the aerospace (clockwise-positive) heading rate
    ha = -h.psi_dot
    p0 = -ha * math.sin(h.beta1c)
    q0 = ha * math.cos(h.beta1c) * math.sin(h.beta1s)
    r0 = ha * math.cos(h.beta1c) * math.cos(h.beta1s)
    tol = eps / T + 1e-9
    assert np.allclose(out["p"], p0, atol=tol) and np.allclose(out["q"], q0, atol=tol) and np.allclose(out["r"], r0, atol=tol)
    # Eqs. 17-19 / m, u_dot = w_dot = 0, v = 0
    w0, u0 = -h.vz, tr["u"][j]
    assert np.allclose(out["X"][i], G * math.sin(h.beta1c) + w0 * q0, atol=1e-5)
    assert np.allclose(out["Y"][i], -G * math.cos(h.beta1c) * math.sin(h.beta1s) + u0 * r0 - w0 * p0, atol=1e-5)
    assert np.allclose(out["Z"][i], -G * math.cos(h.beta1c) * math.cos(h.beta1s) - u0 * q0, atol=1e-5)
    # a coordinated turn (tan β1s = u ψ̇/g): bank into the turn, and Y = −w p (the climb term)
    # up to the chord/arc speed difference
    assert np.all(np.sign(out["beta1s"]) == -turn)
    assert np.max(np.abs(out["Y"] + out["w"] * out["p"])) < abs(h.u * r0) * (h.psi_dot * T) ** 2 / 12 + 1e-5
    assert summ["turn"] == ("left (ccw)" if turn > 0 else "right (cw)")
    assert summ["checks"]["turn_direction_agreement"] == 1.0
    assert abs(summ["checks"]["u_vs_psi_cg_dot_r_turn"]["median"]) < 4 * eps
    # the whole flight is one steady segment: trim = the closed form, perturbations ≈ 0
    assert summ["n_segments"] == 1
    seg = summ["segments"][0]
    assert seg["rev_start"] == out["rev"][0] and seg["rev_end"] == out["rev"][-1]
    tv = seg["trim"]
    assert tv["beta0"]["value"] == pytest.approx(h.beta0, abs=1e-10)
    assert tv["beta1s"]["value"] == pytest.approx(h.beta1s, abs=1e-9)
    assert tv["omega"]["value"] == pytest.approx(h.omega, rel=1e-10)
    assert tv["psi_cg_dot"]["value"] == pytest.approx(h.psi_dot, abs=eps / T)
    assert tv["r_turn"]["value"] == pytest.approx(h.r, abs=2 * h.r * eps)
    assert tv["theta0"]["value"] == pytest.approx(h.theta0, abs=1e-12)
    assert seg["eq21"]["g_sin_beta1c0"] == pytest.approx(G * math.sin(h.beta1c))
    assert np.all(out["segment"] == 0)
    for k in ("d_u", "d_w", "d_omega", "d_beta0", "d_beta1c", "d_theta0"):
        assert np.nanmax(np.abs(out[k])) < 1e-6, k


def _series(n=80, seed=0, noise=None):
    """Revolution columns of a steady turn with a smooth excursion in revolutions 25-45."""
    rng = np.random.default_rng(seed)
    T = 0.1
    ts = np.arange(n) * T
    t = ts + T / 2
    bump = np.where((t > 2.5) & (t < 4.5), np.sin(np.pi * (t - 2.5) / 2.0) ** 2, 0.0)
    u = 1.0 + 0.05 * bump
    psid = 0.8 + 0.1 * bump
    psi = np.cumsum(psid * T)
    cols = {
        "rev": np.arange(n), "t": t, "t_start": ts, "t_end": ts + T, "period": np.full(n, T),
        "omega": 60.0 - 2.0 * bump, "beta0": 0.14 + 0.01 * bump, "beta1s": -0.08 - 0.01 * bump,
        "beta1c": 0.03 + 0.005 * bump, "theta0": 0.15 + 0.01 * (bump > 0),
        "vx": u * np.cos(psi), "vy": u * np.sin(psi), "vz": np.full(n, -0.02),
        "psi_cg": psi,
    }
    r = u / psid
    cols["x"] = np.cumsum(cols["vx"] * T)
    cols["y"] = np.cumsum(cols["vy"] * T)
    del r
    cols["z"] = np.cumsum(cols["vz"] * T)
    if noise:
        for k, s in noise.items():
            cols[k] = cols[k] + rng.normal(0, s, n)
    return cols


def test_two_steady_segments_and_perturbations():
    c = _series()
    out, summ = compute_trim(c)
    segs = [(s["rev_start"], s["rev_end"]) for s in summ["segments"]]
    assert len(segs) == 2
    (a0, b0), (a1, b1) = segs
    assert a0 == 0 and 22 <= b0 <= 24 and 45 <= a1 <= 47 and b1 == 79  # bump: t in (2.5, 4.5) = revs 25..44
    tr0 = summ["segments"][0]["trim"]
    assert tr0["u"]["value"] == pytest.approx(1.0, abs=1e-12)
    assert tr0["theta0"]["value"] == pytest.approx(0.15, abs=1e-12)
    # d_x: referenced to the nearest preceding segment; inside the bump, to segment 0
    k = 35
    # d_u: the revolution-mean speed (arc over period), chord speed / sinc(ψ̇ T/2), about its segment mean
    half = 0.5 * np.abs(out["psi_cg_dot"]) * out["period"]
    arc = np.hypot(c["vx"], c["vy"]) * half / np.sin(half)
    assert out["d_u"][k] == pytest.approx(arc[k] - np.mean(arc[a0:b0 + 1]), abs=1e-12)
    assert abs(out["d_u"][k] - (np.hypot(c["vx"][k], c["vy"][k]) - 1.0)) < 1e-3
    assert out["d_theta0"][k] == pytest.approx(0.01)
    assert out["segment"][k] == -1 and out["segment"][0] == 0 and out["segment"][79] == 1
    assert np.all(np.isfinite(out["d_beta0"]))


def test_no_steady_segment_is_a_warning_and_nan_perturbations():
    c = _series()
    ramp = np.linspace(0, 0.05, len(c["t"])) ** 1.5
    c["beta0"] = c["beta0"] + ramp
    out, summ = compute_trim(c)
    assert summ["n_segments"] == 0 and summ["segments"] == []
    warn = [w for w in summ["warnings"] if "no steady segment" in w]
    # the warning says which variable never settles (the ramp in beta0) and what to change
    assert len(warn) == 1 and "beta0 is steady in 0 % of the 10-revolution windows" in warn[0]
    assert "--trim-from/--trim-to" in warn[0] and "--n-sigma" in warn[0]
    assert np.all(out["segment"] == -1)
    for k in ("d_u", "d_w", "d_omega", "d_beta0", "d_beta1c", "d_theta0"):
        assert np.all(np.isnan(out[k]))


def _white_levels(n, seed):
    rng = np.random.default_rng(seed)
    return {k: (rng.normal(0, 1.0, n), 1e-9) for k in ("u", "w", "beta0")}


def test_window_tests_are_the_steady_windows_one_variable_at_a_time():
    n = 400
    t = np.arange(n) * 0.1
    run = np.where(np.arange(n) < 150, 0, 1)
    levels = _white_levels(n, 3)
    # a periodic wobble of 8 noise standard deviations, period 9 revolutions (a turn harmonic):
    # its second differences are part of the noise scale, yet no 10-revolution window passes
    levels["omega"] = (levels["u"][0][::-1] + 8.0 * np.sin(2 * np.pi * np.arange(n) / 9.0), 1e-9)
    tested = window_tests(t, run, levels, {}, 10, 4.0, 2.5)
    in_run, passed = tested.in_run, tested.passed
    assert set(passed) == set(levels) == set(tested.sigma)
    assert np.array_equal(tested.steady, in_run & passed["u"] & passed["w"] & passed["beta0"] & passed["omega"])
    assert in_run.sum() == (150 - 9) + (250 - 9)           # no window across the run change
    assert not passed["omega"].any()
    for k in ("u", "w", "beta0"):                          # white noise: ~1e-4 of windows fail
        assert passed[k][in_run].mean() > 0.99
    reason = unsteady_reason(in_run, passed, 10)
    assert reason.startswith("omega is steady in 0 % of the 10-revolution windows (the other variables in at least")
    assert "never all at once" not in reason


def test_unsteady_reason_names_each_slow_variable_and_a_joint_failure():
    m = 100
    in_run = np.ones(m, bool)
    half = np.arange(m) < 50
    # a and b each steady in half of the windows, never together; c in 30 %
    passed = {"a": half, "b": ~half, "c": np.arange(m) < 30, "d": np.ones(m, bool)}
    assert unsteady_reason(in_run, passed, 12) == ("c is steady in 30 % of the 12-revolution windows "
                                                   "(the other variables in at least 50 %), but never all at once")
    passed["b"] = np.arange(m) < 20
    assert unsteady_reason(in_run, passed, 12) == ("b is steady in 20 % of the 12-revolution windows "
                                                   "(c in 30 %, the other variables in at least 50 %), but never all at once")
    assert unsteady_reason(in_run, {"x": np.zeros(m, bool)}, 10) == "x is steady in 0 % of the 10-revolution windows"
    assert unsteady_reason(np.zeros(m, bool), passed, 10) == "no 10 revolutions in a row without a gap"
    # the windows outside a run do not count
    in_run[60:] = False
    assert unsteady_reason(in_run, {"x": np.arange(m) >= 60, "y": np.ones(m, bool)}, 10) == (
        "x is steady in 0 % of the 10-revolution windows (the other variable in 100 %)")
    # shares are never rounded to 0 or 100 % unless they are: 3 windows in 1000, 996 in 1000
    in_run = np.ones(1000, bool)
    assert unsteady_reason(in_run, {"omega": np.arange(1000) < 3, "u": np.arange(1000) >= 3}, 10) == (
        "omega is steady in under 1 % of the 10-revolution windows (the other variable in over 99 %), "
        "but never all at once")


def _naive_steady(t, run, levels, rates, n_revs, n_sigma, scatter_sigma):
    """The steady windows of DESIGN.md §4 one window at a time, by numpy.polyfit (the line for
    the levels, the quadratic in scaled time for the rates): a second implementation."""
    nw = len(t) - n_revs + 1
    ok = np.array([run[i] == run[i + n_revs - 1] for i in range(nw)])
    for name, (y, rf, sf) in [(k, (v, f, f)) for k, (v, f) in levels.items()] + list(rates.items()):
        sig = noise_scale(y, run)
        for i in range(nw):
            tw, yw = t[i:i + n_revs], y[i:i + n_revs]
            if not np.isfinite(yw).all():
                ok[i] = False
                continue
            span = tw[-1] - tw[0]
            if name in levels:
                coef, res, *_ = np.polyfit(tw, yw, 1, full=True)
                change = coef[0] * span
                sd = sig * span / np.sqrt(((tw - tw.mean()) ** 2).sum())
                dof = n_revs - 2
            else:
                tc = tw - tw.mean()
                h = np.abs(tc).max()
                x = tc / h
                coef, res, *_ = np.polyfit(x, yw, 2, full=True)
                change = 2 * coef[0] * (x[-1] - x[0]) / h
                vand = np.vander(x, 3)
                sd = sig * 2 * np.sqrt(np.linalg.inv(vand.T @ vand)[0, 0]) * (x[-1] - x[0]) / h
                dof = n_revs - 3
            rms = np.sqrt((res[0] if res.size else 0.0) / dof)
            ok[i] &= abs(change) <= max(n_sigma * sd, rf) and rms <= max(scatter_sigma * sig, sf)
    return ok


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_steady_windows_against_a_window_by_window_implementation(seed):
    rng = np.random.default_rng(seed)
    n = 120
    t = np.cumsum(rng.uniform(0.09, 0.11, n))
    run = (np.arange(n) >= 70).astype(np.int64)
    bump = np.where((t > 3) & (t < 5), np.sin(np.pi * (t - 3) / 2) ** 2, 0.0)
    levels = {"u": (1.0 + 0.002 * bump + rng.normal(0, 1e-4, n), 1e-9),
              "omega": (60.0 - 0.5 * bump + rng.normal(0, 0.01, n), 1e-9)}
    levels["u"][0][17] = np.nan
    psi = np.cumsum(0.8 * (1 + 0.05 * bump) * np.diff(t, prepend=0.0)) + rng.normal(0, 1e-3, n)
    rates = {"psi_cg": (psi, 1e-9, 1e-9)}
    ok = window_tests(t, run, levels, rates, 10, 4.0, 2.5).steady
    naive = _naive_steady(t, run, levels, rates, 10, 4.0, 2.5)
    assert ok.any() and not ok.all()
    np.testing.assert_array_equal(ok, naive)


def test_a_given_interval_without_revolutions_and_a_short_log_say_so():
    c = _series()
    _, summ = compute_trim(c, TrimParams(trim_t_start_s=100.0, trim_t_end_s=101.0))
    (w,) = [w for w in summ["warnings"] if "revolutions" in w and "interval" in w]
    assert "no trim, the d_* perturbation columns are NaN" in w
    assert not any("no steady segment" in w for w in summ["warnings"])   # the interval was given
    short = {k: np.asarray(v)[:8] for k, v in c.items()}
    _, summ = compute_trim(short)
    assert any("no steady segment of at least 10 revolutions: only 8 revolutions, fewer than --min-revs 10"
               in w for w in summ["warnings"])


def test_perturbations_before_first_segment_are_nan():
    c = _series()
    c["theta0"] = np.where(c["t"] < 0.8, 0.2, c["theta0"])  # another input for 8 revolutions (< min_revs)
    out, summ = compute_trim(c)
    a = summ["segments"][0]["rev_start"]
    assert a == 8 and np.all(np.isnan(out["d_u"][:a])) and np.all(np.isfinite(out["d_u"][a:]))


def test_given_trim_interval():
    c = _series()
    out, summ = compute_trim(c, TrimParams(trim_t_start_s=0.5, trim_t_end_s=1.5))
    assert summ["segment_detection"] == "given interval"
    s = summ["segments"][0]
    assert (s["rev_start"], s["rev_end"]) == (5, 14)
    assert np.all(np.isnan(out["d_u"][:5])) and out["segment"][5] == 0 and out["segment"][15] == -1


def test_steady_detection_with_noise_and_a_gap():
    sig = {"beta0": 4e-4, "beta1s": 6e-4, "beta1c": 6e-4, "omega": 0.01, "vx": 1.3e-3, "vy": 1.3e-3, "vz": 1.5e-3,
           "psi_cg": 1.3e-3}
    c = _series(n=120, seed=2, noise=sig)
    # a long pause after revolution 100: a new run, windows do not cross it
    for k in ("t", "t_start", "t_end"):
        c[k] = c[k] + np.where(np.arange(120) > 100, 5.0, 0.0)
    out, summ = compute_trim(c)
    segs = [(s["rev_start"], s["rev_end"]) for s in summ["segments"]]
    assert summ["runs"] == 2
    assert segs[0][0] <= 1 and 18 <= segs[0][1] <= 25
    assert any(a >= 44 and b == 100 for a, b in segs) and any(a == 101 and b == 119 for a, b in segs)
    # noise scales found from the data, close to the injected ones
    assert summ["noise"]["beta0"] == pytest.approx(4e-4, rel=0.35)
    assert summ["noise"]["omega"] == pytest.approx(0.01, rel=0.35)


def test_linear_fit_and_hac_match_statsmodels():
    import statsmodels.api as sm  # a dev dependency: its absence is a broken environment, not a skip
    rng = np.random.default_rng(0)
    x = rng.uniform(0.8, 1.6, 200)
    y = 0.9 / x + rng.normal(0, 0.02, 200)
    y[5] = np.nan
    fit = linear_fit(x, y)
    ok = np.isfinite(y)
    res = sm.OLS(y[ok], sm.add_constant(x[ok])).fit()
    assert fit["slope"] == pytest.approx(res.params[1], rel=1e-10)
    assert fit["intercept"] == pytest.approx(res.params[0], rel=1e-10)
    assert fit["slope_se"] == pytest.approx(res.bse[1], rel=1e-8)
    assert fit["intercept_se"] == pytest.approx(res.bse[0], rel=1e-8)
    assert fit["r2"] == pytest.approx(res.rsquared, rel=1e-10) and fit["n"] == 199
    # Newey-West standard error of a mean = statsmodels HAC (Bartlett, no small-sample correction)
    e = np.convolve(rng.normal(0, 1, 300), [1.0, 0.6, 0.3], mode="same")
    for lags in (0, 1, 3, 6):
        r = sm.OLS(e, np.ones(300)).fit(cov_type="HAC", cov_kwds={"maxlags": lags, "use_correction": False})
        assert newey_west_se(e, lags) == pytest.approx(r.bse[0], rel=1e-10)
    assert linear_fit(np.ones(5), np.arange(5.0)) is None


def test_noise_scale_and_false_alarm_rate_on_white_noise():
    rng = np.random.default_rng(7)
    n = 20000
    y = rng.normal(0, 0.3, n)
    run = np.zeros(n, np.int64)
    # 25th percentile estimator: relative standard error ≈ 1.1/sqrt(n)
    assert noise_scale(y, run) == pytest.approx(0.3, rel=5 * 1.1 / math.sqrt(n))
    # steady windows on pure noise: a window fails a variable with probability
    # P(|N(0,1)| > 4) + P(chi2_8/8 > 2.5²) ≈ 6.3e-5 + 4e-8; seven variables
    t = np.arange(n) * 0.1
    levels = {f"v{k}": (rng.normal(0, 1.0, n), 1e-9) for k in range(7)}
    ok = window_tests(t, run, levels, {}, 10, 4.0, 2.5).steady
    p_fail = 1 - (1 - 6.4e-5) ** 7
    assert 1 - ok.mean() < p_fail + 5 * math.sqrt(p_fail * 10 / len(ok))  # windows overlap: ~10x fewer independent


def test_errors_and_table():
    c = _series()
    with pytest.raises(InputError, match="psi_cg"):
        compute_trim({k: v for k, v in c.items() if k != "psi_cg"})
    with pytest.raises(StageError, match="too few"):
        compute_trim({k: np.asarray(v)[:2] for k, v in c.items()})
    with pytest.raises(InputError, match="time order"):
        compute_trim({k: np.asarray(v)[::-1] for k, v in c.items()})
    with pytest.raises(InputError, match="revolutions table"):
        trim_table(Table({"t": c["t"]}, meta={"stage": "velocity"}))
    tab = trim_table(Table(c, meta={"stage": "revolutions"}))
    assert tab.stage == "trim" and tab.units["d_u"] == "m/s" and tab.units["X"] == "m/s^2"
    assert tab["segment"].dtype == np.int64 and tab.parameters["min_revs"] == 10
    with pytest.raises(ValueError):
        TrimParams(trim_t_start_s=1.0)
