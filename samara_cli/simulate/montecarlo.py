"""Monte Carlo of the whole chain on simulated flights: bias and honesty of the estimates.

A flight of a sample spec (:data:`samara_cli.simulate.samples.SAMPLES`) is simulated with a
given noise seed (``FlightSpec.seed`` drives the measurement alone: marker noise, dropouts,
bursts, label swaps -- :mod:`samara_cli.simulate.measure`; the input, the trajectory and the
truth A, B are the same for every seed) and pushed through the real stages **in process**
with the parameters the CLI uses by default:

    simulate_flight -> ingest (MarkerLog + θ0 log, the sample's input delay) -> pose_stage
    -> velocity_stage -> revolutions_table (flap) -> trim_table -> sysid.identify

(no files: the simulator's in-memory :class:`~samara_cli.formats.markerlog.MarkerLog` goes to
:func:`samara_cli.ingest.ingest` as a reader would give it). Over N seeds,
:func:`monte_carlo_spec` gives per parameter and method the bias in units of the empirical
standard deviation, the standard errors against that deviation, and the coverage of ±2
corrected standard errors. Used by ``benchmarks/bench_e2e.py`` (every spec, 40+ seeds) and
``tests/test_e2e_montecarlo.py`` (a few seeds of one spec).

A flight the stages reject (a :class:`~samara_cli.errors.SamaraError`) is a finding, not an
error: :func:`simulate_and_identify` records the stage and message and the Monte Carlo goes on
(the counts say how many identified); any other exception is a bug and propagates.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from samara_cli.errors import SamaraError

if TYPE_CHECKING:
    from samara_cli.simulate.samples import Sample
    from samara_cli.simulate.truth import Flight
    from samara_cli.sysid.result import IdentificationResult, MethodResult
    from samara_cli.table import Table
    from samara_cli.vehicle import Vehicle

#: corrected s.e. above this fraction of |value| = poorly identified (samara_cli.check's threshold)
POOR_REL_SE = 0.25
SEED_BASE = 1000
STAGES = ("simulate", "ingest", "pose", "velocity", "flap", "trim", "sysid")


# -- one flight -------------------------------------------------------------------------------

def sample_named(name_or_sample: str | Sample) -> Sample:
    from samara_cli.simulate.samples import SAMPLES

    if not isinstance(name_or_sample, str):
        return name_or_sample
    for s in SAMPLES:
        if s.name == name_or_sample:
            return s
    raise KeyError(f"no sample flight {name_or_sample!r} (have {', '.join(s.name for s in SAMPLES)})")


def flight_seed(sample_index: int, k: int, seed_base: int = SEED_BASE) -> int:
    """Noise seed of run ``k`` of sample ``sample_index`` (distinct across samples and runs)."""
    return seed_base + 1000 * sample_index + k


def markers_from_flight(flight: Flight, vehicle: Vehicle | None = None, input_delay_s: float = 0.0) -> Table:
    """The ingest stage on a simulated flight's in-memory marker log and θ0 log.

    Same call as ``samara ingest LOG --inputs LOG.inputs.csv --vehicle V --input-delay D``
    makes after reading the files (:class:`~samara_cli.formats.inputs.ControlInput` with the
    log's time base; the simulated log starts at t = 0)."""
    from samara_cli.formats.inputs import ControlInput
    from samara_cli.ingest import IngestParameters, ingest
    from samara_cli.vehicle import DEFAULT_VEHICLE

    veh = vehicle or DEFAULT_VEHICLE
    control = ControlInput(np.asarray(flight.inputs_t_s, dtype=np.float64),
                           np.asarray(flight.theta0_rad, dtype=np.float64), "simulator θ0 log", "<simulated>", "log")
    params = IngestParameters(input_delay_s=float(input_delay_s), vehicle=veh.name)
    return ingest(flight.log, params, veh, control)


def stage_tables(flight: Flight, input_delay_s: float = 0.0, vehicle: Vehicle | None = None,
                 times: dict[str, float] | None = None) -> dict[str, Table]:
    """markers, pose, kinematics, revolutions and trim tables of one flight (CLI defaults).

    ``times`` (optional dict) receives the wall time of each stage, s."""
    from samara_cli.flap import FlapParams, revolutions_table
    from samara_cli.pose import PoseParams, pose_stage
    from samara_cli.trim import TrimParams, trim_table
    from samara_cli.vehicle import DEFAULT_VEHICLE
    from samara_cli.velocity import VelocityParams, velocity_stage

    veh = vehicle or DEFAULT_VEHICLE
    times = {} if times is None else times
    out = {}
    # the commands run every stage under np.errstate(all="ignore"); so does this
    with np.errstate(all="ignore"):
        t0 = time.perf_counter()
        out["markers"] = markers_from_flight(flight, veh, input_delay_s)
        t1 = time.perf_counter()
        out["pose"] = pose_stage(out["markers"], veh, PoseParams())
        t2 = time.perf_counter()
        vinfo = out["pose"].summary.get("vehicle")           # as `samara velocity` picks the expected spin
        spin = str(vinfo.get("spin", "auto")) if isinstance(vinfo, dict) else "auto"
        out["kinematics"] = velocity_stage(out["pose"], VelocityParams(), expected_spin=spin)
        t3 = time.perf_counter()
        out["revolutions"] = revolutions_table(out["kinematics"], FlapParams())
        t4 = time.perf_counter()
        out["trim"] = trim_table(out["revolutions"], TrimParams())
        t5 = time.perf_counter()
    for k, a, b in (("ingest", t0, t1), ("pose", t1, t2), ("velocity", t2, t3), ("flap", t3, t4), ("trim", t4, t5)):
        times[k] = times.get(k, 0.0) + (b - a)
    return out


def identify_trim(trim: Table, name: str = "trim.parquet") -> IdentificationResult:
    """``samara sysid trim.parquet`` in process: the default model and parameters."""
    from samara_cli.sysid import SysidParameters, identify
    from samara_cli.sysid.model_file import default_model

    return identify([trim], default_model(), SysidParameters(), [name])


def _method_estimates(method: MethodResult | None) -> dict[str, list[float]]:
    """{parameter: [estimate, se, se_corrected]} (NaN where a standard error is undefined)."""
    if method is None:
        return {}
    return {n: [e.estimate, _f(e.se), _f(e.se_corrected)] for n, e in method.parameters.items()}


def _f(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def clean_sample(sample: str | Sample) -> Sample:
    """The sample with its measurement reduced to marker noise (and its input delay): no
    dropouts, bursts or label swaps (``--clean``: separates what those cost)."""
    from samara_cli.simulate.measure import Measurement

    sample = sample_named(sample)
    m = sample.spec.measurement
    return dataclasses.replace(sample, spec=dataclasses.replace(
        sample.spec, measurement=Measurement(noise_m=m.noise_m, input_delay_s=m.input_delay_s)))


def simulate_and_identify(sample: str | Sample, seed: int, vehicle: Vehicle | None = None) -> dict[str, Any]:
    """Simulate one flight of ``sample`` with noise seed ``seed`` and identify it.

    Returns a record: ``seed``, ``ok`` (bool), ``error`` (stage and message, if any),
    ``times`` (s per stage), ``oe`` / ``ee``: {parameter: [estimate, se, se_corrected]},
    ``oe_converged``, ``oe_iterations``, ``n_revolutions``, ``n_trim_rows_used``."""
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.vehicle import DEFAULT_VEHICLE

    sample = sample_named(sample)
    veh = vehicle or DEFAULT_VEHICLE
    rec: dict[str, Any] = {"seed": int(seed), "ok": False, "times": {}}
    stage = "simulate"
    try:
        t0 = time.perf_counter()
        flight = simulate_flight(dataclasses.replace(sample.spec, seed=int(seed)), veh)
        rec["times"]["simulate"] = time.perf_counter() - t0
        stage = "ingest..trim"
        tabs = stage_tables(flight, sample.spec.measurement.input_delay_s, veh, rec["times"])
        rec["n_revolutions"] = int(tabs["revolutions"].n_rows)
        rec["revs_available"] = int(flight.truth["n_revolutions"])      # complete revolutions flown
        rec["revs_trim"] = int(tabs["trim"].n_rows)
        stage = "sysid"
        t0 = time.perf_counter()
        doc = identify_trim(tabs["trim"], sample.name + ".trim.parquet")
        rec["times"]["sysid"] = time.perf_counter() - t0
    except SamaraError as e:  # bad data is a finding: record it and go on (a bug still raises)
        rec["error"] = f"{stage}: {type(e).__name__}: {e}"
        return rec
    rec["ok"] = True
    rec["oe"] = _method_estimates(doc.oe)
    rec["ee"] = _method_estimates(doc.ee)
    rec["oe_converged"] = bool(doc.oe is not None and doc.oe.solver.converged)
    rec["oe_iterations"] = doc.oe.solver.iterations if doc.oe is not None else None
    rec["oe_skipped"] = doc.oe_skipped
    rec["n_records"] = len(doc.data.records)
    rec["revs_used"] = int(sum(r.n_raw for r in doc.data.records))     # trim rows inside sysid's records
    return rec


def truth_parameters(sample: str | Sample) -> dict[str, float]:
    """The simulator's A and B as the default model's named parameters (the layout of
    :func:`samara_cli.simulate.dynamics.matrices_from_parameters`; the truth document's
    ``model.parameters``)."""
    sample = sample_named(sample)
    A = np.asarray(sample.spec.A, dtype=np.float64)
    B = np.asarray(sample.spec.B, dtype=np.float64)
    where = {"X_u": (0, 0), "X_w": (0, 1), "Z_Omega": (1, 2), "Z_beta0": (1, 3), "Omega_Omega": (2, 2),
             "Omega_beta0": (2, 3), "beta0_Omega": (3, 2), "beta1c_u": (4, 0), "beta1c_Omega": (4, 2),
             "beta1c_beta0": (4, 3)}
    inputs = {"X_theta0": 0, "Z_theta0": 1, "beta0_theta0": 3}
    out = {k: float(A[i, j]) for k, (i, j) in where.items()}
    out.update({k: float(B[i]) for k, i in inputs.items()})
    order = ("X_u", "X_w", "X_theta0", "Z_Omega", "Z_beta0", "Z_theta0", "Omega_Omega", "Omega_beta0",
             "beta0_Omega", "beta0_theta0", "beta1c_u", "beta1c_Omega", "beta1c_beta0")
    return {k: out[k] for k in order}


# -- statistics -------------------------------------------------------------------------------

def binomial_ci95(k: int, n: int) -> list[float]:
    """Clopper–Pearson (exact) 95 % interval of a proportion ``k / n``."""
    from scipy import stats

    if n <= 0:
        return [float("nan"), float("nan")]
    lo = float(stats.beta.ppf(0.025, k, n - k + 1)) if k > 0 else 0.0
    hi = float(stats.beta.ppf(0.975, k + 1, n - k)) if k < n else 1.0
    return [lo, hi]


def parameter_stats(est: np.ndarray, se: np.ndarray, sec: np.ndarray, truth: float) -> dict[str, Any]:
    """Monte Carlo figures of one parameter (finite runs only)."""
    from scipy import stats

    ok = np.isfinite(est) & np.isfinite(sec) & np.isfinite(se) & (sec > 0)
    est, se, sec = est[ok], se[ok], sec[ok]
    n = int(est.size)
    if n < 3:
        return {"n": n}
    err = est - truth
    bias = float(err.mean())
    sd = float(est.std(ddof=1))
    t_stat = bias / (sd / math.sqrt(n)) if sd > 0 else float("inf") * np.sign(bias)
    p = float(2 * stats.t.sf(abs(t_stat), n - 1)) if math.isfinite(t_stat) else 0.0
    med = float(np.median(err))
    mad = float(1.4826 * np.median(np.abs(est - np.median(est))))   # robust sd (heavy tails: a few wild runs)
    chi_lo, chi_hi = stats.chi2.ppf([0.025, 0.975], n - 1)
    sd_hi, sd_lo = sd * math.sqrt((n - 1) / chi_lo), sd * math.sqrt((n - 1) / chi_hi)
    m_sec, m_se = float(sec.mean()), float(se.mean())
    z = err / sec
    return {
        "n": n, "truth": truth, "mean": float(est.mean()), "bias": bias, "sd": sd,
        "bias_over_sd": bias / sd if sd > 0 else float("nan"), "bias_t": t_stat, "bias_p": p,
        "bias_over_truth": bias / abs(truth) if truth else float("nan"),
        "median_bias_over_mad": med / mad if mad > 0 else float("nan"), "mad_sd": mad,
        # t of the median (asymptotic s.e. of a normal sample's median: 1.2533 sd / sqrt(n))
        "median_bias_t": med / (1.2533 * mad / math.sqrt(n)) if mad > 0 else float("nan"),
        "mean_se_corrected": m_sec, "mean_se_conventional": m_se,
        "rms_se_corrected": float(np.sqrt(np.mean(sec ** 2))),
        "se_corrected_over_sd": m_sec / sd if sd > 0 else float("nan"),
        "se_corrected_over_sd_ci95": [m_sec / sd_hi, m_sec / sd_lo] if sd > 0 else [float("nan")] * 2,
        "se_conventional_over_sd": m_se / sd if sd > 0 else float("nan"),
        "se_corrected_over_mad": m_sec / mad if mad > 0 else float("nan"),
        "median_se_corrected": float(np.median(sec)),
        # robust pairing for heavy tails: the typical run's s.e. against the robust spread
        "median_se_corrected_over_mad": float(np.median(sec)) / mad if mad > 0 else float("nan"),
        "within_2se_corrected": float(np.mean(np.abs(err) <= 2 * sec)),
        "within_2se_corrected_ci95": binomial_ci95(int(np.sum(np.abs(err) <= 2 * sec)), n),
        "within_2se_conventional": float(np.mean(np.abs(err) <= 2 * se)),
        "within_2se_corrected_of_mean": float(np.mean(np.abs(est - est.mean()) <= 2 * sec)),
        "mean_abs_z": float(np.mean(np.abs(z))), "sd_z": float(z.std(ddof=1)),
        "poorly_identified": float(np.mean(sec > POOR_REL_SE * np.abs(est))),
        "median_rel_se": float(np.median(sec / abs(truth))) if truth else float("nan"),
    }


def summarise_method(records: list[dict[str, Any]], key: str, truth: dict[str, float]) -> dict[str, dict[str, Any]]:
    """Figures over the runs that identified (output error: and converged -- a user discards a
    run sysid reports as not converged; their count is in the spec's ``oe_converged``)."""
    ok = [r for r in records if r.get("ok") and r.get(key) and (key != "oe" or r.get("oe_converged"))]
    out = {}
    for name, tv in truth.items():
        arr = np.array([r[key].get(name, [np.nan] * 3) for r in ok], dtype=np.float64).reshape(-1, 3)
        s = parameter_stats(arr[:, 0], arr[:, 1], arr[:, 2], tv)
        s["well_excited"] = bool(s.get("n", 0) >= 3 and s["median_rel_se"] <= POOR_REL_SE)
        out[name] = s
    return out


def revolution_use(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Revolutions used by sysid (trim rows inside its records) over the complete revolutions
    flown (the simulator's count), over the runs that identified: mean, min and the counts."""
    rows = [(r["revs_used"], r["revs_available"], r.get("revs_trim")) for r in records
            if r.get("revs_used") is not None and r.get("revs_available")]
    if not rows:
        return {"n": 0}
    used = np.array([u for u, _, _ in rows], dtype=np.float64)
    avail = np.array([a for _, a, _ in rows], dtype=np.float64)
    frac = used / avail
    return {"n": len(rows), "available_mean": float(avail.mean()), "used_mean": float(used.mean()),
            "trim_rows_mean": float(np.mean([t for _, _, t in rows if t is not None])),
            "used_fraction_mean": float(frac.mean()), "used_fraction_min": float(frac.min()),
            "runs_below_90pct": int(np.sum(frac < 0.9))}


def pooled_coverage(stats_: dict[str, dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Coverage of ±2 corrected s.e. pooled over the parameters ``names`` (every run × parameter
    a trial) with its Clopper–Pearson 95 % interval. The trials of one run are correlated (one
    noise draw), so the interval is narrower than an exact one would be: read it as a lower bound
    on the uncertainty."""
    ok = [stats_[k] for k in names if stats_.get(k, {}).get("n", 0) >= 3]
    n = int(sum(s["n"] for s in ok))
    k = int(round(sum(s["within_2se_corrected"] * s["n"] for s in ok)))
    return {"parameters": len(ok), "trials": n, "within": k, "coverage": k / n if n else None,
            "ci95": binomial_ci95(k, n)}


# -- the Monte Carlo --------------------------------------------------------------------------

def monte_carlo_spec(sample: str | Sample, n_flights: int, sample_index: int = 0, seed_base: int = SEED_BASE,
                     progress: bool = False, keep_flights: bool = True) -> dict[str, Any]:
    """N flights of one sample spec: per-parameter figures for both methods, timings, failures."""
    sample = sample_named(sample)
    truth = truth_parameters(sample)
    records = []
    t_all = time.perf_counter()
    for k in range(n_flights):
        records.append(simulate_and_identify(sample, flight_seed(sample_index, k, seed_base)))
        if progress and (k + 1) % 10 == 0:
            print(f"  {sample.name}: {k + 1}/{n_flights} ({time.perf_counter() - t_all:.1f} s)", file=sys.stderr,
                  flush=True)
    wall = time.perf_counter() - t_all
    ok = [r for r in records if r["ok"]]
    stage_t = {s: float(np.mean([r["times"].get(s, 0.0) for r in ok])) if ok else None for s in STAGES}
    out: dict[str, Any] = {
        "flights": n_flights, "ok": len(ok),
        "oe_converged": sum(bool(r.get("oe_converged")) for r in ok),
        "oe_iterations_median": float(np.median([r["oe_iterations"] for r in ok if r.get("oe_iterations") is not None]))
        if ok else None,
        "failures": [{"seed": r["seed"], "error": r["error"]} for r in records if not r["ok"]],
        "seeds": [flight_seed(sample_index, 0, seed_base), flight_seed(sample_index, n_flights - 1, seed_base)],
        "input_delay_s": sample.spec.measurement.input_delay_s,
        "spec": {"input": sample.spec.input, "turn": sample.spec.turn, "spin": sample.spec.spin,
                 "loop": sample.spec.loop, "amplitude_deg": math.degrees(sample.spec.amplitude_rad),
                 "duration_s": sample.spec.total_s, "spin_hz": sample.spec.omega0_rad_s / (2 * math.pi)},
        "wall_s": round(wall, 2), "s_per_flight": round(wall / max(n_flights, 1), 4),
        "stage_mean_s": {k: (round(v, 5) if v is not None else None) for k, v in stage_t.items()},
        "revolutions": revolution_use(ok),
        "output_error": summarise_method(records, "oe", truth),
        "equation_error": summarise_method(records, "ee", truth),
    }
    if keep_flights:
        out["flights_raw"] = [{k: r.get(k) for k in ("seed", "ok", "error", "oe_converged", "oe_iterations",
                                                      "n_revolutions", "revs_available", "revs_trim", "revs_used", "oe", "ee")
                               if k in r} for r in records]
    return out
