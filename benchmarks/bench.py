"""``make bench``: the figures the issues ask for, measured on this machine.

Runs each stage's benchmark module (``bench_*.py`` beside this file, each with a
``run(results, tmpdir)`` function), then the whole pipeline on a one-hour 500 Hz log
(``samara run``, wall time and peak memory; per stage: import, read, compute, write and the
command's wall time and peak; ``samara run`` in process: each stage's wall and CPU seconds, the
input delay's estimate overlapping the pose and each write the next stage), ``samara export``
of that run (wall, peak, and in-process import / read / setup / stream), and a campaign of 50
one-minute logs with ``make -j2 all`` and ``samara campaign``. Updates the keys it measured in ``benchmarks/results.json`` (with the
machine: CPU, cores, load average at the start).

Options: ``--quick`` (10-minute log, 6-flight campaign) for a fast look;
``--only NAME`` to run one part (ingest, pose, flap_trim, sysid, e2e, help, pipeline, export,
campaign; export needs pipeline's run folder, so ``--only export`` runs the pipeline too);
``--baseline DIR``: also time ``samara export`` from another source tree (e.g. ``git archive
HEAD | tar -x -C DIR``), side by side in the same run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import statistics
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

from common import run_measured, run_measured_cpu  # noqa: E402

STAGE_BENCHES = ("ingest", "pose", "flap_trim", "sysid", "e2e")


#: runs of the budgeted one-hour commands (samara run, samara sysid): best and median reported
RUN_REPEATS = 3

HELP_COMMANDS = ("ingest", "pose", "velocity", "flap", "trim", "sysid", "run", "export", "campaign", "report")
#: stage -> (library module, input artifact, output artifact) for the per-stage breakdown
STAGE_PARTS = {"ingest": ("samara_cli.ingest", None, "markers.parquet"),
               "pose": ("samara_cli.pose", "markers.parquet", "pose.parquet"),
               "velocity": ("samara_cli.velocity", "pose.parquet", "kinematics.parquet"),
               "flap": ("samara_cli.flap", "kinematics.parquet", "revolutions.parquet"),
               "trim": ("samara_cli.trim", "revolutions.parquet", "trim.parquet"),
               "sysid": ("samara_cli.sysid.identify", "trim.parquet", None)}

_PARTS_CHILD = """
import json, sys, time
t0 = time.perf_counter()
import importlib
importlib.import_module(sys.argv[1])
from samara_cli.artifacts import read_table, write_table
t1 = time.perf_counter()
out = {"import_s": t1 - t0}
if sys.argv[2]:
    read_table(sys.argv[2]); out["read_s"] = time.perf_counter() - t1
if sys.argv[3]:
    t = read_table(sys.argv[3]); t2 = time.perf_counter(); write_table(t, sys.argv[4])
    out["write_s"] = time.perf_counter() - t2
print(json.dumps(out))
"""

_EXPORT_CHILD = """
import json, resource, sys, time
def peak(): return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
def cpu(): return time.process_time()
t0, c0 = time.perf_counter(), cpu()
from samara_cli.report import export as ex
from samara_cli.runfolder import load_run
from samara_cli.vehicle import load_vehicle
t1, c1 = time.perf_counter(), cpu(); out = {"import_s": t1 - t0, "import_cpu_s": c1 - c0, "peak_after_import_mb": peak()}
fits = ex.model_fits_first(sys.argv[1])
t2, c2 = time.perf_counter(), cpu(); out.update(model_replay_s=t2 - t1, model_replay_cpu_s=c2 - c1)
run = load_run(sys.argv[1]); run.cache.update(fits); veh = load_vehicle(sys.argv[3])
t3, c3 = time.perf_counter(), cpu(); out.update(read_s=t3 - t2, read_cpu_s=c3 - c2, peak_after_read_mb=peak())
ex.export_run(run, sys.argv[2], ex.ExportParameters(encoding=sys.argv[4]), veh)
t4, c4 = time.perf_counter(), cpu(); out.update(build_compress_write_s=t4 - t3, build_compress_write_cpu_s=c4 - c3,
                                                peak_mb=peak())
print(json.dumps({k: round(v, 3) for k, v in out.items()}))
"""

#: ``samara run`` as a library call: per stage, its wall seconds and the process's CPU seconds
#: over the same span (every thread: the writer's work on the previous artifact is in it)
_RUN_CHILD = """
import json, os, resource, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from samara_cli.pipeline import FlightOptions, run_flight
out = {"import": {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}}
last = [time.perf_counter(), time.process_time()]
def progress(ev):
    w, c = time.perf_counter(), time.process_time()
    out[ev.stage] = {"wall_s": w - last[0], "cpu_s": c - last[1], "stage_seconds": ev.seconds}
    last[:] = [w, c]
