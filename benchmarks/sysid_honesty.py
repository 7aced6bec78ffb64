"""The Monte Carlo honesty checks of ``samara sysid``'s error bounds (part of
``benchmarks/bench_sysid.py``, which runs them and documents the flights).

- :func:`monte_carlo`: point samples, white or AR(1) colored measurement noise, output error
  and equation error through :func:`samara_cli.sysid.identify`.
- :func:`monte_carlo_averaged`: revolution means with differenced noise (the shipped model),
  stable, or Table 2's unstable model under a stabilising loop.
- :func:`linearised_bias`: the bias of the output-error colored-residual variance estimates
  where the estimator is exactly linear in the noise.
- :func:`monte_carlo_regression`: equation-error bounds where least squares is unbiased.
- :func:`monte_carlo_first_order`: output error of a first-order model with residuals near a
  unit root (AR(1) 0.99, as real flight data), where the residual autoregression is rejected
  and the all-lag double sum is used.

Each reports, per parameter, the fraction of estimates within ±2 standard errors of the
truth and the mean standard error over the empirical sd of the estimates
(:func:`coverage_stats`).
"""

from __future__ import annotations

import time

import numpy as np
from bench_sysid import (
    AMP,
    DT,
    NOISE_REL,
    TRUTH,
    flight_tables,
    point_model,
    simulate_record,
    stabilising_gain,
)

from samara_cli.simulate.averaged import averaged_record, averaged_table


class capture_output_error:
    """Context manager: every :class:`OEResult` that ``identify`` computes is appended to
    ``self.results`` (for what model.json does not carry: SIDPAC's all-lag bounds and the
    residual model of the correction)."""

    def __enter__(self):
        import samara_cli.sysid.output_error as oe

        self.results, self.calls, self._mod, self._orig = [], [], oe, oe.output_error

        def wrapped(*a, **k):
            res = self._orig(*a, **k)
            self.results.append(res)
            self.calls.append((a, k))
            return res

        oe.output_error = wrapped
        return self

    def __exit__(self, *exc):
        self._mod.output_error = self._orig
        return False

    def gain_from_truth(self, truth_structural) -> float:
        """Negative log-likelihood of the last estimate minus that of the same fit started from
        the truth (structural parameters; biases and initial states as before). Positive: the
        solver stopped short of an optimum it could reach (a diagnostic, not a method). NaN
        when the two fits end on different shooting segments (the segment length follows the
        estimate), whose likelihoods do not compare."""
        a, k = self.calls[-1]
        a = list(a)
        a[4] = np.asarray(truth_structural, float)
        res = self._orig(*a, **dict(k, starts=()))
        if list(res.segments) != list(self.results[-1].segments):
            return float("nan")
        return float(self.results[-1].cost - res.cost)


