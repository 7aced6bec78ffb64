"""Throughput of the flap and trim stages on a one-hour 500 Hz log (1.8 M samples).

The kinematics arrays are built synthetically (a helical turn whose radius and speed wander
slowly, a spinning, flapping wing; Gaussian noise on position, azimuth and flap at the
level 0.2 mm markers give), so the benchmark does not depend on the other stages.
Reports samples/s and revolutions/s for both stages, library calls and the commands
(file to file, Parquet); flap also with a held θ0 that steps every 7.3 s (``flap_stepped_input_s``:
the spline's input terms, their gains pooled over the log's pieces), and that stage with the
spline pieces on one and on two threads (``flap_spline_threads``: best wall and CPU of each,
the same bits). ``python benchmarks/bench_flap_trim.py [--minutes M]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def synthetic_kinematics(minutes: float = 60.0, rate_hz: float = 500.0, seed: int = 0) -> dict:
    """Kinematics columns of a long wandering helical flight (see module docstring)."""
    from samara_cli.simulate.geometry import body_rotation, quaternion_from_matrix

    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * rate_hz)
    t = np.arange(n) / rate_hz
    omega = 2 * math.pi * 9.0 * (1 + 0.03 * np.sin(2 * math.pi * t / 47.0))
    psi_w = 0.3 + np.cumsum(omega) / rate_hz
    u = 1.0 + 0.1 * np.sin(2 * math.pi * t / 31.0)
    psid = 0.8 + 0.15 * np.sin(2 * math.pi * t / 23.0)
    psi_cg = np.cumsum(psid) / rate_hz
    vx, vy = u * np.cos(psi_cg), u * np.sin(psi_cg)
    x = np.cumsum(vx) / rate_hz
    y = np.cumsum(vy) / rate_hz
    z = 1.5 + 0.02 * np.sin(2 * math.pi * t / 60.0)
    b1s = np.arctan(-u * -psid / 9.80665)
    beta = 0.14 + b1s * np.sin(psi_w - psi_cg) + 0.03 * np.cos(psi_w - psi_cg)
    q = quaternion_from_matrix(body_rotation(psi_w, beta, np.full(n, 0.1), 1))
    pos = np.column_stack([x, y, z]) + rng.normal(0, 1.5e-4, (n, 3))
    v = np.full((n, 3), np.nan)
    v[1:-1] = (pos[2:] - pos[:-2]) * (rate_hz / 2)
    return {
        "t": t, "frame": np.arange(n, dtype=np.int64), "segment": np.zeros(n, np.int64),
        "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "rms": np.full(n, 2e-4), "n_markers": np.full(n, 3, np.int64), "valid": np.ones(n, bool),
        "theta0": np.full(n, 0.14), "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2],
        "psi_w": psi_w + rng.normal(0, 2.8e-3, n), "beta": beta + rng.normal(0, 3e-3, n),
        "omega": omega,
    }


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _spline_threads(kin: dict, repeat: int) -> dict:
    """The flap stage (stepped input) with its spline pieces on 1 and 2 threads
    (:data:`samara_cli.flap_spline.SPLINE_WORKERS`), interleaved: best wall and CPU (all
    threads) of each, and whether the revolutions are the same bits."""
    import samara_cli.flap_spline as FS
    from samara_cli.flap import compute_revolutions

    default = FS.SPLINE_WORKERS
    best: dict[int, list[float]] = {1: [math.inf, math.inf], 2: [math.inf, math.inf]}
    outs = {}
    try:
        for _ in range(max(repeat, 2)):
            for k in (1, 2):
                FS.SPLINE_WORKERS = k
                t0, c0 = time.perf_counter(), time.process_time()
                outs[k] = compute_revolutions(kin)[0]
                best[k] = [min(best[k][0], time.perf_counter() - t0), min(best[k][1], time.process_time() - c0)]
    finally:
        FS.SPLINE_WORKERS = default
    same = all(np.asarray(outs[1][c]).tobytes() == np.asarray(outs[2][c]).tobytes() for c in outs[1])
    return {"one_s": round(best[1][0], 3), "one_cpu_s": round(best[1][1], 3), "two_s": round(best[2][0], 3),
            "two_cpu_s": round(best[2][1], 3), "same_bits": bool(same), "default_workers": default}


def run(results: dict, tmpdir, minutes: float = 60.0, repeat: int = 2) -> dict:
    """Measure both stages; results["flap_trim"] = {...}."""
    from samara_cli.flap import compute_revolutions
    from samara_cli.trim import compute_trim

    tmpdir = Path(tmpdir)
    t0 = time.perf_counter()
    kin = synthetic_kinematics(minutes)
    build_s = time.perf_counter() - t0
    n = len(kin["t"])
    flap_s, (revs, fsum) = _best(lambda: compute_revolutions(kin), repeat)
    nrev = len(revs["t"])
    # a held input that steps every 7.3 s: the spline fit's input terms, one set of gains pooled
    # over the log's pieces (samara_cli.flap_spline; a constant input has none)
    stepped = dict(kin, theta0=0.14 + 0.02 * (np.floor(kin["t"] / 7.3) % 2))
    flap_input_s, _ = _best(lambda: compute_revolutions(stepped), repeat)
    threads = _spline_threads(stepped, repeat)
    trim_s, (trim, tsum) = _best(lambda: compute_trim(revs), repeat)
    out = {
        "log_minutes": minutes, "samples": n, "revolutions": nrev, "build_s": round(build_s, 2),
        "flap_s": round(flap_s, 3), "flap_samples_per_s": round(n / flap_s), "flap_revolutions_per_s": round(nrev / flap_s),
        "flap_stepped_input_s": round(flap_input_s, 3),
        "trim_s": round(trim_s, 4), "trim_revolutions_per_s": round(nrev / trim_s),
        "trim_samples_per_s": round(n / trim_s),
        "flap_dropped": fsum["dropped"], "trim_segments": tsum["n_segments"],
        "flap_spline_threads": threads,
        "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
    }
    # the commands, file to file (read Parquet, compute, write Parquet with provenance)
    try:
        from samara_cli.artifacts import write_table
        from samara_cli.table import stage_table

        kp = tmpdir / "kinematics.parquet"
        write_table(stage_table("velocity", kin, {}), str(kp))
        exe = [sys.executable, "-m", "samara_cli"]
        for stage, src, dst in (("flap", kp, tmpdir / "revolutions.parquet"), ("trim", tmpdir / "revolutions.parquet",
                                                                               tmpdir / "trim.parquet")):
            t0 = time.perf_counter()
            subprocess.run(exe + [stage, str(src), "-o", str(dst), "--json"], check=True, capture_output=True)
            out[f"{stage}_command_wall_s"] = round(time.perf_counter() - t0, 2)
    except Exception as e:  # artifacts or CLI not available: library numbers still stand
        out["command_error"] = f"{type(e).__name__}: {e}"
    results["flap_trim"] = out
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="samara-bench-flap-") as d:
        run(results, d, a.minutes, a.repeat)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    main()
