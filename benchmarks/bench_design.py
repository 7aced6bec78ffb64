"""Input design checked by Monte Carlo: `samara design` on the sample flights' model (issue 18).

1. **The sample flights' model**: every sample log of ``sample_logs/`` through ``samara run``
   (the files, with their input logs and ``.args``, as ``make demo`` / ``make all`` do), then
   ``samara sysid`` on the five trim tables together (one record per flight: the residual levels
   of five flights, not of one).
2. ``samara design MODEL.json --trim <doublet flight>/trim.parquet -o schedule.csv --json``:
   the multisine for the next flight about the trim of the sample doublet flight
   (``doublet_left_ccw``: 8 rev/s, left turn, 1.2 m/s), its loop, limits and predicted
   Cramér–Rao standard errors.
3. One flight of the schedule through the whole pipeline by the command line:
   ``samara simulate --input-schedule schedule.csv ...`` (the line ``samara design`` prints,
   ``--loop stabilised --loop-gain K``) then ``samara run``.
4. Monte Carlo, N flights each (noise seeds only; the sample doublet's measurement: 0.2 mm marker
   noise, 0.2 % random dropouts), in process as ``benchmarks/bench_e2e.py`` does
   (:func:`samara_cli.simulate.montecarlo.simulate_and_identify`):

   - the designed multisine, flown with the design's loop gain;
   - the sample doublet (open loop, its 0.4 s pulses, its 5.2 s log) with its amplitude scaled so
     that its peak perturbation equals the multisine's: the largest over the states of
     |x_i| / limit_i on the noise-free truth, with the design's limits.

   Per parameter: the multisine's predicted s.e. against the Monte Carlo standard deviation of
   the output-error estimates and the mean corrected s.e. (pass: within 25 %); the median over the
   parameters of the doublet's standard deviation over the multisine's (pass: at least 2).
   Diagnostics: the residual covariance of the Monte Carlo flights against the model's (the
   prediction takes the model's residual levels; a low R̂ of the model shows as a low prediction),
   the Monte Carlo mean of the conventional (uncorrected) s.e. over the predicted one and the mean
   colored-residual factor (corrected over conventional s.e.), which the prediction takes as 1,
   and the prediction's own 10-90 % range over the model's uncertainty (``samara design``'s
   ``prediction.over_model_uncertainty``).

Writes ``benchmarks/results_design.json`` with ``code.samara_cli_sha256`` (the source hash of
``bench_e2e.py``, taken when the run starts: ``--check`` prints STALE when the package changed
since).

Run: ``python benchmarks/bench_design.py [--flights 100] [--model MODEL.json --trim TRIM]`` or
``make bench`` (``DESIGN_FLIGHTS=20`` for fewer). About 1 s per flight on one core.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_e2e import code_state, source_hash, stale_line  # noqa: E402

SAMARA = [sys.executable, "-m", "samara_cli"]
OUT = Path(__file__).with_name("results_design.json")
DOUBLET = "doublet_left_ccw"
SEED_BASE = 70000


def _run(args: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(SAMARA + args, capture_output=True, text=True, cwd=cwd)
    if r.returncode != 0:
        raise SystemExit(f"bench_design: samara {' '.join(args[:2])} failed: {r.stderr.strip()[-500:]}")
    return r


def sample_model(tmp: Path) -> tuple[Path, Path]:
    """Every sample log through ``samara run``, then ``samara sysid`` on the five trim tables."""
    logs = REPO / "sample_logs"
    raws = sorted(p for p in logs.iterdir() if p.suffix in (".csv", ".c3d", ".trc", ".mcap")
                  and not p.name.endswith(".inputs.csv"))
    trims = []
    for raw in raws:
        stem = raw.with_suffix("")
        args = ["run", str(raw), "--vehicle", str(logs / "vehicle.toml"), "-o", str(tmp / stem.name), "--quiet"]
        inputs = Path(str(stem) + ".inputs.csv")
        if inputs.exists():
            args += ["--inputs", str(inputs)]
        extra = Path(str(stem) + ".args")
        if extra.exists():
            args += extra.read_text().split()
        _run(args)
        trims.append(str(tmp / stem.name / "trim.parquet"))
    model = tmp / "sample_flights.model.json"
    _run(["sysid", *trims, "-o", str(model)])
    return model, tmp / DOUBLET / "trim.parquet"


def peak_perturbation(flight, limits: dict) -> float:  # (Flight, dict) -> float
    """max over the limited states of |x_i − trim_i| / limit_i over the noise-free truth frames."""
    sp = flight.spec
    trim = {"u": sp.u0_m_s, "w": -sp.climb_m_s, "omega": sp.omega0_rad_s, "beta0": sp.beta0_rad,
            "beta1c": sp.beta1c_rad}
    out = 0.0
    for k, ref in trim.items():
        if k in limits:
            out = max(out, float(np.max(np.abs(np.asarray(flight.frames[k]) - ref))) / limits[k]["value"])
    return out


def _stats(recs: list[dict], names: list[str]) -> dict:
    ok = [r for r in recs if r.get("ok") and r.get("oe")]
    est = np.array([[r["oe"][k][0] for k in names] for r in ok])
    se = np.array([[r["oe"][k][2] for k in names] for r in ok])
    raw = np.array([[r["oe"][k][1] for k in names] for r in ok])
    return {"n_ok": len(ok), "n_failed": len(recs) - len(ok),
            "converged": int(sum(bool(r.get("oe_converged")) for r in ok)),
            "failures": [r.get("error") for r in recs if not r.get("ok")][:5],
            "mean": dict(zip(names, est.mean(axis=0).tolist(), strict=True)) if len(ok) else {},
            "sd": dict(zip(names, est.std(axis=0, ddof=1).tolist(), strict=True)) if len(ok) > 1 else {},
            "mean_se_corrected": dict(zip(names, np.nanmean(se, axis=0).tolist(), strict=True)) if len(ok) else {},
            "mean_se_conventional": dict(zip(names, np.nanmean(raw, axis=0).tolist(), strict=True)) if len(ok) else {},
            "mean_colored_factor": dict(zip(names, np.nanmean(se / raw, axis=0).tolist(), strict=True))
            if len(ok) else {},
            "R_diag": None}


def monte_carlo(sample, n: int, seed0: int, label: str) -> tuple[list[dict], float]:
    from samara_cli.simulate.montecarlo import simulate_and_identify

    recs, t0 = [], time.perf_counter()
    for k in range(n):
        recs.append(simulate_and_identify(sample, seed0 + k))
        if (k + 1) % 10 == 0 or k + 1 == n:
            print(f"bench_design: {label}: {k + 1}/{n} flights, {time.perf_counter() - t0:.0f} s", flush=True)
    return recs, time.perf_counter() - t0


def noise_ratio(sample, model_R: np.ndarray, seeds: list[int]) -> list[float]:
    """Median over a few flights of diag(R̂ of the flight) / diag(R of the model)."""
    from samara_cli.simulate.montecarlo import identify_trim, stage_tables
    from samara_cli.simulate.truth import simulate_flight

    rs = []
    for s in seeds:
        fl = simulate_flight(dataclasses.replace(sample.spec, seed=s))
        doc = identify_trim(stage_tables(fl, sample.spec.measurement.input_delay_s)["trim"])
        if doc.oe is not None:
            rs.append(np.diag(doc.oe.noise_covariance) / np.diag(model_R))
    return np.median(np.array(rs), axis=0).tolist() if rs else []


def _clean(obj):  # NaN/inf -> None, numpy scalars -> Python
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=int(os.environ.get("SAMARA_DESIGN_FLIGHTS") or 100))
    ap.add_argument("--model", help="use this model.json instead of identifying the sample flights")
    ap.add_argument("--trim", help="with --model: the trim table to plan about")
    ap.add_argument("--check", action="store_true", help="only say whether the results file is stale")
    ap.add_argument("-o", "--output", default=str(OUT))
    a = ap.parse_args()
    if a.check:
        line = stale_line(json.loads(Path(a.output).read_text()), a.output)
        print(line or f"{a.output}: measured on the current source ({source_hash()})")
        raise SystemExit(1 if line else 0)
    from samara_cli.simulate.samples import SAMPLES
    from samara_cli.simulate.schedule import read_schedule_csv
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.sysid.result import IdentificationResult

    wall0, cpu0 = time.perf_counter(), time.process_time()
    load0 = os.getloadavg()
    code = code_state()          # the source this run imports (hashed before it starts)
    with tempfile.TemporaryDirectory(prefix="samara-bench-design-") as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        if a.model:
            model, trim = Path(a.model), Path(a.trim or Path(a.model).with_name("trim.parquet"))
        else:
            model, trim = sample_model(tmp)
        t_model = time.perf_counter() - t0
        sched = tmp / "schedule.csv"
        design = json.loads(_run(["design", str(model), "--trim", str(trim), "-o", str(sched), "--json"]).stdout)
        schedule = read_schedule_csv(sched)
        # 3. one flight of the schedule through the whole pipeline, by the command line
        line = design["schedule"]["simulate"].replace("samara simulate ", "").replace("flight.csv", str(tmp / "f.csv"))
        _run(["simulate", *line.split(), "--seed", "7"])
        _run(["run", str(tmp / "f.csv"), "--inputs", str(tmp / "f.inputs.csv"), "--vehicle",
              str(REPO / "sample_logs" / "vehicle.toml"), "-o", str(tmp / "flight"), "--quiet"])
        cli_flight = IdentificationResult.from_json((tmp / "flight" / "model.json").read_text())
        current = IdentificationResult.from_json(model.read_text())
    names = list(design["parameters"])
    limits = design["limits"]
    ms = design["candidates"]["multisine"]
    s0 = next(s for s in SAMPLES if s.name == DOUBLET)
    ms_spec = dataclasses.replace(s0.spec, input="schedule", schedule=schedule, loop="stabilised",
                                  loop_gain=tuple(design["loop"]["gain"]), trim_s=design["lead_in_s"],
                                  duration_s=None)
    ms_sample = dataclasses.replace(s0, name="designed_multisine", spec=ms_spec)
    peak_ms = peak_perturbation(simulate_flight(ms_spec), limits)
    peak_d = peak_perturbation(simulate_flight(s0.spec), limits)
    d_amp = s0.spec.amplitude_rad * peak_ms / peak_d
    d_sample = dataclasses.replace(s0, name="sample_doublet_same_peak", spec=dataclasses.replace(
        s0.spec, amplitude_rad=d_amp))
    recs_ms, t_ms = monte_carlo(ms_sample, a.flights, SEED_BASE, "designed multisine")
    recs_d, t_d = monte_carlo(d_sample, a.flights, SEED_BASE + 10000, "sample doublet at the same peak")
    st_ms, st_d = _stats(recs_ms, names), _stats(recs_d, names)
    R_model = np.asarray(current.oe.noise_covariance)
    st_ms["R_over_model"] = noise_ratio(ms_sample, R_model, [SEED_BASE + k for k in range(3)])
    st_d["R_over_model"] = noise_ratio(d_sample, R_model, [SEED_BASE + 10000 + k for k in range(3)])
    rows, within = {}, 0
    unc = (design.get("prediction") or {}).get("over_model_uncertainty") or {}
    for k in names:
        pred = ms["se"][k]
        sd, mse = st_ms["sd"].get(k, math.nan), st_ms["mean_se_corrected"].get(k, math.nan)
        ok = abs(sd / pred - 1) <= 0.25
        within += ok
        rows[k] = {"predicted_se": pred, "mc_sd": sd, "mc_mean_se_corrected": mse, "sd_over_predicted": sd / pred,
                   "mean_se_over_predicted": mse / pred, "within_25pct": bool(ok),
                   "mean_conventional_se_over_predicted": st_ms["mean_se_conventional"].get(k, math.nan) / pred,
                   "mc_colored_factor": st_ms["mean_colored_factor"].get(k),
                   "predicted_q10_q90": [unc.get("se_q10", {}).get(k), unc.get("se_q90", {}).get(k)],
                   "doublet_sd": st_d["sd"].get(k), "doublet_over_multisine": st_d["sd"].get(k, math.nan) / sd}
    ratios = [r["doublet_over_multisine"] for r in rows.values() if math.isfinite(r["doublet_over_multisine"])]
    med = float(np.median(ratios)) if ratios else math.nan
    results = {
        "code": code, "flights_per_case": a.flights,
        "model": {"source": "samara run on every sample log, then samara sysid on the five trim tables"
                  if not a.model else str(a.model), "records": len(current.data.records), "time_s": t_model},
        "design": {k: design[k] for k in ("band_hz", "band_reason", "lead_in_s", "manoeuvre_s", "record_s", "loop",
                                          "limits", "multisine", "best", "revolution")},
        "design_candidates_median_relative_se": {k: v["median_relative_se"] for k, v in design["candidates"].items()},
        "cli_flight": {"converged": cli_flight.oe.solver.converged if cli_flight.oe else None,
                       "estimates": {k: [p.estimate, p.se_corrected] for k, p in cli_flight.oe.parameters.items()}
                       if cli_flight.oe else None},
        "peak_perturbation": {"multisine": peak_ms, "sample_doublet": peak_d,
                              "doublet_amplitude_deg": math.degrees(d_amp),
                              "measure": "max over u, w, omega, beta0, beta1c of |x - trim| / limit on the truth"},
        "multisine": st_ms, "doublet": st_d, "parameters": rows,
        "checks": {"within_25pct": f"{within}/{len(names)} parameters: MC sd within 25 % of the predicted s.e.",
                   "within_25pct_count": within,
                   "median_doublet_over_multisine": med, "at_least_2x": bool(med >= 2.0)},
        "timing": {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0,
                   "children_cpu_s": resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime,
                   "mc_wall_s": {"multisine": t_ms, "doublet": t_d}, "loadavg_start": load0,
                   "loadavg_end": os.getloadavg()},
    }
    Path(a.output).write_text(json.dumps(_clean(results), indent=1, sort_keys=True, allow_nan=False) + "\n")
    print(f"bench_design: {within}/{len(names)} parameters within 25 % of the prediction; median doublet/multisine "
          f"sd {med:.2f}; wrote {a.output}")
    for k, r in rows.items():
        print(f"  {k:14s} pred {r['predicted_se']:.3g}  MC sd {r['mc_sd']:.3g} ({r['sd_over_predicted']:.2f})  "
              f"mean se {r['mc_mean_se_corrected']:.3g}  doublet sd {r['doublet_sd']:.3g} "
              f"({r['doublet_over_multisine']:.2f}x)")


if __name__ == "__main__":
    main()