def coverage_stats(E, S, SC, truth, names, SA=None) -> dict:
    """Per-parameter honesty of the bounds over flights: estimates E, conventional S,
    corrected SC (and SIDPAC's all-lag SA) standard errors, (flights, parameters).

    ``se_over_sd_*``: mean standard error / empirical sd of the estimates (1 when honest);
    ``..._robust``: over 1.4826 × the median absolute deviation instead (insensitive to a few
    outlying flights); ``mean_z2``: mean of ((estimate − truth)/se)² (1 when honest);
    ``worst_flight``: the flight of largest mean z² and the ratios without it."""
    err = np.abs(E - truth)
    sd = E.std(axis=0, ddof=1)
    mad = 1.4826 * np.median(np.abs(E - np.median(E, axis=0)), axis=0)
    z2 = ((E - truth) / SC) ** 2
    worst = int(np.argmax(z2.mean(axis=1)))
    keep = np.arange(len(E)) != worst
    per = {}
    for k, name in enumerate(names):
        d = {"within_2se_corrected": round(float(np.mean(err[:, k] <= 2 * SC[:, k])), 3),
             "within_2se_conventional": round(float(np.mean(err[:, k] <= 2 * S[:, k])), 3),
             "bias_over_sd": round(float((E[:, k].mean() - truth[k]) / sd[k]), 3),
             "empirical_sd": float(sd[k]), "mean_se": float(S[:, k].mean()),
             "mean_se_corrected": float(SC[:, k].mean()),
             "se_over_sd_corrected": round(float(SC[:, k].mean() / sd[k]), 3),
             "se_over_sd_conventional": round(float(S[:, k].mean() / sd[k]), 3),
             "se_over_sd_corrected_robust": round(float(SC[:, k].mean() / mad[k]), 3),
             "se_over_sd_corrected_without_worst_flight": round(float(SC[keep, k].mean() / E[keep, k].std(ddof=1)), 3),
             "mean_z2_corrected": round(float(z2[:, k].mean()), 3)}
        if SA is not None:
            d["within_2se_all_lags"] = round(float(np.mean(err[:, k] <= 2 * SA[:, k])), 3)
            d["se_over_sd_all_lags"] = round(float(SA[:, k].mean() / sd[k]), 3)
        per[name] = d
    out = {"per_parameter": per,
           "mean_within_2se_corrected": round(float(np.mean(err <= 2 * SC)), 3),
           "mean_within_2se_conventional": round(float(np.mean(err <= 2 * S)), 3),
           "median_se_over_sd_corrected": round(float(np.median([v["se_over_sd_corrected"] for v in per.values()])), 3),
           "median_se_over_sd_corrected_robust": round(float(np.median([v["se_over_sd_corrected_robust"]
                                                                         for v in per.values()])), 3),
           "mean_z2_corrected": round(float(z2.mean()), 3),
           "worst_flight": {"index": worst, "mean_z2": round(float(z2[worst].mean()), 2),
                            "mean_z2_others": round(float(z2[keep].mean()), 3)}}
    if SA is not None:
        out["mean_within_2se_all_lags"] = round(float(np.mean(err <= 2 * SA)), 3)
    return out


def _method(doc, name: str):
    """The method's result of an IdentificationResult (output error skipped: an error here)."""
    m = doc.method(name)
    if m is None:
        raise RuntimeError(f"{name} skipped: {doc.skipped(name)}")
    return m


def _num(x) -> float:
    """A standard error of the typed result as a float (None, infinite: NaN)."""
    return float("nan") if x is None else float(x)


def _order(res) -> int:
    """Order of the residual model of an OEResult."""
    assert res.noise_model is not None
    return res.noise_model.order


def _oe_arrays(res, st_names, names):
    """Estimate, SE, corrected SE, all-lag SE of an OEResult in ``names`` order."""
    idx = [list(st_names).index(k) for k in names]
    sa = np.sqrt(np.diag(res.cov_colored_all_lags))
    return res.theta[idx], res.se[idx], res.se_colored[idx], sa[idx]


def monte_carlo(flights: int = 100, rho: float = 0.0, records: int = 2, n: int = 200, seed: int = 7) -> dict:
    """Coverage of ±2 standard errors over simulated flights, per parameter and method."""
    from samara_cli.sysid import SysidParameters, identify
    from samara_cli.sysid.statespace import structure

    model = point_model()
    names = list(model.parameters)
    st_names = structure(model).names
    truth = np.array([TRUTH[k] for k in names])
    rng = np.random.default_rng(seed)
    est = {"equation_error": [], "output_error": []}
    se = {"equation_error": [], "output_error": []}
    sec = {"equation_error": [], "output_error": []}
    sea, orders, kinds = [], [], []
    converged = 0
    t0 = time.perf_counter()
    for _ in range(flights):
        with capture_output_error() as cap:
            doc = identify(flight_tables(rng, records, n, rho=rho), model, SysidParameters(stepwise=False, input_hold="zoh"))
        converged += bool(doc.oe is not None and doc.oe.solver.converged)
        for m in est:
            p = _method(doc, m).parameters
            est[m].append([p[k].estimate for k in names])
            se[m].append([_num(p[k].se) for k in names])
            sec[m].append([_num(p[k].se_corrected) for k in names])
        sea.append(_oe_arrays(cap.results[-1], st_names, names)[3])
        orders.append(_order(cap.results[-1]))
        kinds.append(str(cap.results[-1].noise_model.correction))
    wall = time.perf_counter() - t0
    out = {"flights": flights, "records_per_flight": records, "samples_per_record": n, "dt_s": DT,
           "noise": {"relative_std": NOISE_REL, "ar1_rho": rho}, "oe_converged": converged,
           "wall_s": round(wall, 2), "truth": dict(zip(names, truth.tolist(), strict=True)),
           "oe_residual_model_orders": np.bincount(orders).tolist(),
           "oe_corrections": {k: kinds.count(k) for k in sorted(set(kinds))}}
    for m in est:
        out[m] = coverage_stats(np.array(est[m]), np.array(se[m]), np.array(sec[m]), truth, names,
                                np.array(sea) if m == "output_error" else None)
    return out


