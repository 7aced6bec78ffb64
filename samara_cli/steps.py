"""Each stage's output from its input, computed once for the stage commands and the pipeline.

``samara pose MARKERS -o pose.parquet`` and :func:`samara_cli.pipeline.run_flight` call the same
function here, so a run folder written in one process holds the same bytes as the chain of
stage commands. A step takes the in-memory input table and the stage's frozen parameters and
returns the output table without its input records; :func:`write_artifact` adds those (file
names and sha256 of what the stage read, library versions) and writes the file atomically.

Numeric libraries are imported inside the functions (a stage command's ``--help`` stays fast).

Errors are :class:`~samara_cli.errors.SamaraError` naming ``source``, the file the input came
from (the message a stage command prints for that file).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, TypeAlias

from samara_cli.errors import InputError, SamaraError

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.flap import FlapParams
    from samara_cli.formats.inputs import ControlInput
    from samara_cli.ingest import IngestParameters
    from samara_cli.pose import PoseParams
    from samara_cli.sysid import Model, SysidParameters
    from samara_cli.sysid.result import IdentificationResult
    from samara_cli.table import Table
    from samara_cli.trim import TrimParams
    from samara_cli.vehicle import Vehicle
    from samara_cli.velocity import VelocityParams

#: an input of an artifact: a file path, or its record ``{"name", "sha256"}`` computed already
InputFile: TypeAlias = "str | os.PathLike[str] | Mapping[str, str]"


@contextlib.contextmanager
def naming(source: str | os.PathLike[str] | None) -> Iterator[None]:
    """Errors raised inside name ``source`` (when they name no file), and absurd values in a
    damaged table give NaN/inf (invalid frames) rather than numpy warnings."""
    import numpy as np

    try:
        with np.errstate(all="ignore"):
            yield
    except SamaraError as e:
        if source is None:
            raise
        raise e.with_path(os.fspath(source)) from None


def input_record(path: str | os.PathLike[str]) -> dict[str, str]:
    """The provenance record of one input file: ``{"name": basename, "sha256": ...}``."""
    from samara_cli.table import input_record as record

    return record(path)


def with_provenance(table: Table, inputs: Sequence[InputFile]) -> Table:
    """``table`` with the records of ``inputs`` and the library versions in its provenance
    (what every artifact carries besides its stage, parameters and summary;
    :func:`samara_cli.table.with_inputs`)."""
    from samara_cli.table import with_inputs

    return with_inputs(table, inputs)


def write_artifact(table: Table, path: str | os.PathLike[str], inputs: Sequence[InputFile]) -> Table:
    """Add the input records and versions (:func:`with_provenance`), write atomically by
    extension (``.parquet`` or ``.mcap``); returns the table as written."""
    from samara_cli.artifacts import write_table

    table = with_provenance(table, inputs)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)   # as `samara run -o` does
    write_table(table, path)
    return table


def write_artifact_overlapped(columns: Table, finish: Callable[[], Table], path: str | os.PathLike[str],
                              inputs: Callable[[], Sequence[InputFile]]) -> Table:
    """:func:`write_artifact` of ``finish()`` with ``inputs()``, the columns written meanwhile.

    A ``.parquet`` artifact's columns (``columns``: the output table's final columns and units)
    are encoded and compressed on a second thread while this one computes the rest of the table
    (``finish()``: its summary) and the input records (``inputs()``: sha256 of the inputs);
    the provenance is added when the file is closed (:class:`~samara_cli.artifacts.parquet.ParquetStreamWriter`).
    The same bytes as :func:`write_artifact` (``.mcap``: just that). An error in ``finish`` or
    ``inputs`` leaves no file. Returns the table as written.
    """
    from concurrent.futures import Future, ThreadPoolExecutor

    if os.path.splitext(os.fspath(path))[1].lower() != ".parquet":
        return write_artifact(finish(), path, inputs())
    from samara_cli.artifacts.parquet import write_parquet_deferred

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)   # as write_artifact does
    meta: Future[dict[str, object]] = Future()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="samara-writer") as pool:
        written = pool.submit(write_parquet_deferred, columns.columns, columns.units, path, meta.result)
        try:
            out = with_provenance(finish(), inputs())
            if out.names != columns.names or out.units != columns.units or any(
                    out.columns[n].__array_interface__ != columns.columns[n].__array_interface__
                    for n in out.names):
                raise RuntimeError("finish() gave other columns than those being written")
        except BaseException as e:
            meta.set_exception(e)          # the writer drops the file
            with contextlib.suppress(BaseException):
                written.result()
            raise
        meta.set_result(dict(out.meta))
        written.result()
    return out


# -- a user's own table (DESIGN.md §3.1d) --------------------------------------------------------

#: what each stage reads, for the warning about a table without provenance
READS = {"pose": "markers", "velocity": "pose", "flap": "kinematics", "trim": "revolutions", "sysid": "trim"}


def unknown_provenance_warning(table: Table, stage: str, source: str | os.PathLike[str] | None) -> str | None:
    """The warning for an input table with no samara provenance (a CSV/Parquet written by
    another program: ``table.stage`` is None), else None. The stage proceeds on its columns."""
    if table.stage is not None:
        return None
    name = os.path.basename(os.fspath(source)) if source is not None else "the input table"
    return (f"{name}: no samara provenance (a table written by another program): the provenance is unknown; "
            f"its columns are read as a {READS.get(stage, stage)} table (SI units, angles in rad, z up)")


def _warned(out: Table, warning: str | None) -> Table:
    """``out`` with ``warning`` first among its summary's warnings."""
    if warning is None:
        return out
    meta = dict(out.meta)
    summary = dict(meta.get("summary") or {})
    summary["warnings"] = [warning, *list(summary.get("warnings") or [])]
    meta["summary"] = summary
    return out.replace(meta=meta)


