"""Colored-residual bounds of output error that never fall back to white silently, and the
choice between whole records and multiple shooting.

- AR(1) noise with coefficient 0.99 (residuals near a unit root, as real flight data): the
  residual autoregression is rejected, the all-lag double sum is used and named, and its
  standard errors match the Monte Carlo spread (the Cramér–Rao bound does not).
- The real Twin Otter longitudinal manoeuvre (../shared/reference/twin-otter-lon, skipped when
  absent): the corrected/Cramér–Rao ratio equals that of an all-lag sandwich computed here
  independently (scipy simulation, finite-difference Jacobian, dense block-Toeplitz double sum).
- Whole records for a model whose free simulation stays bounded, segments set by the unstable
  mode otherwise, and model.json says which and why.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from samara_cli.sysid import SysidParameters, identify, parse_model
from samara_cli.sysid.identify import shooting_plan
from samara_cli.sysid.oe_bounds import CORRECTION_ALL_LAGS, CORRECTION_AR, MAX_RADIUS, choose_autoregression
from samara_cli.sysid.output_error import OEOptions, output_error, segment_length
from samara_cli.sysid.statespace import structure
from samara_cli.table import Table

FIRST_ORDER = {"model": {"time": "t", "states": ["x"], "inputs": ["u"]},
               "equations": {"x": {"bias": True, "terms": {"a": "x", "b": "u"}}}}
LON = {"model": {"time": "t", "states": ["alpha", "q"], "inputs": ["de"]},
       "equations": {"alpha": {"bias": True, "terms": {"Z_alpha": "alpha", "Z_q": "q", "Z_de": "de"}},
                     "q": {"bias": True, "terms": {"M_alpha": "alpha", "M_q": "q", "M_de": "de"}}}}


def _ar1(rng, n, rho, burn=2000):
    from scipy.signal import lfilter

    return lfilter([np.sqrt(1 - rho ** 2)], [1.0, -rho], rng.normal(size=n + burn))[burn:]


def test_near_unit_root_autoregression_is_rejected_not_white():
    """Akaike's criterion on the autocovariance of an AR(1) of 0.995 wants order 1, radius
    0.995 ≥ MAX_RADIUS: the admissible fit is white, and the choice says it was rejected; an AR(1)
    of 0.6 is accepted as such."""
    acov = np.array([[[0.995 ** k]] for k in range(6)])
    c = choose_autoregression(acov, 1000, 5)
    assert c.A.shape[0] == 0 and c.rejected_order == 1 and c.rejected_radius == pytest.approx(0.995)
    assert c.rejected_radius >= MAX_RADIUS
    ok = choose_autoregression(np.array([[[0.6 ** k]] for k in range(6)]), 1000, 5)
    assert ok.A.shape[0] == 1 and ok.rejected_order is None


def test_ar1_099_monte_carlo_all_lag_bounds():
    """First-order model, random binary input, output noise AR(1) with coefficient 0.99 (the
    correlation time is 100 samples of a 500-sample record): over 80 flights the corrected
    standard errors (the all-lag double sum when the autoregression is rejected) match the
    empirical spread of the estimates within 20 %; the Cramér–Rao bound of the pole is ~3 times
    too small. The scipy ZOH simulator is independent of the engine."""
    from scipy.signal import cont2discrete, dlsim

    st = structure(parse_model(FIRST_ORDER))
    dt, n, a, b = 0.02, 500, -8.0, 5.0
    sysd = cont2discrete((np.array([[a]]), np.array([[b, 1.0]]), np.eye(1), np.zeros((1, 2))), dt)[:4]
    rng = np.random.default_rng(0)
    est, se, sec, kinds = [], [], [], []
    for _ in range(80):
        u = np.repeat(rng.choice([-1.0, 1.0], size=n), rng.integers(1, 5, size=n))[:n]
        _, y, _ = dlsim((*sysd, dt), np.column_stack([u, np.full(n, 0.1)]), x0=[0.1])
        z = y + 0.1 * _ar1(rng, n, 0.99)[:, None]
        r = output_error(st, dt, [u[:, None]], [z], np.array([0.9 * a, 1.1 * b]), OEOptions(hold="zoh"))
        assert r.converged and r.noise_model is not None
        est.append(r.theta[:2])
        se.append(r.se[:2])
        sec.append(r.se_colored[:2])
        kinds.append(r.noise_model.correction)
        if r.noise_model.correction == CORRECTION_ALL_LAGS:
            assert r.noise_model.rejected and "rejected" in r.noise_model.method
            np.testing.assert_allclose(r.cov_colored, r.cov_colored_all_lags)
    est = np.array(est)
    sd = est.std(axis=0, ddof=1)
    ratio_c = np.sqrt(np.mean(np.square(sec), axis=0)) / sd
    ratio_w = np.sqrt(np.mean(np.square(se), axis=0)) / sd
    cover = np.mean(np.abs(est - [a, b]) <= 2 * np.array(sec), axis=0)
    print(f"AR(1) 0.99: corrected s.e. / empirical sd {ratio_c}, Cramér–Rao {ratio_w}, coverage ±2 s.e. {cover}, "
          f"all-lag fallback in {kinds.count(CORRECTION_ALL_LAGS)} of 80")
    assert kinds.count(CORRECTION_ALL_LAGS) >= 30           # often rejected (near a unit root)
    assert set(kinds) <= {CORRECTION_ALL_LAGS, CORRECTION_AR}
    assert np.all(np.abs(ratio_c - 1) < 0.2), ratio_c
    assert ratio_w[0] < 0.5                                  # white bound of the pole: far too small
    assert np.all(cover >= 0.88)


def _lon_data(shared_dir):
    import pyarrow.csv as pcsv

    tab = pcsv.read_csv(shared_dir / "reference" / "twin-otter-lon" / "twin_otter_lon.csv")
    return {k: tab.column(k).to_numpy() for k in tab.column_names}


def test_twin_otter_lon_corrected_ratio_matches_independent_all_lag_sandwich(shared_dir):
    from scipy.signal import cont2discrete, dlsim

    d = _lon_data(shared_dir)
    dt = float(np.median(np.diff(d["t"])))
    u, z = d["de"][:, None], np.column_stack([d["alpha"], d["q"]])
    st = structure(parse_model(LON))
    r = output_error(st, dt, [u], [z], np.array([-1.5, 1.0, -0.1, -5.2, -2.6, -7.8]), OEOptions(hold="zoh"))
    assert r.converged and r.noise_model is not None
    assert r.noise_model.correction == CORRECTION_ALL_LAGS and r.noise_model.rejected
    lag1 = [np.corrcoef(v[1:], v[:-1])[0, 1] for v in r.residuals[0].T]
    assert min(lag1) > 0.95                                  # real flight data: near a unit root

    # independent: scipy simulation of the estimate, Jacobian by central differences over every
    # parameter (structural, equation biases, initial state)
    def sim(p):
        A = np.array([[p[0], p[1]], [p[3], p[4]]])
        B = np.array([[p[2], 1.0, 0.0], [p[5], 0.0, 1.0]])
        sysd = cont2discrete((A, B, np.eye(2), np.zeros((2, 3))), dt)[:4]
        return dlsim((*sysd, dt), np.column_stack([u[:, 0], np.full(len(u), p[6]), np.full(len(u), p[7])]),
                     x0=p[8:10])[1]

    p_hat = np.concatenate([r.theta, r.x0[0]])
    v = z - sim(p_hat)
    np.testing.assert_allclose(v, r.residuals[0], atol=1e-6 * np.abs(z).max())
    N, q, K = len(v), 2, len(p_hat)
    J = np.empty((N, q, K))
    for k in range(K):
        h = 1e-6 * max(abs(p_hat[k]), 1e-3)
        pp, pm = p_hat.copy(), p_hat.copy()
        pp[k] += h
        pm[k] -= h
        J[..., k] = (sim(pp) - sim(pm)) / (2 * h)
    Rinv = np.diag(1.0 / np.mean(v ** 2, axis=0))
    W = np.einsum("ab,nbk->nak", Rinv, J).reshape(N * q, K)
    M = J.reshape(N * q, K).T @ W
    # the biased, non-demeaned residual autocorrelation over every lag, as a dense block-Toeplitz matrix
    r_k = np.array([v[k:].T @ v[:N - k] for k in range(N)]) / N          # r(k) = (1/N) Σ v(n+k) v(n)ᵀ
    lag = np.arange(N)[:, None] - np.arange(N)[None, :]
    Sig = np.where((lag >= 0)[..., None, None], r_k[np.abs(lag)], np.swapaxes(r_k[np.abs(lag)], -1, -2))
    Sig = Sig.transpose(0, 2, 1, 3).reshape(N * q, N * q)
    Mi = np.linalg.inv(M)
    sand = Mi @ (W.T @ Sig @ W) @ Mi
    ratio_ref = np.sqrt(np.diag(sand) / np.diag(Mi))[:8]
    ratio = (r.se_colored / r.se)[:8]
    print("Twin Otter lon: corrected / CR", np.round(ratio, 2), "independent all-lag sandwich", np.round(ratio_ref, 2))
    assert np.all(ratio_ref > 2.0)                           # the coloring matters here
    np.testing.assert_allclose(ratio, ratio_ref, rtol=0.25)


def test_twin_otter_lon_model_json_names_method_and_shooting(shared_dir):
    """Through identify, as model.json stores it: the correction is named (and is the method of
    the corrected covariance), the records are simulated whole, and the reason is given."""
    from samara_cli.sysid.result import IdentificationResult, validate

    d = _lon_data(shared_dir)
    res = identify([Table(d)], parse_model(LON), SysidParameters(stepwise=False))
    doc = res.to_dict()
    validate(doc)
    oe = IdentificationResult.from_json(json.dumps(doc)).oe
    assert oe is not None
    rm = oe.solver.residual_model
    assert rm.correction == CORRECTION_ALL_LAGS and rm.rejected and "spectral radius" in rm.rejected
    assert oe.covariance_corrected_method == rm.method and "m_colores" in rm.method
    assert oe.solver.shooting.startswith("whole records") and len(oe.solver.segments) == 1
    assert oe.solver.shooting_reason is not None and oe.solver.shooting_reason.startswith("whole records")
    ratio = [p.se_corrected / p.se for p in oe.parameters.values()]
    assert min(ratio) > 2.0


def test_shooting_plan_whole_records_or_doubling_time():
    params = SysidParameters()
    dt = 0.1
    stable = np.array([[-1.0, 0.5], [0.0, -0.2]])
    plan = shooting_plan(stable, dt, params, 2, 2000)
    assert plan.segment_samples is None and "stays bounded" in plan.reason
    # slowly divergent: growth e^0.5 over the 10 s record (below max_growth 10): whole records
    slow = np.array([[0.05, 0.0], [0.0, -1.0]])
    assert shooting_plan(slow, dt, params, 2, 101).segment_samples is None
    # the same mode over a 100 s record grows by e^5: segments of log(10)/σ s
    plan = shooting_plan(slow, dt, params, 2, 1001)
    assert plan.segment_samples == min(segment_length(slow, dt, 10.0, 10), params.max_segment_samples)
    assert "diverges" in plan.reason and "time to double 13.9 s" in plan.reason
    fast = np.array([[0.9, 0.0], [0.0, -1.0]])
    plan = shooting_plan(fast, dt, params, 2, 1001)
    assert plan.segment_samples == int(np.floor(np.log(10.0) / 0.9 / dt)) + 1
    # asked for explicitly
    assert shooting_plan(fast, dt, SysidParameters(segment_s=0.0), 2, 1001).segment_samples is None
    assert shooting_plan(stable, dt, SysidParameters(segment_s=5.0), 2, 1001).segment_samples == 50


def test_stable_flights_use_whole_records_unstable_use_segments():
    """The default model with stable parameters over 300-sample records: whole records (the
    answer equals ``segment_s = 0``'s); Table 2's unstable model: segments."""
    from samara_cli.sysid.model_file import default_model

    from support.sysid_cases import DT, STATES, TABLE2_OE, sim_record, trim_tables

    tabs = trim_tables(n_records=2, n=300, seed=3, noise=0.02)

    m = parse_model({**_point_model(default_model())})
    auto = identify(tabs, m, SysidParameters(stepwise=False, iv_lags=0))
    whole = identify(tabs, m, SysidParameters(stepwise=False, iv_lags=0, segment_s=0.0))
    oa, ow = auto.oe, whole.oe
    assert oa is not None and ow is not None
    assert len(oa.solver.segments) == 2 and oa.solver.shooting_reason.startswith("whole records")
    assert auto.simulation is not None and auto.simulation.equation_error_segment_samples is None
    for k, p in oa.parameters.items():
        assert p.estimate == pytest.approx(ow.parameters[k].estimate, rel=1e-6, abs=1e-9)
    # Table 2 as printed (X_u > 0): the start's free simulation diverges over 8 s records
    st = structure(default_model())
    A, B, _, _ = st.matrices(np.array([TABLE2_OE[k] for k in st.names]))
    rng = np.random.default_rng(4)
    utabs = []
    for _ in range(3):
        u, y, _ = sim_record(A, B[:, 0], 80, rng, 0.01)
        utabs.append(Table({"t": np.arange(80) * DT, "d_theta0": u[:, 0],
                            **{f"d_{s}": y[:, i].copy() for i, s in enumerate(STATES)}}))
    res = identify(utabs, m, SysidParameters(stepwise=False, iv_lags=0))
    assert res.oe is not None and res.simulation is not None
    reason = res.oe.solver.shooting_reason
    assert reason is not None and reason.startswith("multiple shooting") and "time to double" in reason
    assert len(res.oe.solver.segments) > 3 and res.oe.solver.shooting.startswith("multiple shooting")
    assert res.simulation.equation_error_segment_samples is not None


def _point_model(model):
    """The default model's structure as point samples with white noise (trim_tables' data)."""
    eqs = {e.name: {"bias": True, "terms": {t.name: t.regressor for t in e.estimated_terms}} for e in model.equations}
    return {"model": {"time": "t", "states": list(model.states), "inputs": list(model.inputs)},
            "columns": {**{s: f"d_{s}" for s in model.states}, **{i: f"d_{i}" for i in model.inputs}},
            "equations": eqs}