def monte_carlo_averaged(flights: int = 100, records: int = 2, n: int = 200, seed: int = 11,
                         unstable: bool = False, check_optimum: bool = True) -> dict:
    """Coverage on revolution means with differenced noise on u, w, Ω (the shipped model, as the
    trim stage gives the data): exact interval means for an input constant over each interval;
    input hold "zoh" (exact for these flights). ``unstable``: Table 2's own model under a
    stabilising loop (closed-loop data, multiple shooting). ``check_optimum``: also fit every
    flight from the truth and report how much likelihood that start gains over the estimate
    (``truth_start_gain``: a solver stopping short shows there; it found 6.3 in one flight and
    > 0.05 in 42 of 100 before the weak-direction fix of the output-error iteration)."""
    from samara_cli.sysid import SysidParameters, default_model, identify
    from samara_cli.sysid.statespace import structure

    model = default_model()
    names = list(model.parameters)
    tr = dict(TRUTH, X_u=0.8978) if unstable else TRUTH
    truth = np.array([tr[k] for k in names])
    st = structure(model)
    A, B, _, _ = st.matrices(truth)
    K = stabilising_gain(A, B[:, 0]) if unstable else None
    rng = np.random.default_rng(seed)
    est, se, sec, sea, orders, converged, gains = [], [], [], [], [], 0, []
    t0 = time.perf_counter()
    for _ in range(flights):
        tabs = []
        for _ in range(records):
            lev = np.repeat(rng.choice([-1.0, 1.0], size=n) * AMP, rng.integers(3, 9, size=n))[:n]
            x0 = rng.normal(size=5) * np.array([0.02, 0.02, 0.3, 0.002, 0.002])
            u, means = averaged_record(A, B[:, 0], lev, feedback=K, x0=x0)
            tabs.append(averaged_table(u, means, rng, scale=1.0 if unstable else 3.0))
        with capture_output_error() as cap:
            doc = identify(tabs, model, SysidParameters(stepwise=False, input_hold="zoh"))
        converged += bool(doc.oe is not None and doc.oe.solver.converged)
        p = _method(doc, "output_error").parameters
        est.append([p[k].estimate for k in names])
        se.append([_num(p[k].se) for k in names])
        sec.append([_num(p[k].se_corrected) for k in names])
        sea.append(_oe_arrays(cap.results[-1], st.names, names)[3])
        orders.append(_order(cap.results[-1]))
        if check_optimum:
            tc = time.perf_counter()
            gains.append(cap.gain_from_truth(np.array([tr[k] for k in st.names])))
            t0 += time.perf_counter() - tc          # the check is not part of the wall time
    extra = {}
    if check_optimum:
        g = np.array(gains)
        ok = np.isfinite(g)
        g = g[ok] if ok.any() else np.zeros(1)
        extra["truth_start_gain"] = {"flights_compared": int(ok.sum()),
                                     "mean": round(float(g.mean()), 4), "max": round(float(g.max()), 4),
                                     "min": round(float(g.min()), 4),
                                     "flights_over_0.01": int(np.sum(g > 0.01)), "flights_over_0.05": int(np.sum(g > 0.05))}
    return {**extra, "flights": flights, "records_per_flight": records, "revolutions_per_record": n, "dt_s": DT,
            "model": "Table 2 (unstable) under a stabilising loop" if unstable else "Table 2 with X_u < 0 (stable)",
            "noise": "differenced on u, w, omega; white on beta0, beta1c (the sample logs' levels"
                     + (")" if unstable else " x 3)"),
            "oe_converged": converged, "wall_s": round(time.perf_counter() - t0, 2),
            "oe_residual_model_orders": np.bincount(orders).tolist(),
            "output_error": coverage_stats(np.array(est), np.array(se), np.array(sec), truth, names, np.array(sea))}


