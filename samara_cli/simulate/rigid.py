"""Simulated rigid-body pose logs (DESIGN.md §3.1b): what a tracker streams when only its solved
rigid body is recorded, with the tracker's body frame rotated off the samara's body frame and
its origin off the CG, and writers for every rigid-body format ingest reads.

Frames: ``R_tb`` maps tracker-frame coordinates to body-frame coordinates (the vehicle file's
``rotation``); ``c_t`` is the vector from the tracker origin to the CG in tracker axes (the
vehicle file's ``origin_to_cg``). With the body pose ``(p_cg, R_wb)`` of the truth,

    R_wt = R_wb · R_tb,        p_origin = p_cg − R_wt · c_t.

==========  ===========================================================================================
format      layout written
==========  ===========================================================================================
rb-csv      plain CSV ``t,frame,x,y,z,qw,qx,qy,qz`` (m, z-up, LF; 12 decimals); no ``frame`` column for a
            host-stamped log without counter; ``NAME.`` prefixes when decoys are added
rb-parquet  the same columns in Parquet (float64, exact)
rb-motive   Motive CSV 1.23 rigid-body export: ``Rigid Body`` columns Rotation X,Y,Z,W, Position X,Y,Z,
            Mean Marker Error (mm, y-up, CRLF, 9 decimals), one group per body
rb-ros2     ROS 2 ``geometry_msgs/msg/PoseStamped`` on ``/<name>/pose`` (MCAP, cdr); ``header.stamp`` = the
            log's time (host stamps with ``--host-clock``)
rb-tf       ROS 2 ``tf2_msgs/msg/TFMessage`` on ``/tf``, child frame = body name
rb-mocap4r2 ROS 2 ``mocap4r2_msgs/msg/RigidBodies`` on ``/rigid_bodies`` with ``frame_number``
==========  ===========================================================================================
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from samara_cli.atomic import atomic_path
from samara_cli.formats.rigidbody import RigidBodyLog
from samara_cli.simulate.writers import ROS_HEADER_MSGDEF as _HEADER

RB_FORMATS = ("rb-csv", "rb-parquet", "rb-motive", "rb-ros2", "rb-tf", "rb-mocap4r2")
RB_EXTENSIONS = {"rb-csv": ".csv", "rb-parquet": ".parquet", "rb-motive": ".csv", "rb-ros2": ".mcap",
                 "rb-tf": ".mcap", "rb-mocap4r2": ".mcap"}


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit wxyz quaternions."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def tracker_rotation(span_deg: tuple[float, float, float] = (3.0, -2.0, 20.0)) -> np.ndarray:
    """A tracker→body quaternion: rotations about body x, y, z by the given degrees (x first)."""
    qs = [np.array([np.cos(np.radians(a) / 2), *(np.sin(np.radians(a) / 2) * e)])
          for a, e in zip(span_deg, np.eye(3), strict=True)]
    q = quat_mul(qs[2], quat_mul(qs[1], qs[0]))
    return q / np.linalg.norm(q)


def rigid_body_log(frames: dict[str, np.ndarray], rotation_tb: np.ndarray, origin_to_cg_t: np.ndarray,
                   name: str = "samara", rate_hz: float | None = None) -> RigidBodyLog:
    """The tracker's rigid body of a simulated flight (module docstring), z-up, noiseless.

    Parameters
    ----------
    frames : dict
        The flight's per-frame truth (``t, frame, x, y, z, qw, qx, qy, qz``).
    rotation_tb : ndarray, shape (4,)
        Tracker → body quaternion (wxyz).
    origin_to_cg_t : ndarray, shape (3,)
        Tracker origin → CG, tracker axes, m.
    """
    q_wb = np.stack([frames[k] for k in ("qw", "qx", "qy", "qz")], axis=1)
    q_wt = quat_mul(q_wb, np.asarray(rotation_tb, dtype=np.float64)[None])
    cg = np.stack([frames["x"], frames["y"], frames["z"]], axis=1)
    R = quat_matrix(q_wt)
    origin = cg - np.einsum("nij,j->ni", R, np.asarray(origin_to_cg_t, dtype=np.float64))
    t = np.asarray(frames["t"], dtype=np.float64)
    return RigidBodyLog(t.copy(), np.asarray(frames["frame"], dtype=np.int64).copy(), name, origin, q_wt,
                        np.full(t.size, 1e-4), rate_hz, "z", True, (name,),
                        {"format": "simulated", "source": "samara simulate"})


def with_host_clock(log: RigidBodyLog, clock: Any, seed_seq: np.random.SeedSequence
                    ) -> tuple[RigidBodyLog, dict[str, Any]]:
    """The rigid-body log as a host PC would have stamped it (:mod:`samara_cli.simulate.hostclock`)."""
    from samara_cli.simulate.hostclock import host_clock_truth, host_stamps

    stamps, rows, dup, lost = host_stamps(log.t_s, clock, seed_seq)
    out = dataclasses.replace(log, t_s=stamps, frame=log.frame[rows], position_m=log.position_m[rows],
                              quat_wxyz=log.quat_wxyz[rows],
                              error_m=log.error_m[rows] if log.error_m is not None else None,
                              rate_hz=log.rate_hz if clock.frame_counter else None,
                              frame_counter=bool(clock.frame_counter))
    return out, host_clock_truth(clock, log.t_s, stamps, rows, dup, lost)


def decoy(log: RigidBodyLog, name: str = "wand", shift_m: float = 0.5) -> RigidBodyLog:
    """A second body (for ``--rigid-body``): the same motion shifted by ``shift_m`` in x."""
    return dataclasses.replace(log, name=name, position_m=log.position_m + np.array([shift_m, 0.0, 0.0]))


# -- writers ----------------------------------------------------------------------------------------

def _text(path: str | os.PathLike[str], text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)


def _rows(cols: list[np.ndarray], fmts: list[str], delim: str, nl: str) -> str:
    data = np.column_stack(cols)
    fmt = delim.join(fmts)
    body = nl.join(fmt % tuple(r) for r in data.tolist())
    return (body.replace(delim + "nan", delim) + nl) if body else ""


def write_rb_csv(logs: list[RigidBodyLog], path: str | os.PathLike[str]) -> None:
    """Plain rigid-body CSV (module docstring)."""
    first = logs[0]
    pre = [f"{b.name}." if len(logs) > 1 else "" for b in logs]
    head = ["t"] + (["frame"] if first.frame_counter else [])
    cols: list[np.ndarray] = [first.t_s] + ([first.frame.astype(np.float64)] if first.frame_counter else [])
    for b, p in zip(logs, pre, strict=True):
        head += [p + k for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        cols += [b.position_m[:, i] for i in range(3)] + [b.quat_wxyz[:, i] for i in range(4)]
    fm = ["%.9f" if not first.frame_counter else "%.6f"] + (["%d"] if first.frame_counter else [])
    fm += ["%.12f"] * (7 * len(logs))
    _text(path, ",".join(head) + "\n" + _rows(cols, fm, ",", "\n"))


def write_rb_parquet(logs: list[RigidBodyLog], path: str | os.PathLike[str]) -> None:
    """Plain rigid-body Parquet (the CSV's columns, float64)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    first = logs[0]
    data: dict[str, Any] = {"t": first.t_s}
    if first.frame_counter:
        data["frame"] = first.frame
    for b in logs:
        p = f"{b.name}." if len(logs) > 1 else ""
        for i, k in enumerate("xyz"):
            data[p + k] = b.position_m[:, i]
        for i, k in enumerate(("qw", "qx", "qy", "qz")):
            data[p + k] = b.quat_wxyz[:, i]
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(data), tmp)