# -- the stages ---------------------------------------------------------------------------------

def ingest_step(src: str | os.PathLike[str], params: IngestParameters, vehicle: Vehicle | None = None,
                inputs: str | os.PathLike[str] | None = None) -> Table:
    """The ingest stage: the raw marker log ``src`` (and the input log ``inputs``) -> markers table.

    Parameters
    ----------
    src : path
        Raw marker log (format from ``params.format`` or the content).
    params : IngestParameters
        ``params.vehicle`` is set from ``vehicle``.
    vehicle : Vehicle, optional
        Keep (and rename to) its markers.
    inputs : path, optional
        Input log, ``FILE`` or ``FILE:COL,...`` (its channels, DESIGN.md §3.1d; also
        ``params.input_columns``); without one, ``params.input_channel`` names a channel of
        ``src`` itself.

    With an input log and a vehicle, the input delay is estimated
    (:func:`samara_cli.input_delay.delay_from_markers`) and reported in the summary's
    ``input_delay``; ``params.input_delay_estimate`` applies it (a second pass).
    """
    table, finish = ingest_begin(src, params, vehicle, inputs)
    return table if finish is None else finish()


class IngestFinish:
    """The rest of :func:`ingest_step` after the parse (:func:`ingest_begin`): call it to
    estimate the input delay and get the final markers table.

    Attributes
    ----------
    whole_flight : bool
        The estimate reads every frame of the table (:func:`samara_cli.input_delay.delay_frames`):
        ``finish(kinematics=kin)`` then takes the kinematics table ``kin`` of the whole markers
        table by the default pose and velocity parameters, computed already, instead of
        computing it again -- the same table as ``finish()``.
    """

    def __init__(self, table: Table, src: str | os.PathLike[str], params: IngestParameters, vehicle: Vehicle,
                 control: ControlInput, in_path: str | None) -> None:
        from samara_cli.input_delay import delay_frames

        self._args = (table, src, params, vehicle, control, in_path)
        a, b = delay_frames(table, control, params.input_delay_s)
        self.whole_flight = a == 0 and b == len(table)

    def __call__(self, kinematics: Table | None = None) -> Table:
        return _ingest_finish(*self._args, kinematics=kinematics)


