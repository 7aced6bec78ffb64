"""Ingest throughput on a one-hour 500 Hz 3-marker OptiTrack Motive CSV (1.8 M rows).

Measures, on the same file:

- ``bare``: :func:`pyarrow.csv.read_csv` of the data rows (header lines skipped, types
  inferred, multi-threaded) — the floor of what any CSV reader can do here;
- ``read``: :func:`samara_cli.formats.detect.read_marker_log` (header parse, typed read,
  frame/time checks, mm -> m), the data block in parts on one thread per CPU;
- ``read_one_part``: the same with the data block in one pyarrow parse (its threads follow
  ``OMP_NUM_THREADS``, which every ``samara`` process sets to 1);
- ``ingest``: read + :func:`samara_cli.ingest.ingest` (z-up, breaks, stats) — the ratio
  ``ingest / bare`` is the overhead we add (the issue aims for < 1.5x);
- ``write``: the markers table written to Parquet (what ``samara ingest`` does last).

Wall times are the best of ``repeat`` interleaved runs, with the median of the per-run
ratios; CPU times (all threads) are reported too, since on a shared machine the wall-time
ratio moves with the load (``load_average_1min``).

Run standalone (``python benchmarks/bench_ingest.py [--minutes M]``) or through
``benchmarks/bench.py``, which calls :func:`run`.

:func:`run_ros2` (``--ros2``) measures ROS 2 ``mocap4r2_msgs/msg/Markers`` in MCAP the same
way: frames/s of :func:`~samara_cli.formats.detect.read_marker_log` (vectorised CDR,
:mod:`samara_cli.formats.ros2_cdr`) against the ``mcap_ros2`` message-by-message decoder
on the same file (``--no-reference`` skips the latter, ~2 min for an hour).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

RATE_HZ = 500.0
MARKERS = ("root", "tip_le", "tip_te")


def write_motive(path: Path, minutes: float = 60.0, seed: int = 1, missing: float = 0.002) -> tuple[int, int]:
    """A Motive 1.23 CSV (mm, y-up) of a spinning wing, vectorised: (rows, bytes)."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pacsv

    n = int(round(minutes * 60 * RATE_HZ))
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    psi = 2 * np.pi * 8.0 * t
    cols = {"frame": pa.array(np.arange(n, dtype=np.int64)), "time": pa.array(np.round(t, 6))}
    radius = (0.01, 0.086, 0.082)
    for j, name in enumerate(MARKERS):
        x = 1500 * np.cos(0.1 * t) + 1000 * radius[j] * np.cos(psi + j)
        y = 1200 + 10 * np.sin(2 * np.pi * t) + rng.normal(0, 0.2, n)   # y-up: height
        z = 1500 * np.sin(0.1 * t) + 1000 * radius[j] * np.sin(psi + j)
        gone = rng.random(n) < missing
        for axis, v in zip("XYZ", (x, y, z), strict=True):
            cols[f"{name}.{axis}"] = pa.array(np.round(v, 6), mask=gone)
    names = [f"Samara:{m}" for m in MARKERS for _ in range(3)]
    header = ["Format Version,1.23,Take Name,bench,Take Notes,,Capture Frame Rate,500.000000,Export Frame Rate,"
              f"500.000000,Capture Start Time,2000-01-01 12.00.00.000 PM,Total Frames in Take,{n},"
              f"Total Exported Frames,{n},Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global",
              "", ",Type," + ",".join(["Marker"] * 9), ",Name," + ",".join(names),
              ",ID," + ",".join(f'"{i // 3:032X}"' for i in range(9)), ",," + ",".join(["Position"] * 9),
              "Frame,Time (Seconds)," + ",".join("XYZ" * 3)]
    with open(path, "wb") as f:
        f.write(("\r\n".join(header) + "\r\n").encode())
        pacsv.write_csv(pa.table(cols), f, write_options=pacsv.WriteOptions(include_header=False))
    return n, path.stat().st_size