#: y-up file world from z-up: (X, Y, Z) = (x, z, −y), a −90° rotation about x
_Q_ZUP_TO_YUP = np.array([np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0])


def write_rb_motive(logs: list[RigidBodyLog], path: str | os.PathLike[str], *, rate_hz: float) -> None:
    """Motive CSV 1.23 rigid-body export (module docstring)."""
    first = logs[0]
    n = first.n_frames
    kv = ["Format Version", "1.23", "Take Name", "samara-simulated", "Take Notes", "", "Capture Frame Rate",
          f"{rate_hz:.6f}", "Export Frame Rate", f"{rate_hz:.6f}", "Capture Start Time", "2000-01-01 12.00.00.000 PM",
          "Total Frames in Take", str(n), "Total Exported Frames", str(n), "Rotation Type", "Quaternion",
          "Length Units", "Millimeters", "Coordinate Space", "Global"]
    types, names, ids, kinds, axes, cols = [], [], [], [], [], []
    for j, b in enumerate(logs):
        q = quat_mul(_Q_ZUP_TO_YUP[None], b.quat_wxyz)
        p = np.stack([b.position_m[:, 0], b.position_m[:, 2], -b.position_m[:, 1]], axis=1) * 1000.0
        entries = [("Rotation", a, q[:, i]) for a, i in (("X", 1), ("Y", 2), ("Z", 3), ("W", 0))]
        entries += [("Position", a, p[:, i]) for i, a in enumerate("XYZ")]
        err = b.error_m if b.error_m is not None else np.full(n, 1e-4)
        entries.append(("Mean Marker Error", "", err * 1000.0))
        for kind, axis, c in entries:
            types.append("Rigid Body")
            names.append(b.name)
            ids.append(str(j + 1))
            kinds.append(kind)
            axes.append(axis)
            cols.append(c)
    nl = "\r\n"
    lines = [",".join(kv), "", ",Type," + ",".join(types), ",Name," + ",".join(names), ",ID," + ",".join(ids),
             ",," + ",".join(kinds), "Frame,Time (Seconds)," + ",".join(axes)]
    body = _rows([first.frame.astype(np.float64), first.t_s] + cols, ["%d", "%.9f"] + ["%.12f"] * len(cols), ",", nl)
    _text(path, nl.join(lines) + nl + body)


