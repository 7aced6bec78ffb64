"""``samara export``: one Foxglove-ready MCAP of a run folder.

Channels (JSON encoding; log time = start + ``t``, ns since the Unix epoch, where start is the log's
absolute start time that the markers table records (``summary["start_time"]``, e.g. a ROS 2 MCAP's
first frame), else ``--start-time``, else 0 (Foxglove shows 1970; the summary says which,
:func:`time_base`):

=============================  =========================  ==================================================
topic                          schema                     content
=============================  =========================  ==================================================
``/samara/markers_3d``         foxglove.SceneUpdate       one message: marker spheres + outline at their
                                                          body-frame positions, locked to ``samara`` (moved
                                                          by ``/tf``); ``measured_markers``: the measured
                                                          positions in ``world``, every k-th frame
``/tf``                        foxglove.FrameTransform    ``world`` -> ``samara`` (body axes at the CG), k-th
``/samara/cg_pose``            foxglove.PoseInFrame       CG pose in ``world``, every k-th frame
``/samara/scene``              foxglove.SceneUpdate       one message at the first time: CG track line, steady
                                                          segments, turn circles, wing plate locked to
                                                          ``samara`` (so it spins with the body frame): the
                                                          planform of the vehicle's ``[wing]``, else the
                                                          marker triangle
``/samara/<stage>``            jsonschema ``samara.<s>``  every row of each artifact at full rate; dotted
                                                          column names nested (``root.x`` -> ``root: {x}``)
                                                          so Foxglove's plot paths reach them
``/samara/model/<method>``     jsonschema                 measured and model output per state (Fig. 9)
=============================  =========================  ==================================================

k = 1 by default (every frame: the log rate), or k = ceil(frame rate / ``scene_rate_hz``) (frame rate
from the median frame interval) so the 3-D channels run at ≤ ``scene_rate_hz``; frames without a finite pose are left out of ``/tf`` and
``/samara/cg_pose``. Metadata records ``samara.<stage>`` hold each artifact's provenance,
``samara.model`` the model file, ``samara.export`` the parameters and channel list.

Messages are built column-wise (Arrow string kernels or one ``%`` per block, no Python per message)
in blocks of :data:`EXPORT_BLOCK_ROWS` rows and handed to :mod:`samara_cli.artifacts.mcap_writer` a
block at a time (no Python call per message in the writer), merged in log-time order (ties by the
channel order above). Each channel's blocks are built on its own thread one block ahead and the
chunks are compressed on a worker thread (:func:`write_streams` ``prefetch``, ``McapWriter(threads=1)``);
a column block another table already formatted with equal values (the kinematics table repeats the
pose columns) reuses its text (:class:`TextCache`). Memory stays bounded: the tables plus a few blocks
per channel. Deterministic: the same run folder gives the same bytes, whatever the thread timing.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from samara_cli import __version__
from samara_cli.artifacts import foxglove as fx
from samara_cli.artifacts.mcap_writer import McapWriter, MessageBlock, write_streams
from samara_cli.atomic import atomic_path
from samara_cli.report import scene as sc
from samara_cli.report.run_view import Run
from samara_cli.table import Table, canonical_json
from samara_cli.vehicle import Vehicle

MARKER_COLORS = ((0.95, 0.30, 0.25, 1.0), (0.20, 0.65, 0.95, 1.0), (0.30, 0.85, 0.35, 1.0), (0.95, 0.80, 0.20, 1.0),
                 (0.75, 0.40, 0.95, 1.0), (0.95, 0.55, 0.15, 1.0))
#: rows per message block: ~5 MB of text for the widest table, so memory stays bounded
EXPORT_BLOCK_ROWS = 8192
SEG_RGBA = ((0.12, 0.47, 0.71, 1.0), (0.17, 0.63, 0.17, 1.0), (0.58, 0.40, 0.74, 1.0), (0.55, 0.34, 0.29, 1.0))


@dataclass(frozen=True)
class ExportParameters:
    """Options of ``samara export``.

    Parameters
    ----------
    scene_rate_hz : float or None
        Highest message rate of the 3-D scene channels (markers, /tf, CG pose), Hz; None (the
        default): every frame, the log rate (an 8 Hz wing at 500 Hz is drawn 60 times per turn).
    marker_diameter_m : float
        Sphere diameter drawn for each marker, m.
    track_points : int
        Most points in the CG track line.
    start_time_ns : int or None
        Absolute time of the log's ``t = 0``, ns since the Unix epoch (``--start-time``); overrides
        the start time the markers table records (:func:`time_base`).
    measured_markers : bool
        ``/samara/markers_3d`` as the measured marker positions in ``world``, one SceneUpdate per scene
        frame (``--measured-markers``; ~1.2 kB per frame). Default False: one SceneUpdate of the
        markers' body-frame positions locked to ``samara``, moved by ``/tf`` at the log rate (the
        measured positions stay plot-able in ``/samara/markers``); without a pose, the measured ones.
    """

    scene_rate_hz: float | None = None
    marker_diameter_m: float = 0.012
    track_points: int = 20000
    start_time_ns: int | None = None
    measured_markers: bool = False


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


@dataclass
class Channel:
    topic: str
    schema_name: str
    schema: bytes
    blocks: Iterable[MessageBlock]
    count: int
    first_ns: int | None
    last_ns: int | None
    note: str = ""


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


def scene_stride(t: np.ndarray, rate_hz: float | None) -> int:
    """k = ceil(frame rate / rate_hz), frame rate from the median positive frame interval (≥ 1);
    1 when ``rate_hz`` is None (every frame)."""
    if rate_hz is None:
        return 1
    d = np.diff(np.asarray(t, dtype=np.float64))
    d = d[np.isfinite(d) & (d > 0)]
    if not len(d):
        return 1
    return max(1, int(math.ceil((1.0 / float(np.median(d))) / rate_hz - 1e-9)))


# -- signals: any table as nested JSON rows ------------------------------------------------------

def _tree(names: list[str]) -> list[tuple[str, Any]]:
    """Ordered (key, column name | subtree); ``a.b`` nests under ``a`` unless ``a`` is itself a column."""
    flat = set(names)
    root: dict[str, Any] = {}
    for n in names:
        head, dot, rest = n.partition(".")
        if dot and head not in flat and rest:
            root.setdefault(head, {})
            if isinstance(root[head], dict):
                root[head][rest] = n
                continue
        root[n] = n
    return [(k, (list(v.items()) if isinstance(v, dict) else v)) for k, v in root.items()]


def _kind(col: np.ndarray) -> Any:
    return {"f": ["number", "null"], "i": "integer", "b": "boolean"}[col.dtype.kind]


def signal_schema(table: Table, title: str) -> dict:
    """jsonschema of one nested row message (units under ``unit``)."""
    def props(tree):
        out, req = {}, []
        for k, v in tree:
            if isinstance(v, list):
                p, r = props(v)
                out[k] = {"type": "object", "properties": p, "required": r, "additionalProperties": False}
            else:
                out[k] = {"type": _kind(table.columns[v]), "unit": table.units.get(v, "")}
            req.append(k)
        return out, req
    p, r = props(_tree(table.names))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": p, "required": r, "additionalProperties": False}


def _pieces(tree, lits: list[str], order: list[str]) -> None:
    """The row text as literals around the values: ``lits[0] v0 lits[1] v1 ... lits[-1]``."""
    lits[-1] += "{"
    for i, (k, v) in enumerate(tree):
        lits[-1] += ("," if i else "") + json.dumps(k) + ":"
        if isinstance(v, list):
            _pieces(v, lits, order)
        else:
            order.append(v)
            lits.append("")
    lits[-1] += "}"


def _text(col: np.ndarray):
    """One column as JSON text in an Arrow string array (shortest round-trip floats, NaN/±inf -> null)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    text = pc.cast(pa.array(col), pa.string())
    if col.dtype.kind == "f":
        bad = ~np.isfinite(col)
        if bad.any():
            text = pc.if_else(pa.array(bad), pa.scalar("null"), text)
    return text