def write_ros2(path: Path, minutes: float = 10.0, seed: int = 1, missing: float = 0.002) -> tuple[int, int]:
    """The same spinning wing as ROS 2 Markers in MCAP (m, z-up; writers.write_ros2_mcap): (frames, bytes)."""
    import numpy as np

    from samara_cli.formats.markerlog import MarkerLog
    from samara_cli.simulate.writers import write_ros2_mcap

    n = int(round(minutes * 60 * RATE_HZ))
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    psi = 2 * np.pi * 8.0 * t
    r = np.array([0.01, 0.086, 0.082])
    xyz = np.stack([1.5 * np.cos(0.1 * t)[:, None] + r * np.cos(psi[:, None] + np.arange(3)),
                    1.5 * np.sin(0.1 * t)[:, None] + r * np.sin(psi[:, None] + np.arange(3)),
                    np.broadcast_to((1.2 + 0.01 * np.sin(2 * np.pi * t))[:, None], (n, 3)) + rng.normal(0, 2e-4, (n, 3))],
                   axis=-1)
    xyz[rng.random((n, 3)) < missing] = np.nan
    write_ros2_mcap(MarkerLog(t_s=t, frame=np.arange(n), names=MARKERS, xyz_m=xyz), path)
    return n, path.stat().st_size


def run_ros2(results: dict, tmpdir, minutes: float = 10.0, reference: bool = True) -> dict:
    """Measure ROS 2 MCAP reading; stores under ``results["ingest_ros2"]``."""
    import numpy as np

    from samara_cli.formats import ros2_mcap
    from samara_cli.formats.detect import read_marker_log

    path = Path(tmpdir) / "bench_ros2.mcap"
    t0 = time.perf_counter()
    frames, size = write_ros2(path, minutes)
    res = {"file": "ROS 2 mocap4r2_msgs/msg/Markers, MCAP zstd, 3 markers, 500 Hz, 0.2 % missing",
           "minutes": minutes, "frames": frames, "size_mb": round(size / 1e6, 1),
           "generate_s": round(time.perf_counter() - t0, 2)}
    log = read_marker_log(str(path))
    read_s, read_cpu = _best(lambda: read_marker_log(str(path)), 2)
    res.update(read_s=round(read_s, 3), read_cpu_s=round(read_cpu, 3), frames_per_s=round(frames / read_s),
               decoder=log.meta["decoder"])
    if reference:
        t0 = time.perf_counter()
        ref = ros2_mcap._read_ros2(str(path), log.meta["topic"], log.meta["time_origin_ns"], decoder="mcap_ros2")
        ref_s = time.perf_counter() - t0
        res.update(mcap_ros2_s=round(ref_s, 2), mcap_ros2_frames_per_s=round(frames / ref_s),
                   speedup=round(ref_s / read_s, 1),
                   identical=bool(ref.names == log.names and np.array_equal(ref.xyz_m, log.xyz_m, equal_nan=True)
                                  and np.array_equal(ref.t_s, log.t_s)))
    res.update(load_average_1min=round(os.getloadavg()[0], 2), cpus=os.cpu_count())
    os.remove(path)
    results["ingest_ros2"] = res
    return res


