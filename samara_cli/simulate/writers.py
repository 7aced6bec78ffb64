"""Writers: a :class:`~samara_cli.formats.markerlog.MarkerLog` (metres, z-up) to every ingest format
of DESIGN.md §3.1, plus the θ0 input log and the truth file. Every writer is atomic (temporary file
in the target folder, then ``os.replace``) and deterministic (no wall-clock time is written).

=========  =========================================================================================
format     layout written (imitating real exports; precision)
=========  =========================================================================================
motive     OptiTrack Motive CSV 1.23: key/value first line (``Length Units`` Millimeters or Meters),
           blank line, ``,Type`` / ``,Name`` (``Subject:marker``) / ``,ID`` [/ ``,Parent``] /
           ``,,Position`` rows, ``Frame,Time (Seconds),X,Y,Z,...``; y-up; CRLF; blank cell = missing;
           optional solved ``Rigid Body Marker`` columns (same names) that readers must ignore.
           Positions 6 decimals in mm (1 nm) or 9 in m; time 6 decimals.
vicon      Vicon Nexus CSV: ``Trajectories``, rate line, names (``Subject:marker``) every third
           column, ``Frame,Sub Frame,X,Y,Z,...``, units row ``mm``; z-up; CRLF; delimiter ``,`` or
           ``;``; frames from 1; blank = missing. 5 decimals in mm (10 nm).
c3d        C3D via ezc3d: float storage (POINT:SCALE −0.01), Intel, POINT:UNITS mm, X_SCREEN +X /
           Y_SCREEN +Z (z-up), residual = the log's residual in mm (0.01 mm steps, 0.01–2.55 mm; 0.2 if
           the log has none) where valid and −1 where missing; θ0 (if given)
           as analog channel ``theta0`` in deg at ``analog_per_frame`` samples per frame (zero-order
           hold of the logged input at the analog sample times). float32: ~1e-4 mm at 2 m.
trc        OpenSim TRC 4: tab-delimited header rows, ``Frame#``/``Time`` + X1 Y1 Z1 ..., trailing
           tab, blank line before the data, y-up, mm, frames from 1; blank = missing. 6 decimals.
mcap       The project's markers channel: a markers Table (``t, frame, <name>.x/.y/.z`` in m, z-up;
           ``<name>.residual`` and ``theta0`` (rad, zero-order hold) when given) written with
           :func:`samara_cli.artifacts.write_table` (channel ``/samara/markers``). Exact (JSON repr).
ros2       ROS 2 ``mocap4r2_msgs/msg/Markers`` recorded to MCAP (cdr, ``mcap_ros2.writer``), one message
           per frame on ``/markers``, header.stamp = frame time, visible markers only, m, z-up
           (REP 103), ``marker_index`` = marker number, ``marker_name`` = name. Exact (float64).
csv        Plain CSV: ``t,frame,<name>.x,<name>.y,<name>.z,...``, m, z-up, LF, blank = missing;
           t 6 decimals, positions 9 decimals (1 nm).
=========  =========================================================================================

y-up files (motive, trc) hold (X, Y, Z) = (x, z, −y): a +90° rotation about x of the z-up frame,
undone on ingest by x = X, y = −Z, z = Y.

The θ0 input log (:func:`write_inputs_csv`) is a CSV with header ``t,theta0_deg`` (or
``t,theta0_rad``): time in s on the flight computer's clock (6 decimals), θ0 absolute (trim +
perturbation) in the unit of the header (10 decimals), LF line ends.
"""

from __future__ import annotations

import json
import os
import zlib
from typing import Any

import numpy as np

from samara_cli.atomic import atomic_path
from samara_cli.formats.markerlog import MarkerLog

FORMATS = ("motive", "vicon", "c3d", "trc", "mcap", "ros2", "csv")
EXTENSIONS = {"motive": ".csv", "vicon": ".csv", "c3d": ".c3d", "trc": ".trc", "mcap": ".mcap", "ros2": ".mcap",
              "csv": ".csv"}
_LENGTH = {"mm": (1000.0, "Millimeters"), "m": (1.0, "Meters")}