class TextCache:
    """Column texts shared between tables: the kinematics table repeats every pose column, and
    ``t``, ``frame``, ``segment``, ``theta0`` recur in markers, pose and kinematics. A block's text
    is formatted once (the first table to ask; a concurrent asker waits for it) and reused where
    the values are equal (checked, NaN == NaN); the ``size`` newest entries are kept."""

    def __init__(self, size: int = 96) -> None:
        self._entries: dict[tuple[str, int, int, str], Any] = {}
        self._size = size

    def text(self, name: str, a: int, values: np.ndarray) -> Any:
        from concurrent.futures import Future

        key = (name, a, len(values), values.dtype.str)
        mine: Future[tuple[np.ndarray, Any]] = Future()
        fut = self._entries.setdefault(key, mine)       # atomic under the GIL
        if fut is mine:
            try:
                mine.set_result((values, _text(values)))
            except BaseException as e:
                mine.set_exception(e)
                raise
            while len(self._entries) > self._size:
                self._entries.pop(next(iter(self._entries)), None)
        src, text = fut.result()
        if src is values or np.array_equal(src, values, equal_nan=values.dtype.kind == "f"):
            return text
        return _text(values)


def signal_messages(table: Table, ns: np.ndarray, cache: TextCache | None = None) -> Iterator[MessageBlock]:
    """Nested JSON row messages, built column-wise by Arrow one block of rows at a time (no Python
    per row or value): floats in their shortest round-trip form, NaN and ±inf as null. With a
    ``cache``, a column block equal to one another table already formatted reuses its text."""
    import pyarrow as pa
    import pyarrow.compute as pc

    order: list[str] = []
    lits = [""]
    _pieces(_tree(table.names), lits, order)
    cols = [np.asarray(table.columns[n]) for n in order]
    for a, b in fx.iter_blocks(table.n_rows, EXPORT_BLOCK_ROWS):
        if not cols:
            yield MessageBlock.from_list(ns[a:b], [lits[0].encode()] * (b - a))
            continue
        parts: list = []
        for lit, name, c in zip(lits, order, cols, strict=False):
            if lit:
                parts.append(pa.scalar(lit))
            parts.append(_text(c[a:b]) if cache is None else cache.text(name, a, c[a:b]))
        if lits[-1]:
            parts.append(pa.scalar(lits[-1]))
        yield MessageBlock.from_arrow(ns[a:b], pc.binary_join_element_wise(*parts, ""))