load = os.getloadavg()[0]
run_flight(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], FlightOptions(), progress=progress, keep_tables=False)
out["total"] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "load_1min_at_start": load}
print(json.dumps({k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in out.items()}))
"""

#: like benchmarks/common.py's launcher, and the command's CPU time (user + system, children included)
_CPU_LAUNCHER = """
import json, os, sys, time
cmd = json.loads(sys.argv[1])
with open(sys.argv[2] if len(sys.argv) > 2 else os.devnull, "wb") as null:
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    pid = os.posix_spawn(cmd[0], cmd, dict(os.environ), file_actions=[(os.POSIX_SPAWN_DUP2, null.fileno(), 1)])
    _, status, ru = os.wait4(pid, 0)
    wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "cpu": ru.ru_utime + ru.ru_stime, "rss_kb": ru.ru_maxrss, "load_1min": load,
                  "code": os.waitstatus_to_exitcode(status)}))
"""


def _run_cpu(cmd: list[str], cwd: Path | None = None, stdout: Path | None = None) -> dict:
    """``wall_s``, ``cpu_s`` (user + system), ``peak_rss_mb`` of one command started by a small
    launcher (see :func:`common.run_measured`), and the 1-minute load average when it started;
    the command's standard output goes to ``stdout`` (default: discarded)."""
    import shutil

    if cwd is not None:
        cmd = ["env", "-C", str(cwd)] + cmd
    cmd = [shutil.which(cmd[0]) or cmd[0], *cmd[1:]]
    r = subprocess.run([sys.executable, "-c", _CPU_LAUNCHER, json.dumps(cmd), *([str(stdout)] if stdout else [])],
                       capture_output=True, text=True, check=True)
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    if doc["code"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr}")
    return {"wall_s": round(doc["wall"], 2), "cpu_s": round(doc["cpu"], 2), "peak_rss_mb": round(doc["rss_kb"] / 1024, 1),
            "load_1min_at_start": round(doc["load_1min"], 2)}


def machine() -> dict:
    """Python, platform, CPU model and count, memory, load average when the benchmark starts."""
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        mem = next(int(x.split()[1]) for x in Path("/proc/meminfo").read_text().splitlines()
                   if x.startswith("MemTotal")) / 1e6
    except (OSError, StopIteration):
        mem = float("nan")
    return {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
            "cpu": cpu, "mem_gb": round(mem, 1), "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
            "note": "shared machine: other sessions run at the same time; compare figures of one run only"}