def to_y_up(xyz: np.ndarray) -> np.ndarray:
    """z-up (x, y, z) -> y-up file axes (X, Y, Z) = (x, z, −y)."""
    return np.stack([xyz[..., 0], xyz[..., 2], -xyz[..., 1]], axis=-1)


def _check_log(log: MarkerLog) -> None:
    if log.up_axis != "z":
        raise ValueError(f"writers take z-up logs (this one is {log.up_axis}-up)")
    if log.xyz_m.shape != (log.n_frames, log.n_markers, 3):
        raise ValueError("xyz_m must have shape (n_frames, n_markers, 3)")


def _rate(log: MarkerLog) -> float:
    if log.rate_hz:
        return float(log.rate_hz)
    dt = np.median(np.diff(log.t_s)) if log.n_frames > 1 else 1.0
    return float(1.0 / dt)


def _text_table(columns: list[np.ndarray], formats: list[str], delimiter: str, newline: str) -> str:
    """Rows of formatted numbers; NaN cells are written empty. The first column must be finite."""
    fmt = delimiter.join(formats)
    data = np.column_stack(columns)
    body = newline.join(fmt % tuple(row) for row in data.tolist())
    if np.isnan(data).any():
        body = body.replace(delimiter + "nan", delimiter)
    return body + newline if body else ""


def _write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)


def _subject_names(log: MarkerLog, subject: str | None) -> list[str]:
    return [f"{subject}:{n}" if subject and ":" not in n else n for n in log.names]


# --- Motive ----------------------------------------------------------------------------------

def write_motive_csv(log: MarkerLog, path: str | os.PathLike, *, length_unit: str = "mm", subject: str = "Samara",
                     take_name: str = "samara-simulated", parent_row: bool = False,
                     rigid_body_markers: bool = False) -> None:
    """OptiTrack Motive CSV 1.23 (y-up, CRLF). See the module docstring for the layout.

    Parameters
    ----------
    log : MarkerLog
        Metres, z-up.
    path : path-like
    length_unit : {"mm", "m"}
        ``Length Units``: Millimeters (6 decimals) or Meters (9 decimals).
    subject : str
        Prefix of the marker names (``Subject:marker``); "" for none.
    take_name : str
    parent_row : bool
        Add a ``,Parent`` label row (some Motive versions write one).
    rigid_body_markers : bool
        Also write solved ``Rigid Body Marker`` columns carrying the same names (readers ignore them).
    """
    _check_log(log)
    scale, unit_word = _LENGTH[length_unit]
    dec = 6 if length_unit == "mm" else 9
    rate = _rate(log)
    n = log.n_frames
    names = _subject_names(log, subject)
    kv = ["Format Version", "1.23", "Take Name", take_name, "Take Notes", "", "Capture Frame Rate", f"{rate:.6f}",
          "Export Frame Rate", f"{rate:.6f}", "Capture Start Time", "2000-01-01 12.00.00.000 PM",
          "Total Frames in Take", str(n), "Total Exported Frames", str(n), "Rotation Type", "Quaternion",
          "Length Units", unit_word, "Coordinate Space", "Global"]
    groups = [("Marker", names, to_y_up(log.xyz_m) * scale)]
    if rigid_body_markers:
        solved = to_y_up(log.xyz_m) * scale
        groups.append(("Rigid Body Marker", names, solved))
    types, nm, ids, parents, kinds, axes, cols = [], [], [], [], [], [], []
    for kind, gnames, xyz in groups:
        for j, name in enumerate(gnames):
            ident = f'"{zlib.crc32((kind + name).encode()):08X}{j:024X}"'
            for a, axis in enumerate("XYZ"):
                types.append(kind)
                nm.append(name)
                ids.append(ident)
                parents.append(subject or "")
                kinds.append("Position")
                axes.append(axis)
                cols.append(xyz[:, j, a])
    nl = "\r\n"
    lines = [",".join(kv), "", ",Type," + ",".join(types), ",Name," + ",".join(nm), ",ID," + ",".join(ids)]
    if parent_row:
        lines.append(",Parent," + ",".join(parents))
    lines += [",," + ",".join(kinds), "Frame,Time (Seconds)," + ",".join(axes)]
    body = _text_table([log.frame.astype(np.float64), np.asarray(log.t_s, dtype=np.float64)] + cols,
                       ["%d", "%.6f"] + [f"%.{dec}f"] * len(cols), ",", nl)
    _write_text(path, nl.join(lines) + nl + body)