def list_blocks(times: Sequence[int], data: Sequence[bytes], block: int = fx.BLOCK_ROWS) -> Iterator[MessageBlock]:
    """Messages given as parallel lists, as blocks for the writer."""
    for a in range(0, len(times), block):
        yield MessageBlock.from_list(np.asarray(times[a:a + block], dtype=np.int64), data[a:a + block])


def table_times(table: Table, base_ns: int = 0) -> np.ndarray:
    """Log times of the rows, ns: ``base_ns + round(t * 1e9)`` (the row index where ``t`` is not usable)."""
    if "t" in table and table.columns["t"].dtype.kind == "f":
        return fx.times_ns(table["t"]) + np.int64(base_ns)
    return np.arange(table.n_rows, dtype=np.int64) + np.int64(base_ns)


def signal_channel(topic: str, title: str, table: Table, base_ns: int = 0, cache: TextCache | None = None) -> Channel:
    ns = table_times(table, base_ns)
    return Channel(topic, title, canonical_json(signal_schema(table, title)).encode(),
                   signal_messages(table, ns, cache), table.n_rows, int(ns.min()) if len(ns) else None,
                   int(ns.max()) if len(ns) else None, "every row")


# -- 3-D scene ---------------------------------------------------------------------------------

def _markers_xyz(markers: Table) -> tuple[list[str], list[np.ndarray]]:
    from samara_cli.report.figures import marker_names

    names = marker_names(markers)
    return names, [np.column_stack([np.asarray(markers[f"{n}.{a}"], dtype=np.float64) for a in "xyz"])
                   for n in names]