def ingest_begin(src: str | os.PathLike[str], params: IngestParameters, vehicle: Vehicle | None = None,
                 inputs: str | os.PathLike[str] | None = None) -> tuple[Table, IngestFinish | None]:
    """:func:`ingest_step` in two parts: the markers table as parsed, and the rest.

    Returns
    -------
    table : Table
        The markers table without the input delay's estimate (its columns, units and every
        other summary entry are final).
    finish : IngestFinish or None
        Estimates the input delay and returns the final table, ``ingest_step``'s result (None:
        ``table`` is final already). It reads ``table`` only, so it may run on another thread
        while the pose stage computes on ``table`` (``samara run``), or take the kinematics
        computed from ``table`` (:class:`IngestFinish`); with ``params.input_delay_estimate``
        the second pass is done here and ``finish`` is None.
    """
    import dataclasses

    from samara_cli.formats.inputs import split_inputs_spec

    params = dataclasses.replace(params, vehicle=vehicle.name if vehicle is not None else None)
    in_path: str | None = None
    if inputs:
        in_path, cols = split_inputs_spec(os.fspath(inputs))
        if cols and not params.input_columns:
            params = dataclasses.replace(params, input_columns=cols)
    table, control = _ingest_once(os.fspath(src), params, vehicle, in_path)
    if control is None or vehicle is None:
        if params.input_delay_estimate:
            raise InputError("--input-delay estimate needs an input log and --vehicle (the response it is "
                             "estimated from is the pose)")
        return table, None
    finish = IngestFinish(table, src, params, vehicle, control, in_path)
    if params.input_delay_estimate:
        return finish(), None
    return table, finish


def _ingest_finish(table: Table, src: str | os.PathLike[str], params: IngestParameters, vehicle: Vehicle,
                   control: ControlInput, in_path: str | None, kinematics: Table | None = None) -> Table:
    """The input delay of :func:`ingest_step`: estimated (and with ``input_delay_estimate``
    applied by a second pass), reported in the summary; ``kinematics`` as :class:`IngestFinish`."""
    import dataclasses

    from samara_cli.input_delay import delay_from_markers

    try:
        est = delay_from_markers(table, vehicle, control, params.input_delay_s, kinematics)
    except SamaraError as e:
        if params.input_delay_estimate:
            raise
        est = {"identified": False, "reason": f"pose/velocity failed: {e.message}"}
    if params.input_delay_estimate:
        if not est.get("identified"):
            raise InputError(f"--input-delay estimate: the delay is not identified ({est.get('reason')}); "
                             "give it in seconds", in_path)
        params = dataclasses.replace(params, input_delay_s=float(est["estimate_s"]))
        table = _ingest_once(os.fspath(src), params, vehicle, in_path)[0]
        est["applied_s"] = float(est["estimate_s"])
    meta = dict(table.meta)
    summary = dict(meta.get("summary") or {})
    summary["input_delay"] = est
    if est.get("identified") and not params.input_delay_estimate:
        se = float(est["se_s"])
        if abs(float(est["estimate_s"]) - params.input_delay_s) > max(3 * se, 1e-3):
            summary["warnings"] = [*list(summary.get("warnings") or []),
                                   f"the input log's delay is estimated at {est['estimate_s'] * 1e3:.1f} ± "
                                   f"{se * 1e3:.1f} ms, {params.input_delay_s * 1e3:g} ms is applied "
                                   "(--input-delay estimate applies the estimate)"]
    meta["summary"] = summary
    return table.replace(meta=meta)


