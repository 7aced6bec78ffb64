"""``samara export``: one Foxglove-ready MCAP of a run folder.

Channels (log time = start + ``t``, ns since the Unix epoch, where start is the log's absolute
start time that the markers table records (``summary["start_time"]``, e.g. a ROS 2 MCAP's first
frame), else ``--start-time``, else 0 (Foxglove shows 1970; the summary says which,
:func:`time_base`):

===========================  ===========================================  ==========================================
topic                        schema (default ``cdr`` / ``--encoding json``) content
===========================  ===========================================  ==========================================
``/samara/markers_3d``       foxglove.SceneUpdate (JSON, both)            the markers (:mod:`.export_scene`)
``/tf``                      foxglove_msgs/msg/FrameTransform /           ``world`` -> ``samara``, every k-th frame
                             foxglove.FrameTransform
``/samara/cg_pose``          foxglove_msgs/msg/PoseInFrame /              CG pose in ``world``, the same frames
                             foxglove.PoseInFrame
``/samara/scene``            foxglove.SceneUpdate (JSON, both)            CG track, steady segments, turn circles,
                                                                          the wing plate locked to ``samara``
``/samara/<stage>``          samara_msgs/msg/<Stage> (ros2msg) /          every row of each artifact at full rate
                             samara.<stage> (jsonschema)                  (:mod:`.export_cdr`, :mod:`.export_json`)
``/samara/model/<method>``   samara_msgs/msg/Model<Method> /              measured and model output per state
                             samara.model.<method>                        (Fig. 9)
===========================  ===========================================  ==========================================

``/samara/kinematics`` carries only the columns the pose table does not have with the same values
(``t`` and ``frame`` always): velocity, acceleration, ``psi_w``, ``beta``, ``omega``...; the pose
columns are plotted from ``/samara/pose`` (the channel note lists what was left out).

Why CDR by default: a one-hour 500 Hz run is ~9 M row messages; as JSON every number is formatted
as text (~3.5 GB before compression, ~30 s on two cores), as fixed-size ROS 2 CDR records the
messages of a block are one numpy array (~1.1 GB, no formatting). Foxglove reads ``ros2msg``/``cdr``
channels without ROS and recognises its well-known schemas under their ROS 2 names; the stage
``.mcap`` artifacts stay JSON (DESIGN.md §3.2), and ``--encoding json`` writes the export that way too.

k = 1 by default (every frame: the log rate), or k = ceil(frame rate / ``scene_rate_hz``).
Metadata records ``samara.<stage>`` hold each artifact's provenance, ``samara.model`` the model
file, ``samara.export`` the parameters and channel list.

Messages are handed to :mod:`samara_cli.artifacts.mcap_writer` a block at a time (no Python call per
message), merged in log-time order (ties by the channel order above); each channel's blocks are
built on its own thread one block ahead, chunks are compressed on two worker threads and written
on a third. Memory stays
bounded: the tables plus a few blocks per channel. Deterministic: the same run folder gives the
same bytes, whatever the thread timing.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from samara_cli import __version__
from samara_cli.artifacts.mcap_writer import McapWriter, write_streams
from samara_cli.atomic import atomic_path
from samara_cli.report.export_base import Channel, ExportParameters, scene_stride, without_shared_columns
from samara_cli.report.export_json import TextCache
from samara_cli.report.export_scene import (
    body_markers_channel,
    markers_channel,
    pose_scene_channels,
    scene_channel,
    wing_geometry,
)
from samara_cli.report.run_view import Run
from samara_cli.table import Table, canonical_json
from samara_cli.vehicle import Vehicle

__all__ = ["NO_TIME_BASE", "ExportParameters", "ExportSummary", "export_run", "model_fits_first", "parse_start_time",
           "scene_stride", "time_base", "write_export"]


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_run` wrote.

    Attributes
    ----------
    channels : dict
        topic -> {schema, messages, first_ns, last_ns, note} (log times, ns since the Unix epoch).
    start_ns : int
        Log time of the run's ``t = 0``, ns since the Unix epoch (0 when none is known).
    time_base : str
        Which base was used: ``"log start time from <source>"``, ``"--start-time"`` or
        ``"none recorded: t = 0 at 1970-01-01, give --start-time"``.
    wing : str
        What the wing plate is: ``"planform from the vehicle's [wing] (R = ..., c = ...)"``, or the
        marker triangle and why.
    """

    channels: dict[str, dict[str, Any]]
    start_ns: int
    time_base: str
    wing: str


NO_TIME_BASE = "none recorded: t = 0 at 1970-01-01, give --start-time"