def _numbers(col: np.ndarray, ok: np.ndarray):
    """``col`` as JSON number text (shortest round-trip) in an Arrow string array, null where not ``ok``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    return pc.cast(pa.array(np.where(ok, col, 0.0), mask=~ok), pa.string())


def _split_template(template: str, keys: Sequence[str]) -> list[str]:
    """``template`` cut at each ``@key@`` (in ``keys`` order): the literals around the values."""
    out = []
    for k in keys:
        head, _, template = template.partition(f"@{k}@")
        out.append(head)
    return out + [template]


def _join_present(texts: Sequence[Any]) -> Any:
    """Row-wise ``",".join`` of the non-null texts ("" when none). (``binary_join_element_wise``'s
    ``null_handling="skip"`` drops rows whose values are all null in pyarrow 1x, so each present
    text gets a leading comma and the first one is trimmed.)"""
    import pyarrow.compute as pc

    parts = [pc.fill_null(pc.binary_join_element_wise(",", t, ""), "") for t in texts]
    return pc.utf8_ltrim(pc.binary_join_element_wise(*parts, ""), characters=",")


def marker_scene_messages(ns: np.ndarray, xyz: Sequence[np.ndarray], colors: Sequence[Sequence[float]],
                          diameter_m: float) -> Iterator[MessageBlock]:
    """``foxglove.SceneUpdate`` messages of the markers (one sphere per finite marker, a line through the
    finite markers when there are two or more), built column-wise by Arrow a block of rows at a time:
    no Python work per message. Entity ``markers`` in ``world``, stamped with ``ns``."""
    import pyarrow as pa
    import pyarrow.compute as pc

    line_lits = _split_template(
        '[{"type":1,"pose":{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}},'
        '"thickness":2,"scale_invariant":true,"points":[@P@],"color":' + sc.color_json((0.85, 0.85, 0.85, 0.9))
        + ',"colors":[],"indices":[]}]', ["P"])
    ent = sc.entity_json(0, fx.WORLD, "markers", spheres="[@S@]", lines="@L@").replace(
        '"timestamp":{"sec":0,"nsec":0}', '"timestamp":{"sec":@s@,"nsec":@n@}', 1)
    lits = _split_template(sc.scene_update([ent]).decode(), ["s", "n", "S", "L"])
    d = f"{diameter_m:.6g}"
    sphere_tail = [',"orientation":{"x":0,"y":0,"z":0,"w":1}},"size":{"x":' + d + ',"y":' + d + ',"z":' + d
                   + '},"color":' + sc.color_json(c) + "}" for c in colors]
    for a, b in fx.iter_blocks(len(ns), EXPORT_BLOCK_ROWS):
        spheres, points, n_ok = [], [], np.zeros(b - a, dtype=np.int64)
        for m, tail in zip(xyz, sphere_tail, strict=True):
            blk = m[a:b]
            ok = np.isfinite(blk).all(axis=1)
            n_ok += ok
            x, y, z = (_numbers(blk[:, j], ok) for j in range(3))
            pt = pc.binary_join_element_wise('{"x":', x, ',"y":', y, ',"z":', z, "}", "")   # null if not finite
            points.append(pt)
            spheres.append(pc.binary_join_element_wise('{"pose":{"position":', pt, tail, ""))
        sphere_text, point_text = _join_present(spheres), _join_present(points)
        line = pc.if_else(pa.array(n_ok >= 2),
                          pc.binary_join_element_wise(line_lits[0], point_text, line_lits[1], ""), pa.scalar("[]"))
        t = ns[a:b]
        sec = pc.cast(pa.array(t // 1_000_000_000), pa.string())
        nsec = pc.cast(pa.array(t % 1_000_000_000), pa.string())
        msgs = pc.binary_join_element_wise(lits[0], sec, lits[1], nsec, lits[2], sphere_text, lits[3], line,
                                           lits[4], "")
        yield MessageBlock.from_arrow(t, msgs)


def markers_channel(markers: Table, p: ExportParameters, base_ns: int = 0) -> Channel | None:
    names, xyz = _markers_xyz(markers)
    if not names or "t" not in markers:
        return None
    t = np.asarray(markers["t"], dtype=np.float64)
    k = scene_stride(t, p.scene_rate_hz)
    rows = np.arange(0, markers.n_rows, k)
    ns = fx.times_ns(t[rows], rows) + np.int64(base_ns)
    sub = [x[rows] for x in xyz] if k > 1 else xyz
    colors = [MARKER_COLORS[i % len(MARKER_COLORS)] for i in range(len(names))]
    return Channel("/samara/markers_3d", "foxglove.SceneUpdate", fx.schema_bytes("foxglove.SceneUpdate"),
                   marker_scene_messages(ns, sub, colors, p.marker_diameter_m),
                   len(rows), int(ns[0]) if len(ns) else None, int(ns[-1]) if len(ns) else None,
                   "every frame" if k == 1 else f"every {k}th frame")


def body_markers_channel(run: Run, p: ExportParameters, base_ns: int = 0) -> Channel | None:
    """``/samara/markers_3d`` as one SceneUpdate: a sphere per marker at its body-frame position
    (:func:`wing_body_points`) and the marker outline, in ``samara`` with ``frame_locked``, so
    Foxglove moves them with ``/tf`` at the log rate; None without markers and a pose."""
    from samara_cli.report.figures import marker_names

    markers, pose = run.get("markers"), run.get("pose")
    body = wing_body_points(run)
    if markers is None or pose is None or body is None or "t" not in pose:
        return None
    names = marker_names(markers)
    got = fx.pose_rows(pose)
    if got is None or not len(got[0]) or len(names) != len(body):
        return None
    ns0 = int(got[1][0]) + int(base_ns)
    colors = [MARKER_COLORS[i % len(MARKER_COLORS)] for i in range(len(names))]
    spheres = sc.sphere_lists([pt[None, :] for pt in body], colors, p.marker_diameter_m)[0]
    ent = sc.entity_json(ns0, fx.BODY, "markers", frame_locked=True,
                         metadata={"what": "markers at their body-frame positions (median over frames), "
                                           "moved by /tf", "names": ",".join(names)},
                         spheres=f"[{spheres}]",
                         lines="[" + sc.line_json(body, (0.85, 0.85, 0.85, 0.9), 2.0, loop=True) + "]")
    return Channel("/samara/markers_3d", "foxglove.SceneUpdate", fx.schema_bytes("foxglove.SceneUpdate"),
                   list_blocks([ns0], [sc.scene_update([ent])]), 1, ns0, ns0,
                   "one message: body-frame markers locked to samara, moved by /tf (--measured-markers: "
                   "measured positions every frame)")


def wing_body_points(run: Run) -> np.ndarray | None:
    """Marker positions in the body frame relative to the CG (median over frames), (m, 3)."""
    markers, pose = run.get("markers"), run.get("pose")
    if markers is None or pose is None or markers.n_rows != pose.n_rows:
        return None
    got = fx.pose_rows(pose)
    if got is None:
        return None
    idx, _, cg, q = got
    if not len(idx):
        return None
    step = max(1, len(idx) // 2000)
    idx, cg, q = idx[::step], cg[::step], q[::step]
    x, y, z, w = q.T
    rot = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                    np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                    np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    _, xyz = _markers_xyz(markers)
    pts = []
    for m in xyz:
        pb = np.einsum("nji,nj->ni", rot, m[idx] - cg)     # R^T (p - cg)
        pts.append(np.nanmedian(pb, axis=0) if np.isfinite(pb).all(axis=1).any() else np.full(3, np.nan))
    out = np.array(pts)
    return out if np.isfinite(out).all() and len(out) >= 3 else None


def wing_planform(radius_m: float, chord_m: float, cg_body_m: np.ndarray) -> np.ndarray:
    """The wing planform as two triangles (6, 3) in the ``samara`` frame (body axes at the CG), m.

    A rectangle in the body x-y plane (DESIGN.md §4: x = span root->tip, y = toward the leading
    edge): x from the root (body origin) to ``radius_m``, y from ``-chord_m/2`` (trailing edge)
    to ``+chord_m/2`` (leading edge), z = 0; shifted by ``-cg_body_m`` because the frame's origin
    is the CG. The vehicle file gives no chord position, so the chord is centred on the x axis.
    """
    R, h = float(radius_m), 0.5 * float(chord_m)
    corners = np.array([[0.0, -h, 0.0], [R, -h, 0.0], [R, h, 0.0], [0.0, h, 0.0]])
    return corners[[0, 1, 2, 0, 2, 3]] - np.asarray(cg_body_m, dtype=np.float64)[None, :]


def wing_geometry(run: Run, vehicle: Vehicle | None) -> tuple[np.ndarray | None, str]:
    """Triangles (3k, 3) of the wing plate in the ``samara`` frame and a note saying what they are."""
    if vehicle is not None and vehicle.wing is not None:
        w = vehicle.wing
        return (wing_planform(w.radius_m, w.chord_m, vehicle.cg_body_m),
                f"planform from the vehicle's [wing] (radius {w.radius_m:.6g} m, chord {w.chord_m:.6g} m)")
    why = "no vehicle file given (--vehicle)" if vehicle is None else "the vehicle file has no [wing]"
    wing = wing_body_points(run)
    if wing is None:
        return None, f"no wing drawn: {why} and no marker geometry (markers + pose)"
    tri = wing[[0, 1, 2]] if len(wing) == 3 else np.vstack([wing[[0, i, i + 1]] for i in range(1, len(wing) - 1)])
    return tri, f"marker triangle ({why})"


def scene_channel(run: Run, p: ExportParameters, base_ns: int = 0,
                  wing: np.ndarray | None = None) -> Channel | None:
    from samara_cli.report.figures import steady_circles

    pose, revs = run.get("pose"), run.get("revolutions")
    times = [np.asarray(t["t"], dtype=np.float64) for t in (pose, revs, run.get("markers")) if t is not None
             and "t" in t]
    if not times or (pose is None and revs is None):
        return None
    ns0 = int(min(fx.times_ns(np.array([np.nanmin(t)]))[0] for t in times if np.isfinite(t).any())) + int(base_ns)
    ents = []
    if pose is not None and all(c in pose for c in "xyz"):
        xyz = np.column_stack([np.asarray(pose[c], dtype=np.float64) for c in "xyz"])
        step = max(1, int(math.ceil(len(xyz) / p.track_points)))
        ents.append(sc.entity_json(ns0, fx.WORLD, "cg_track", metadata={"what": f"CG track (every {step} frames)"},
                                   lines="[" + sc.line_json(xyz[::step], (0.6, 0.6, 0.6, 1.0), 1.5) + "]"))
    if revs is not None and all(c in revs for c in "xyz"):
        th = np.linspace(0, 2 * np.pi, 121)[:-1]
        xr = np.column_stack([np.asarray(revs[c], dtype=np.float64) for c in "xyz"])
        for j, rows, (xc, yc, r), zm in steady_circles(run):
            rgba = SEG_RGBA[j % len(SEG_RGBA)]
            circle = np.column_stack([xc + r * np.cos(th), yc + r * np.sin(th), np.full_like(th, zm)])
            ents.append(sc.entity_json(ns0, fx.WORLD, f"steady_segment_{j}",
                                       metadata={"segment": str(j), "r_turn_fit_m": f"{r:.6g}"},
                                       lines="[" + sc.line_json(xr[rows], rgba, 4.0) + ","
                                       + sc.line_json(circle, rgba[:3] + (0.6,), 2.0, loop=True) + "]"))
    if wing is not None:
        ents.append(sc.entity_json(ns0, fx.BODY, "wing", frame_locked=True,
                                   triangles="[" + sc.triangles_json(wing, (0.9, 0.75, 0.3, 0.8)) + "]"))
    if not ents:
        return None
    return Channel("/samara/scene", "foxglove.SceneUpdate", fx.schema_bytes("foxglove.SceneUpdate"),
                   list_blocks([ns0], [sc.scene_update(ents)]), 1, ns0, ns0, "one message")


def _pose_blocks(ns: np.ndarray, xyz: np.ndarray, q: np.ndarray, which: int) -> Iterator[MessageBlock]:
    """FrameTransform (``which`` 0) or PoseInFrame (1) messages, formatted a block at a time (bounded
    memory); only this channel's template is formatted."""
    for a, b in fx.iter_blocks(len(ns), EXPORT_BLOCK_ROWS):
        yield MessageBlock.from_buffer(ns[a:b], *fx.pose_texts(ns[a:b], xyz[a:b], q[a:b], which))