def _ingest_once(src: str, params: IngestParameters, vehicle: Vehicle | None,
                 inputs: str | None) -> tuple[Table, ControlInput | None]:
    """One pass of :func:`ingest_step`: the table and the input log read (None without one)."""
    from samara_cli.formats.detect import read_inputs, read_marker_log
    from samara_cli.formats.inputs import pick_channel
    from samara_cli.formats.rigidbody import read_rigid_body_log, sniff_rigid_body
    from samara_cli.ingest import ingest

    # a Motive export with rigid bodies and markers: the vehicle file (or --rigid-body) says which
    prefer_rb = params.rigid_body is not None or (
        vehicle is not None and vehicle.rigid_body is not None and not vehicle.marker_names)
    rb_kind = sniff_rigid_body(src, prefer_rb) if params.format in (None, "motive", "plain", "mcap") else None
    if rb_kind is not None:  # a rigid-body pose log (DESIGN.md §3.1b; samara_cli.rigidingest)
        from samara_cli.rigidingest import ingest_rigid_body

        rb = read_rigid_body_log(src, rb_kind, params.rigid_body)
        rb_control = read_inputs(inputs, params.input_channel, params.input_columns) if inputs else None
        try:
            return ingest_rigid_body(rb, params, rb_control, src), rb_control
        except SamaraError as e:
            raise e.with_path(src) from None
    if params.rigid_body:
        raise InputError("--rigid-body: this file is a marker log, not a rigid-body pose log", src)
    log = read_marker_log(src, params.format)
    control = None
    if inputs:
        control = read_inputs(inputs, params.input_channel, params.input_columns)
    elif params.input_channel:
        if log.meta.get("format") in ("ros2-mcap",):
            control = read_inputs(src, params.input_channel)
        else:
            control = pick_channel(log, params.input_channel, src)
    try:
        return ingest(log, params, vehicle, control, src), control
    except SamaraError as e:
        raise e.with_path(src) from None


def pose_step(markers: Table, vehicle: Vehicle, params: PoseParams,
              source: str | os.PathLike[str] | None = None) -> Table:
    """The pose stage: markers table -> pose table (:func:`samara_cli.pose.pose_stage`)."""
    from samara_cli.pose import pose_stage

    _check_pose_vehicle(markers, vehicle, source)
    with naming(source):
        return _warned(pose_stage(markers, vehicle, params), unknown_provenance_warning(markers, "pose", source))


def _check_pose_vehicle(markers: Table, vehicle: Vehicle, source: str | os.PathLike[str] | None) -> None:
    from samara_cli.rigidpose import is_rigid_body_table

    if vehicle.rigid_body is not None and not vehicle.marker_names and not is_rigid_body_table(markers):
        raise InputError("this markers table holds markers, but the vehicle file has only a [rigid_body] section: "
                         "ingest the log again with --vehicle (or --rigid-body NAME) to read its rigid body",
                         os.fspath(source) if source is not None else None)


def pose_step_begin(markers: Table, vehicle: Vehicle, params: PoseParams,
                    source: str | os.PathLike[str] | None = None) -> tuple[Table, Callable[[], Table]]:
    """:func:`pose_step` in two parts (:func:`samara_cli.pose.pose_begin`): the pose table's
    final columns and units, and ``finish()`` -> the pose table of :func:`pose_step` (its
    summary computed then) -- for :func:`write_artifact_overlapped`."""
    from samara_cli.pose import pose_begin

    _check_pose_vehicle(markers, vehicle, source)
    with naming(source):
        columns, finish_pose = pose_begin(markers, vehicle, params)

    def finish() -> Table:
        with naming(source):
            out = finish_pose()
        return _warned(out, unknown_provenance_warning(markers, "pose", source))

    return columns, finish


def vehicle_spin(pose: Table) -> str:
    """The spin sense the vehicle file states, as the pose stage recorded it (else "auto")."""
    vehicle = pose.summary.get("vehicle")
    return str(vehicle.get("spin", "auto")) if isinstance(vehicle, dict) else "auto"


