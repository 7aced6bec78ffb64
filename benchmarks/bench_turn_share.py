"""Monte Carlo: long records with a quiet tail, u measured as a chord speed in a turn.

The flight is ``bench_sysid.long_log_table``'s (Table 2's unstable model under a stabilising
loop, a 6 s random multistep of θ0, then quiet trim; exact revolution means at 8 rev/s), with
the sample logs' noise, except that u's is the error of a chord speed turning by the turn angle
α = 0.1 rad per revolution (0.8 rad/s at 8 rev/s, the pipeline's one-hour log), written from
the geometry (``samara_cli.simulate.averaged.averaged_table``: cos α a(i+1) − a(i) + sin α c(i+1),
isotropic end-point errors), not from the moving average the estimator assumes.

Each flight is identified twice with ``samara sysid``'s defaults (zero-order hold, exact for
these flights): with the default model, whose u carries the turn's white share
(``white_share = "turn"``, :mod:`samara_cli.sysid.noise_model`), and with u declared purely
differenced (the model before it). Reported per record length and model: the coverage of the
13 parameters' ±2 corrected-s.e. intervals with its 95 % Wilson interval, the RMS standardised
error, and per parameter the mean standardised error (bias in s.e.) with its 95 % interval.

Writes ``benchmarks/results_turn_share.json`` (stamped with the package source hash: ``make
bench-check``). Run: ``python benchmarks/bench_turn_share.py [--flights 40] [--seconds 600 3600]``
(two processes; about 3 minutes for 40 flights of each length on this machine), ``--pipeline-flights
N``: also N simulated one-hour logs through every stage (about a minute each), ``--pipeline-cuts
60 600 1800``: those also identified on their first 60, 600, 1800 s (``--time-range``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SAMARA_THREADS", "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bench_sysid  # noqa: E402
from bench_e2e import code_state  # noqa: E402

TURN_ANGLE = 0.1
SEED_BASE = 5100
OUT = HERE / "results_turn_share.json"


def _models():
    from samara_cli.sysid import default_model

    m = default_model()
    plain = replace(m, outputs=tuple(replace(o, white_share=0.0, white_share_expr="") for o in m.outputs))
    return {"turn_share": m, "differenced": plain}


def one_flight(job: tuple[float, int]) -> dict:
    """Both fits of one flight: the standardised errors of the 13 parameters per model."""
    from samara_cli.sysid import SysidParameters

    seconds, seed = job
    tab = bench_sysid.long_log_table(seconds, seed=seed, turn_angle=TURN_ANGLE)
    truth = dict(bench_sysid.TRUTH, X_u=0.8978)
    out: dict = {"seconds": seconds, "seed": seed}
    for name, model in _models().items():
        out[name] = _fit(tab, model, SysidParameters(input_hold="zoh"), truth)
    return out


def _fit(tab, model, params, truth: dict) -> dict:
    """One identification: the standardised errors (estimate − truth)/corrected s.e. of output
    error, whether it converged and its wall time (or why output error was skipped)."""
    from samara_cli.sysid import identify

    t0 = time.perf_counter()
    doc = identify([tab], model, params)
    if doc.oe is None:
        return {"skipped": str(doc.oe_skipped)}
    return {"z": {k: (v.estimate - truth[k]) / v.se_corrected for k, v in doc.oe.parameters.items()},
            "converged": bool(doc.oe.solver.converged), "wall_s": round(time.perf_counter() - t0, 2)}


def pipeline_flight(job: tuple[int, tuple[float, ...]]) -> dict:
    """One simulated one-hour log through every stage (``samara simulate --duration 3600 --loop
    stabilised --input multisine --manoeuvre 6``, then ``samara run``, in a temporary folder),
    its trim table identified with both models, and on each cut of ``job[1]`` with the turn's
    share: the standardised errors against the truth file."""
    import subprocess
    import tempfile

    from samara_cli.artifacts import read_table
    from samara_cli.sysid import SysidParameters

    seed, cuts = job
    samara = [sys.executable, "-m", "samara_cli"]
    with tempfile.TemporaryDirectory(prefix="samara-turn-") as d:
        log = Path(d) / "hour.csv"
        subprocess.run(samara + ["simulate", "-o", str(log), "--format", "motive", "--duration", "3600", "--loop",
                                 "stabilised", "--input", "multisine", "--manoeuvre", "6", "--seed", str(seed)],
                       check=True, capture_output=True)
        subprocess.run(samara + ["run", str(log), "--inputs", str(log.with_suffix(".inputs.csv")), "--vehicle",
                                 str(HERE.parent / "sample_logs" / "vehicle.toml"), "-o", str(Path(d) / "run")],
                       check=True, capture_output=True)
        truth = json.loads(log.with_suffix(".truth.json").read_text())["model"]["parameters"]
        tab = read_table(Path(d) / "run" / "trim.parquet")
    out: dict = {"seconds": "pipeline_3600", "seed": seed}
    models = _models()
    for name, model in models.items():
        out[name] = _fit(tab, model, SysidParameters(), truth)
    for cut in cuts:
        out[f"turn_share_first_{cut:.0f}_s"] = _fit(tab, models["turn_share"],
                                                   SysidParameters(time_range_s=(0.0, float(cut))), truth)
    return out


def wilson(k: int, n: int, z: float = 1.96) -> list[float]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return [float("nan"), float("nan")]
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return [round(c - h, 4), round(c + h, 4)]


def summarise(rows: list[dict], seconds: float | str, name: str) -> dict:
    fits = [r[name] for r in rows if r["seconds"] == seconds and name in r and "z" in r[name]]
    if not fits:
        return {"flights": 0}
    names = list(fits[0]["z"])
    Z = np.array([[f["z"][k] for k in names] for f in fits])
    inside = int(np.sum(np.abs(Z) <= 2))
    n = Z.size
    mean = Z.mean(axis=0)
    half = 1.96 * Z.std(axis=0, ddof=1) / math.sqrt(len(fits))
    return {"flights": len(fits), "converged": int(sum(f["converged"] for f in fits)),
            "coverage_2se": round(inside / n, 4), "coverage_ci95": wilson(inside, n),
            "rms_z": round(float(np.sqrt(np.mean(Z ** 2))), 3),
            "mean_z": {k: [round(float(mean[i]), 2), round(float(mean[i] - half[i]), 2), round(float(mean[i] + half[i]), 2)]
                       for i, k in enumerate(names)},
            "median_wall_s": float(np.median([f["wall_s"] for f in fits]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=40)
    ap.add_argument("--seconds", type=float, nargs="+", default=[600.0, 3600.0])
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--pipeline-flights", type=int, default=0,
                    help="also this many one-hour logs simulated and run through every stage (about 1 min each)")
    ap.add_argument("--pipeline-cuts", type=float, nargs="*", default=[],
                    help="the pipeline flights also identified on their first CUT seconds (turn share)")
    ap.add_argument("-o", "--output", type=Path, default=OUT)
    a = ap.parse_args()
    jobs = [(s, SEED_BASE + k) for s in a.seconds for k in range(a.flights)]
    t0 = time.perf_counter()
    with get_context("spawn").Pool(a.processes) as pool:
        rows = list(pool.imap_unordered(one_flight, sorted(jobs, key=lambda j: -j[0])))
        rows += list(pool.imap_unordered(pipeline_flight, [(SEED_BASE + k, tuple(a.pipeline_cuts))
                                                           for k in range(a.pipeline_flights)]))
    res = {"code": code_state(), "turn_angle_rad": TURN_ANGLE, "flights_per_length": a.flights,
           "seed_base": SEED_BASE, "wall_s": round(time.perf_counter() - t0, 1),
           "flight": "bench_sysid.long_log_table: Table 2 (X_u unstable) under a stabilising loop, 6 s multistep, "
                     "quiet rest; u's noise that of a chord speed turning by turn_angle per revolution",
           "results": {f"{s:.0f}_s": {name: summarise(rows, s, name) for name in ("turn_share", "differenced")}
                       for s in a.seconds}}
    if a.pipeline_flights:
        res["pipeline_flights"] = a.pipeline_flights
        res["results"]["pipeline_3600_s"] = {name: summarise(rows, "pipeline_3600", name)
                                             for name in ("turn_share", "differenced")}
        for cut in a.pipeline_cuts:
            key = f"turn_share_first_{cut:.0f}_s"
            res["results"][f"pipeline_first_{cut:.0f}_s"] = {"turn_share": summarise(rows, "pipeline_3600", key)}
    a.output.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    for length, by in res["results"].items():
        for name, r in by.items():
            if r.get("flights"):  # (the pipeline cuts: the turn share only)
                print(f"{length:>7} {name:>11}: coverage {r['coverage_2se']:.3f} {r['coverage_ci95']}, "
                      f"RMS z {r['rms_z']:.2f}, converged {r['converged']}/{r['flights']}", flush=True)


if __name__ == "__main__":
    main()