def pose_scene_channels(pose: Table, p: ExportParameters, base_ns: int = 0) -> list[Channel]:
    got = fx.pose_rows(pose)
    if got is None:
        return []
    idx, _, xyz, q = got
    t = np.asarray(pose["t"], dtype=np.float64)
    k = scene_stride(t, p.scene_rate_hz)
    if k > 1:
        keep = idx % k == 0
        idx, xyz, q = idx[keep], xyz[keep], q[keep]
    ns = fx.times_ns(t[idx], idx) + np.int64(base_ns)
    note = "every frame with a finite pose" if k == 1 else f"every {k}th frame with a finite pose"
    first, last = (int(ns[0]), int(ns[-1])) if len(ns) else (None, None)
    return [Channel(topic, name, fx.schema_bytes(name), _pose_blocks(ns, xyz, q, j), len(ns), first, last, note)
            for j, (topic, name) in enumerate(((fx.TF_TOPIC, "foxglove.FrameTransform"),
                                               (fx.POSE_TOPIC, "foxglove.PoseInFrame")))]


# -- model outputs ------------------------------------------------------------------------------

def model_channels(run: Run, base_ns: int = 0) -> list[Channel]:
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
        out.append(signal_channel(f"/samara/model/{method}", f"samara.model.{method}", tab, base_ns))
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
    cache = TextCache()
    for stage in run.table_names():
        t = run.get(stage)
        if t is not None:
            out.append(signal_channel(f"/samara/{stage}", f"samara.{stage}", t, base_ns, cache))
    out.extend(model_channels(run, base_ns))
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
            # zstd 1: ~2x faster than 3 on this JSON; compressed on a worker thread while the next
            # blocks are built (each channel on its own thread): the same bytes as one thread
            w = McapWriter(f, library=f"samara {__version__}", level=1, threads=1)
            schemas: dict[tuple[str, bytes], int] = {}     # one record per distinct schema
            ids = []
            for c in chans:
                key = (c.schema_name, c.schema)
                if key not in schemas:
                    schemas[key] = w.add_schema(c.schema_name, "jsonschema", c.schema)
                ids.append(w.add_channel(c.topic, "json", schemas[key]))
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