def bench_help(results: dict) -> None:
    exe = [sys.executable, "-m", "samara_cli"]
    # the bytecode of the current source, as an installed package has it (`make install` compiles
    # it once; with PYTHONDONTWRITEBYTECODE set, edited modules would be compiled at every start)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(Path(__file__).resolve().parents[1] / "samara_cli")],
                   capture_output=True, check=False)
    times = {}
    for args in (["--help"], *([c, "--help"] for c in HELP_COMMANDS)):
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
    load0 = os.getloadavg()
    # the command three times (the first one's folder is the one the other parts use): on a shared
    # machine the fastest of them is the figure nearest the machine's own speed, the spread says how
    # much the other sessions took (timeit's rule: the minimum)
    import shutil

    runs = []
    for k in range(RUN_REPEATS):
        folder = tmp / ("hour" if k == 0 else f"hour_rep{k}")
        runs.append(run_measured_cpu(samara + ["run", str(log), "--inputs", str(inputs), "--vehicle", str(vehicle),
                                               "-o", str(folder), "--quiet"]))
        if k:                       # (a new folder each time, removed outside the timing)
            shutil.rmtree(folder)
    wall, rss, cpu = runs[0]
    frames = int(minutes * 60 * 500)
    stages = {}
    for stage, args in (("ingest", ["ingest", str(log), "--inputs", str(inputs), "--vehicle", str(vehicle), "-o", str(tmp / "s_markers.parquet")]),
                        ("pose", ["pose", str(tmp / "s_markers.parquet"), "--vehicle", str(vehicle), "-o", str(tmp / "s_pose.parquet")]),
                        ("velocity", ["velocity", str(tmp / "s_pose.parquet"), "-o", str(tmp / "s_kin.parquet")]),
                        ("flap", ["flap", str(tmp / "s_kin.parquet"), "-o", str(tmp / "s_rev.parquet")]),
                        ("trim", ["trim", str(tmp / "s_rev.parquet"), "-o", str(tmp / "s_trim.parquet")]),
                        ("sysid", ["sysid", str(tmp / "s_trim.parquet"), "-o", str(tmp / "s_model.json")])):
        w, r, c = run_measured_cpu(samara + args + ["--json"])
        stages[stage] = {"wall_s": round(w, 3), "cpu_s": round(c, 3), "peak_rss_mb": round(r, 1),
                         "frames_per_s": round(frames / w)}
        if stage == "sysid":         # (the budgeted one: as samara run, three times)
            again = [w] + [run_measured_cpu(samara + args + ["--json"])[0] for _ in range(RUN_REPEATS - 1)]
            stages[stage].update({"walls_s": [round(x, 3) for x in again], "best_wall_s": round(min(again), 3),
                                  "median_wall_s": round(statistics.median(again), 3)})
    run_json = subprocess.run(samara + ["run", str(log), "--inputs", str(inputs), "--vehicle", str(vehicle),
                                        "-o", str(tmp / "hour_j"), "--json"], capture_output=True, text=True)
    in_run = {}
    if run_json.returncode == 0:
        in_run = {k: v.get("seconds") for k, v in json.loads(run_json.stdout).get("stages", {}).items()}
    r = subprocess.run([sys.executable, "-c", _RUN_CHILD, str(log), str(vehicle), str(inputs), str(tmp / "hour_cpu")],
                       capture_output=True, text=True, cwd=REPO)
    in_process = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {"error": r.stderr[-400:]}
    for stage, (module, src, dst) in STAGE_PARTS.items():
        args = [module, str(tmp / "hour" / src) if src else "", str(tmp / "hour" / dst) if dst else "",
                str(tmp / f"rewrite_{dst}") if dst else ""]
        r = subprocess.run([sys.executable, "-c", _PARTS_CHILD, *args], capture_output=True, text=True, check=True)
        parts = json.loads(r.stdout.strip().splitlines()[-1])
        if in_run.get(stage) is not None:       # the writes are on the writer thread, overlapping the next stage
            parts["compute_in_samara_run_s"] = in_run[stage]
        if stage in in_process:
            parts["in_process_wall_s"] = in_process[stage]["wall_s"]
            parts["in_process_cpu_s"] = in_process[stage]["cpu_s"]
        stages[stage].update({k: round(v, 3) for k, v in parts.items()})
    results["pipeline"] = {
        "log_minutes": minutes, "frames": frames, "csv_mb": round(log.stat().st_size / 1e6, 1),
        "simulate_s": round(sim_s, 2), "samara_run_wall_s": round(wall, 2), "samara_run_cpu_s": round(cpu, 2),
        "samara_run_walls_s": [round(x[0], 2) for x in runs], "samara_run_best_wall_s": round(min(x[0] for x in runs), 2),
        "samara_run_median_wall_s": round(statistics.median(x[0] for x in runs), 2),
        "samara_run_peak_rss_mb_max": round(max(x[1] for x in runs), 1),
        "samara_run_peak_rss_mb": round(rss, 1), "load_average_around_samara_run": [round(x, 2) for x in load0],
        "per_stage_commands": stages, "samara_run_in_process": in_process,
        "budget": "one-hour log: samara run < 8 s wall, peak memory < 1 GB (wall on an unloaded machine: "
                  "compare cpu_s when the load average is above the core count)",
    }


def bench_export(results: dict, tmp: Path, baseline: str | None) -> None:
    """``samara export`` of the pipeline's run folder: wall, CPU and peak of the command in the
    default CDR encoding and with ``--encoding json`` (and of a baseline source tree), side by side,
    and the in-process parts (import, model replay, read, build + compress + write)."""
    folder, vehicle = tmp / "hour", REPO / "sample_logs" / "vehicle.toml"
    if not folder.is_dir():
        results["export"] = {"skipped": "no run folder (run the pipeline part)"}
        return
    out: dict = {"run_folder_mb": round(sum(f.stat().st_size for f in folder.iterdir()) / 1e6, 1)}
    trees = [("current", str(REPO), "cdr"), ("current_json", str(REPO), "json")]
    trees += [("baseline", str(Path(baseline).resolve()), None)] if baseline else []
    for name, tree, encoding in trees:
        cmd = ["env", f"PYTHONPATH={tree}", sys.executable, "-m", "samara_cli", "export", str(folder), "-o",
               str(tmp / f"export_{name}.mcap"), "--vehicle", str(vehicle), "--json"]
        cmd += ["--encoding", encoding] if encoding else []
        out[name] = _run_cpu(cmd, cwd=tmp)    # not from the repo: `-m` puts the cwd first on sys.path
        out[name]["mcap_mb"] = round((tmp / f"export_{name}.mcap").stat().st_size / 1e6, 1)
    r = subprocess.run([sys.executable, "-c", _EXPORT_CHILD, str(folder), str(tmp / "export_parts.mcap"), str(vehicle),
                        "cdr"], capture_output=True, text=True, check=True)
    out["current_in_process"] = json.loads(r.stdout.strip().splitlines()[-1])
    out["budget"] = "one-hour run: samara export < 10 s, peak < 1.5 GB"
    out["note"] = ("current: default CDR messages; current_json: --encoding json (the old layout, minus the pose "
                   "columns in /samara/kinematics); wall on a shared 2-core machine: see load_1min_at_start, cpu_s")
    results["export"] = out


