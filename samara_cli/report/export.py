"""``samara export``: one Foxglove-ready MCAP of a run folder.

Channels (JSON encoding; log time = ``t`` in ns in the log's time base, ≥ 0):

=============================  =========================  ==================================================
topic                          schema                     content
=============================  =========================  ==================================================
``/samara/markers_3d``         foxglove.SceneUpdate       marker spheres + wing outline, every k-th frame
``/tf``                        foxglove.FrameTransform    ``world`` -> ``samara`` (body axes at the CG), k-th
``/samara/cg_pose``            foxglove.PoseInFrame       CG pose in ``world``, every k-th frame
``/samara/scene``              foxglove.SceneUpdate       one message at the first time: CG track line, steady
                                                          segments, turn circles, wing plate locked to
                                                          ``samara`` (so it spins with the body frame)
``/samara/<stage>``            jsonschema ``samara.<s>``  every row of each artifact at full rate; dotted
                                                          column names nested (``root.x`` -> ``root: {x}``)
                                                          so Foxglove's plot paths reach them
``/samara/model/<method>``     jsonschema                 measured and model output per state (Fig. 9)
=============================  =========================  ==================================================

k = ceil(frame rate / ``scene_rate_hz``) (frame rate from the median frame interval), so the 3-D
channels run at ≤ ``scene_rate_hz``; frames without a finite pose are left out of ``/tf`` and
``/samara/cg_pose``. Metadata records ``samara.<stage>`` hold each artifact's provenance,
``samara.model`` the model file, ``samara.export`` the parameters and channel list.

Messages are built in blocks of rows and handed to :mod:`samara_cli.artifacts.mcap_writer` a block
at a time (no Python call per message in the writer), merged in log-time order (ties by the
channel order above; memory stays bounded on 1-hour logs). Deterministic: the same run folder
gives the same bytes.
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

MARKER_COLORS = ((0.95, 0.30, 0.25, 1.0), (0.20, 0.65, 0.95, 1.0), (0.30, 0.85, 0.35, 1.0), (0.95, 0.80, 0.20, 1.0),
                 (0.75, 0.40, 0.95, 1.0), (0.95, 0.55, 0.15, 1.0))
SEG_RGBA = ((0.12, 0.47, 0.71, 1.0), (0.17, 0.63, 0.17, 1.0), (0.58, 0.40, 0.74, 1.0), (0.55, 0.34, 0.29, 1.0))


@dataclass(frozen=True)
class ExportParameters:
    """Options of ``samara export``.

    Parameters
    ----------
    scene_rate_hz : float
        Highest message rate of the 3-D scene channels (markers, /tf, CG pose), Hz.
    marker_diameter_m : float
        Sphere diameter drawn for each marker, m.
    track_points : int
        Most points in the CG track line.
    """

    scene_rate_hz: float = 60.0
    marker_diameter_m: float = 0.012
    track_points: int = 20000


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


def scene_stride(t: np.ndarray, rate_hz: float) -> int:
    """k = ceil(frame rate / rate_hz), frame rate from the median positive frame interval (≥ 1)."""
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
        text = pc.if_else(pa.array(~np.isfinite(col)), pa.scalar("null"), text)
    return text


def signal_messages(table: Table, ns: np.ndarray) -> Iterator[MessageBlock]:
    """Nested JSON row messages, built column-wise by Arrow one block of rows at a time (no Python
    per row or value): floats in their shortest round-trip form, NaN and ±inf as null."""
    import pyarrow as pa
    import pyarrow.compute as pc

    order: list[str] = []
    lits = [""]
    _pieces(_tree(table.names), lits, order)
    cols = [np.asarray(table.columns[n]) for n in order]
    for a, b in fx.iter_blocks(table.n_rows):
        if not cols:
            yield MessageBlock.from_list(ns[a:b], [lits[0].encode()] * (b - a))
            continue
        parts: list = []
        for lit, c in zip(lits, cols, strict=False):
            if lit:
                parts.append(pa.scalar(lit))
            parts.append(_text(c[a:b]))
        if lits[-1]:
            parts.append(pa.scalar(lits[-1]))
        yield MessageBlock.from_arrow(ns[a:b], pc.binary_join_element_wise(*parts, ""))


def list_blocks(times: Sequence[int], data: Sequence[bytes], block: int = fx.BLOCK_ROWS) -> Iterator[MessageBlock]:
    """Messages given as parallel lists, as blocks for the writer."""
    for a in range(0, len(times), block):
        yield MessageBlock.from_list(np.asarray(times[a:a + block], dtype=np.int64), data[a:a + block])


def table_times(table: Table) -> np.ndarray:
    if "t" in table and table.columns["t"].dtype.kind == "f":
        return fx.times_ns(table["t"])
    return np.arange(table.n_rows, dtype=np.int64)


def signal_channel(topic: str, title: str, table: Table) -> Channel:
    ns = table_times(table)
    return Channel(topic, title, canonical_json(signal_schema(table, title)).encode(),
                   signal_messages(table, ns), table.n_rows, int(ns.min()) if len(ns) else None,
                   int(ns.max()) if len(ns) else None, "every row")


# -- 3-D scene ---------------------------------------------------------------------------------

def _markers_xyz(markers: Table) -> tuple[list[str], list[np.ndarray]]:
    from samara_cli.report.figures import marker_names

    names = marker_names(markers)
    return names, [np.column_stack([np.asarray(markers[f"{n}.{a}"], dtype=np.float64) for a in "xyz"])
                   for n in names]


def markers_channel(markers: Table, p: ExportParameters) -> Channel | None:
    names, xyz = _markers_xyz(markers)
    if not names or "t" not in markers:
        return None
    t = np.asarray(markers["t"], dtype=np.float64)
    k = scene_stride(t, p.scene_rate_hz)
    rows = np.arange(0, markers.n_rows, k)
    ns = fx.times_ns(t[rows], rows)
    sub = [x[rows] for x in xyz]
    colors = [MARKER_COLORS[i % len(MARKER_COLORS)] for i in range(len(names))]

    def gen() -> Iterator[MessageBlock]:
        for a, b in fx.iter_blocks(len(rows), 8192):
            spheres = sc.sphere_lists([s[a:b] for s in sub], colors, p.marker_diameter_m)
            pts = []
            for s in sub:
                ok = np.isfinite(s[a:b]).all(axis=1)
                txt = [""] * (b - a)
                idx = np.flatnonzero(ok)
                for i, m in zip(idx.tolist(), fx.format_rows('{"x":%.9g,"y":%.9g,"z":%.9g}', list(s[a:b][idx].T),
                                                              len(idx)), strict=True):
                    txt[i] = m.decode()
                pts.append(txt)
            msgs = []
            for i in range(b - a):
                p_row = [x[i] for x in pts if x[i]]
                line = ('[{"type":1,"pose":{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,'
                        '"w":1}},"thickness":2,"scale_invariant":true,"points":[' + ",".join(p_row) + '],"color":'
                        + sc.color_json((0.85, 0.85, 0.85, 0.9)) + ',"colors":[],"indices":[]}]'
                        if len(p_row) >= 2 else "[]")
                ent = sc.entity_json(int(ns[a + i]), fx.WORLD, "markers", spheres=f"[{spheres[i]}]", lines=line)
                msgs.append(sc.scene_update([ent]))
            yield MessageBlock.from_list(ns[a:b], msgs)

    return Channel("/samara/markers_3d", "foxglove.SceneUpdate", fx.schema_bytes("foxglove.SceneUpdate"), gen(),
                   len(rows), int(ns[0]) if len(ns) else None, int(ns[-1]) if len(ns) else None,
                   f"every {k}th frame")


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


def scene_channel(run: Run, p: ExportParameters) -> Channel | None:
    from samara_cli.report.figures import steady_circles

    pose, revs = run.get("pose"), run.get("revolutions")
    times = [np.asarray(t["t"], dtype=np.float64) for t in (pose, revs, run.get("markers")) if t is not None
             and "t" in t]
    if not times or (pose is None and revs is None):
        return None
    ns0 = int(min(fx.times_ns(np.array([np.nanmin(t)]))[0] for t in times if np.isfinite(t).any()))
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
    wing = wing_body_points(run)
    if wing is not None:
        tri = wing[[0, 1, 2]] if len(wing) == 3 else np.vstack([wing[[0, i, i + 1]] for i in range(1, len(wing) - 1)])
        ents.append(sc.entity_json(ns0, fx.BODY, "wing", frame_locked=True,
                                   triangles="[" + sc.triangles_json(tri, (0.9, 0.75, 0.3, 0.8)) + "]"))
    if not ents:
        return None
    return Channel("/samara/scene", "foxglove.SceneUpdate", fx.schema_bytes("foxglove.SceneUpdate"),
                   list_blocks([ns0], [sc.scene_update(ents)]), 1, ns0, ns0, "one message")


def pose_scene_channels(pose: Table, p: ExportParameters) -> list[Channel]:
    t = np.asarray(pose["t"], dtype=np.float64)
    k = scene_stride(t, p.scene_rate_hz)
    rows = np.arange(0, pose.n_rows, k)
    out = []
    for topic, name, schema, msgs in fx.pose_channels(pose, rows=rows):
        if isinstance(msgs, fx.Messages):
            times, data = msgs.times, msgs.data
        else:
            times, data = [m[0] for m in msgs], [m[1] for m in msgs]
        out.append(Channel(topic, name, schema, list_blocks(times, data), len(msgs),
                           times[0] if len(msgs) else None, times[-1] if len(msgs) else None,
                           f"every {k}th frame with a finite pose"))
    return out


# -- model outputs ------------------------------------------------------------------------------

def model_channels(run: Run) -> list[Channel]:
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
        out.append(signal_channel(f"/samara/model/{method}", f"samara.model.{method}", tab))
        out[-1].note = ("measured ẋ (central differences) vs A x + B u" if rate
                        else "measured x vs simulated from the measured θ0")
    return out


# -- the file -------------------------------------------------------------------------------------

def channels(run: Run, p: ExportParameters) -> list[Channel]:
    out: list[Channel] = []
    markers, pose = run.get("markers"), run.get("pose")
    if pose is None:
        pose = run.get("kinematics")
    if markers is not None:
        c = markers_channel(markers, p)
        if c is not None:
            out.append(c)
    if pose is not None and "t" in pose:
        out.extend(pose_scene_channels(pose, p))
    c = scene_channel(run, p)
    if c is not None:
        out.append(c)
    for stage in run.table_names():
        t = run.get(stage)
        if t is not None:
            out.append(signal_channel(f"/samara/{stage}", f"samara.{stage}", t))
    out.extend(model_channels(run))
    return out


def write_export(run: Run, path: str | os.PathLike, params: ExportParameters | None = None) -> dict[str, Any]:
    """Write the MCAP atomically; returns {topic: {schema, messages, first_ns, last_ns, note}}."""
    p = params or ExportParameters()
    chans = channels(run, p)
    summary = {c.topic: {"schema": c.schema_name, "messages": c.count, "first_ns": c.first_ns, "last_ns": c.last_ns,
                         "note": c.note} for c in chans}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            w = McapWriter(f, library=f"samara {__version__}")
            schemas: dict[tuple[str, bytes], int] = {}     # one record per distinct schema
            ids = []
            for c in chans:
                key = (c.schema_name, c.schema)
                if key not in schemas:
                    schemas[key] = w.add_schema(c.schema_name, "jsonschema", c.schema)
                ids.append(w.add_channel(c.topic, "json", schemas[key]))
            write_streams(w, [(cid, c.blocks) for cid, c in zip(ids, chans, strict=True)])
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
                                             "channels": canonical_json(summary)})
            w.finish()
    return summary
