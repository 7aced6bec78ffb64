"""``make bench``: the figures the issues ask for, measured on this machine.

Runs each stage's benchmark module (``bench_*.py`` beside this file, each with a
``run(results, tmpdir)`` function), then the whole pipeline on a one-hour 500 Hz log
(``samara run``, wall time and peak memory) and a campaign of 50 one-minute logs with
``make -j2 all``. Writes ``benchmarks/results.json``.

Options: ``--quick`` (10-minute log, 6-flight campaign) for a fast look;
``--only NAME`` to run one part (ingest, pose, flap_trim, sysid, e2e, help, pipeline, campaign).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

from common import run_measured  # noqa: E402

STAGE_BENCHES = ("ingest", "pose", "flap_trim", "sysid", "e2e")


def bench_help(results: dict) -> None:
    exe = [sys.executable, "-m", "samara_cli"]
    times = {}
    for args in (["--help"], ["pose", "--help"], ["sysid", "--help"], ["ingest", "--help"]):
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            subprocess.run(exe + args, capture_output=True, check=True)
            best = min(best, time.perf_counter() - t0)
        times[" ".join(["samara"] + args)] = round(best, 4)
    results["help_s"] = times


def _run_timed(cmd: list[str], cwd: Path | None = None) -> tuple[float, float]:
    """Wall time and peak RSS (MB) of one command and its descendants, started by a small
    launcher so that this process's own size does not leak into the figure."""
    if cwd is not None:
        cmd = ["env", "-C", str(cwd)] + cmd
    return run_measured(cmd)


def bench_pipeline(results: dict, tmp: Path, minutes: float) -> None:
    samara = [sys.executable, "-m", "samara_cli"]
    log = tmp / "hour.csv"
    t0 = time.perf_counter()
    subprocess.run(samara + ["simulate", "-o", str(log), "--format", "motive", "--duration", str(minutes * 60), "--loop", "stabilised", "--input", "multisine", "--manoeuvre", "6",
                             "--seed", "7"], check=True, capture_output=True)
    sim_s = time.perf_counter() - t0
    inputs = tmp / "hour.inputs.csv"
    vehicle = REPO / "sample_logs" / "vehicle.toml"
    wall, rss = _run_timed(samara + ["run", str(log), "--inputs", str(inputs), "--vehicle", str(vehicle),
                                     "-o", str(tmp / "hour"), "--quiet"])
    frames = int(minutes * 60 * 500)
    stages = {}
    for stage, args in (("ingest", ["ingest", str(log), "--inputs", str(inputs), "--vehicle", str(vehicle), "-o", str(tmp / "s_markers.parquet")]),
                        ("pose", ["pose", str(tmp / "s_markers.parquet"), "--vehicle", str(vehicle), "-o", str(tmp / "s_pose.parquet")]),
                        ("velocity", ["velocity", str(tmp / "s_pose.parquet"), "-o", str(tmp / "s_kin.parquet")]),
                        ("flap", ["flap", str(tmp / "s_kin.parquet"), "-o", str(tmp / "s_rev.parquet")]),
                        ("trim", ["trim", str(tmp / "s_rev.parquet"), "-o", str(tmp / "s_trim.parquet")]),
                        ("sysid", ["sysid", str(tmp / "s_trim.parquet"), "-o", str(tmp / "s_model.json")])):
        w, r = _run_timed(samara + args + ["--json"])
        stages[stage] = {"wall_s": round(w, 3), "peak_rss_mb": round(r, 1), "frames_per_s": round(frames / w)}
    results["pipeline"] = {
        "log_minutes": minutes, "frames": frames, "csv_mb": round(log.stat().st_size / 1e6, 1),
        "simulate_s": round(sim_s, 2), "samara_run_wall_s": round(wall, 2), "samara_run_peak_rss_mb": round(rss, 1),
        "per_stage_commands": stages,
        "budget": "one-hour log: samara run < 15 s, peak memory < 1.5 GB",
    }


def bench_campaign(results: dict, tmp: Path, n: int) -> None:
    logs = tmp / "campaign"
    logs.mkdir()
    samara = [sys.executable, "-m", "samara_cli"]
    for i in range(n):
        subprocess.run(samara + ["simulate", "-o", str(logs / f"f{i:02d}.csv"), "--format", "motive",
                                 "--duration", "60", "--loop", "stabilised", "--input", "multisine", "--manoeuvre", "6", "--seed", str(100 + i)], check=True, capture_output=True)
    (logs / "vehicle.toml").write_text((REPO / "sample_logs" / "vehicle.toml").read_text())
    build = tmp / "build"
    cmd = ["make", "-C", str(REPO), "-j2", "all", f"LOGS={logs}", f"BUILD={build}", f"VENV={Path(sys.executable).parents[1]}"]
    wall, rss = _run_timed(cmd)
    results["campaign"] = {"flights": n, "minutes_each": 1, "make_j2_wall_s": round(wall, 2),
                           "s_per_flight": round(wall / n, 3), "peak_rss_mb_largest_child": round(rss, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", action="append")
    ap.add_argument("-o", "--output", default=str(HERE / "results.json"))
    a = ap.parse_args()
    only = set(a.only or [])
    results: dict = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}}
    with tempfile.TemporaryDirectory(prefix="samara-bench-") as d:
        tmp = Path(d)
        for name in STAGE_BENCHES:
            if only and name not in only:
                continue
            try:
                mod = importlib.import_module(f"bench_{name}")
            except ModuleNotFoundError:
                results[name] = {"skipped": "no benchmark module"}
                continue
            sub = tmp / name
            sub.mkdir()
            print(f"bench: {name} …", flush=True)
            try:
                mod.run(results, sub)
            except Exception:
                results[name + "_error"] = traceback.format_exc(limit=3)
        if not only or "help" in only:
            bench_help(results)
        if not only or "pipeline" in only:
            print("bench: pipeline …", flush=True)
            bench_pipeline(results, tmp, 10.0 if a.quick else 60.0)
        if not only or "campaign" in only:
            print("bench: campaign …", flush=True)
            bench_campaign(results, tmp, 6 if a.quick else 50)
    text = json.dumps(results, indent=2, sort_keys=True)
    Path(a.output).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
