"""Pose and velocity throughput on a one-hour 500 Hz 3-marker log (1.8 M frames).

Measures, in one process on the same synthetic log (a spinning, coning wing on a helix, 0.2 mm
marker noise, 0.5 % dropouts):

- ``fit``: :func:`samara_cli.posefit.fit_rigid_columns` (the batched Horn/QCP kernel), frames/s;
- ``align_vectors``: a per-frame ``scipy.spatial.transform.Rotation.align_vectors`` loop (centred
  points, weights) on a slice of ``--slice`` frames, frames/s; the ratio per frame must be >= 250
  (issue 17; the whole ``samara pose`` command >= 100);
- ``svd``: a batched LAPACK SVD of the (n, 3, 3) cross-covariance stack (the SVD alone, without
  building it), for context;
- ``pose_stage`` / ``velocity_stage``: the library stages on the in-memory tables;
- the ``samara pose`` and ``samara velocity`` commands on Parquet files in a child process each:
  wall time, CPU time (user + system, every thread) and peak RSS (``wait4``), which must stay
  < 1 GB; ``samara_pose_speedup_vs_align_vectors`` is the whole command (process start, imports,
  reading, the fit, the summary, writing) against the per-frame loop measured in this run, on
  all the frames: it must be >= 100 (issue 17); ``samara_pose_speedup_side_by_side``: the same
  ratio with the loop measured just before each run of the command (sorted; the median is
  what the machine's drifting speed disturbs least);
- ``samara_pose_parts``: the command's parts one after the other in a fresh process (import,
  read, compute, input sha256, write: wall and CPU each) -- the command itself overlaps the
  sha256 with the read and compute, and the write with the summary.

Timings are the best of ``--repeat`` runs (the machine is shared; the commands too, at least
2), with the 1-minute load average at the best run's start. Run standalone
(``python benchmarks/bench_pose.py [--minutes M]``) or through ``benchmarks/bench.py``, which calls
:func:`run`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

RATE_HZ = 500.0


def synthetic_markers(minutes: float = 60.0, seed: int = 1, noise_m: float = 2e-4, dropout: float = 0.005):
    """A markers Table of a samara-like flight: CG on a 1.5 m helix at 1.2 m/s, wing spinning at
    50 rad/s CCW with 0.15 rad coning and a once-per-rev flap, markers of the default vehicle."""
    import numpy as np

    from samara_cli.table import Table
    from samara_cli.vehicle import DEFAULT_VEHICLE as V

    n = int(round(minutes * 60 * RATE_HZ)) + 1
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    psi_cg = 0.8 * t
    cg = np.column_stack([1.5 * np.sin(psi_cg), -1.5 * np.cos(psi_cg), 1.5 + 0.05 * np.sin(0.3 * t)])
    psi = 50.0 * t
    beta = 0.15 + 0.03 * np.cos(psi - psi_cg)
    feather = 0.14
    cp, sp, cb, sb = np.cos(psi), np.sin(psi), np.cos(beta), np.sin(beta)
    cf, sf = np.cos(feather), np.sin(feather)
    # R = Rz(psi) Ry(-beta) Rx(feather), column by column
    e_x = np.column_stack([cp * cb, sp * cb, sb])
    e_y0 = np.column_stack([-sp, cp, np.zeros(n)])
    e_z0 = np.column_stack([-cp * sb, -sp * sb, cb])
    e_y = cf * e_y0 + sf * e_z0
    e_z = -sf * e_y0 + cf * e_z0
    rel = V.markers_body_m - V.cg_body_m
    cols = {"t": t, "frame": np.arange(n, dtype=np.int64), "segment": np.zeros(n, np.int64)}
    for i, name in enumerate(V.marker_names):
        p = cg + rel[i, 0] * e_x + rel[i, 1] * e_y + rel[i, 2] * e_z + rng.normal(scale=noise_m, size=(n, 3))
        p[rng.random(n) < dropout] = np.nan
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = np.ascontiguousarray(p[:, c])
    return Table(cols, {"t": "s"}, {"stage": "markers"})


def _best(f, repeat):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


from common import run_measured_cpu as _child_cpu  # noqa: E402

#: the pose command's parts one after the other, in a fresh process: wall and CPU seconds each
_PARTS_CHILD = """
import json, sys, time
w0, c0 = time.perf_counter(), time.process_time()
out = {}
def lap(name):
    global w0, c0
    w, c = time.perf_counter(), time.process_time()
    out[name] = {"wall_s": round(w - w0, 3), "cpu_s": round(c - c0, 3)}
    w0, c0 = w, c
