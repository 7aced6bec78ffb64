"""Benchmarks of ``samara sysid``: timings and a Monte Carlo of the error bounds' honesty.

1. Timings (13 parameters, 5 states, Eq. 25 structure, 1 to 5 records of 200 samples):
   equation error (stepwise off) and output error (from the equation-error start), median of
   several runs; output error on five records must converge in under 1 s. Then long logs as
   the trim stage gives them (revolution means, differenced noise on u, w, Ω, Table 2's
   unstable model under a stabilising loop, a 6 s manoeuvre then quiet trim): 10 minutes
   (4 800 revolutions) and one hour (28 800): identify() time, iterations, convergence.
2. Monte Carlo (>= 100 simulated flights): fraction of estimates within ±2 corrected (and
   conventional) standard errors of the truth, per parameter, for white and for colored
   (AR(1)) measurement noise, for output error and equation error, on point samples (the model
   with ``sampling = "sample"``, white noise); and on revolution means with differenced noise
   (the shipped model); plus a regression Monte Carlo where least squares is unbiased
   (noise-free regressors, AR(1) equation error) for the equation-error bounds. Per parameter
   also the mean standard error over the empirical sd of the estimates (plain, robust by the
   median absolute deviation, and without the single worst flight), the mean squared
   standardised error, and for output error SIDPAC's all-lag corrected bounds beside the
   shipped ones (:func:`coverage_stats`).
3. The bias of the output-error colored-residual variance estimates in the linearised problem
   (:func:`linearised_bias`: exact dense projection of noise drawn from a known covariance):
   what separates a biased variance formula from the estimator's own sampling behaviour.

Truth system: Table 2's output-error column with the sign of X_u flipped (X_u = −0.8978), so
the forward-speed mode is stable; the Ω–β0 pair (−1.13 ± 2.54j) is stable and w and β1c are
integrators, so long records stay bounded ("stable-ish"). Table 2's own model is unstable
(X_u > 0, doubling time 0.77 s) and is exercised with multiple shooting in the tests and in
the long-log timings. Point-sample flights are simulated with scipy.signal.cont2discrete +
dlsim (zero-order hold); revolution-mean flights by scipy.linalg.expm of the system augmented
with its integral (the exact mean over each interval, input constant over it); both
independent of the engine's own discretisation; input θ0 is a random multistep.

The Monte Carlo functions are in ``benchmarks/sysid_honesty.py``.

Run: ``python benchmarks/bench_sysid.py [--flights 100] [-o results_sysid.json]``, or through
``benchmarks/bench.py`` (function :func:`run`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# the reference simulator of revolution means (shared with the tests)
from samara_cli.simulate.averaged import averaged_record, averaged_table  # noqa: E402

TRUTH = {"X_u": -0.8978, "X_w": 1.6108, "X_theta0": 114.35, "Z_Omega": 0.2237, "Z_beta0": -17.695,
         "Z_theta0": 38.942, "Omega_Omega": -2.2649, "Omega_beta0": 1231.1, "beta0_Omega": -0.0063,
         "beta0_theta0": -2.3455, "beta1c_u": 0.5628, "beta1c_Omega": 0.0872, "beta1c_beta0": -22.543}
DT = 0.1          # s: one sample per revolution at 10 Hz
AMP = 0.004       # rad: θ0 multistep amplitude
NOISE_REL = 0.05  # measurement noise, fraction of each state's standard deviation


def truth_matrices(model=None):
    from samara_cli.sysid import default_model
    from samara_cli.sysid.statespace import structure

    st = structure(model or default_model())
    return st, st.matrices(np.array([TRUTH[k] for k in st.names]))


def simulate_record(A, B, n, rng, noise_rel=NOISE_REL, rho=0.0, bias=None):
    """One record: multistep θ0, ZOH simulation (scipy.signal), noisy outputs y = x + v."""
    from scipy.signal import cont2discrete, dlsim, lfilter

    holds = rng.integers(3, 9, size=n)
    levels = rng.choice([-1.0, 1.0], size=n) * AMP
    u = np.repeat(levels, holds)[:n]
    b = np.zeros(5) if bias is None else bias
    Bx = np.column_stack([B, b])
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, Bx, np.eye(5), np.zeros((5, 2))), DT, method="zoh")
    x0 = rng.normal(size=5) * np.array([0.02, 0.02, 0.3, 0.002, 0.002])
    _, y, _ = dlsim((Ad, Bd, Cd, Dd, DT), np.column_stack([u, np.ones(n)]), x0=x0)
    e = rng.normal(size=y.shape)
    if rho:
        e = lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], e, axis=0)
    return u, y + e * noise_rel * y.std(axis=0)


def point_model():
    """The shipped model read as point samples with white noise (what simulate_record gives)."""
    from samara_cli.sysid import default_model

    return default_model().with_measurement(sampling="sample", noise="white")


def stabilising_gain(A, B, dt=DT):
    """Discrete LQR at the revolution rate, Bryson weights (the simulator's scales)."""
    from scipy.linalg import solve_discrete_are

    from samara_cli.sysid.statespace import discretize

    d = discretize(A, B.reshape(-1, 1), dt)
    Q = np.diag(1.0 / np.array([0.05, 0.1, 3.0, 0.01, 0.03]) ** 2)
    R = np.array([[1.0 / np.radians(0.5) ** 2]])
    P = solve_discrete_are(d.Phi, d.Gu, Q, R)
    return np.linalg.solve(R + d.Gu.T @ P @ d.Gu, d.Gu.T @ P @ d.Phi)[0]


def flight_tables(rng, records=1, n=200, noise_rel=NOISE_REL, rho=0.0):
    from samara_cli.table import Table

    st, (A, B, C, D) = truth_matrices()
    tabs = []
    for _ in range(records):
        u, y = simulate_record(A, B[:, 0], n, rng, noise_rel, rho)
        cols = {"t": np.arange(n) * DT, "d_theta0": u}
        for i, s in enumerate(("u", "w", "omega", "beta0", "beta1c")):
            cols[f"d_{s}"] = y[:, i]
        tabs.append(Table(cols))
    return tabs


def bench_timing(results: dict, repeats: int = 5) -> None:
    """The timings with one BLAS thread, as the sysid stage runs (:mod:`samara_cli.sysid.blas`)."""
    from samara_cli.sysid.blas import single_thread_blas

    with single_thread_blas():
        _bench_timing(results, repeats)


def _bench_timing(results: dict, repeats: int = 5) -> None:
    from samara_cli.sysid import SysidParameters
    from samara_cli.sysid.equation_error import equation_error
    from samara_cli.sysid.identify import identify
    from samara_cli.sysid.options import OEOptions
    from samara_cli.sysid.output_error import output_error
    from samara_cli.sysid.prepare import prepare_records
    from samara_cli.sysid.statespace import structure

    model = point_model()
    st = structure(model)
    rng = np.random.default_rng(2024)
    out = {}
    for nrec in range(1, 6):
        tabs = flight_tables(rng, nrec)
        prep = prepare_records(tabs, model)
        recs, info = prep.records, prep.info
        ee_t, oe_t, oe_c, id_t, its = [], [], [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            ee = equation_error(recs, model)
            ee_t.append(time.perf_counter() - t0)
            th = np.array([dict(zip(e.design.names, e.result.theta, strict=True))[k] for k in st.names
                           for e in ee if k in e.design.names])
            bias = np.zeros((nrec, 5))
            for i, e in enumerate(ee):
                for r in range(nrec):
                    bias[r, i] = e.result.theta[e.design.names.index(f"bias_{e.equation.lhs}@{r}")]
            ins = [np.column_stack([r.values["theta0"]]) for r in recs]
            outs = [np.column_stack([r.outputs[s] for s in model.states]) for r in recs]
            t0, c0 = time.perf_counter(), time.process_time()
            oe = output_error(st, info.dt_s, ins, outs, th, bias0=bias)
            oe_t.append(time.perf_counter() - t0)
            oe_c.append(time.process_time() - c0)
            its.append(oe.iterations)
            assert oe.converged, oe.reason
            t0 = time.perf_counter()
            identify(tabs, model, SysidParameters(stepwise=True, input_hold="zoh"))
            id_t.append(time.perf_counter() - t0)
        out[f"{nrec}_records"] = {
            "samples": int(sum(r.n for r in recs)),
            "parameters": {"structural": 13, "biases": 5 * nrec, "initial_states": 5 * nrec},
            "equation_error_s": round(float(np.median(ee_t)), 5),
            "output_error_s": round(float(np.median(oe_t)), 4),
            "output_error_best_s": round(float(np.min(oe_t)), 4),
            "output_error_cpu_s": round(float(np.median(oe_c)), 4),
            "output_error_iterations": int(np.median(its)),
            "identify_total_s": round(float(np.median(id_t)), 4),
        }
    out["output_error_5_records_under_1s"] = out["5_records"]["output_error_s"] < 1.0
    out["output_error_5_records_under_0.1s"] = out["5_records"]["output_error_s"] < 0.1
    # Table 2's own (unstable) model: five 6-s records, multiple shooting from the EE start
    from samara_cli.sysid.output_error import segment_length

    th_true = np.array([dict(TRUTH, X_u=0.8978)[k] for k in st.names])
    A, B, _, _ = st.matrices(th_true)
    seg = segment_length(A, DT, 10.0, 10)
    ins, outs = [], []
    for _ in range(5):
        u, y = simulate_record(A, B[:, 0], 60, rng)
        ins.append(u[:, None])
        outs.append(y)
    times, its = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        oe = output_error(st, DT, ins, outs, th_true * (1 + 0.2 * rng.normal(size=13)), OEOptions(segment_samples=seg))
        times.append(time.perf_counter() - t0)
        its.append(oe.iterations)
    out["table2_unstable_5_records"] = {"samples": 300, "segment_samples": seg, "segments": len(oe.segments),
                                        "output_error_s": round(float(np.median(times)), 4),
                                        "output_error_iterations": int(np.median(its)), "converged": bool(oe.converged)}
    out.update(bench_long_logs())
    results["timing"] = out


def long_log_table(seconds: float, dt: float = 0.125, seed: int = 7, turn_angle: float = 0.0):
    """A trim table as the stages give it for a long flight: Table 2's unstable model under a
    stabilising loop, a 6 s random multistep, then quiet trim; revolution means at 8 rev/s,
    the sample logs' noise (differenced on u, w, Ω; u's as a chord speed turning by
    ``turn_angle`` per revolution, :func:`samara_cli.simulate.averaged.averaged_table`)."""
    from samara_cli.sysid.statespace import structure

    st = structure(point_model())
    A, B, _, _ = st.matrices(np.array([dict(TRUTH, X_u=0.8978)[k] for k in st.names]))
    rng = np.random.default_rng(seed)
    N = int(round(seconds / dt))
    n_exc = int(round(6.0 / dt))
    lev = np.zeros(N)
    lev[:n_exc] = np.repeat(rng.choice([-1.0, 1.0], size=n_exc) * 0.0035, rng.integers(2, 6, size=n_exc))[:n_exc]
    u, means = averaged_record(A, B[:, 0], lev, feedback=stabilising_gain(A, B[:, 0], dt), dt=dt)
    return averaged_table(u, means, rng, dt, turn_angle=turn_angle)


def bench_long_logs(repeats: int = 2) -> dict:
    """identify() on 10-minute and one-hour trim tables (one BLAS thread, as the stage runs)."""
    from samara_cli.sysid import SysidParameters, identify

    out = {}
    for label, seconds in (("10_minutes", 600.0), ("1_hour", 3600.0)):
        tab = long_log_table(seconds)
        times, cpus, doc = [], [], None
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            doc = identify([tab], params=SysidParameters(input_hold="zoh"))   # exact for these flights
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        assert doc is not None and doc.oe is not None, doc and doc.oe_skipped
        sv = doc.oe.solver
        truth = dict(TRUTH, X_u=0.8978)
        z = {k: round((v.estimate - truth[k]) / v.se_corrected, 2) if v.se_corrected else float("nan")
             for k, v in doc.oe.parameters.items()}
        out[f"long_log_{label}"] = {
            "revolutions": int(tab.n_rows), "identify_s": round(float(min(times)), 3),
            "identify_cpu_s": round(float(min(cpus)), 3),
            "output_error_iterations": sv.iterations, "converged": sv.converged, "reason": sv.reason,
            "segments": len(sv.segments), "segment_samples": sv.segment_samples,
            "start": sv.stages[0].start, "z_output_error": z,
            "within_2se": round(float(np.mean(np.abs(list(z.values())) < 2)), 3)}
    return out


def run(results: dict, tmpdir=None, flights: int = 100) -> None:
    """Entry point for benchmarks/bench.py: fills ``results["sysid"]``."""
    sys.modules.setdefault("bench_sysid", sys.modules[__name__])     # one module when run as a script
    from sysid_honesty import (
        linearised_bias,
        monte_carlo,
        monte_carlo_averaged,
        monte_carlo_first_order,
        monte_carlo_regression,
    )

    res: dict = {"truth_system": "Table 2 output-error values with X_u = -0.8978 (stable forward-speed mode)"}
    bench_timing(res)
    res["monte_carlo_white"] = monte_carlo(flights, rho=0.0)
    res["monte_carlo_colored"] = monte_carlo(flights, rho=0.8, seed=8)
    res["monte_carlo_averaged"] = monte_carlo_averaged(flights)
    res["monte_carlo_averaged_closed_loop"] = monte_carlo_averaged(flights, unstable=True, seed=12)
    res["linearised_variance_bias"] = {c: linearised_bias(c, 2 * flights) for c in ("white", "ar1", "averaged")}
    res["monte_carlo_regression_colored"] = monte_carlo_regression(2 * flights, rho=0.8)
    res["monte_carlo_regression_white"] = monte_carlo_regression(2 * flights, rho=0.0, seed=10)
    # residuals near a unit root (real flight data: lag-1 autocorrelation 0.96–0.997): the
    # residual autoregression is rejected and the all-lag double sum is used
    res["monte_carlo_colored_ar099"] = monte_carlo(flights, rho=0.99, seed=13)
    res["monte_carlo_first_order_ar099"] = monte_carlo_first_order(flights, rho=0.99)
    res["monte_carlo_regression_ar099"] = monte_carlo_regression(2 * flights, rho=0.99, seed=14)
    results["sysid"] = res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=100)
    ap.add_argument("--timing-only", action="store_true",
                    help="only the timings: update results_sysid.json's timing, keep the Monte Carlo")
    ap.add_argument("-o", "--output", default=str(Path(__file__).with_name("results_sysid.json")))
    a = ap.parse_args()
    if a.timing_only:
        out = Path(a.output)
        stored = json.loads(out.read_text()) if out.exists() else {"sysid": {}}
        res: dict = {}
        bench_timing(res)
        stored.setdefault("sysid", {})["timing"] = res["timing"]
        out.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        print(json.dumps(res["timing"], indent=1))
        return
    from bench_e2e import code_state  # the source this Monte Carlo measures (stale when samara_cli/ changes)

    results: dict = {"code": code_state()}
    run(results, None, a.flights)
    Path(a.output).write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    r = results["sysid"]
    print(json.dumps(r["timing"], indent=1))
    for case in ("monte_carlo_white", "monte_carlo_colored", "monte_carlo_averaged", "monte_carlo_averaged_closed_loop"):
        mc = r[case]
        print(case, "OE converged", mc["oe_converged"], "/", mc["flights"], f"({mc['wall_s']} s)")
        for m in ("output_error", "equation_error"):
            if m not in mc:
                continue
            o = mc[m]
            print(f"  {m}: within ±2 corrected SE {o['mean_within_2se_corrected']:.3f}, "
                  f"conventional {o['mean_within_2se_conventional']:.3f}"
                  + (f", all lags {o['mean_within_2se_all_lags']:.3f}" if "mean_within_2se_all_lags" in o else "")
                  + f"; mean z² {o['mean_z2_corrected']:.2f}")
            for k, v in o["per_parameter"].items():
                print(f"    {k:14s} corr {v['within_2se_corrected']:.2f}  conv {v['within_2se_conventional']:.2f}"
                      + (f"  all-lags {v['within_2se_all_lags']:.2f}" if "within_2se_all_lags" in v else "")
                      + f"  se/sd {v['se_over_sd_corrected']:.2f} (robust {v['se_over_sd_corrected_robust']:.2f})"
                      f"  bias/sd {v['bias_over_sd']:+.2f}")
    for c, v in r["linearised_variance_bias"].items():
        print("linearised", c, {k: (v[k]["min"], v[k]["median"], v[k]["max"]) for k in
                                ("all_lags_residuals", "all_lags_noise", "autoregressive_residuals")})
    for case in ("monte_carlo_regression_colored", "monte_carlo_regression_white"):
        print(case, r[case]["within_2se_corrected"], "conventional", r[case]["within_2se_conventional"])


if __name__ == "__main__":
    main()
