"""Rigid-body pose logs (DESIGN.md §3.1b): the tracker's solved rigid body, no raw markers.

Readers return a :class:`RigidBodyLog` in metres and seconds, in the file's own world axes
(``up_axis``), quaternions Hamilton ``(w, x, y, z)``, tracker body → file world:

- plain CSV/Parquet: ``t, x, y, z, qw, qx, qy, qz`` (optionally ``frame``, ``error``), or the
  same with a ``NAME.`` prefix for several bodies; m, s, z-up.
- OptiTrack Motive CSV rigid-body columns: ``Type`` = ``Rigid Body``, ``Rotation`` X/Y/Z/W,
  ``Position`` X/Y/Z, ``Mean Marker Error``; ``Length Units``; y-up. An Euler-angle export
  (``Rotation Type`` not ``Quaternion``) is refused.
- ROS 2 in MCAP (``geometry_msgs/msg/PoseStamped``: the body is the topic;
  ``tf2_msgs/msg/TFMessage``: the body is the child frame; ``mocap4r2_msgs/msg/RigidBodies``:
  ``rigid_body_name``, with ``frame_number``): time from ``header.stamp``, else the log time;
  z-up (REP 103).

:func:`sniff_rigid_body` tells whether a file is such a log (so that ingest picks this reader).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.common import header_rate

ROS_POSE_SCHEMAS = ("geometry_msgs/msg/PoseStamped", "tf2_msgs/msg/TFMessage", "mocap4r2_msgs/msg/RigidBodies")
_QUAT = ("qw", "qx", "qy", "qz")
_POS = ("x", "y", "z")
_LENGTH = {"millimeters": 1e-3, "meters": 1.0, "centimeters": 1e-2}


@dataclass(frozen=True)
class RigidBodyLog:
    """One rigid body's solved pose, as recorded.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Time of each sample, s (the file's time base).
    frame : ndarray of int64, shape (n,)
    name : str
        The body read (of ``names_found``).
    position_m : ndarray, shape (n, 3)
        Origin of the tracker's body frame, m, file world axes; NaN where not tracked.
    quat_wxyz : ndarray, shape (n, 4)
        Hamilton unit quaternion, tracker body → file world; NaN where not tracked.
    error_m : ndarray, shape (n,), or None
        The source's mean marker error, m.
    rate_hz : float or None
    up_axis : {"x", "y", "z"}
    frame_counter : bool
        Whether ``frame`` is the tracker's counter (False: numbered by row).
    names_found : tuple of str
    meta : dict
    """

    t_s: np.ndarray
    frame: np.ndarray
    name: str
    position_m: np.ndarray
    quat_wxyz: np.ndarray
    error_m: np.ndarray | None = None
    rate_hz: float | None = None
    up_axis: str = "z"
    frame_counter: bool = True
    names_found: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.t_s.shape[0])


def pick_body(names: list[str], wanted: str | None, path: str) -> str:
    """The body to read: ``wanted``, or the only one. The error lists the names found."""
    if wanted is None:
        if len(names) == 1:
            return names[0]
        raise InputError(f"the file holds {len(names)} rigid bodies ({', '.join(names)}): pick one with "
                         "--rigid-body NAME", path)
    if wanted in names:
        return wanted
    folded = [n for n in names if n.casefold() == wanted.casefold()]
    if len(folded) == 1:
        return folded[0]
    raise InputError(f"no rigid body {wanted!r} in the file; it has: {', '.join(names) or '(none)'}", path)


# -- sniffing ------------------------------------------------------------------------------------

def _csv_header_cells(line: str) -> list[str]:
    return [c.strip().strip('"').lower() for c in line.replace(";", ",").split(",")]


def _plain_bodies(cells: list[str]) -> list[str] | None:
    """Body names of a plain rigid-body header ("" = unprefixed), or None if it is not one."""
    if not any(c in ("t", "time", "t_s", "time_s") for c in cells):
        return None
    bodies = []
    if all(q in cells for q in _QUAT + _POS):
        bodies.append("")
    for c in cells:
        if c.endswith(".qw"):
            pre = c[:-3]
            if all(f"{pre}.{k}" in cells for k in _QUAT[1:] + _POS):
                bodies.append(pre)
    return bodies or None


def sniff_rigid_body(path: str, prefer_rigid_body: bool = False) -> str | None:
    """"plain", "motive" or "ros2" when ``path`` is a rigid-body pose log, else None.

    A Motive export holding rigid bodies *and* labelled markers (Motive's default export
    options) is a marker log unless ``prefer_rigid_body`` (the vehicle file has a
    ``[rigid_body]`` section and no markers, or ``--rigid-body`` was given).
    """
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError:
        return None
    if head.startswith(b"PAR1"):
        import pyarrow.parquet as pq

        try:
            names = [n.lower() for n in pq.read_schema(path).names]
        except Exception:  # noqa: BLE001 - not ours to judge: the marker reader will say
            return None
        return "plain" if _plain_bodies(names) else None
    if head.startswith(b"\x89MCAP"):
        try:
            from mcap.reader import make_reader

            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is None:
                return None
            schemas = {s.name for s in summary.schemas.values()}
        except Exception:  # noqa: BLE001
            return None
        has_markers = any(s.endswith("/Markers") or s.startswith("samara") for s in schemas) or any(
            c.topic == "/samara/markers" for c in summary.channels.values())
        return "ros2" if schemas & set(ROS_POSE_SCHEMAS) and not has_markers else None
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff")
    lines = text.splitlines()
    if not lines:
        return None
    if lines[0].strip().startswith("Format Version"):
        types = next((ln for ln in lines[:12] if ln.startswith(",Type,") or ln.startswith("Type,")), "")
        cells = [c.strip() for c in types.split(",")]
        return "motive" if "Rigid Body" in cells and ("Marker" not in cells or prefer_rigid_body) else None
    return "plain" if _plain_bodies(_csv_header_cells(lines[0])) else None


# -- plain CSV / Parquet -----------------------------------------------------------------------------

def _columns_plain(path: str) -> dict[str, np.ndarray]:
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic == b"PAR1":
        import pyarrow.parquet as pq

        tab = pq.read_table(path)
    else:
        import pyarrow.csv as pcsv

        try:
            tab = pcsv.read_csv(path, parse_options=pcsv.ParseOptions(delimiter=_delimiter(path)))
        except Exception as e:  # noqa: BLE001 - pyarrow's parse errors carry the line
            raise FormatError(f"not a plain rigid-body CSV: {e}".splitlines()[0], path) from None
    out = {}
    for name, col in zip(tab.column_names, tab.columns, strict=True):
        try:
            out[name.strip().lower()] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
        except (TypeError, ValueError):
            raise FormatError(f"column {name!r} is not numeric", path) from None
    return out


def _delimiter(path: str) -> str:
    with open(path, encoding="utf-8", errors="replace") as f:
        first = f.readline()
    return ";" if first.count(";") > first.count(",") else ","


def read_plain_rigid_body(path: str, body: str | None = None) -> RigidBodyLog:
    """Plain CSV/Parquet ``t, x, y, z, qw, qx, qy, qz`` [``frame``, ``error``] (m, s, z-up)."""
    cols = _columns_plain(path)
    bodies = _plain_bodies(list(cols))
    if not bodies:
        raise FormatError("no rigid-body columns (t, x, y, z, qw, qx, qy, qz)", path, "line 1")
    shown = [b or "(unnamed)" for b in bodies]
    chosen = pick_body(shown, body, path)
    pre = bodies[shown.index(chosen)]
    p = f"{pre}." if pre else ""
    tname = next(c for c in ("t", "time", "t_s", "time_s") if c in cols)
    t = cols[tname]
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise FormatError("blank or non-numeric time", path, f"line {i + 2}")
    n = t.size
    frame_col = cols.get(f"{p}frame", cols.get("frame"))
    counter = frame_col is not None
    frame = np.asarray(frame_col, dtype=np.int64) if counter else np.arange(n, dtype=np.int64)
    pos = np.stack([cols[p + k] for k in _POS], axis=1)
    q = np.stack([cols[p + k] for k in _QUAT], axis=1)
    err = cols.get(f"{p}error")
    return RigidBodyLog(t, frame, chosen, pos, q, err, None, "z", counter, tuple(shown),
                        {"format": "plain-rigid-body", "format_version": "", "length_unit": "m", "axes": "z-up",
                         "warnings": []})


# -- Motive CSV ------------------------------------------------------------------------------------

def read_motive_rigid_body(path: str, body: str | None = None) -> RigidBodyLog:
    """OptiTrack Motive CSV rigid-body columns (see module docstring)."""
    with open(path, encoding="utf-8-sig", errors="replace", newline="") as f:
        head = [f.readline() for _ in range(12)]
    kvc = [c.strip() for c in head[0].rstrip("\r\n").split(",")]
    kv = {kvc[i]: kvc[i + 1] for i in range(0, len(kvc) - 1, 2)}
    rot = kv.get("Rotation Type", "Quaternion")
    if rot.lower() != "quaternion":
        raise FormatError(f"rotations are exported as {rot!r} Euler angles: export quaternions from Motive "
                          "(Export options: Rotation Type = Quaternion)", path, "line 1")
    unit_word = kv.get("Length Units", "Meters").lower()
    if unit_word not in _LENGTH:
        raise FormatError(f"unknown 'Length Units' {kv.get('Length Units')!r}", path, "line 1")
    scale = _LENGTH[unit_word]
    rows: dict[str, list[str]] = {}
    hdr = None
    kind_row: list[str] | None = None
    for i, ln in enumerate(head):
        cells = ln.rstrip("\r\n").split(",")
        if i == 0:
            continue
        if cells[0].lower() == "frame":
            hdr = i
            axes = [c.strip() for c in cells]
            break
        if len(cells) > 1 and cells[1].strip() in ("Type", "Name", "ID", "Parent"):
            rows[cells[1].strip()] = cells
        elif len(cells) > 2 and cells[0] == "" and cells[1] == "" and any(c.strip() for c in cells[2:]):
            kind_row = cells
    if hdr is None or "Type" not in rows or "Name" not in rows or kind_row is None:
        raise FormatError("not a Motive rigid-body CSV (no Type/Name/kind rows before 'Frame')", path)
    types, names, kinds = rows["Type"], rows["Name"], kind_row
    groups: dict[str, dict[str, int]] = {}
    for j in range(2, len(axes)):
        if j >= len(types) or types[j].strip() != "Rigid Body":
            continue
        name = names[j].strip()
        kind = kinds[j].strip() if j < len(kinds) else ""
        key = {"Rotation": "q", "Position": "p"}.get(kind)
        g = groups.setdefault(name, {})
        if key:
            g[key + axes[j].lower()] = j
        elif kind.startswith("Mean Marker Error"):
            g["error"] = j
    bodies = [b for b, g in groups.items() if all(k in g for k in ("qx", "qy", "qz", "qw", "px", "py", "pz"))]
    if not bodies:
        raise FormatError("no rigid body with Rotation X/Y/Z/W and Position X/Y/Z columns", path)
    chosen = pick_body(bodies, body, path)
    g = groups[chosen]
    import pyarrow.csv as pcsv

    tab = pcsv.read_csv(path, read_options=pcsv.ReadOptions(skip_rows=hdr + 1, autogenerate_column_names=True),
                        convert_options=pcsv.ConvertOptions(strings_can_be_null=True))

    def col(j: int) -> np.ndarray:
        return np.asarray(tab.column(j).to_numpy(zero_copy_only=False), dtype=np.float64)

    frame = col(0).astype(np.int64)
    t = col(1)
    pos = np.stack([col(g["px"]), col(g["py"]), col(g["pz"])], axis=1) * scale
    q = np.stack([col(g["qw"]), col(g["qx"]), col(g["qy"]), col(g["qz"])], axis=1)
    err = col(g["error"]) * scale if "error" in g else None
    rate, rate_said = header_rate([("Export Frame Rate", kv.get("Export Frame Rate")),
                                   ("Capture Frame Rate", kv.get("Capture Frame Rate"))])
    up = kv.get("Up Axis", "Y").strip().lower()[:1] or "y"
    return RigidBodyLog(t, frame, chosen, pos, q, err, rate, up, True, tuple(bodies),
                        {"format": "motive-rigid-body", "format_version": kv.get("Format Version", ""),
                         "length_unit": unit_word, "axes": f"{up}-up", "warnings": rate_said,
                         "up_stated": "Up Axis" in kv,
                         "first_data_line": hdr + 2})


# -- ROS 2 MCAP --------------------------------------------------------------------------------------

def read_ros2_rigid_body(path: str, body: str | None = None) -> RigidBodyLog:
    """PoseStamped / TFMessage / mocap4r2 RigidBodies messages in MCAP (module docstring)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    series: dict[str, dict[str, list[Any]]] = {}

    def add(name: str, stamp_ns: int, log_ns: int, frame: int | None, pose: Any) -> None:
        s = series.setdefault(name, {"t": [], "f": [], "p": []})
        s["t"].append(stamp_ns if stamp_ns else log_ns)
        s["f"].append(frame)
        s["p"].append(pose)

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            sname = schema.name if schema is not None else ""
            if sname not in ROS_POSE_SCHEMAS:
                continue
            if sname == "tf2_msgs/msg/TFMessage":
                for tr in msg.transforms:
                    st = tr.header.stamp
                    tf = tr.transform
                    add(tr.child_frame_id, st.sec * 1_000_000_000 + st.nanosec, message.log_time, None,
                        (tf.translation.x, tf.translation.y, tf.translation.z,
                         tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z))
                continue
            st = msg.header.stamp
            stamp = st.sec * 1_000_000_000 + st.nanosec
            if sname == "geometry_msgs/msg/PoseStamped":
                p = msg.pose
                add(channel.topic, stamp, message.log_time, None,
                    (p.position.x, p.position.y, p.position.z, p.orientation.w, p.orientation.x, p.orientation.y,
                     p.orientation.z))
            else:
                for rb in msg.rigidbodies:
                    p = rb.pose
                    add(rb.rigid_body_name, stamp, message.log_time, int(msg.frame_number),
                        (p.position.x, p.position.y, p.position.z, p.orientation.w, p.orientation.x,
                         p.orientation.y, p.orientation.z))
    if not series:
        raise FormatError(f"no rigid-body messages ({', '.join(ROS_POSE_SCHEMAS)})", path)
    names = sorted(series)
    chosen = pick_body(names, body, path)
    s = series[chosen]
    ns = np.array(s["t"], dtype=np.int64)
    origin = int(ns.min())
    t = (ns - origin) * 1e-9
    arr = np.array(s["p"], dtype=np.float64)
    counter = all(f is not None for f in s["f"]) and len(set(s["f"])) > 1
    frame = np.array(s["f"], dtype=np.int64) if counter else np.arange(t.size, dtype=np.int64)
    return RigidBodyLog(t, frame, chosen, arr[:, :3], arr[:, 3:], None, None, "z", counter, tuple(names),
                        {"format": "ros2-rigid-body", "format_version": "", "length_unit": "m",
                         "axes": "z-up (REP 103)", "warnings": [], "time_origin_ns": origin, "up_stated": True,
                         "frame_source": "frame_number" if counter else "message index"})


def read_rigid_body_log(path: str | os.PathLike[str], kind: str | None = None, body: str | None = None
                        ) -> RigidBodyLog:
    """Read a rigid-body pose log (``kind`` from :func:`sniff_rigid_body` when omitted)."""
    p = os.fspath(path)
    kind = kind or sniff_rigid_body(p)
    if kind == "plain":
        return read_plain_rigid_body(p, body)
    if kind == "motive":
        return read_motive_rigid_body(p, body)
    if kind == "ros2":
        return read_ros2_rigid_body(p, body)
    raise FormatError("not a rigid-body pose log", p)
