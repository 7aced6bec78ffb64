"""A second, independent generator of rigid-body flight logs: a monocopter on a helical turn.

Written for the real-data tests (``tests/test_realworld_rigidbody.py``) without any of
``samara_cli``: the kinematics are built here from closed-form geometry, rotations go through
``scipy.spatial.transform.Rotation`` and the files are written by hand (Motive CSV), by the
standard ``csv`` module (plain pose CSV) and by ``mcap_ros2``'s writer (ROS 2 PoseStamped).

The flight (all in a z-up inertial frame)
-----------------------------------------
- CG on a circle of radius ``R`` about ``center``, arc speed ``u``, climb rate ``vz``; the
  heading turns at ``turn · u / R`` (turn = +1 left / counter-clockwise seen from above).
- The wing spins at ``Ω`` (rad/s) with sense ``spin`` (+1 counter-clockwise seen from above)
  about the tip-path-plane normal ``n``, tilted from the vertical toward the turn centre by
  ``bank = atan(u² / (g R))`` (a coordinated turn) plus ``tilt_fwd`` about the radial direction.
- Span ``x_b = cos β0 (cos α e1 + sin α e2) + sin β0 n`` with ``α = α0 + spin Ω t``, ``e1`` the
  world x axis projected on the plane normal to ``n``, ``e2 = n × e1`` (``spin_reference =
  "world"``, the default). As ``n`` turns with the heading, that ``e1`` wobbles about ``n`` by
  O(bank²) at twice the turn frequency, so the spin rate about ``n`` does too: a flight periodic
  at the turn frequency, not a steady turn. ``spin_reference = "heading"`` makes the steady
  helical turn instead: ``e1`` the radial direction projected on that plane and
  ``α = α0 + (spin Ω − ψ̇) t``, so the whole configuration is fixed in the frame that turns with
  the heading, the body's rate about ``n`` is constant, and the span's mean inertial azimuth rate
  is still ``spin Ω``; leading edge
  ``y_b = spin (−sin α e1 + cos α e2)`` (the direction the span moves), turned by the feathering
  angle about the span; ``z_b = x_b × y_b``. The inertial azimuth of the span then advances by
  2π per 2π of ``α``: its mean rate is exactly ``spin Ω``.
- The tracker's rigid-body frame T is fixed to the body: ``v_body = R_tb v_tracker``, so
  ``R_wt = R_wb R_tb``; its origin is ``p_cg − R_wt c_t`` (``c_t``: origin → CG, tracker axes).

Files
-----
- :func:`write_motive_csv`: OptiTrack Motive 1.23 CSV export (header key/value line, blank line,
  ``Type/Name/ID`` rows, the kind row, ``Frame,Time (Seconds),...``) with several rigid bodies
  (Rotation X/Y/Z/W, Position X/Y/Z, Mean Marker Error), their "Rigid Body Marker" columns
  (Position X/Y/Z, Marker Quality) and the physical "Marker" columns, millimetres, y-up world
  (file = Rx(−90°)·z-up), blank cells where a body is not tracked, frame numbers starting
  anywhere with frames missing.
- :func:`write_plain_csv`: ``t,x,y,z,qw,qx,qy,qz`` with host timestamps (:func:`host_stamps`).
- :func:`write_ros2_mcap`: ``geometry_msgs/msg/PoseStamped`` per body topic, header stamps (and
  log times) from the host clock.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

G = 9.80665


@dataclass(frozen=True)
class Monocopter:
    """Parameters of the flight (module docstring); SI units."""

    duration_s: float = 9.0
    rate_hz: float = 250.0
    spin_hz: float = 6.5
    spin: int = 1
    turn: int = 1
    R: float = 1.1
    u: float = 1.15
    vz: float = -0.2
    center: tuple[float, float] = (0.3, -0.4)
    z0: float = 1.6
    polar0: float = 0.7
    beta0: float = math.radians(7.0)
    feather: float = math.radians(12.0)
    tilt_fwd: float = math.radians(1.5)
    alpha0: float = 0.4
    #: tracker frame -> body frame (Euler xyz, deg, applied to tracker coordinates)
    tracker_euler_deg: tuple[float, float, float] = (23.0, -11.0, 131.0)
    #: tracker origin -> CG, tracker axes, m
    c_t: tuple[float, float, float] = (0.045, -0.018, 0.007)
    noise_pos_m: float = 0.0
    noise_att_rad: float = 0.0
    seed: int = 1
    #: "world" (the spin phase from world x projected on the tip-path plane) or "heading" (from
    #: the radial direction: a steady helical turn); module docstring
    spin_reference: str = "world"

    @property
    def omega(self) -> float:
        return 2 * math.pi * self.spin_hz

    @property
    def bank(self) -> float:
        return math.atan(self.u ** 2 / (G * self.R))

    @property
    def psi_dot(self) -> float:
        """Heading rate, counter-clockwise positive, rad/s."""
        return self.turn * self.u / self.R

    @property
    def R_tb(self) -> np.ndarray:
        return Rotation.from_euler("xyz", self.tracker_euler_deg, degrees=True).as_matrix()


@dataclass(frozen=True)
class Track:
    """Sampled truth: times, CG, body axes (columns of R_wb), tracker pose."""

    t: np.ndarray
    cg: np.ndarray
    R_wb: np.ndarray
    origin: np.ndarray
    R_wt: np.ndarray


def fly(m: Monocopter, t: np.ndarray | None = None) -> Track:
    """The flight sampled at ``t`` (default: ``rate_hz`` over ``duration_s``)."""
    if t is None:
        t = np.arange(int(round(m.duration_s * m.rate_hz))) / m.rate_hz
    polar = m.polar0 + m.psi_dot * t
    radial = np.stack([np.cos(polar), np.sin(polar), np.zeros_like(t)], axis=1)   # centre -> CG
    cg = np.stack([m.center[0] + m.R * radial[:, 0], m.center[1] + m.R * radial[:, 1], m.z0 + m.vz * t], axis=1)
    heading = polar + m.turn * math.pi / 2
    fwd = np.stack([np.cos(heading), np.sin(heading), np.zeros_like(t)], axis=1)
    zhat = np.array([0.0, 0.0, 1.0])
    # normal tilted toward the centre (−radial) by the bank angle, and forward/back by tilt_fwd
    n = (math.cos(m.bank) * math.cos(m.tilt_fwd) * zhat - math.sin(m.bank) * radial
         + math.sin(m.tilt_fwd) * fwd)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    if m.spin_reference == "world":
        ref = np.broadcast_to(np.array([1.0, 0.0, 0.0]), n.shape)
        alpha = m.alpha0 + m.spin * m.omega * t
    elif m.spin_reference == "heading":
        ref = radial
        alpha = m.alpha0 + (m.spin * m.omega - m.psi_dot) * t
    else:
        raise ValueError(f"spin_reference {m.spin_reference!r}: 'world' or 'heading'")
    e1 = ref - np.sum(n * ref, axis=1)[:, None] * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    xb = math.cos(m.beta0) * (ca * e1 + sa * e2) + math.sin(m.beta0) * n
    y0 = m.spin * (-sa * e1 + ca * e2)
    z0 = np.cross(xb, y0)
    yb = math.cos(m.feather) * y0 + math.sin(m.feather) * z0
    zb = np.cross(xb, yb)
    R_wb = np.stack([xb, yb, zb], axis=2)
    rng = np.random.default_rng(m.seed)
    if m.noise_att_rad:
        R_wb = (Rotation.from_matrix(R_wb) * Rotation.from_rotvec(rng.normal(0, m.noise_att_rad, (t.size, 3)))
                ).as_matrix()
    R_wt = R_wb @ m.R_tb
    origin = cg - np.einsum("nij,j->ni", R_wt, np.asarray(m.c_t))
    if m.noise_pos_m:
        origin = origin + rng.normal(0, m.noise_pos_m, origin.shape)
    return Track(t, cg, R_wb, origin, R_wt)


# --- independent arithmetic on the truth ---------------------------------------------------------

def span_azimuth(R_wb: np.ndarray) -> np.ndarray:
    """Unwrapped azimuth of the span in the z-up world, rad."""
    return np.unwrap(np.arctan2(R_wb[:, 1, 0], R_wb[:, 0, 0]))


def complete_turns(phi: np.ndarray) -> int:
    """Complete 2π turns ``[2πk, 2π(k+1))`` of a non-decreasing angle between its ends."""
    two_pi = 2 * math.pi
    return max(0, math.floor(phi[-1] / two_pi) - math.ceil(phi[0] / two_pi))


def expected_revolutions(m: Monocopter, track: Track, runs: list[np.ndarray]) -> int:
    """Complete revolutions within each run of contiguous frames (sample indices), summed."""
    psi = span_azimuth(track.R_wb)
    return sum(complete_turns(m.spin * psi[r]) for r in runs if r.size > 1)


def chord_speed(m: Monocopter) -> float:
    """Mean horizontal velocity over one revolution: the chord of the arc swept, per period."""
    half = 0.5 * abs(m.psi_dot) * (2 * math.pi / m.omega)
    return m.u * math.sin(half) / half


# --- host clock -------------------------------------------------------------------------------------

def host_stamps(n: int, rate_hz: float, seed: int, *, drift_ppm: float = 15.0, stall_every_s: float = 1.3,
                dup_fraction: float = 0.01, t_host0: float = 1712.25) -> tuple[np.ndarray, np.ndarray]:
    """Host receive stamps of ``n`` tracker samples, and the sample index of each logged row.

    One-sided latency: 0.8 ms plus an exponential tail (mean 2.5 ms), capped at 34 ms; stalls
    of 18–33 ms every ~``stall_every_s`` after which the samples arrive in a burst (each 40 µs
    after the previous); ``dup_fraction`` of the rows are followed by a re-read of the same
    sample (same data, a later stamp). No sample is lost. Stamps never decrease.

    Returns
    -------
    stamps : ndarray, shape (n_rows,)
        s, on the host clock (origin ``t_host0``).
    index : ndarray of int, shape (n_rows,)
        The tracker sample each row holds.
    """
    rng = np.random.default_rng(seed)
    t_true = np.arange(n) / rate_hz * (1 + drift_ppm * 1e-6)
    lat = np.minimum(0.8e-3 + rng.exponential(2.5e-3, n), 34e-3)
    s = t_true + lat
    k = int(stall_every_s * rate_hz * 0.5)
    while k < n:
        d = rng.uniform(18e-3, 33e-3)
        end_t = t_true[k] + d
        j = k
        while j < n and t_true[j] < end_t:
            j += 1
        s[k:j] = end_t + 0.8e-3 + 40e-6 * np.arange(j - k)
        k = j + int(rng.uniform(0.6, 1.4) * stall_every_s * rate_hz)
    s = np.maximum.accumulate(s)
    s = np.maximum(s, t_true)             # latency is never negative
    assert np.all(s - t_true <= 34.5e-3) and np.all(s - t_true >= 0)
    dup = np.flatnonzero(rng.random(n - 1) < dup_fraction)
    index = np.sort(np.concatenate([np.arange(n), dup]))
    stamps = s[index].copy()
    first = np.concatenate([[True], np.diff(index) != 0])
    # a re-read is stamped between its sample and the next one
    nxt = np.append(s, s[-1] + 1.0 / rate_hz)
    rep = np.flatnonzero(~first)
    stamps[rep] = s[index[rep]] + 0.5 * (nxt[index[rep] + 1] - s[index[rep]])
    return stamps + t_host0, index


# --- writers ---------------------------------------------------------------------------------------

def wxyz(R: np.ndarray) -> np.ndarray:
    """Hamilton (w, x, y, z) of rotation matrices (scipy's scalar-last, reordered)."""
    q = Rotation.from_matrix(R).as_quat()
    return q[:, [3, 0, 1, 2]]


def plain_world(pos: np.ndarray, R: np.ndarray, yaw_deg: float, offset: tuple[float, float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
    """A z-up tracker world: rotated by ``yaw_deg`` about z, origin moved by ``offset``."""
    Rz = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    return pos @ Rz.T + np.asarray(offset), np.einsum("ij,njk->nik", Rz, R)


#: z-up world -> Motive's y-up world (x, y, z) -> (x, z, −y): the inverse of Rx(+90°)
ZUP_TO_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def write_plain_csv(path: str, stamps: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> None:
    """``t,x,y,z,qw,qx,qy,qz`` (m, s, Hamilton body -> world), one row per logged sample."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "x", "y", "z", "qw", "qx", "qy", "qz"])
        for i in range(stamps.size):
            w.writerow([f"{stamps[i]:.6f}"] + [f"{v:.7f}" for v in pos[i]] + [f"{v:.9f}" for v in quat[i]])


@dataclass(frozen=True)
class MotiveBody:
    """One rigid body of a Motive export: its name, id, samples (NaN = not tracked) and the
    rigid-body markers (body-fixed offsets in the tracker frame, m)."""

    name: str
    rb_id: int
    pos_m: np.ndarray          # (n, 3), y-up file world
    quat_wxyz: np.ndarray      # (n, 4), tracker body -> file world
    markers_t: np.ndarray      # (k, 3)
    error_m: float = 0.00031


def _fmt(v: float, digits: int = 6) -> str:
    return "" if not np.isfinite(v) else f"{v:.{digits}f}"


def write_motive_csv(path: str, frames: np.ndarray, rate_hz: float, bodies: list[MotiveBody],
                     take: str = "monocopter_take_007") -> None:
    """Motive 1.23 CSV rigid-body export, millimetres (module docstring)."""
    n = frames.size
    head = ["Format Version", "1.23", "Take Name", take, "Take Notes", "", "Capture Frame Rate", f"{rate_hz:.6f}",
            "Export Frame Rate", f"{rate_hz:.6f}", "Capture Start Time", "2021-06-02 03.14.15.926 PM",
            "Total Frames in Take", str(int(frames[-1] - frames[0] + 1)), "Total Exported Frames", str(n),
            "Rotation Type", "Quaternion", "Length Units", "Millimeters", "Coordinate Space", "Global"]
    axes = ["Frame", "Time (Seconds)"]
    types, names, ids, kinds = ["", "Type"], ["", "Name"], ["", "ID"], ["", ""]
    cols: list[np.ndarray] = []

    def add(typ: str, name: str, ident: str, kind: str, axis: str, col: np.ndarray) -> None:
        types.append(typ)
        names.append(name)
        ids.append(ident)
        kinds.append(kind)
        axes.append(axis)
        cols.append(col)

    for b in bodies:
        ok = np.isfinite(b.quat_wxyz).all(axis=1)
        R = Rotation.from_quat(np.where(ok[:, None], b.quat_wxyz, [1.0, 0.0, 0.0, 0.0])[:, [1, 2, 3, 0]])
        tracked = np.isfinite(b.pos_m).all(axis=1)
        q = b.quat_wxyz
        for k, a, col in zip(["Rotation"] * 4 + ["Position"] * 3, "XYZWXYZ",
                             [q[:, 1], q[:, 2], q[:, 3], q[:, 0]] + [b.pos_m[:, i] * 1e3 for i in range(3)],
                             strict=True):
            add("Rigid Body", b.name, str(b.rb_id), k, a, col)
        add("Rigid Body", b.name, str(b.rb_id), "Mean Marker Error", "", np.where(tracked, b.error_m * 1e3, np.nan))
        for j, off in enumerate(b.markers_t):          # the marker constraints (solved)
            mp = b.pos_m + R.apply(off)
            mp[~tracked] = np.nan
            for i, a in enumerate("XYZ"):
                add("Rigid Body Marker", f"{b.name}:Marker{j + 1}", f"{b.rb_id}:{j + 1}", "Position", a, mp[:, i] * 1e3)
            add("Rigid Body Marker", f"{b.name}:Marker{j + 1}", f"{b.rb_id}:{j + 1}", "Marker Quality", "",
                np.where(tracked, 0.98, np.nan))
        for j, off in enumerate(b.markers_t):          # the physical (labelled) markers
            mp = b.pos_m + R.apply(off) + 1e-4
            mp[~tracked] = np.nan
            for i, a in enumerate("XYZ"):
                add("Marker", f"{b.name}:Marker{j + 1}", f"{b.rb_id}{j:02d}8B1A11EAF43947E3DD4CBA4", "Position", a,
                    mp[:, i] * 1e3)
    data = np.stack(cols, axis=1)
    with open(path, "w", newline="") as f:
        f.write(",".join(head) + "\r\n\r\n")
        for row in (types, names, ids):
            f.write(",".join(row) + "\r\n")
        f.write(",".join(kinds) + "\r\n")
        f.write(",".join(axes) + "\r\n")
        for i in range(n):
            f.write(f"{int(frames[i])},{frames[i] / rate_hz:.6f}," + ",".join(_fmt(v) for v in data[i]) + "\r\n")


POSE_STAMPED_MSGDEF = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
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


def write_ros2_mcap(path: str, topics: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                    epoch_ns: int = 1_718_000_000_000_000_000) -> None:
    """PoseStamped messages: topic -> (host stamps s, positions (m, z-up), quaternions wxyz).

    ``header.stamp`` is the host stamp; the log time is 0.2 ms later (the recorder's own read).
    Messages of all topics are written in log-time order.
    """
    from mcap_ros2.writer import Writer

    rows = []
    for topic, (st, _pos, _q) in topics.items():
        ns = epoch_ns + np.rint(st * 1e9).astype(np.int64)
        rows += [(int(ns[i]), topic, i) for i in range(st.size)]
    rows.sort()
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED_MSGDEF)
        seq: dict[str, int] = {}
        for ns, topic, i in rows:
            _, pos, q = topics[topic]
            msg = {"header": {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000},
                              "frame_id": "world"},
                   "pose": {"position": {"x": float(pos[i, 0]), "y": float(pos[i, 1]), "z": float(pos[i, 2])},
                            "orientation": {"x": float(q[i, 1]), "y": float(q[i, 2]), "z": float(q[i, 3]),
                                            "w": float(q[i, 0])}}}
            seq[topic] = seq.get(topic, 0) + 1
            w.write_message(topic, schema, msg, log_time=ns + 200_000, publish_time=ns, sequence=seq[topic])
        w.finish()


def vehicle_toml(m: Monocopter, how: str = "rotation", origin_to_cg: str | None = None) -> str:
    """A vehicle file with a ``[rigid_body]`` section for this flight's tracker frame.

    ``how``: "rotation" (the tracker -> body quaternion) or "axes" (span and leading-edge
    axes as vectors in tracker coordinates: the rows of ``R_tb``).
    """
    R = m.R_tb
    lines = ["[vehicle]", 'name = "monocopter"', "mass = 0.12", f'spin = "{"ccw" if m.spin > 0 else "cw"}"', "",
             "[rigid_body]"]
    if how == "rotation":
        q = Rotation.from_matrix(R).as_quat()
        lines.append("rotation = [" + ", ".join(f"{v:.15f}" for v in q[[3, 0, 1, 2]]) + "]")
    else:
        lines.append("span_axis = [" + ", ".join(f"{v:.15f}" for v in R[0]) + "]")
        lines.append("leading_edge_axis = [" + ", ".join(f"{v:.15f}" for v in R[1]) + "]")
    lines.append(f"origin_to_cg = {origin_to_cg}" if origin_to_cg is not None
                 else "origin_to_cg = [" + ", ".join(f"{v:.6f}" for v in m.c_t) + "]")
    return "\n".join(lines) + "\n"
