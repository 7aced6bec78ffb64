"""Ingest throughput on a one-hour 500 Hz 3-marker OptiTrack Motive CSV (1.8 M rows).

Measures, on the same file:

- ``bare``: :func:`pyarrow.csv.read_csv` of the data rows (header lines skipped, types
  inferred, multi-threaded) — the floor of what any CSV reader can do here;
- ``read``: :func:`samara_cli.formats.detect.read_marker_log` (header parse, typed read,
  frame/time checks, mm -> m);
- ``ingest``: read + :func:`samara_cli.ingest.ingest` (z-up, breaks, stats) — the ratio
  ``ingest / bare`` is the overhead we add (the issue aims for < 1.5x);
- ``write``: the markers table written to Parquet (what ``samara ingest`` does last).

Wall times are the best of ``repeat`` interleaved runs, with the median of the per-run
ratios; CPU times (all threads) are reported too, since on a shared machine the wall-time
ratio moves with the load (``load_average_1min``).

Run standalone (``python benchmarks/bench_ingest.py [--minutes M]``) or through
``benchmarks/bench.py``, which calls :func:`run`.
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


def _best(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best CPU time (all threads of this process) over ``repeat`` runs, s."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu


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

    def full():
        return ingest(read_marker_log(str(path)))

    # interleaved, so that the three see the same load on a shared machine
    runs = {"bare": [], "read": [], "ingest": []}
    for _ in range(repeat):
        for name, fn in (("bare", bare), ("read", read), ("ingest", full)):
            runs[name].append(_best(fn, 1))
    bare_s, bare_cpu = (min(v) for v in zip(*runs["bare"], strict=True))
    read_s, read_cpu = (min(v) for v in zip(*runs["read"], strict=True))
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
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="log length (default: one hour)")
    ap.add_argument("--repeat", type=int, default=3, help="timings per measurement (best kept)")
    a = ap.parse_args(argv)
    results: dict = {}
    with tempfile.TemporaryDirectory() as d:
        run(results, d, a.minutes, a.repeat)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