def bench_samara_campaign(results: dict, tmp: Path) -> None:
    """``samara campaign`` on the logs bench_campaign made: one pool, imports once per campaign;
    wall and CPU of the whole command (main process + workers), the peak of the main process, and
    where the flights' time went (``--json`` profile)."""
    logs, build = tmp / "campaign", tmp / "build_pool"
    cmd = [sys.executable, "-m", "samara_cli", "campaign", str(logs), "-o", str(build), "-j", "2", "--json"]
    first = _run_cpu(cmd, stdout=tmp / "campaign.json")
    n = len([p for p in logs.glob("f*.csv") if not p.name.endswith(".inputs.csv")])   # the flights, not their inputs
    again = _run_cpu(cmd)
    p = json.loads((tmp / "campaign.json").read_text())["profile"]
    # the workers are children of the pool's fork server, which the command does not wait for: their
    # CPU is not in the command's rusage, so it is taken from the --json profile (each worker's own count)
    cpu = first["cpu_s"] + p["flight_cpu_s"]
    entry = {"samara_campaign_j2": {**first, "cpu_s_main": first["cpu_s"], "cpu_s_workers": p["flight_cpu_s"],
                                    "cpu_s": round(cpu, 2)},
             "samara_campaign_j2_wall_s": first["wall_s"],
             "samara_campaign_s_per_flight": round(first["wall_s"] / max(n, 1), 3),
             "samara_campaign_cpu_s_per_flight": round(cpu / max(n, 1), 3),
             "samara_campaign_peak_rss_mb": first["peak_rss_mb"], "samara_campaign_up_to_date": again,
             "samara_campaign_up_to_date_wall_s": again["wall_s"],
             "profile": {**p, "note": "the first run: worker CPU and per-stage wall seconds summed over flights"}}
    results.setdefault("campaign", {}).update(entry)


def bench_campaign(results: dict, tmp: Path, n: int, make: bool = True) -> None:
    logs = tmp / "campaign"
    logs.mkdir()
    samara = [sys.executable, "-m", "samara_cli"]
    for i in range(n):
        subprocess.run(samara + ["simulate", "-o", str(logs / f"f{i:02d}.csv"), "--format", "motive",
                                 "--duration", "60", "--loop", "stabilised", "--input", "multisine", "--manoeuvre", "6", "--seed", str(100 + i)], check=True, capture_output=True)
    (logs / "vehicle.toml").write_text((REPO / "sample_logs" / "vehicle.toml").read_text())
    results["campaign"] = {"flights": n, "minutes_each": 1}
    if not make:
        return
    build = tmp / "build"
    cmd = ["make", "-C", str(REPO), "-j2", "all", f"LOGS={logs}", f"BUILD={build}", f"VENV={Path(sys.executable).parents[1]}"]
    wall, rss = _run_timed(cmd)
    results["campaign"].update({"make_j2_wall_s": round(wall, 2), "s_per_flight": round(wall / n, 3),
                                "peak_rss_mb_largest_child": round(rss, 1)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", action="append")
    ap.add_argument("-o", "--output", default=str(HERE / "results.json"))
    ap.add_argument("--baseline", help="another source tree whose `samara export` is timed beside this one")
    ap.add_argument("--no-make", action="store_true", help="campaign: skip the `make -j2 all` side of the comparison")
    ap.add_argument("--run-folder", help="export: time this existing one-hour run folder instead of running the "
                                         "pipeline part first")
    a = ap.parse_args()
    only = set(a.only or [])
    if "export" in only and not a.run_folder:
        only.add("pipeline")
    results: dict = {"machine": machine()}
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
        if not only or "export" in only:
            print("bench: export …", flush=True)
            if a.run_folder:
                (tmp / "hour").symlink_to(Path(a.run_folder).resolve())
            bench_export(results, tmp, a.baseline)
        if not only or "campaign" in only:
            print("bench: campaign …", flush=True)
            bench_campaign(results, tmp, 6 if a.quick else 50, make=not a.no_make)
            bench_samara_campaign(results, tmp)
    out = Path(a.output)
    stored = json.loads(out.read_text()) if out.exists() else {}
    stored.update(results)                       # keep the parts this run did not measure
    text = json.dumps(stored, indent=2, sort_keys=True)
    out.write_text(text + "\n")
    print(json.dumps(results, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
