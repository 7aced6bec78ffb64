"""Which benchmark results were measured on another ``samara_cli`` source (``make bench-check``).

Every ``benchmarks/results_*.json`` of a Monte Carlo stores the hash of the package source it
measured (:func:`bench_e2e.source_hash`: ``code.samara_cli_sha256``, or ``samara_cli_sha256`` at
the top of the file). This compares each with the working tree's and prints one line per file:
``ok``, ``STALE`` (another source: its coverage and bias figures say nothing about this one until
its benchmark runs again) or ``NO HASH`` (cannot tell). Exit status 1 when any file is stale or
carries no hash. ``results.json`` (timings of the machine, with copies of the Monte Carlo
summaries) is not checked. Not part of ``make test``: a commit that changes the package stales the Monte
Carlo until it is run again, which is expected between commits and wrong only in a release.

Run: ``python benchmarks/bench_check.py [--dir benchmarks]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_e2e import source_hash  # noqa: E402


def stored_hash(results: dict) -> str | None:
    """The source hash a results file says it measured, or None."""
    code = results.get("code")
    if isinstance(code, dict) and code.get("samara_cli_sha256"):
        return str(code["samara_cli_sha256"])
    top = results.get("samara_cli_sha256")
    return str(top) if top else None


def check(folder: Path, now: str) -> list[tuple[str, str]]:
    """(file name, verdict line) for every results_*.json in ``folder``, sorted by name."""
    out = []
    for p in sorted(folder.glob("results_*.json")):
        try:
            stored = stored_hash(json.loads(p.read_text()))
        except (OSError, ValueError) as e:
            out.append((p.name, f"NO HASH  {p.name}: unreadable ({e})"))
            continue
        if stored is None:
            out.append((p.name, f"NO HASH  {p.name}: no source hash stored (re-run its benchmark)"))
        elif stored != now:
            out.append((p.name, f"STALE    {p.name}: measured on {stored}, the source is {now}"))
        else:
            out.append((p.name, f"ok       {p.name}: measured on the current source ({now})"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=str(HERE), help="folder of the results files (default: benchmarks/)")
    a = ap.parse_args(argv)
    rows = check(Path(a.dir), source_hash())
    for _, line in rows:
        print(line)
    if not rows:
        print(f"no results_*.json in {a.dir}")
    return 1 if any(not line.startswith("ok") for _, line in rows) or not rows else 0


if __name__ == "__main__":
    raise SystemExit(main())