# --- Vicon -----------------------------------------------------------------------------------

def write_vicon_csv(log: MarkerLog, path: str | os.PathLike, *, delimiter: str = ",", subject: str = "Samara") -> None:
    """Vicon Nexus CSV, one ``Trajectories`` section, mm, z-up, CRLF, frames from 1.

    Parameters
    ----------
    log : MarkerLog
        Metres, z-up.
    path : path-like
    delimiter : {",", ";"}
    subject : str
        Prefix of the marker names (``Subject:marker``); "" for none.
    """
    _check_log(log)
    if delimiter not in (",", ";"):
        raise ValueError("delimiter must be ',' or ';'")
    d = delimiter
    rate = _rate(log)
    n, m = log.n_frames, log.n_markers
    width = 2 + 3 * m
    names = _subject_names(log, subject)
    pad = d * (width - 1)
    rate_txt = f"{rate:g}"
    name_row = d * 2 + d.join(f"{name}{d}{d}" for name in names).rstrip(d) + d * 2
    lines = ["Trajectories" + pad, rate_txt + pad, name_row,
             "Frame" + d + "Sub Frame" + d + d.join(["X", "Y", "Z"] * m),
             d * 2 + d.join(["mm"] * (3 * m))]
    frame = (log.frame - log.frame[0] + 1).astype(np.float64) if n else np.zeros(0)
    xyz = log.xyz_m * 1000.0
    cols = [frame, np.zeros(n)] + [xyz[:, j, a] for j in range(m) for a in range(3)]
    body = _text_table(cols, ["%d", "%d"] + ["%.5f"] * (3 * m), d, "\r\n")
    _write_text(path, "\r\n".join(lines) + "\r\n" + body)


# --- TRC -------------------------------------------------------------------------------------