def linearised_bias(case: str = "white", draws: int = 200, seed: int = 21) -> dict:
    """Bias of the output-error colored-residual variance estimates in the linearised problem,
    where the estimator is exactly linear in the noise: one flight (2 records × 200 samples,
    sensitivities at the estimate), noise e drawn from a known stationary Σ, residuals
    v̂ = (I − H)e with H = Z(ZᵀR⁻¹Z)⁻¹ZᵀR⁻¹ over every global and local parameter (dense, an
    independent projection), and the mean over draws of each variance estimate divided by the
    true variance M⁻¹[Σ S̃ᵀR⁻¹ Σ R⁻¹S̃]M⁻¹. ``case``: "white" (point samples, white noise),
    "ar1" (point samples, AR(1) ρ = 0.8 on every output), "averaged" (revolution means,
    differenced noise on u, w, Ω: white in the whitened form)."""
    from samara_cli.sysid.oe_bounds import residual_model, segment_index, toeplitz_form
    from samara_cli.sysid.oe_linalg import noise_covariance, schur_solve
    from samara_cli.sysid.oe_problem import SegmentProblem, effective_sensitivities, normal_blocks
    from samara_cli.sysid.options import OEOptions
    from samara_cli.sysid.output_error import output_error
    from samara_cli.sysid.regression import colored_sandwich
    from samara_cli.sysid.statespace import structure

    average = case == "averaged"
    rho = 0.8 if case == "ar1" else 0.0
    model = default_model_for(average)
    st = structure(model)
    truth = np.array([TRUTH[k] for k in st.names])
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(seed)
    ins, outs = [], []
    for _ in range(2):
        if average:
            lev = np.repeat(rng.choice([-1.0, 1.0], size=200) * AMP, rng.integers(3, 9, size=200))[:200]
            u, means = averaged_record(A, B[:, 0], lev, x0=rng.normal(size=5) * np.array([0.02, 0.02, 0.3, 0.002, 0.002]))
            tab = averaged_table(u, means, rng)
            ins.append(u[:, None])
            outs.append(np.column_stack([tab[f"d_{v}"] for v in ("u", "w", "omega", "beta0", "beta1c")]))
        else:
            u, y = simulate_record(A, B[:, 0], 200, rng)
            ins.append(u[:, None])
            outs.append(y)
    diff = [o.noise == "differenced" for o in model.outputs]
    res = output_error(st, DT, ins, outs, truth, OEOptions(average=average, differenced=tuple(diff)))
    P = SegmentProblem(st, DT, ins, outs, res.segments, "zoh", None, average, diff)
    g = res.theta
    V, sens = P.simulate(g, P.with_offsets(g, res.x0_boundary), jac=True)[2:]
    R = noise_covariance(V, P.N, False, np.zeros(5))
    Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, R)
    Sch, G = schur_solve(Mgg, Mgl, Mll, ggq, glq, 0.0)[2:]
    C = np.linalg.inv(Sch)
    Ri = np.linalg.inv(R)
    W_list = P.per_record(np.einsum("ab,slbk->slak", Ri, effective_sensitivities(P, sens, G)))
    lens = [len(w) for w in W_list]
    # the true noise autocovariance (whitened form) and its dense covariance
    sd = np.sqrt(np.diag(R))
    acf = (rho ** np.arange(max(lens)))[:, None, None] * np.diag(sd ** 2)[None] if rho else np.diag(sd ** 2)[None]
    true = np.diag(C @ sum(toeplitz_form(W, acf) for W in W_list) @ C)
    Z = np.zeros((P.S, P.L, 5, P.Kg + P.S * P.nl))
    Z[..., :P.Kg] = np.swapaxes(sens.Jg, 0, 1)
    for s in range(P.S):   # over segments: each segment's local columns
        Z[s, :, :, P.Kg + s * P.nl:P.Kg + (s + 1) * P.nl] = sens.Jl[:, s] * P.mask[s][:, None, None]
    Zf = np.concatenate([z.reshape(-1, Z.shape[-1]) for z in P.per_record(Z)])
    w = np.tile(np.diag(Ri), len(Zf) // 5)
    H = Zf @ np.linalg.solve(Zf.T @ (Zf * w[:, None]), (Zf * w[:, None]).T)
    Lc = []
    for n in lens:   # over records: Cholesky factor of the stationary covariance
        k = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        Lc.append(np.linalg.cholesky(np.kron(rho ** k if rho else np.eye(n), np.diag(sd ** 2))))
    dof = P.N * 5 / (P.N * 5 - (P.Kg + P.S * P.nl))
    idx = segment_index(P)
    acc = {"all_lags_residuals": 0.0, "all_lags_noise": 0.0, "autoregressive_residuals": 0.0}
    orders = []
    for _ in range(draws):
        e = np.concatenate([(L @ rng.standard_normal(L.shape[0])).reshape(-1, 5) for L in Lc])
        v = e - (H @ e.ravel()).reshape(-1, 5)
        split = np.cumsum(lens)[:-1]
        acc["all_lags_residuals"] += dof * np.diag(C @ colored_sandwich(W_list, np.split(v, split), P.N) @ C)
        acc["all_lags_noise"] += np.diag(C @ colored_sandwich(W_list, np.split(e, split), P.N) @ C)
        m = residual_model(P, sens, v[idx] * P.mask[..., None], R, (Mgg, Mgl, Mll))
        orders.append(m.order)
        acc["autoregressive_residuals"] += np.diag(C @ sum(toeplitz_form(W, m.acf) for W in W_list) @ C)
    out = {"case": case, "draws": draws, "parameters_fitted": int(P.Kg + P.S * P.nl), "samples": int(P.N),
           "residual_model_orders": np.bincount(orders).tolist()}
    for k, a in acc.items():
        r = a / draws / true
        out[k] = {"min": round(float(r[:13].min()), 3), "median": round(float(np.median(r[:13])), 3),
                  "max": round(float(r[:13].max()), 3),
                  "per_parameter": dict(zip(st.names, np.round(r[:13], 3).tolist(), strict=True))}
    return out


def default_model_for(average: bool):
    from samara_cli.sysid import default_model

    return default_model() if average else point_model()


def monte_carlo_regression(flights: int = 200, n: int = 400, rho: float = 0.8, seed: int = 9) -> dict:
    """Equation-error honesty where least squares is unbiased: a Twin-Otter-like regression
    z = θ₁ α + θ₂ q + θ₃ δe + θ₄ + v, regressors from a short-period response to a random
    multistep (no regressor noise), v AR(1) colored (ρ) or white."""
    from scipy.signal import cont2discrete, dlsim, lfilter

    from samara_cli.sysid.regression import ols

    rng = np.random.default_rng(seed)
    truth = np.array([-5.2, -2.6, -7.9, -0.003])
    A = np.array([[-1.2, 1.0], [-5.2, -2.6]])
    Bc = np.array([[-0.1], [-7.9]])
    dt = 0.02
    sysd = cont2discrete((A, Bc, np.eye(2), np.zeros((2, 1))), dt)
    hits_c, hits_conv = [], []
    for _ in range(flights):
        de = np.repeat(rng.choice([-1.0, 1.0], size=n) * 0.02, rng.integers(10, 40, size=n))[:n]
        _, y, _ = dlsim(sysd, de[:, None])
        X = np.column_stack([y[:, 0], y[:, 1], de, np.ones(n)])
        e = rng.normal(size=n) * 0.01
        v = lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], e) if rho else e
        res = ols(X, X @ truth + v)
        err = np.abs(res.theta - truth)
        hits_c.append(err <= 2 * res.se_colored)
        hits_conv.append(err <= 2 * res.se)
    names = ["Z_alpha", "Z_q", "Z_de", "bias"]
    return {"flights": flights, "samples": n, "ar1_rho": rho,
            "within_2se_corrected": dict(zip(names, np.mean(hits_c, axis=0).round(3).tolist(), strict=True)),
            "within_2se_conventional": dict(zip(names, np.mean(hits_conv, axis=0).round(3).tolist(), strict=True))}


