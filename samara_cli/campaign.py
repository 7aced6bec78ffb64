"""A campaign: every flight of a folder of raw logs, each into its run folder, on all cores.

The flights are found by the conventions of ``make all`` (DESIGN.md §6): every marker log
(``*.csv``, ``*.c3d``, ``*.trc``, ``*.mcap``) in the folder except the input logs
``<flight>.inputs.csv``; beside a log, ``<flight>.inputs.csv`` is its θ0 input log and
``<flight>.args`` holds extra ``samara run`` options for it; ``vehicle.toml`` in the folder is
the vehicle. Each flight is :func:`samara_cli.pipeline.run_flight` into ``BUILD/<flight>/``,
so its files are the bytes ``samara run`` (and ``make all``) writes.

Work is spread over one pool of worker processes forked from one server that imported the
pipeline and every stage module once (:data:`PRELOAD`: numpy, scipy, pyarrow and the stages are
paid once per campaign, not per flight or per worker); each flight's outcome carries its stage
times and the CPU seconds its worker spent (:func:`campaign_profile` sums them). A flight
is skipped when its stamp (``BUILD/<flight>/.campaign.json``: sha256 of every input file, the
options, the library versions and a fingerprint of the package's source) is unchanged and
every artifact is there -- incremental like make.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

from samara_cli import runfolder
from samara_cli.errors import SamaraError
from samara_cli.pipeline import FlightOptions, run_flight

#: raw-log extensions of a campaign folder (as the Makefile's RAW)
LOG_EXTENSIONS: tuple[str, ...] = (".csv", ".c3d", ".trc", ".mcap")
INPUTS_SUFFIX = ".inputs.csv"
ARGS_SUFFIX = ".args"
VEHICLE_FILE = "vehicle.toml"
STAMP_FILE = ".campaign.json"
#: modules the pool's fork server imports once, so each worker starts with them (a flight imports
#: ~800 modules: numpy, scipy.linalg, pyarrow.parquet, the formats and the stages; pandas is what
#: pyarrow imports on its first numpy conversion, ~340 modules, 0.3-0.8 CPU-s a worker otherwise)
PRELOAD: tuple[str, ...] = ("samara_cli.pipeline", "samara_cli.campaign", "samara_cli.steps", "samara_cli.ingest",
                            "samara_cli.input_delay", "samara_cli.formats.detect", "samara_cli.pose",
                            "samara_cli.rigidpose", "samara_cli.velocity", "samara_cli.flap", "samara_cli.trim",
                            "samara_cli.trim_missing", "samara_cli.sysid.identify", "samara_cli.sysid.blas",
                            "samara_cli.artifacts.parquet", "pyarrow.parquet", "pyarrow.csv", "pyarrow.compute",
                            "pyarrow.pandas_compat", "pandas", "ctypes.util", "scipy.linalg", "threadpoolctl")


@dataclass(frozen=True)
class Flight:
    """One flight of a campaign folder.

    Attributes
    ----------
    name : str
        The log's name without extension (its run folder's name).
    log : str
        Raw marker log.
    inputs : str or None
        ``<name>.inputs.csv`` beside it, if there is one.
    args : tuple of str
        The words of ``<name>.args`` (extra ``samara run`` options), if there is one.
    vehicle : str
        ``vehicle.toml`` of the folder.
    """

    name: str
    log: str
    inputs: str | None
    args: tuple[str, ...]
    vehicle: str


@dataclass(frozen=True)
class FlightOutcome:
    """What became of one flight.

    Attributes
    ----------
    name : str
    folder : str
        Its run folder.
    status : {"done", "skipped", "failed"}
        ``skipped``: up to date (nothing written).
    seconds : float
        Wall time of the flight in its worker, s.
    error : str or None
        The one-line error of a failed flight.
    warnings : tuple of str
        ``stage: message`` for every warning of the stages.
    cpu_seconds : float
        CPU time the worker process spent on the flight (all its threads), s.
    stage_seconds : dict of str to float
        Stage -> wall time of its computation (:attr:`samara_cli.pipeline.FlightResult.seconds`).
    """

    name: str
    folder: str
    status: str
    seconds: float = 0.0
    error: str | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)
    cpu_seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)


def find_flights(logdir: str | os.PathLike[str]) -> list[Flight]:
    """The flights of a campaign folder, sorted by name (the Makefile's conventions).

    Raises
    ------
    InputError
        Not a folder, no ``vehicle.toml`` in it, or no raw log.
    """
    import shlex

    from samara_cli.errors import InputError

    folder = os.fspath(logdir)
    if not os.path.isdir(folder):
        raise InputError("campaign folder not found" if not os.path.exists(folder) else "not a folder", folder)
    vehicle = os.path.join(folder, VEHICLE_FILE)
    if not os.path.isfile(vehicle):
        raise InputError(f"no {VEHICLE_FILE} in the campaign folder", folder)
    logs = sorted(p for ext in LOG_EXTENSIONS for p in glob.glob(os.path.join(glob.escape(folder), "*" + ext))
                  if not p.endswith(INPUTS_SUFFIX) and os.path.isfile(p))
    if not logs:
        raise InputError(f"no raw logs ({', '.join('*' + e for e in LOG_EXTENSIONS)}) in the campaign folder", folder)
    out = []
    for log in logs:
        stem = os.path.splitext(log)[0]
        inputs = stem + INPUTS_SUFFIX
        args_path = stem + ARGS_SUFFIX
        args: tuple[str, ...] = ()
        if os.path.isfile(args_path):
            try:
                with open(args_path, encoding="utf-8") as f:
                    args = tuple(shlex.split(f.read(), comments=True))
            except (OSError, UnicodeDecodeError, ValueError) as e:
                raise InputError(f"not a readable options file ({e})", args_path) from None
        out.append(Flight(os.path.basename(stem), log, inputs if os.path.isfile(inputs) else None, args, vehicle))
    names = [f.name for f in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"two logs for the same flight name(s) {', '.join(dup)} (one run folder each)", folder)
    return out


def source_fingerprint() -> str:
    """sha256 over the package's source files (a code change rebuilds, like make's rules)."""
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256()
    for path in sorted(glob.glob(os.path.join(root, "**", "*.py"), recursive=True)
                       + glob.glob(os.path.join(root, "**", "*.toml"), recursive=True)):
        h.update(os.path.relpath(path, root).encode())
        with open(path, "rb") as f:
            h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


def flight_stamp(flight: Flight, options: FlightOptions, fingerprint: str,
                 versions: dict[str, str] | None = None) -> dict[str, Any]:
    """What a run folder was made from: input records, options, versions, source fingerprint.

    ``versions``: :func:`samara_cli.table.library_versions`, when the caller has it (it reads the
    installed packages' metadata, ~10 ms per package: once per campaign, not per flight)."""
    from samara_cli.table import input_record, jsonable, library_versions

    files = [p for p in (flight.log, flight.inputs, flight.vehicle, options.model) if p]
    return {"inputs": [input_record(p) for p in files], "args": list(flight.args),
            "options": jsonable(dataclasses.asdict(options)),
            "versions": library_versions() if versions is None else versions, "source": fingerprint}


def up_to_date(folder: str, stamp: dict[str, Any]) -> bool:
    """The run folder holds every artifact and was made from exactly ``stamp``."""
    try:
        with open(os.path.join(folder, STAMP_FILE), encoding="utf-8") as f:
            old = json.load(f)
    except (OSError, ValueError):
        return False
    if not isinstance(old, dict) or {k: v for k, v in old.items() if k != "stages"} != json.loads(json.dumps(stamp)):
        return False
    stages = old.get("stages")
    return isinstance(stages, list) and all(runfolder.find_artifact(folder, str(s)) is not None for s in stages)


def process_flight(flight: Flight, options: FlightOptions, build: str, stamp: dict[str, Any]) -> FlightOutcome:
    """Run one flight into ``build/<name>`` and write its stamp (in a worker process)."""
    from samara_cli.atomic import write_text_atomic

    folder = os.path.join(build, flight.name)
    t0, c0 = time.perf_counter(), time.process_time()
    stamp_path = os.path.join(folder, STAMP_FILE)
    try:
        if os.path.exists(stamp_path):      # a failed or partial rerun must not look up to date
            os.unlink(stamp_path)
        res = run_flight(flight.log, flight.vehicle, flight.inputs, folder, options, keep_tables=False)
    except SamaraError as e:
        return FlightOutcome(flight.name, folder, "failed", time.perf_counter() - t0, e.one_line(),
                             cpu_seconds=time.process_time() - c0)
    warnings = tuple(f"{s}: {w}" for s, ws in res.warnings.items() for w in ws)
    write_text_atomic(stamp_path, json.dumps({**stamp, "stages": list(res.paths)}, sort_keys=True, indent=1) + "\n")
    return FlightOutcome(flight.name, folder, "done", time.perf_counter() - t0, None, warnings,
                         time.process_time() - c0, {k: round(float(v), 4) for k, v in res.seconds.items()})


def campaign_profile(outcomes: Sequence[FlightOutcome]) -> dict[str, Any]:
    """Where a campaign's time went: flights built, their summed wall and worker CPU seconds, and
    the summed wall seconds of each stage (over the flights built; skipped ones cost nothing)."""
    built = [o for o in outcomes if o.status != "skipped"]
    stages: dict[str, float] = {}
    for o in built:
        for k, v in o.stage_seconds.items():
            stages[k] = stages.get(k, 0.0) + v
    return {"flights_built": len(built), "flight_wall_s": round(sum(o.seconds for o in built), 3),
            "flight_cpu_s": round(sum(o.cpu_seconds for o in built), 3),
            "stage_wall_s": {k: round(v, 3) for k, v in stages.items()}}


def run_campaign(jobs: Sequence[tuple[Flight, FlightOptions]], build: str | os.PathLike[str], *,
                 workers: int | None = None, force: bool = False,
                 progress: Callable[[FlightOutcome], None] | None = None) -> list[FlightOutcome]:
    """Process flights in one pool of worker processes, skipping those up to date.

    Parameters
    ----------
    jobs : sequence of (Flight, FlightOptions)
        Each flight with its options (``samara campaign`` parses ``<flight>.args`` into them).
    build : path
        Each flight goes to ``build/<flight.name>/``.
    workers : int, optional
        Worker processes (default: every core, at most one per flight to do).
    force : bool
        Rebuild flights that are up to date.
    progress : callable, optional
        Called with each :class:`FlightOutcome` as it completes.

    Returns
    -------
    list of FlightOutcome
        In the order of ``jobs``. A failed flight does not stop the others.
    """
    import multiprocessing

    build = os.fspath(build)
    os.makedirs(build, exist_ok=True)
    from samara_cli.table import library_versions

    fingerprint, versions = source_fingerprint(), library_versions()
    outcomes: dict[str, FlightOutcome] = {}
    todo = []
    for flight, options in jobs:
        stamp = flight_stamp(flight, options, fingerprint, versions)
        folder = os.path.join(build, flight.name)
        if not force and up_to_date(folder, stamp):
            outcomes[flight.name] = FlightOutcome(flight.name, folder, "skipped")
            if progress is not None:
                progress(outcomes[flight.name])
        else:
            todo.append((flight, options, stamp))
    n = min(workers or os.cpu_count() or 1, len(todo))
    if n <= 1:
        for flight, options, stamp in todo:
            outcomes[flight.name] = process_flight(flight, options, build, stamp)
            if progress is not None:
                progress(outcomes[flight.name])
    elif todo:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            futures = {pool.submit(process_flight, f, o, build, s): f.name for f, o, s in todo}
            for fut in as_completed(futures):
                outcomes[futures[fut]] = fut.result()
                if progress is not None:
                    progress(outcomes[futures[fut]])
    return [outcomes[f.name] for f, _ in jobs]