import numpy, pyarrow.parquet
from samara_cli.artifacts import read_table, write_table
from samara_cli.pose import PoseParams
from samara_cli.steps import input_record, pose_step, with_provenance
from samara_cli.vehicle import load_vehicle
lap("import")
veh = load_vehicle(sys.argv[2])
markers = read_table(sys.argv[1])
lap("read")
pose = pose_step(markers, veh, PoseParams(), sys.argv[1])
lap("compute")
records = [input_record(sys.argv[1]), input_record(sys.argv[2])]
lap("sha256")
write_table(with_provenance(pose, records), sys.argv[3])
lap("write")
print(json.dumps(out))
"""


def _command(cmd: list[str], repeat: int, beside=None) -> dict:
    """The best (least wall) of ``repeat`` runs of ``cmd``: wall, CPU, peak RSS, load; with
    ``beside`` (a function returning seconds), also ``ratios``: ``beside()`` measured right
    before each run over that run's wall time (the machine's speed drifts between phases: a
    ratio of two figures measured a minute apart can be off by 2x)."""
    import os

    best: dict = {}
    ratios = []
    for _ in range(max(1, repeat)):
        ref = beside() if beside is not None else None
        load = os.getloadavg()[0]
        wall, rss, cpu = _child_cpu(cmd)
        if ref is not None:
            ratios.append(ref / wall)
        if not best or wall < best["wall_s"]:
            best = {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "peak_rss_mb": round(rss, 1),
                    "load_1min": round(load, 2)}
    if ratios:
        best["ratios"] = sorted(round(r, 1) for r in ratios)
    return best


def _parts(markers: Path, vehicle: Path, out: Path) -> dict:
    import subprocess

    r = subprocess.run([sys.executable, "-c", _PARTS_CHILD, str(markers), str(vehicle), str(out)],
                       capture_output=True, text=True, check=True, cwd=str(REPO))
    return json.loads(r.stdout.strip().splitlines()[-1])


def run(results: dict, tmpdir, minutes: float = 60.0, slice_frames: int = 2000, repeat: int = 5) -> dict:
    """Measure and store ``results["pose"]`` (see module docstring); returns it."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from samara_cli import posefit
    from samara_cli.artifacts import write_table
    from samara_cli.pose import marker_columns, pose_stage
    from samara_cli.vehicle import DEFAULT_VEHICLE as V
    from samara_cli.vehicle import vehicle_toml
    from samara_cli.velocity import VelocityParams, velocity_stage

    tmp = Path(tmpdir)
    t0 = time.perf_counter()
    markers = synthetic_markers(minutes)
    gen_s = time.perf_counter() - t0
    n = markers.n_rows
    B = V.markers_body_m
    cols = marker_columns(markers, V.marker_names)

    # the per-frame scipy loop on a slice (valid frames), same weights convention
    P = np.stack([np.column_stack(c)[:slice_frames * 2] for c in cols], axis=1)
    P = P[np.isfinite(P).all(axis=(1, 2))][:slice_frames]
    n_slice = int(P.shape[0])
    w = np.ones(len(B))

    def loop():
        for i in range(n_slice):
            p = P[i]
            Rotation.align_vectors(p - p.mean(axis=0), B - B.mean(axis=0), weights=w)

    # interleaved, best of each: the machine is shared, both see the same load
    fit_s = loop_s = float("inf")
    for _ in range(repeat):
        fit_s = min(fit_s, _best(lambda: posefit.fit_rigid_columns(B, cols), 1))
        loop_s = min(loop_s, _best(loop, 1) / n_slice)

    # batched SVD of the cross-covariance stack (context: the 20-40x)
    m = min(n, 400_000)
    Pm = np.stack([np.column_stack(c)[:m] for c in cols], axis=1)
    Pm = np.nan_to_num(Pm - np.nanmean(Pm, axis=1, keepdims=True))
    H = np.einsum("ma,nmb->nab", B - B.mean(axis=0), Pm)
    svd_s = _best(lambda: np.linalg.svd(H), repeat) / m

    pose_s = _best(lambda: pose_stage(markers, V), max(1, repeat - 1))
    pose = pose_stage(markers, V)
    vel_s = _best(lambda: velocity_stage(pose), max(1, repeat - 1))
    vel_sg_s = _best(lambda: velocity_stage(pose, VelocityParams(method="savgol")), 1)

    # the commands, each in its own process, on Parquet files
    mk = tmp / "markers.parquet"
    write_table(markers, mk)
    veh = tmp / "vehicle.toml"
    veh.write_text(vehicle_toml(V))
    samara = [sys.executable, "-m", "samara_cli"]
    runs = max(2, repeat)          # best of as many runs as the loop and the fit

    def loop_all_frames() -> float:  # the per-frame loop, best of 2, scaled to every frame
        return min(_best(loop, 1), _best(loop, 1)) / n_slice * n

    pose_cmd = _command(samara + ["pose", str(mk), "--vehicle", str(veh), "-o", str(tmp / "pose.parquet"), "--json"],
                        runs, loop_all_frames)
    parts = _parts(mk, veh, tmp / "pose_parts.parquet")
    vel_cmd = _command(samara + ["velocity", str(tmp / "pose.parquet"), "-o", str(tmp / "kin.parquet"), "--json"],
                       runs)
    pose_wall, pose_rss = pose_cmd["wall_s"], pose_cmd["peak_rss_mb"]
    vel_wall, vel_rss = vel_cmd["wall_s"], vel_cmd["peak_rss_mb"]
    fit_per = fit_s / n
    cmd_ratio = loop_s * n / pose_wall
    side = pose_cmd["ratios"]
    side_median = side[len(side) // 2]
    out = {
        "frames": n,
        "log_minutes": minutes,
        "generate_s": round(gen_s, 2),
        "fit_frames_per_s": round(n / fit_s),
        "fit_ns_per_frame": round(fit_per * 1e9, 1),
        "align_vectors_frames_per_s": round(1.0 / loop_s),
        "align_vectors_us_per_frame": round(loop_s * 1e6, 2),
        "align_vectors_slice_frames": n_slice,
        "speedup_vs_align_vectors": round(loop_s / fit_per, 1),
        "svd_batched_frames_per_s": round(1.0 / svd_s),
        "speedup_of_batched_svd_alone": round(loop_s / svd_s, 1),
        "pose_stage_s": round(pose_s, 3),
        "pose_stage_frames_per_s": round(n / pose_s),
        "velocity_stage_s": round(vel_s, 3),
        "velocity_stage_frames_per_s": round(n / vel_s),
        "velocity_savgol_stage_s": round(vel_sg_s, 3),
        "align_vectors_loop_all_frames_s": round(loop_s * n, 1),
        "samara_pose_wall_s": round(pose_wall, 2),
        "samara_pose_cpu_s": pose_cmd["cpu_s"],
        "samara_pose_load_1min": pose_cmd["load_1min"],
        "samara_pose_frames_per_s": round(n / pose_wall),
        "samara_pose_speedup_vs_align_vectors": round(cmd_ratio, 1),
        "samara_pose_speedup_side_by_side": side,
        "samara_pose_speedup_side_by_side_median": side_median,
        "samara_pose_peak_rss_mb": round(pose_rss, 1),
        "samara_pose_parts": parts,
        "samara_pose_runs": runs,
        "samara_velocity_wall_s": round(vel_wall, 2),
        "samara_velocity_cpu_s": vel_cmd["cpu_s"],
        "samara_velocity_peak_rss_mb": round(vel_rss, 1),
        "requirement": ("fit >= 250x align_vectors per frame; the whole samara pose command >= 100x the loop on "
                        "all frames; peak memory < 1 GB for the one-hour log"),
        "ok": bool(loop_s / fit_per >= 250 and cmd_ratio >= 100 and side_median >= 100
                   and max(pose_rss, vel_rss) < 1024),
    }
    results["pose"] = out
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--slice", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="samara-bench-pose-") as d:
        run(results, d, a.minutes, a.slice, a.repeat)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