def monte_carlo_first_order(flights: int = 100, rho: float = 0.99, n: int = 500, seed: int = 0) -> dict:
    """Output error of ẋ = a x + b u + bias, y = x + v (a = −8 1/s, b = 5, dt = 0.02 s, random
    binary input held 1–4 samples, ZOH by scipy.signal), v AR(1) with coefficient ``rho``
    (0.99: correlation time 100 samples, residuals near a unit root as on real flight data):
    coverage of ±2 corrected / Cramér–Rao / all-lag standard errors, and how often the
    residual autoregression was rejected (the all-lag double sum used instead)."""
    from scipy.signal import cont2discrete, dlsim, lfilter

    from samara_cli.sysid import parse_model
    from samara_cli.sysid.output_error import OEOptions, output_error
    from samara_cli.sysid.statespace import structure

    st = structure(parse_model({"model": {"time": "t", "states": ["x"], "inputs": ["u"]},
                                "equations": {"x": {"bias": True, "terms": {"a": "x", "b": "u"}}}}))
    dt, a, b = 0.02, -8.0, 5.0
    sysd = cont2discrete((np.array([[a]]), np.array([[b, 1.0]]), np.eye(1), np.zeros((1, 2))), dt)[:4]
    rng = np.random.default_rng(seed)
    E, S, SC, SA, kinds = [], [], [], [], []
    converged = 0
    t0 = time.perf_counter()
    for _ in range(flights):
        u = np.repeat(rng.choice([-1.0, 1.0], size=n), rng.integers(1, 5, size=n))[:n]
        _, y, _ = dlsim((*sysd, dt), np.column_stack([u, np.full(n, 0.1)]), x0=[0.1])
        e = lfilter([np.sqrt(1 - rho ** 2)], [1.0, -rho], rng.normal(size=n + 2000))[2000:]
        r = output_error(st, dt, [u[:, None]], [y + 0.1 * e[:, None]], np.array([0.9 * a, 1.1 * b]),
                         OEOptions(hold="zoh"))
        converged += bool(r.converged)
        E.append(r.theta[:2])
        S.append(r.se[:2])
        SC.append(r.se_colored[:2])
        assert r.cov_colored_all_lags is not None and r.noise_model is not None
        SA.append(np.sqrt(np.diag(r.cov_colored_all_lags))[:2])
        kinds.append(str(r.noise_model.correction))
    out = {"flights": flights, "samples": n, "dt_s": dt, "ar1_rho": rho, "oe_converged": converged,
           "wall_s": round(time.perf_counter() - t0, 2), "truth": {"a": a, "b": b},
           "oe_corrections": {k: kinds.count(k) for k in sorted(set(kinds))},
           "output_error": coverage_stats(np.array(E), np.array(S), np.array(SC), np.array([a, b]), ["a", "b"],
                                          np.array(SA))}
    return out
