"""A whole flight in one process: raw log -> every artifact of a run folder -> the model.

:func:`run_flight` is ``samara run`` as a library call (for notebooks and tests)::

    from samara_cli.pipeline import FlightOptions, run_flight
    from samara_cli.trim import TrimParams

    res = run_flight("flight.csv", "vehicle.toml", "flight.inputs.csv", "build/flight",
                     FlightOptions(trim=TrimParams(min_revs=12)))
    res.tables["trim"]          # the trim table, as written to build/flight/trim.parquet
    res.model.oe.parameters     # the typed identification result (model.json)

Each stage runs on the previous stage's table in memory, through the same function as its
stage command (:mod:`samara_cli.steps`); each artifact is written as soon as it is computed,
atomically, by one writer thread while the next stage computes. Provenance is the stage
command's (input file names and sha256 -- the previous artifact as written -- library versions,
canonical parameters, summary), so the folder holds the same bytes as the stage chain
``samara ingest ... | pose | velocity | flap | trim | sysid`` with the same parameters. File
names come from :mod:`samara_cli.runfolder`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from samara_cli import runfolder, steps
from samara_cli.flap import FlapParams
from samara_cli.ingest import IngestParameters
from samara_cli.pipeline_delay import delay_from_kinematics, pose_beside
from samara_cli.pose import PoseParams
from samara_cli.report.run_view import Run
from samara_cli.sysid import SysidParameters
from samara_cli.sysid.result import IdentificationResult
from samara_cli.table import Table
from samara_cli.trim import TrimParams
from samara_cli.velocity import VelocityParams

__all__ = ["FlightOptions", "FlightResult", "StageDone", "run_flight"]


@dataclass(frozen=True)
class FlightOptions:
    """The parameters of every stage of :func:`run_flight` (the defaults are the commands').

    Attributes
    ----------
    ingest, pose, velocity, flap, trim : frozen parameter dataclasses
        Each stage's parameters (:class:`~samara_cli.ingest.IngestParameters`,
        :class:`~samara_cli.pose.PoseParams`, :class:`~samara_cli.velocity.VelocityParams`,
        :class:`~samara_cli.flap.FlapParams`, :class:`~samara_cli.trim.TrimParams`).
        ``ingest.vehicle`` is set from the vehicle.
    sysid : SysidParameters or None
        The identification's parameters (:class:`~samara_cli.sysid.SysidParameters`); None
        stops after the trim table (no model.json).
    spin : {"auto", "ccw", "cw"} or None
        Spin sense the velocity stage expects (None: the vehicle file's, as ``samara velocity``).
    model : str or None
        ``model.toml`` for sysid (None: the shipped Eq. 25 model).
    table_ext : {".parquet", ".mcap"}
        Format of the table artifacts.
    overlap_writes : bool
        Write each artifact on a second thread while the next stage computes (the provenance,
        which names the previous artifact's sha256, is added there once that one is written).
    delay_beside_pose : bool
        With ``overlap_writes``: estimate the input delay (the markers table's summary) on a
        third thread while the pose computes (the same tables; on a one-hour log up to ~0.8 s
        less wall time on an idle 2-core machine, none when the cores are busy, and ~100-150 MB
        more peak memory: the markers and pose writes then run during the velocity and flap).
    delay_from_kinematics : bool
        When the input delay's estimate reads the whole flight
        (:attr:`samara_cli.steps.IngestFinish.whole_flight`: a short log, or inputs changing
        throughout it) and the pose and velocity parameters are the defaults, estimate it from
        this run's own kinematics table, after the velocity stage, instead of computing the
        pose and velocity of the flight a second time for it (the same tables; ~0.1 CPU-s less
        per one-minute flight). Takes precedence over ``delay_beside_pose``.
    """

    ingest: IngestParameters = field(default_factory=IngestParameters)
    pose: PoseParams = field(default_factory=PoseParams)
    velocity: VelocityParams = field(default_factory=VelocityParams)
    spin: str | None = None
    flap: FlapParams = field(default_factory=FlapParams)
    trim: TrimParams = field(default_factory=TrimParams)
    sysid: SysidParameters | None = field(default_factory=SysidParameters)
    model: str | None = None
    table_ext: str = runfolder.TABLE_EXTENSIONS[0]
    overlap_writes: bool = True
    delay_beside_pose: bool = True
    delay_from_kinematics: bool = True


@dataclass(frozen=True)
class StageDone:
    """What :func:`run_flight` reports to its ``progress`` callback.

    Attributes
    ----------
    stage : str
        ``ingest`` ... ``sysid``.
    index, total : int
        Position (1-based) and number of stages.
    path : str
        The artifact (being) written.
    seconds : float
        Wall time of the stage's computation (the write overlaps the next stage).
    summary : dict
        The stage's summary (``model.json``'s ``summary`` for sysid).
    warnings : tuple of str
        The stage's warnings.
    skipped : str or None
        Why the stage did not run (then nothing was written at ``path``).
    """

    stage: str
    index: int
    total: int
    path: str
    seconds: float
    summary: Mapping[str, Any]
    warnings: tuple[str, ...]
    skipped: str | None = None


@dataclass
class FlightResult:
    """What :func:`run_flight` computed and wrote.

    Attributes
    ----------
    folder : str
        The run folder.
    paths : dict of str to str
        Stage -> artifact written (every stage that ran).
    tables : dict of str to Table
        Stage (``ingest`` ... ``trim``) -> its table as written (provenance included); only
        the revolutions and trim tables when ``keep_tables=False``.
    model : IdentificationResult or None
        The identified model, as written to ``model.json`` (None when sysid did not run).
    warnings : dict of str to tuple of str
        Stage -> the warnings it raised (also in each artifact's summary).
    seconds : dict of str to float
        Stage -> wall time of its computation.
    skipped : dict of str to str
        Stage -> why it did not run (``sysid`` on a flight whose inputs are absent or never
        vary, DESIGN.md §3.1d; the reason is also its warning).
    """

    folder: str
    paths: dict[str, str] = field(default_factory=dict)
    tables: dict[str, Table] = field(default_factory=dict)
    model: IdentificationResult | None = None
    warnings: dict[str, tuple[str, ...]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)

    def run(self) -> Run:
        """The tables kept, as :func:`samara_cli.runfolder.load_run` would read them (for
        :func:`samara_cli.report.html.build_report` and the export without re-reading)."""
        out = Run(self.folder, stages=runfolder.TABLE_NAMES,
                  model=self.model.to_dict() if self.model is not None else None)
        for stage in runfolder.TABLE_STAGES:
            a = runfolder.artifact(stage)
            if stage in self.tables:
                out.tables[a.name] = self.tables[stage]
                out.files[a.name] = os.path.basename(self.paths[stage])
            else:
                out.problems[a.name] = "not kept in memory" if stage in self.paths else "missing"
        if self.model is not None:
            out.files["model"] = os.path.basename(self.paths["sysid"])
        else:
            out.problems["model"] = "missing"
        return out


def _write_and_record(table: Table, path: str) -> dict[str, str]:
    """Write one table artifact; return its input record (for the next stage's provenance)."""
    from samara_cli.artifacts import write_table

    write_table(table, path)
    release_memory()
    return steps.input_record(path)


def release_memory() -> None:
    """Give freed memory back to the system: Arrow's pool (it keeps the buffers of a Parquet
    read or write, ~200 MB for a one-hour log) and the C heap (``malloc_trim``, glibc only).
    The next stage's arrays then reuse pages the process has returned instead of adding to its
    peak. Changes no result."""
    import sys

    # only a pyarrow whose import has finished: the writer thread may be importing it right now
    # (a partially initialised module has no default_memory_pool yet)
    pa = sys.modules.get("pyarrow")
    ready = pa is not None and not getattr(getattr(pa, "__spec__", None), "_initializing", False)
    pool = getattr(pa, "default_memory_pool", None) if ready else None
    if pool is not None:
        pool().release_unused()
    if sys.platform.startswith("linux"):
        libc = _libc()
        if libc is not None:
            with contextlib.suppress(OSError, AttributeError):
                libc.malloc_trim(0)


@functools.lru_cache(maxsize=1)
def _libc() -> Any:
    """The C library (found once: ``find_library`` runs ``ldconfig``), or None."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


class _Writer:
    """Writes each table artifact on one thread (or inline) and hands back its record."""

    def __init__(self, overlap: bool) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="samara-writer") if overlap else None

    def submit(self, table: Table, path: str) -> Callable[[], dict[str, str]]:
        if self._pool is None:
            record = _write_and_record(table, path)
            return lambda: record
        fut: Future[dict[str, str]] = self._pool.submit(_write_and_record, table, path)
        return fut.result

    def submit_after(self, table: Table, path: str, inputs: Callable[[], list[Mapping[str, str]]],
                     keep: Callable[[Table], None]) -> Callable[[], dict[str, str]]:
        """Write ``table`` with the provenance of ``inputs()`` -- called on the writer thread, after
        the writes before it (the previous artifact's record): the next stage computes meanwhile
        instead of waiting for that write. ``keep`` gets the table as written."""
        def job() -> dict[str, str]:
            out = steps.with_provenance(table, inputs())
            keep(out)
            return _write_and_record(out, path)

        if self._pool is None:
            record = job()
            return lambda: record
        fut: Future[dict[str, str]] = self._pool.submit(job)
        return fut.result

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)


def run_flight(log: str | os.PathLike[str], vehicle: str | os.PathLike[str],
               inputs: str | os.PathLike[str] | None, out_dir: str | os.PathLike[str],
               options: FlightOptions | None = None, *,
               progress: Callable[[StageDone], None] | None = None, keep_tables: bool = True) -> FlightResult:
    """Run every stage on the raw log ``log`` and write each artifact into ``out_dir``.

    Parameters
    ----------
    log : path
        Raw marker log (any format ``samara ingest`` reads).
    vehicle : path
        ``vehicle.toml``.
    inputs : path or None
        θ0 input log (CSV/Parquet/MCAP/C3D), or None.
    out_dir : path
        The run folder (created if missing); file names from :mod:`samara_cli.runfolder`.
    options : FlightOptions, optional
    progress : callable, optional
        Called with a :class:`StageDone` after each stage's computation.
    keep_tables : bool
        Keep the markers, pose and kinematics tables in the result (False frees each as soon as
        the next stage has used it: the least memory on long logs).

    Returns
    -------
    FlightResult

    Raises
    ------
    SamaraError
        As the failing stage command: one line naming the file. The artifacts of the stages
        before it are complete on disk; nothing partial is left of the failing one.
    """
    from samara_cli.vehicle import load_vehicle

    opt = options or FlightOptions()
    log, vehicle_path = os.fspath(log), os.fspath(vehicle)
    inputs = os.fspath(inputs) if inputs else None
    from samara_cli.formats.inputs import split_inputs_spec

    in_file = split_inputs_spec(inputs)[0] if inputs else None     # FILE[:COL,...] (DESIGN.md §3.1d)
    folder = os.fspath(out_dir)
    paths = runfolder.stage_paths(folder, opt.table_ext)
    _refuse_overwriting_inputs(paths, [p for p in (log, in_file, vehicle_path, opt.model) if p])
    os.makedirs(folder, exist_ok=True)
    plan = runfolder.PIPELINE_STAGES if opt.sysid is not None else runfolder.TABLE_STAGES
    result = FlightResult(folder)
    veh = load_vehicle(vehicle_path)
    vehicle_record = steps.input_record(vehicle_path)

    def done(stage: str, t0: float, summary: Mapping[str, Any], warnings: Any, skipped: str | None = None,
             seconds: float | None = None) -> None:
        dt = time.perf_counter() - t0 if seconds is None else seconds
        result.seconds[stage] = dt
        result.warnings[stage] = tuple(str(w) for w in (warnings or ()))
        if skipped is None:
            result.paths[stage] = paths[stage]
        else:
            result.skipped[stage] = skipped
        if progress is not None:
            progress(StageDone(stage, plan.index(stage) + 1, len(plan), paths[stage], dt, summary,
                               result.warnings[stage], skipped))

    writer = _Writer(opt.overlap_writes)
    try:
        # each stage: compute on the previous table (its write still running), then wait for that
        # write, whose record completes this table's provenance, and hand this table to the writer
        t0 = time.perf_counter()
        table, finish = steps.ingest_begin(log, opt.ingest, veh, inputs)
        release_memory()                # the raw log's parse buffers
        record: Callable[[], dict[str, str]] = _no_record

        def finish_ingest(markers: Table, seconds: float | None = None) -> None:
            nonlocal table, record
            table = steps.with_provenance(markers, [p for p in (log, in_file) if p] + [vehicle_record])
            record = writer.submit(table, paths["ingest"])
            _keep(result, "ingest", table, keep_tables)
            done("ingest", t0, table.summary, table.summary.get("warnings"), seconds=seconds)

        def next_stage(stage: str, compute: Callable[[Table], Table], extra: list[Mapping[str, str]],
                       seconds: float | None = None) -> None:
            nonlocal table, record
            t0 = time.perf_counter()
            out = compute(table)
            release_memory()
            prev = record
            # the provenance (the previous artifact's record) is added on the writer thread once
            # that artifact is written: this stage's table is computed on meanwhile
            record = writer.submit_after(out, paths[stage], lambda: [prev()] + extra,
                                         functools.partial(_keep, result, stage, keep_all=keep_tables))
            table = out
            done(stage, t0, table.summary, table.summary.get("warnings"), seconds=seconds)

        src = paths

        def pose(t: Table) -> Table:
            return steps.pose_step(t, veh, opt.pose, src["ingest"])

        def velocity(t: Table) -> Table:
            return steps.velocity_step(t, opt.velocity, opt.spin, src["pose"])

        if (finish is not None and opt.delay_from_kinematics and finish.whole_flight
                and opt.pose == PoseParams() and opt.velocity == VelocityParams()):
            # the estimate reads the kinematics of the whole flight by the default parameters:
            # this run's own, instead of a second pose and velocity (the same tables)
            tables, seconds = delay_from_kinematics(
                table, finish, finish_ingest, pose, velocity, time.perf_counter() - t0,
                lambda p, s: next_stage("pose", lambda _: p, [vehicle_record], seconds=s))
            del finish
            next_stage("pose", lambda _: tables.pop(0), [vehicle_record], seconds=seconds[0])
            next_stage("velocity", lambda _: tables.pop(0), [], seconds=seconds[1])
        else:
            if finish is None or not (opt.overlap_writes and opt.delay_beside_pose):
                finish_ingest(table if finish is None else finish())
                del finish                 # it holds the markers table: no reference left once written
                next_stage("pose", pose, [vehicle_record])
            else:
                # the input delay's estimate (the markers table's summary) on a second thread while the
                # pose computes on the same columns: the same tables as one after the other
                out, pose_s = pose_beside(table, finish, finish_ingest, pose, time.perf_counter() - t0)
                box = [out]
                del finish, out
                next_stage("pose", lambda _: box.pop(), [vehicle_record], seconds=pose_s)
            next_stage("velocity", velocity, [])
        next_stage("flap", lambda t: steps.flap_step(t, opt.flap, src["velocity"]), [])
        next_stage("trim", lambda t: steps.trim_step(t, opt.trim, src["flap"]), [])
        record()                       # the trim table is on disk before sysid reads its record
        if opt.sysid is not None:
            t0 = time.perf_counter()
            why = sysid_skip_reason(table, opt.model)
            if why is None:
                result.model = _identify(table, paths["trim"], paths["sysid"], opt.sysid, opt.model)
                done("sysid", t0, dataclasses.asdict(result.model.summary), result.model.warnings)
            else:                     # no stale model.json beside the new trim table
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(paths["sysid"])
                done("sysid", t0, {}, [f"sysid skipped: {why}"], skipped=why)
    finally:
        writer.close()
    return result


def _no_record() -> dict[str, str]:
    raise RuntimeError("no artifact written yet")


def sysid_skip_reason(trim: Table, model_path: str | None = None) -> str | None:
    """Why the model cannot be identified from this flight's trim table, or None.

    A flight without an input log, or whose inputs never vary, still gives the trim table;
    ``samara run`` then skips sysid with this reason as its warning (DESIGN.md §3.1d). Other
    problems of the data are the identification's own errors.
    """
    import numpy as np

    from samara_cli.sysid import load_model

    model = load_model(model_path)
    for name in model.inputs:
        col = str(model.columns.get(name, name))
        if col not in trim:
            return f"the trim table has no column {col!r} for the input {name} (give samara run --inputs)"
        v = np.asarray(trim[col], dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return f"input {name} ({col}) is NaN in every row (no input log? give samara run --inputs)"
        if float(np.ptp(v)) == 0.0:
            return f"input {name} ({col}) never varies: no manoeuvre to identify a model from"
    return None


def _refuse_overwriting_inputs(paths: Mapping[str, str], inputs: list[str]) -> None:
    """An artifact path that is one of the inputs is an error before any work (as each stage command)."""
    from samara_cli.errors import InputError

    given = {os.path.abspath(p) for p in inputs}
    for path in paths.values():
        if os.path.abspath(path) in given:
            raise InputError("output would overwrite an input", path)


def _keep(result: FlightResult, stage: str, table: Table, keep_all: bool) -> None:
    """Keep a stage's table (as written, provenance included) in the result."""
    if keep_all or stage in ("flap", "trim"):
        result.tables[stage] = table


def _identify(trim: Table, trim_path: str, out: str, params: SysidParameters,
              model: str | None) -> IdentificationResult:
    """Identify the model from the trim table and write ``model.json`` (as ``samara sysid``)."""
    result = steps.sysid_step([trim], [trim_path], params, model)
    steps.write_model(result, out)
    return result