_POSE = """================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""
POSE_STAMPED_MSGDEF = "std_msgs/Header header\ngeometry_msgs/Pose pose\n" + _HEADER + _POSE
TF_MSGDEF = ("geometry_msgs/TransformStamped[] transforms\n"
             "================================================================================\n"
             "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
             "geometry_msgs/Transform transform\n" + _HEADER +
             "================================================================================\n"
             "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
             "================================================================================\n"
             "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
             "================================================================================\n"
             "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")
RIGID_BODIES_MSGDEF = ("std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/RigidBody[] rigidbodies\n" + _HEADER +
                       "================================================================================\n"
                       "MSG: mocap4r2_msgs/RigidBody\nstring rigid_body_name\nmocap4r2_msgs/Marker[] markers\n"
                       "geometry_msgs/Pose pose\n"
                       "================================================================================\n"
                       "MSG: mocap4r2_msgs/Marker\nint8 id_type\nint32 marker_index\nstring marker_name\n"
                       "geometry_msgs/Point translation\n" + _POSE)


def write_rb_ros2(logs: list[RigidBodyLog], path: str | os.PathLike[str], kind: str = "rb-ros2") -> None:
    """ROS 2 rigid-body messages in MCAP: PoseStamped, TFMessage or mocap4r2 RigidBodies."""
    from mcap_ros2.writer import Writer

    first = logs[0]
    t = first.t_s
    ns = np.round((t - t[0]) * 1e9).astype(np.int64) + 1_700_000_000_000_000_000
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            w = Writer(f)
            if kind == "rb-ros2":
                schema = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED_MSGDEF)
            elif kind == "rb-tf":
                schema = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MSGDEF)
            else:
                schema = w.register_msgdef("mocap4r2_msgs/msg/RigidBodies", RIGID_BODIES_MSGDEF)
            P = [b.position_m.tolist() for b in logs]
            Q = [b.quat_wxyz.tolist() for b in logs]
            frames = first.frame.tolist() if first.frame_counter else [0] * first.n_frames
            for i, tns in enumerate(ns.tolist()):
                hdr = {"stamp": {"sec": tns // 1_000_000_000, "nanosec": tns % 1_000_000_000}, "frame_id": "world"}

                def pose(k: int, i: int = i) -> dict[str, Any]:
                    p, q = P[k][i], Q[k][i]
                    return {"position": {"x": p[0], "y": p[1], "z": p[2]},
                            "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}}
                if kind == "rb-ros2":
                    for k, b in enumerate(logs):
                        w.write_message(f"/{b.name}/pose", schema, {"header": hdr, "pose": pose(k)},
                                        log_time=tns, publish_time=tns, sequence=i)
                elif kind == "rb-tf":
                    trs = [{"header": hdr, "child_frame_id": b.name,
                            "transform": {"translation": pose(k)["position"], "rotation": pose(k)["orientation"]}}
                           for k, b in enumerate(logs)]
                    w.write_message("/tf", schema, {"transforms": trs}, log_time=tns, publish_time=tns, sequence=i)
                else:
                    rbs = [{"rigid_body_name": b.name, "markers": [], "pose": pose(k)} for k, b in enumerate(logs)]
                    w.write_message("/rigid_bodies", schema, {"header": hdr, "frame_number": int(frames[i]),
                                                              "rigidbodies": rbs},
                                    log_time=tns, publish_time=tns, sequence=i)
            w.finish()


def write_rigid_body_log(logs: list[RigidBodyLog], path: str | os.PathLike[str], fmt: str, *,
                         rate_hz: float) -> None:
    """Write ``logs`` (the first is the vehicle, the rest decoys) in ``fmt`` (one of :data:`RB_FORMATS`)."""
    if fmt == "rb-csv":
        write_rb_csv(logs, path)
    elif fmt == "rb-parquet":
        write_rb_parquet(logs, path)
    elif fmt == "rb-motive":
        write_rb_motive(logs, path, rate_hz=rate_hz)
    elif fmt in ("rb-ros2", "rb-tf", "rb-mocap4r2"):
        write_rb_ros2(logs, path, fmt)
    else:
        raise ValueError(f"unknown rigid-body format {fmt!r} (one of {', '.join(RB_FORMATS)})")