def write_trc(log: MarkerLog, path: str | os.PathLike) -> None:
    """OpenSim TRC (PathFileType 4), tab-delimited, mm, y-up, frames from 1, 6 decimals."""
    _check_log(log)
    rate = _rate(log)
    n, m = log.n_frames, log.n_markers
    t = "\t"
    head = [t.join(["PathFileType", "4", "(X/Y/Z)", os.path.basename(os.fspath(path))]),
            t.join(["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                    "OrigDataStartFrame", "OrigNumFrames"]),
            t.join([f"{rate:g}", f"{rate:g}", str(n), str(m), "mm", f"{rate:g}", "1", str(n)]),
            "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in log.names),
            "\t\t" + "".join(f"X{j + 1}\tY{j + 1}\tZ{j + 1}\t" for j in range(m)),
            ""]
    xyz = to_y_up(log.xyz_m) * 1000.0
    cols = [np.arange(1, n + 1, dtype=np.float64), np.asarray(log.t_s, dtype=np.float64)]
    cols += [xyz[:, j, a] for j in range(m) for a in range(3)]
    body = _text_table(cols, ["%d", "%.6f"] + ["%.6f"] * (3 * m), "\t", "\t\n")
    _write_text(path, "\n".join(head) + "\n" + body)


# --- plain CSV -------------------------------------------------------------------------------

def write_plain_csv(log: MarkerLog, path: str | os.PathLike) -> None:
    """Plain CSV ``t,frame,<name>.x,<name>.y,<name>.z``: m, z-up, LF; 9 decimals (1 nm).

    A host-stamped log without a frame counter (``meta["frame_counter"]`` False) has no
    ``frame`` column, and its stamps get 9 decimals (1 ns)."""
    _check_log(log)
    m = log.n_markers
    counter = log.meta.get("frame_counter", True)
    header = ",".join(["t"] + (["frame"] if counter else []) + [f"{name}.{a}" for name in log.names for a in "xyz"])
    cols = [np.asarray(log.t_s, dtype=np.float64)] + ([log.frame.astype(np.float64)] if counter else [])
    cols += [log.xyz_m[:, j, a] for j in range(m) for a in range(3)]
    body = _text_table(cols, (["%.6f", "%d"] if counter else ["%.9f"]) + ["%.9f"] * (3 * m), ",", "\n")
    _write_text(path, header + "\n" + body)


# --- C3D -------------------------------------------------------------------------------------

def _zoh(t_in: np.ndarray, v_in: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """Zero-order hold of (t_in, v_in) at t_out (the first value before the first sample)."""
    k = np.searchsorted(np.asarray(t_in), t_out + 1e-9, side="right") - 1
    return np.asarray(v_in)[np.clip(k, 0, len(v_in) - 1)]


def write_c3d(log: MarkerLog, path: str | os.PathLike, *, theta0: tuple[np.ndarray, np.ndarray] | None = None,
              analog_per_frame: int = 1) -> None:
    """C3D (float, Intel, mm, z-up) via ezc3d, θ0 as analog channel ``theta0`` (deg).

    Parameters
    ----------
    log : MarkerLog
        Metres, z-up. ``residual_m`` (if any) becomes the residual word in mm.
    path : path-like
    theta0 : (t_s, theta0_rad), optional
        The logged input; sampled by zero-order hold at the analog times (frame time + i/analog rate).
    analog_per_frame : int
        Analog samples per point frame.
    """
    import ezc3d

    _check_log(log)
    rate = _rate(log)
    n, m = log.n_frames, log.n_markers
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(log.names)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = ["samara marker"] * m
    c.add_parameter("POINT", "X_SCREEN", "+X")
    c.add_parameter("POINT", "Y_SCREEN", "+Z")
    pts = np.ones((4, m, n))
    xyz = np.asarray(log.xyz_m, dtype=np.float64) * 1000.0
    missing = np.asarray(np.isnan(xyz).any(axis=2))            # (n, m)
    pts[:3] = np.where(missing[..., None], 0.0, xyz).transpose(2, 1, 0)
    # C3D keeps the residual in one byte times |POINT:SCALE|: with SCALE = -0.01 (float storage)
    # residuals are 0.01 mm steps from 0.01 to 2.55 mm (0 would mean "interpolated")
    c["parameters"]["POINT"]["SCALE"]["value"] = [-0.01]
    res = (np.where(np.isnan(log.residual_m), 0.2e-3, log.residual_m) * 1000.0 if log.residual_m is not None
           else np.full((n, m), 0.2))
    res = np.where(missing, -1.0, np.clip(np.round(res / 0.01) * 0.01, 0.01, 2.55))
    c["data"]["points"] = pts
    c["data"]["meta_points"]["residuals"] = res.T[None]
    if theta0 is not None:
        k = int(analog_per_frame)
        arate = rate * k
        ta = np.asarray(log.t_s)[0] + np.arange(n * k) / arate
        vals = np.degrees(_zoh(theta0[0], theta0[1], ta))
        c["parameters"]["ANALOG"]["RATE"]["value"] = [arate]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = ["theta0"]
        c["parameters"]["ANALOG"]["DESCRIPTIONS"]["value"] = ["collective input theta0 (logged)"]
        c["parameters"]["ANALOG"]["UNITS"]["value"] = ["deg"]
        c["parameters"]["ANALOG"]["SCALE"]["value"] = [1.0]
        c["parameters"]["ANALOG"]["OFFSET"]["value"] = [0]
        c["parameters"]["ANALOG"]["GEN_SCALE"]["value"] = [1.0]
        c["data"]["analogs"] = vals[None, None, :]
    with atomic_path(path) as tmp:
        out = tmp + ".c3d"
        try:
            c.write(out)
            os.replace(out, tmp)
        finally:
            if os.path.exists(out):
                os.unlink(out)


# --- MCAP ------------------------------------------------------------------------------------

def markers_table(log: MarkerLog, theta0: tuple[np.ndarray, np.ndarray] | None = None):
    """The project's markers Table of a z-up log (see module docstring)."""
    from samara_cli.table import stage_table

    _check_log(log)
    t = np.asarray(log.t_s, dtype=np.float64)
    cols: dict[str, np.ndarray] = {"t": t - t[0] if t.size else t, "frame": log.frame.astype(np.int64)}
    units = {"t": "s", "frame": ""}
    for j, name in enumerate(log.names):
        for a, axis in enumerate("xyz"):
            cols[f"{name}.{axis}"] = log.xyz_m[:, j, a]
            units[f"{name}.{axis}"] = "m"
    if log.residual_m is not None:
        for j, name in enumerate(log.names):
            cols[f"{name}.residual"] = log.residual_m[:, j]
            units[f"{name}.residual"] = "m"
    if theta0 is not None:
        cols["theta0"] = _zoh(theta0[0], theta0[1], t)
        units["theta0"] = "rad"
    summary = {"source": log.meta.get("source", "samara simulate"), "rate_hz": _rate(log),
               "n_frames": log.n_frames, "markers": list(log.names), "up_axis": "z"}
    return stage_table("markers", cols, units, parameters={"rate_hz": _rate(log)}, summary=summary)


def write_markers_mcap(log: MarkerLog, path: str | os.PathLike, *,
                       theta0: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """The project's markers channel ``/samara/markers`` (via :func:`samara_cli.artifacts.write_table`)."""
    from samara_cli.artifacts import write_table

    write_table(markers_table(log, theta0), path)


#: the std_msgs/Header part of a ROS 2 message definition (shared by every stamped message written)
ROS_HEADER_MSGDEF = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

MOCAP4R2_MARKERS_MSGDEF = """std_msgs/Header header
uint32 frame_number
mocap4r2_msgs/Marker[] markers
""" + ROS_HEADER_MSGDEF + """================================================================================
MSG: mocap4r2_msgs/Marker
int8 USE_NAME=0
int8 USE_INDEX=1
int8 USE_BOTH=2
int8 id_type
int32 marker_index
string marker_name
geometry_msgs/Point translation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""


def write_ros2_mcap(log: MarkerLog, path: str | os.PathLike, *, topic: str = "/markers",
                    frame_id: str = "world") -> None:
    """ROS 2 ``mocap4r2_msgs/msg/Markers`` messages in MCAP (one per frame, visible markers only).

    One Python-level message per frame (the ROS 2 serializer works message by message):
    about 20 µs per frame.
    """
    from mcap_ros2.writer import Writer

    _check_log(log)
    t = np.asarray(log.t_s, dtype=np.float64)
    ns = np.round((t - t[0]) * 1e9).astype(np.int64) if t.size else np.zeros(0, np.int64)
    names = list(log.names)
    xyz = log.xyz_m.tolist()
    valid = (~np.isnan(log.xyz_m).any(axis=2)).tolist()
    # a host-stamped log without a frame counter: frame_number constant (readers number by message)
    frames = log.frame.tolist() if log.meta.get("frame_counter", True) else [0] * log.n_frames
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            w = Writer(f)
            schema = w.register_msgdef("mocap4r2_msgs/msg/Markers", MOCAP4R2_MARKERS_MSGDEF)
            for i, tns in enumerate(ns.tolist()):
                markers = [{"id_type": 2, "marker_index": j, "marker_name": names[j],
                            "translation": {"x": p[0], "y": p[1], "z": p[2]}}
                           for j, (p, ok) in enumerate(zip(xyz[i], valid[i], strict=False)) if ok]
                msg = {"header": {"stamp": {"sec": tns // 1_000_000_000, "nanosec": tns % 1_000_000_000},
                                  "frame_id": frame_id},
                       "frame_number": int(frames[i]), "markers": markers}
                w.write_message(topic, schema, msg, log_time=tns, publish_time=tns, sequence=i)
            w.finish()


# --- dispatch, inputs, truth -----------------------------------------------------------------

def format_from_path(path: str | os.PathLike) -> str:
    """Default format for an extension: .csv -> motive, .c3d, .trc, .mcap -> mcap."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    by_ext = {".csv": "motive", ".c3d": "c3d", ".trc": "trc", ".mcap": "mcap"}
    if ext not in by_ext:
        raise ValueError(f"cannot tell the format from the extension {ext or '(none)'}")
    return by_ext[ext]


def write_marker_log(log: MarkerLog, path: str | os.PathLike, fmt: str | None = None, *,
                     theta0: tuple[np.ndarray, np.ndarray] | None = None, **options) -> str:
    """Write ``log`` in ``fmt`` (default from the extension); ``theta0`` goes where the format carries it
    (c3d analog channel, mcap ``theta0`` column). Returns the format written."""
    fmt = fmt or format_from_path(path)
    if fmt == "motive":
        write_motive_csv(log, path, **options)
    elif fmt == "vicon":
        write_vicon_csv(log, path, **options)
    elif fmt == "c3d":
        write_c3d(log, path, theta0=theta0, **options)
    elif fmt == "trc":
        write_trc(log, path, **options)
    elif fmt == "mcap":
        write_markers_mcap(log, path, theta0=theta0, **options)
    elif fmt == "ros2":
        write_ros2_mcap(log, path, **options)
    elif fmt == "csv":
        write_plain_csv(log, path, **options)
    else:
        raise ValueError(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    return fmt


def write_inputs_csv(t_s: np.ndarray, theta0_rad: np.ndarray, path: str | os.PathLike, *, unit: str = "deg") -> None:
    """θ0 input log: CSV ``t,theta0_deg`` (or ``t,theta0_rad``), LF; t 6 decimals, θ0 10 decimals."""
    if unit not in ("deg", "rad"):
        raise ValueError("unit must be 'deg' or 'rad'")
    v = np.degrees(theta0_rad) if unit == "deg" else np.asarray(theta0_rad, dtype=np.float64)
    body = _text_table([np.asarray(t_s, dtype=np.float64), v], ["%.6f", "%.10f"], ",", "\n")
    _write_text(path, f"t,theta0_{unit}\n" + body)


def motor_pct(theta0_rad: np.ndarray, offset_pct: float, gain_pct_per_deg: float, trim_theta0_rad: float) -> np.ndarray:
    """The motor command a flight computer logs for θ0: ``OFFSET + GAIN·(θ0 − θ0_trim)``, % (GAIN in %/deg)."""
    return offset_pct + gain_pct_per_deg * np.degrees(np.asarray(theta0_rad, dtype=np.float64) - trim_theta0_rad)


def write_motor_csv(t_s: np.ndarray, theta0_rad: np.ndarray, offset_pct: float, gain_pct_per_deg: float,
                    trim_theta0_rad: float, path: str | os.PathLike) -> None:
    """A motor-command input log instead of θ0: CSV ``t,motor_pct`` (:func:`motor_pct`), LF."""
    v = motor_pct(theta0_rad, offset_pct, gain_pct_per_deg, trim_theta0_rad)
    body = _text_table([np.asarray(t_s, dtype=np.float64), v], ["%.6f", "%.10f"], ",", "\n")
    _write_text(path, "t,motor_pct\n" + body)


def with_motor_command(flight: Any, offset_pct: float, gain_pct_per_deg: float) -> Any:
    """The flight with its truth saying the input log holds a motor command: the column, the map
    to θ0, and the model's B for the motor input (B_θ0 · dθ0/dmotor, rad per %)."""
    import dataclasses

    truth = dict(flight.truth)
    rad_per_pct = float(np.radians(1.0 / gain_pct_per_deg))
    truth["motor_command"] = {
        "column": "motor_pct", "unit": "%", "offset_pct": offset_pct, "gain_pct_per_deg": gain_pct_per_deg,
        "definition": "motor_pct = offset_pct + gain_pct_per_deg * (theta0 - theta0_trim) [deg]; the actuator "
                      "turns it into theta0, so d_motor_pct = d_theta0 / rad_per_pct",
        "rad_per_pct": rad_per_pct,
        "B_motor": {k: float(v) * rad_per_pct for k, v in _b_column(truth).items()},
    }
    return dataclasses.replace(flight, truth=truth)


def _b_column(truth: dict[str, Any]) -> dict[str, float]:
    """The truth model's θ0 column of B by parameter name (X_theta0, ...)."""
    params = truth.get("model", {}).get("parameters", {})
    return {k: float(v) for k, v in params.items() if k.endswith("_theta0")}


def write_truth_json(flight, path: str | os.PathLike, *, frames: bool = False) -> None:
    """The truth document (``flight.truth``; with ``frames=True`` also the per-frame truth)."""
    from samara_cli.simulate.truthdoc import frames_section

    doc = dict(flight.truth)
    if frames:
        doc["frames"] = frames_section(flight.frames)
    text = json.dumps(doc, allow_nan=False, separators=(",", ":"))
    _write_text(path, text + "\n")