def _best(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best CPU time (all threads of this process) over ``repeat`` runs, s."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def _pyarrow_cpus() -> int:
    import pyarrow as pa

    return int(pa.cpu_count())


def run(results: dict, tmpdir, minutes: float = 60.0, repeat: int = 3) -> dict:
    """Measure and store under ``results["ingest"]``; returns that dict."""
    import pyarrow.csv as pacsv

    from samara_cli.artifacts import write_table
    from samara_cli.formats.detect import read_marker_log
    from samara_cli.ingest import ingest

    tmp = Path(tmpdir)
    path = tmp / "bench_motive.csv"
    t0 = time.perf_counter()
    rows, size = write_motive(path, minutes)
    gen_s = time.perf_counter() - t0

    def bare():
        pacsv.read_csv(path, read_options=pacsv.ReadOptions(skip_rows=7, autogenerate_column_names=True))

    def read():
        return read_marker_log(str(path))

    def read_one_part():               # the data block in one parse (pyarrow's own threads)
        from samara_cli.formats import common

        split, common.SPLIT_BYTES = common.SPLIT_BYTES, 1 << 62
        try:
            return read_marker_log(str(path))
        finally:
            common.SPLIT_BYTES = split

    def full():
        return ingest(read_marker_log(str(path)))

    # interleaved, so that the three see the same load on a shared machine
    runs = {"bare": [], "read": [], "read_one_part": [], "ingest": []}
    for _ in range(repeat):
        for name, fn in (("bare", bare), ("read", read), ("read_one_part", read_one_part), ("ingest", full)):
            runs[name].append(_best(fn, 1))
    bare_s, bare_cpu = (min(v) for v in zip(*runs["bare"], strict=True))
    read_s, read_cpu = (min(v) for v in zip(*runs["read"], strict=True))
    one_s, one_cpu = (min(v) for v in zip(*runs["read_one_part"], strict=True))
    ingest_s, ingest_cpu = (min(v) for v in zip(*runs["ingest"], strict=True))
    ratios = sorted(i[0] / b[0] for i, b in zip(runs["ingest"], runs["bare"], strict=True))
    table = full()
    out = tmp / "bench_markers.parquet"
    t0 = time.perf_counter()
    write_table(table, out)
    write_s = time.perf_counter() - t0
    mb = size / 1e6
    res = {
        "file": "Motive CSV 1.23, 3 markers, 500 Hz, mm, y-up, 0.2 % blank cells",
        "minutes": minutes, "rows": rows, "size_mb": round(mb, 1), "generate_s": round(gen_s, 2),
        "bare_pyarrow_s": round(bare_s, 3), "read_s": round(read_s, 3), "ingest_s": round(ingest_s, 3),
        "write_parquet_s": round(write_s, 3),
        # the data block in parts on one thread per CPU (formats.common.read_csv_block) against one
        # pyarrow parse, whose threads follow OMP_NUM_THREADS (1 in every samara process)
        "read_one_part_s": round(one_s, 3), "read_one_part_cpu_s": round(one_cpu, 3),
        "ratio_read_to_read_one_part": round(read_s / one_s, 3), "pyarrow_cpu_count": _pyarrow_cpus(),
        "bare_mb_per_s": round(mb / bare_s, 1), "ingest_mb_per_s": round(mb / ingest_s, 1),
        "bare_rows_per_s": round(rows / bare_s), "ingest_rows_per_s": round(rows / ingest_s),
        "ratio_ingest_to_bare": round(ingest_s / bare_s, 3), "ratio_read_to_bare": round(read_s / bare_s, 3),
        "ratio_ingest_to_bare_median_of_pairs": round(ratios[len(ratios) // 2], 3),
        "cpu_s": {"bare": round(bare_cpu, 3), "read": round(read_cpu, 3), "ingest": round(ingest_cpu, 3)},
        "cpu_ratio_ingest_to_bare": round(ingest_cpu / bare_cpu, 3),
        "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
    }
    os.remove(path)
    os.remove(out)
    results["ingest"] = res
    # ROS 2 MCAP: 10 minutes (generating a one-hour file alone takes about a minute)
    run_ros2(results, tmpdir, 10.0 if minutes >= 10 else minutes)
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=None, help="log length (default: one hour; 10 min with --ros2)")
    ap.add_argument("--repeat", type=int, default=3, help="timings per measurement (best kept)")
    ap.add_argument("--ros2", action="store_true", help="ROS 2 MCAP instead (default 10 minutes)")
    ap.add_argument("--no-reference", action="store_true", help="with --ros2: skip the mcap_ros2 decoder")
    a = ap.parse_args(argv)
    results: dict = {}
    with tempfile.TemporaryDirectory() as d:
        if a.ros2:
            run_ros2(results, d, 10.0 if a.minutes is None else a.minutes, not a.no_reference)
        else:
            run(results, d, 60.0 if a.minutes is None else a.minutes, a.repeat)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
