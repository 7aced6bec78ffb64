"""Stage ``ingest`` for rigid-body pose logs (DESIGN.md §3.1b): a
:class:`~samara_cli.formats.rigidbody.RigidBodyLog` -> the markers artifact holding the rigid
body: ``t, frame, segment, rb.x, rb.y, rb.z`` (m, z-up world), ``rb.qw, rb.qx, rb.qy, rb.qz``
(Hamilton, unit, tracker body → world, sign-continuous), ``rb.error`` (m) where the source gives
one, ``theta0`` where an input log was given.

Only the world side is rotated for a y-up (or x-up) source: ``R_zup = R_up · R_file`` with
``R_up`` the rotation of :func:`samara_cli.ingest.to_z_up`; the tracker's body axes are left as
they are (the vehicle file's ``[rigid_body]`` section maps them to the body frame in ``pose``).
Time: the clock of :mod:`samara_cli.clock` (duplicates = the same pose again).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from samara_cli.clock import ClockOptions, duplicate_rows, repair_clock
from samara_cli.errors import FormatError
from samara_cli.formats.common import usable_rate
from samara_cli.formats.rigidbody import RigidBodyLog
from samara_cli.ingest import X_UP_ROTATION, Y_UP_ROTATION, IngestParameters, to_z_up, up_axis_source
from samara_cli.ingest_inputs import attach_inputs
from samara_cli.table import Table, stage_table

#: world rotation to z-up as a quaternion, per source up axis
UP_QUATERNION = {"z": np.array([1.0, 0.0, 0.0, 0.0]),
                 "y": np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]),        # +90° about x
                 "x": np.array([0.5, 0.5, 0.5, 0.5])}                                    # (x,y,z) = (Y,Z,X)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive finite quaternions have a non-negative dot product (the
    first finite one with w ≥ 0); NaN rows pass the chain on."""
    q = np.array(q, dtype=np.float64, copy=True)
    ok = np.isfinite(q).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return q
    qq = q[idx]
    dots = np.einsum("ij,ij->i", qq[1:], qq[:-1])
    flips = np.concatenate([[qq[0, 0] < 0], dots < 0])
    sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)
    q[idx] = qq * sign[:, None]
    return q


def ingest_rigid_body(rb: RigidBodyLog, params: IngestParameters = IngestParameters(), control: Any = None,
                      path: str | None = None) -> Table:
    """Build the markers artifact of a rigid-body log (module docstring)."""
    n = rb.n_frames
    if n == 0:
        raise FormatError("no data frames", path)
    pos = np.asarray(rb.position_m, dtype=np.float64)
    q = np.asarray(rb.quat_wxyz, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1)
    bad = np.isfinite(norm) & (np.abs(norm - 1.0) > 1e-3)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FormatError(f"quaternion of norm {norm[i]:.6g} (not a unit quaternion: is the column order "
                          "qw, qx, qy, qz?)", path, f"frame {int(rb.frame[i])}")
    missing = ~(np.isfinite(pos).all(axis=1) & np.isfinite(q).all(axis=1)) | (norm == 0)
    pos = np.where(missing[:, None], np.nan, pos)
    q = np.where(missing[:, None], np.nan, q / np.where(norm > 0, norm, 1.0)[:, None])
    dup = duplicate_rows(np.concatenate([pos, q], axis=1))
    counter = bool(rb.frame_counter)
    if counter:
        dup &= np.concatenate([[False], np.diff(rb.frame) == 0])
    clock = repair_clock(np.asarray(rb.t_s, dtype=np.float64), rb.frame if counter else None, rb.rate_hz, dup,
                         ClockOptions(params.clock, params.gap_factor), path)
    keep = clock.keep
    pos, q, missing = pos[keep], q[keep], missing[keep]
    err = np.asarray(rb.error_m, dtype=np.float64)[keep] if rb.error_m is not None else None
    frame = np.asarray(rb.frame, dtype=np.int64)[keep] if counter else clock.index + int(rb.frame[0])
    up = params.up or rb.up_axis
    pos = to_z_up(pos, up)
    q = sign_continuous(quat_mul(UP_QUATERNION[up][None], q))
    t = clock.t_s - clock.t_s[0]
    cols: dict[str, np.ndarray] = {"t": t, "frame": frame, "segment": clock.segment}
    units = {"t": "s", "frame": "", "segment": ""}
    for i, k in enumerate("xyz"):
        cols[f"rb.{k}"] = np.ascontiguousarray(pos[:, i])
        units[f"rb.{k}"] = "m"
    for i, k in enumerate(("qw", "qx", "qy", "qz")):
        cols[f"rb.{k}"] = np.ascontiguousarray(q[:, i])
        units[f"rb.{k}"] = ""
    if err is not None:
        cols["rb.error"] = np.where(missing, np.nan, err)
        units["rb.error"] = "m"
    warnings = list(rb.meta.get("warnings", []))
    summary: dict[str, Any] = {
        "format": rb.meta.get("format"), "format_version": rb.meta.get("format_version"),
        "source_units": rb.meta.get("length_unit"), "source_axes": rb.meta.get("axes", f"{rb.up_axis}-up"),
        "up_axis": up, "up_axis_source": up_axis_source(rb.meta, params.up), "rotation": {"z": "none", "y": Y_UP_ROTATION, "x": X_UP_ROTATION}[up] + " (world side only)",
        "frames": int(t.size), "duration_s": float(t[-1]),
        "rate_hz": usable_rate(rb.rate_hz) or (1.0 / clock.period_s if clock.period_s else None),
        "rigid_body": rb.name, "rigid_bodies_found": list(rb.names_found),
        "missing": float(missing.mean()), "n_markers": 0, "markers": {},
        "segments": int(clock.segment[-1]) + 1, "breaks": clock.breaks, "clock": clock.summary,
    }
    if clock.summary.get("duplicates_dropped"):
        warnings.append(f"{clock.summary['duplicates_dropped']} exact duplicate sample(s) dropped")
    if clock.breaks:
        warnings.append(f"{len(clock.breaks)} break(s) in the log; segments {summary['segments']}")
    summary["warnings"] = warnings
    if control is not None:   # input channels held onto the frames, flight cropped to their log
        attach_inputs(cols, units, summary, control, params.input_delay_s, params.crop_to_inputs,
                      float(clock.t_s[0]), path)
    params = dataclasses.replace(params)
    return stage_table("markers", cols, units, parameters=params, summary=summary)