def time_base(run: Run, p: ExportParameters) -> tuple[int, str]:
    """The absolute time of ``t = 0`` (ns since the Unix epoch) and where it comes from.

    ``p.start_time_ns`` if given; else the ``start_time`` the ingest stage records in the markers
    table's summary (``{"unix_ns": int, "source": str}``: e.g. a ROS 2 MCAP's first frame time);
    else 0 (Foxglove then shows 1970-01-01).
    """
    if p.start_time_ns is not None:
        return int(p.start_time_ns), "--start-time"
    for stage in ("markers", "pose", "kinematics"):
        t = run.get(stage)
        rec = t.summary.get("start_time") if t is not None else None
        if isinstance(rec, dict) and isinstance(rec.get("unix_ns"), int) and rec["unix_ns"] >= 0:
            return int(rec["unix_ns"]), f"log start time from {rec.get('source') or stage}"
    return 0, NO_TIME_BASE


def parse_start_time(text: str) -> int:
    """``--start-time``: ISO 8601 (``2024-05-01T10:30:00.25Z``, ``+02:00``; no zone = UTC) or Unix epoch
    seconds (``1714559400.25``) -> ns since the Unix epoch; InputError otherwise."""
    import datetime as dt
    from decimal import Decimal, InvalidOperation

    from samara_cli.errors import InputError

    s = text.strip()
    try:
        sec = Decimal(s)
    except InvalidOperation:
        sec = None
    if sec is not None:
        if not sec.is_finite() or sec < 0 or sec >= Decimal(9e9):
            raise InputError(f"--start-time {text!r}: epoch seconds must be in [0, 9e9)")
        return int((sec * 1_000_000_000).to_integral_value())
    try:
        when = dt.datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith(("Z", "z")) else s)
    except ValueError:
        raise InputError(f"--start-time {text!r} is neither ISO 8601 (2024-05-01T10:30:00Z) nor epoch seconds") \
            from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.UTC)
    delta = when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    ns = (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000
    if ns < 0:
        raise InputError(f"--start-time {text!r} is before 1970-01-01")
    return ns


def table_channel(topic: str, title: str, table: Table, p: ExportParameters, base_ns: int = 0,
                  cache: TextCache | None = None) -> Channel:
    """``table`` as row messages in ``p.encoding`` (:mod:`.export_cdr` or :mod:`.export_json`)."""
    if p.encoding == "cdr":
        from samara_cli.report.export_cdr import cdr_table_channel

        return cdr_table_channel(topic, title, table, base_ns)
    from samara_cli.report.export_json import json_table_channel

    return json_table_channel(topic, title, table, base_ns, cache)


def model_channels(run: Run, base_ns: int = 0, p: ExportParameters | None = None) -> list[Channel]:
    """``/samara/model/<method>``: measured and model outputs per state (the report's Fig. 9 replay)."""
    from samara_cli.report.figures import Missing
    from samara_cli.report.figures_model import fit_series

    try:
        fs = fit_series(run)
    except Missing:
        return []
    out = []
    for method, meas, mod, rate in (("equation_error", fs.xdot, fs.xdot_model, True),
                                    ("output_error", fs.x, fs.x_model, False)):
        if mod is None:
            continue
        cols: dict[str, np.ndarray] = {"t": fs.t, "record": fs.record.astype(np.int64)}
        units = {"t": "s"}
        trim = run.get("trim")
        for j, s in enumerate(fs.states):
            u = trim.units.get(f"d_{s}", "") if trim is not None else ""
            u = (f"{u}/s" if u else "1/s") if rate else u
            for kind, arr in (("measured", meas), ("model", mod)):
                cols[f"{kind}.{s}"] = arr[:, j]
                units[f"{kind}.{s}"] = u
        tab = Table(cols, units, {})
        out.append(table_channel(f"/samara/model/{method}", f"samara.model.{method}", tab,
                                 p or ExportParameters(), base_ns))
        out[-1].note = ("measured ẋ (central differences) vs A x + B u" if rate
                        else "measured x vs simulated from the measured θ0")
    return out


def model_fits_first(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The model replay of a run folder from its trim table and model file alone, as entries for
    :attr:`Run.cache` (empty when either is missing, unreadable or the replay fails: the full run
    then computes it and says why). Done before :func:`samara_cli.runfolder.load_run` reads the
    big tables, its working memory (~0.4 GB on a one-hour log) does not add to theirs."""
    from samara_cli.artifacts import read_table
    from samara_cli.errors import SamaraError
    from samara_cli.report.figures_model import fit_series
    from samara_cli.runfolder import TABLE_NAMES, artifact, find_artifact, read_json_object

    trim_path, model_path = find_artifact(folder, "trim"), find_artifact(folder, "sysid")
    if trim_path is None or model_path is None:
        return {}
    try:
        small = Run(os.fspath(folder), stages=TABLE_NAMES, tables={artifact("trim").name: read_table(trim_path)},
                    model=read_json_object(model_path))
        fit_series(small)
    except (SamaraError, OSError, ValueError):     # the full run computes it again and says why
        return {}
    return {k: v for k, v in small.cache.items() if not isinstance(v, Exception)}


# -- the file -------------------------------------------------------------------------------------

def channels(run: Run, p: ExportParameters, base_ns: int = 0, wing: np.ndarray | None = None) -> list[Channel]:
    """Every channel of the export, in the order written (the merge's tie order)."""
    out: list[Channel] = []
    markers, pose = run.get("markers"), run.get("pose")
    if pose is None:
        pose = run.get("kinematics")
    if markers is not None:
        c = None if p.measured_markers else body_markers_channel(run, p, base_ns)
        c = markers_channel(markers, p, base_ns) if c is None else c
        if c is not None:
            out.append(c)
    if pose is not None and "t" in pose:
        out.extend(pose_scene_channels(pose, p, base_ns))
    c = scene_channel(run, p, base_ns, wing)
    if c is not None:
        out.append(c)
    cache = TextCache() if p.encoding == "json" else None
    for stage in run.table_names():
        t = run.get(stage)
        if t is None:
            continue
        dropped: list[str] = []
        pose_table = run.get("pose")
        if stage == "kinematics" and pose_table is not None:
            t, dropped = without_shared_columns(t, pose_table)
        out.append(table_channel(f"/samara/{stage}", f"samara.{stage}", t, p, base_ns, cache))
        if dropped:
            out[-1].note = "every row; the columns equal to the pose table's are in /samara/pose: " + ", ".join(dropped)
    out.extend(model_channels(run, base_ns, p))
    return out


def export_run(run: Run, path: str | os.PathLike, params: ExportParameters | None = None,
               vehicle: Vehicle | None = None) -> ExportSummary:
    """Write the MCAP of ``run`` atomically.

    Parameters
    ----------
    run : Run
    path : path
        The ``.mcap`` to write.
    params : ExportParameters, optional
    vehicle : Vehicle, optional
        Its ``[wing]`` (radius, chord) is drawn as the wing plate; without one, the marker triangle.

    Returns
    -------
    ExportSummary
        The channels, the time base used and what the wing plate is (also in the
        ``samara.export`` metadata record).
    """
    p = params or ExportParameters()
    base_ns, base_note = time_base(run, p)
    wing, wing_note = wing_geometry(run, vehicle)
    chans = channels(run, p, base_ns, wing)
    summary = {c.topic: {"schema": c.schema_name, "messages": c.count, "first_ns": c.first_ns, "last_ns": c.last_ns,
                         "note": c.note} for c in chans}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            # CDR: zstd -3 (a fast level, standard frames): on the one-hour run ~20 % less
            # compression CPU than -1 (which was 1.5x faster than level 1) for a file 5 % larger;
            # JSON text loses 45 % of its compression at -1, so level 1. Chunks are built and
            # compressed on two worker threads and written on a third while the next blocks are
            # built (each channel on its own thread): the same bytes as one thread. Chunk CRCs
            # yes, the data section's CRC no (0 in DataEnd, as mcap's own writer does by default):
            # a 0.7 GB pass over the file for a check no reader of a viewer file makes
            w = McapWriter(f, library=f"samara {__version__}", level=-3 if p.encoding == "cdr" else 1, threads=2,
                           data_crc=False)
            schemas: dict[tuple[str, str, bytes], int] = {}     # one record per distinct schema
            ids = []
            for c in chans:
                key = (c.schema_name, c.schema_encoding, c.schema)
                if key not in schemas:
                    schemas[key] = w.add_schema(c.schema_name, c.schema_encoding, c.schema)
                ids.append(w.add_channel(c.topic, c.message_encoding, schemas[key], c.metadata))
            write_streams(w, [(cid, c.blocks) for cid, c in zip(ids, chans, strict=True)], prefetch=True)
            for stage in run.table_names():
                t = run.get(stage)
                if t is not None:
                    w.add_metadata(f"samara.{stage}", {"provenance": canonical_json(t.meta),
                                                       "file": run.files.get(stage, "")})
            if run.model is not None:
                w.add_metadata("samara.model", {"model": canonical_json(run.model)})
            if run.truth is not None:
                w.add_metadata("samara.truth", {"truth": canonical_json(run.truth)})
            w.add_metadata("samara.export", {"parameters": canonical_json(asdict(p)),
                                             "channels": canonical_json(summary),
                                             "time_base": base_note, "start_ns": str(base_ns), "wing": wing_note})
            w.finish()
    return ExportSummary(summary, base_ns, base_note, wing_note)


def write_export(run: Run, path: str | os.PathLike, params: ExportParameters | None = None,
                 vehicle: Vehicle | None = None) -> dict[str, Any]:
    """:func:`export_run`, returning only {topic: {schema, messages, first_ns, last_ns, note}}."""
    return export_run(run, path, params, vehicle).channels