def velocity_step(pose: Table, params: VelocityParams, spin: str | None = None,
                  source: str | os.PathLike[str] | None = None) -> Table:
    """The velocity stage: pose table -> kinematics table; ``spin`` None: the vehicle's."""
    from samara_cli.velocity import velocity_stage

    with naming(source):
        out = velocity_stage(pose, params, expected_spin=vehicle_spin(pose) if spin is None else spin)
    return _warned(out, unknown_provenance_warning(pose, "velocity", source))


def flap_step(kinematics: Table, params: FlapParams, source: str | os.PathLike[str] | None = None) -> Table:
    """The flap stage: kinematics table -> revolutions table, carrying every input channel the
    kinematics table lists (:func:`samara_cli.ingest_inputs.input_names`)."""
    from samara_cli.flap import revolutions_table
    from samara_cli.ingest_inputs import input_names

    with naming(source):
        result: Table = revolutions_table(kinematics, params, input_names(kinematics))
    return _warned(result, unknown_provenance_warning(kinematics, "flap", source))


def trim_step(revolutions: Table, params: TrimParams, source: str | os.PathLike[str] | None = None) -> Table:
    """The trim stage: revolutions table -> trim table."""
    from samara_cli.trim import trim_table

    with naming(source):
        result: Table = trim_table(revolutions, params)
    return _warned(result, unknown_provenance_warning(revolutions, "trim", source))


# -- sysid --------------------------------------------------------------------------------------

def sysid_step(tables: Sequence[Table], inputs: Sequence[str | os.PathLike[str]], params: SysidParameters,
               model_path: str | os.PathLike[str] | None = None, model: Model | None = None) -> IdentificationResult:
    """The sysid stage: data tables read from ``inputs`` -> the identification result.

    Parameters
    ----------
    tables : sequence of Table
        One table per file of ``inputs`` (trim tables, or any table with the model's columns).
    inputs : sequence of path
        The files, for the records and error messages (basenames go into the records).
    params : SysidParameters
    model_path : path, optional
        ``model.toml`` (default: the shipped Eq. 25 model).
    model : Model, optional
        ``model_path`` loaded already (:func:`samara_cli.sysid.load_model`).

    Returns
    -------
    IdentificationResult
        :func:`samara_cli.sysid.identify`'s result with its provenance: the records of
        ``inputs``, of the model file (and whether it is the default), library versions.
    """
    import dataclasses

    from samara_cli.sysid import DEFAULT_MODEL_PATH, identify, load_model
    from samara_cli.table import input_record, library_versions

    paths = [os.fspath(p) for p in inputs]
    mp = os.fspath(model_path) if model_path is not None else None
    if model is None:
        model = load_model(mp)
    names = [os.path.basename(p) for p in paths]
    import numpy as np

    try:
        with np.errstate(all="ignore"):   # absurd values in a damaged table give inf/NaN, not numpy warnings
            result = identify(list(tables), model, params, names)
    except InputError as e:
        if e.path in names:  # records carry basenames (deterministic provenance); errors name the path given
            e.path = paths[names.index(e.path)]
        raise e.with_path(e.path or (paths[0] if len(paths) == 1 else ", ".join(paths))) from None
    except SamaraError as e:
        raise e.with_path(", ".join(paths)) from None
    own = [w for t, p in zip(tables, paths, strict=True)
           if (w := unknown_provenance_warning(t, "sysid", p)) is not None]
    if own:
        result = dataclasses.replace(result, warnings=(*own, *result.warnings),
                                     summary=dataclasses.replace(result.summary,
                                                                 warnings=result.summary.warnings + len(own)))
    return result.with_provenance([input_record(p) for p in paths],
                                  {**input_record(mp or str(DEFAULT_MODEL_PATH)), "default": mp is None},
                                  library_versions())


def write_model(result: IdentificationResult, path: str | os.PathLike[str]) -> str:
    """Write ``model.json`` atomically (:meth:`IdentificationResult.to_json`); returns the text."""
    from samara_cli.atomic import write_text_atomic

    text = result.to_json()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)   # as write_artifact does
    write_text_atomic(os.fspath(path), text)
    return text
