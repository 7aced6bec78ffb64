"""Stage ``pose`` for rigid-body logs (DESIGN.md §3.1b): the markers artifact's ``rb.*`` columns
and the vehicle's ``[rigid_body]`` section -> the pose table of §3.2.

With ``R_tb`` (tracker -> body coordinates) and ``c_t`` (tracker origin -> CG, tracker axes)::

    R_wb = R_wt · R_tbᵀ,      p_cg = p_origin + R_wt · c_t.

``rms`` is ``rb.error`` (NaN without one), ``n_markers = -1`` (unknown), ``valid`` = pose finite.

``origin_to_cg = "estimate"`` (:func:`estimate_origin_to_cg`): the CG is the body-fixed point
whose inertial path has the least once-per-revolution content. Over windows of two revolutions
the CG path is smooth (a quartic in time fits it to ~0.1 µm), while an off-axis point adds a circle at
Ω. With ``c = B·u`` (``B`` = two unit vectors normal to the mean spin axis ``a`` and ``a``
itself, tracker axes) least squares of ``(I − H)(p_origin + R_wt c) = 0``, ``H`` the projection
on a quartic in time per window of two revolutions, gives ``u``. The axial component is observable only through the
once-per-revolution tilt of the body against the spin axis (flapping, β1s/β1c): when the
normal matrix shows it is not (condition number above 10⁶ or axial s.e. above 5 mm) it is
taken as given (``origin_to_cg_axial``, default 0) and only the two normal components are
estimated. Standard errors: the cluster-robust (sandwich) covariance with the windows as
clusters, not the formal covariance (the residuals are far from white); measured coverage of
±2 s.e.: 95 % over 100 simulated flights (0.2 mm position, 0.5 mrad attitude noise). Note: taking
the axial component as given when flapping is present biases the normal components by about
the axial error times the flap amplitude (simulated: 1.2 mm for 5.7 mm axial at β1 ≈ 0.1 rad).

The summary reports the mean spin axis in body axes (the mean direction of the body angular
velocity, oriented up) and the coning it implies, ``β0 = asin(a_b · x_b)``: a tracker frame set
a few degrees off the span shows up there. A mean spin axis more than 30° off the vertical is an
error naming the axis the data spins about and the ``--up`` value that fixes it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from samara_cli.consistency import spin_sense_warning
from samara_cli.errors import ConfigError, StageError
from samara_cli.ingest_inputs import copy_inputs
from samara_cli.table import Table, stage_table
from samara_cli.vehicle import RigidBodyFrame, Vehicle, rotation_quaternion

RB_COLUMNS = ("rb.x", "rb.y", "rb.z", "rb.qw", "rb.qx", "rb.qy", "rb.qz")
MAX_TILT_DEG = 30.0
#: the CG path over one revolution: a polynomial of this degree in time (a quartic leaves ~0.1 µm
#: of a 1.5 m turn radius at 8 rev/s)
POLY_DEGREE = 4
#: revolutions per window (two: a quartic barely absorbs the two once-per-revolution cycles)
REVS_PER_WINDOW = 2


def is_rigid_body_table(markers: Table) -> bool:
    """Whether a markers artifact holds a rigid body (``rb.*`` columns) rather than markers."""
    return all(c in markers for c in RB_COLUMNS)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) v`` for (n, 4) quaternions and (n, 3) or (3,) vectors.

    ``v + w t + u × t`` with ``t = 2 u × v`` (``w``, ``u`` the scalar and vector parts), formed
    component by component (the products of ``np.cross``, without its copies)."""
    q = np.asarray(q, dtype=np.float64)
    w = q[:, 0]
    u = [q[:, 1], q[:, 2], q[:, 3]]
    vb = np.broadcast_to(np.asarray(v, dtype=np.float64), (q.shape[0], 3))
    vv = [vb[:, 0], vb[:, 1], vb[:, 2]]
    t = [2.0 * c for c in _cross(u, vv)]
    ut = _cross(u, t)
    out = np.empty((q.shape[0], 3))
    for i in range(3):
        x = w * t[i]
        x += vv[i]
        x += ut[i]
        out[:, i] = x
    return out


#: frames per chunk of :func:`spin_axis` (its temporaries stay a few MB on a one-hour log)
SPIN_AXIS_CHUNK = 1 << 16


def spin_axis(q_wb: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean spin axis from consecutive orientations.

    For consecutive valid poses ``a``, ``b`` the body-frame increment is ``r = a* ⊗ b`` (sign
    chosen with ``r_w >= 0``), its vector part ``w_b`` a body-axis direction of the angular
    velocity and ``w_w = R(a) w_b`` the same in world axes; the axes are the means of ``w_b``
    and ``w_w`` over the log. Computed per component on the quaternion rows (each an (n,)
    array; a transposed (4, n) array gives contiguous rows), chunk by chunk.

    Parameters
    ----------
    q_wb : ndarray, shape (n, 4)
        Body -> world quaternions (w, x, y, z); rows with a NaN are skipped.

    Returns
    -------
    axis_body : ndarray, shape (3,)
        Mean direction of the body angular velocity in body axes, oriented so that it points
        up in the world.
    axis_world : ndarray, shape (3,)
        The same in world axes.
    sense : float
        +1 counter-clockwise seen from above, −1 clockwise.
    """
    n = max(len(q_wb) - 1, 0)
    sw, sb, snorm, count = np.zeros(3), np.zeros(3), 0.0, 0
    rows = [q_wb[:, i] for i in range(4)]
    finite = np.isfinite(rows[0])
    for r in rows[1:]:
        finite &= np.isfinite(r)
    for c0 in range(0, n, SPIN_AXIS_CHUNK):   # over chunks of frames (bounded temporaries)
        c1 = min(c0 + SPIN_AXIS_CHUNK, n)
        ok = finite[c0:c1] & finite[c0 + 1:c1 + 1]
        a = [r[c0:c1] for r in rows]
        b = [r[c0 + 1:c1 + 1] for r in rows]
        k = int(np.count_nonzero(ok))
        if k == 0:
            continue
        if k < ok.size:
            a, b = [x[ok] for x in a], [x[ok] for x in b]
        w_body, w_world = _increments(a, b)
        sw += [np.cumsum(x)[-1] for x in w_world]        # sequential sums (those of a (k, 3) axis-0 sum)
        sb += [np.cumsum(x)[-1] for x in w_body]
        nrm = w_world[0] * w_world[0]
        nrm += w_world[1] * w_world[1]
        nrm += w_world[2] * w_world[2]
        snorm += float(np.sqrt(nrm, out=nrm).sum())
        count += k
    if count == 0:
        raise StageError("no two consecutive valid poses: the spin axis is unknown")
    mw = sw / count
    if not np.linalg.norm(mw) > max(1e-9, 0.5 * snorm / count):
        raise ValueError("no steady rotation")
    sense = 1.0 if mw[2] >= 0 else -1.0                   # up-oriented axis: flip by the spin sense
    axis_world = mw * sense / np.linalg.norm(mw)
    mb = sb / count * sense
    return mb / np.linalg.norm(mb), axis_world, sense


def _cross(u: list[np.ndarray], v: list[np.ndarray]) -> list[np.ndarray]:
    """``u × v`` of vectors given as three component arrays (the products of ``np.cross``)."""
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def _increments(a: list[np.ndarray], b: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Body-frame increments ``r = a* ⊗ b`` (``r_w >= 0``) of quaternions given as four
    component arrays: their vector parts in body axes and rotated by ``a`` to world axes
    (:func:`quat_mul` and :func:`rotate`, component by component)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    cx, cy, cz = -ax, -ay, -az                             # the conjugate's vector part
    rw = aw * bw - cx * bx - cy * by - cz * bz
    sgn = np.where(rw < 0, -1.0, 1.0)
    rx = (aw * bx + cx * bw + cy * bz - cz * by) * sgn
    ry = (aw * by - cx * bz + cy * bw + cz * bx) * sgn
    rz = (aw * bz + cx * by - cy * bx + cz * bw) * sgn
    v = [rx, ry, rz]
    u = [ax, ay, az]
    t = [2.0 * c for c in _cross(u, v)]
    ut = _cross(u, t)
    return v, [v[i] + aw * t[i] + ut[i] for i in range(3)]


def spin_axis_summary(q_wb: np.ndarray, up: str) -> dict[str, Any]:
    """The pose summary's spin-axis entries; an error when the axis is > 30° off vertical.

    Parameters
    ----------
    q_wb : ndarray, shape (n, 4)
        Body -> world quaternions (NaN rows skipped).
    up : str
        The up axis the log was ingested with (for the ``--up`` hint).

    Returns ``spin_axis_body`` None when the log shows no steady rotation.

    Raises
    ------
    StageError
        The mean spin axis is more than 30° off the vertical: the message names the world axis
        the data spins about and the ``--up`` value that fixes it.
    """
    try:
        axis_b, axis_w, sense = spin_axis(q_wb)
    except ValueError:
        return {"spin_axis_body": None, "spin_axis_note": "no steady rotation: the spin axis is not defined"}
    tilt = float(np.degrees(np.arccos(np.clip(axis_w[2], -1.0, 1.0))))
    if tilt > MAX_TILT_DEG:
        k = int(np.argmax(np.abs(axis_w[:2])))
        hint = {("z", 1): "--up y", ("y", 1): "--up z", ("z", 0): "--up x", ("x", 0): "--up z"}.get(
            (up, k), "the --up of the source")
        raise StageError(f"the vehicle spins about the world {'xy'[k]} axis ({tilt:.0f}° off vertical): the "
                         f"source's vertical axis is wrong (ingested as {up}-up); ingest again with {hint}")
    return {"spin_axis_body": axis_b.tolist(), "spin_axis_world": axis_w.tolist(), "spin_axis_tilt_deg": tilt,
            "spin_sense": "ccw" if sense > 0 else "cw",
            "implied_beta0_rad": float(np.arcsin(np.clip(axis_b[0], -1.0, 1.0)))}


def estimate_origin_to_cg(t: np.ndarray, p_o: np.ndarray, q_wt: np.ndarray, axis_t: np.ndarray, axial_m: float,
                          period_s: float) -> dict[str, Any]:
    """The tracker origin -> CG vector from the once-per-revolution content (module docstring).

    All three components are estimated when the flight makes them observable (flapping tilts the
    body against the spin axis once per revolution, which exposes the axial component): the
    summed normal matrix is well conditioned and the axial standard error below 5 mm. Otherwise
    only the two components normal to the mean spin axis are, the axial one taken as ``axial_m``.
    Standard errors: cluster-robust (sandwich) covariance with the windows (two revolutions)
    as clusters, not the formal covariance (the residuals are far from white).

    Returns
    -------
    dict
        ``estimated_m`` (tracker axes), ``basis`` (e1, e2, spin axis, tracker axes), ``se_m``
        (along the basis; axial NaN when given), ``axial`` ("estimated" or "given"),
        ``windows``.
    """
    a = axis_t / np.linalg.norm(axis_t)
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    basis = np.stack([e1, e2, a], axis=1)                            # (3, 3), columns
    ok = np.isfinite(p_o).all(axis=1) & np.isfinite(q_wt).all(axis=1)
    dt = float(np.median(np.diff(t)))
    w = max(16, int(round(REVS_PER_WINDOW * period_s / dt)))
    nwin = ok.size // w
    idx = np.arange(nwin * w).reshape(nwin, w)
    idx = idx[ok[idx].all(axis=1)] if nwin else idx
    if idx.shape[0] < 6:
        raise StageError("origin_to_cg = \"estimate\" needs at least 12 revolutions without a missing pose")
    tt = t[idx] - t[idx].mean(axis=1, keepdims=True)
    tn = tt / max(float(np.abs(tt).max()), 1e-12)
    Qb, _ = np.linalg.qr(np.stack([tn**k for k in range(POLY_DEGREE + 1)], axis=2))   # polynomial basis per window

    def resid(x: np.ndarray) -> np.ndarray:                           # (I - H) x per window
        return x - Qb @ (np.swapaxes(Qb, 1, 2) @ x)

    R = np.stack([rotate(q_wt[idx].reshape(-1, 4), np.tile(col, (idx.size, 1))).reshape(idx.shape + (3,))
                  for col in basis.T], axis=3)                        # (W, w, 3 world, 3 basis)
    Ar = resid(R.reshape(R.shape[0], w, 9)).reshape(R.shape)
    yr = resid(p_o[idx])
    N = np.einsum("kiaj,kial->kjl", Ar, Ar)
    g = -np.einsum("kiaj,kia->kj", Ar, yr)
    nb = max(3, idx.shape[0])
    blocks = np.array_split(np.arange(idx.shape[0]), nb)

    def solve(cols: list[int], fixed: float | None) -> tuple[np.ndarray, np.ndarray]:
        Ns, gs = N[:, cols][:, :, cols], g[:, cols]
        if fixed is not None:
            gs = gs - N[:, cols, 2] * fixed
        Ninv = np.linalg.inv(Ns.sum(axis=0))
        u = Ninv @ gs.sum(axis=0)
        # cluster-robust (sandwich) covariance, blocks as clusters: scores g_b − N_b u
        sc = np.array([gs[b].sum(axis=0) - Ns[b].sum(axis=0) @ u for b in blocks])
        cov = Ninv @ (sc.T @ sc) @ Ninv * (len(blocks) / (len(blocks) - 1))
        return u, np.sqrt(np.diag(cov))

    u3, se3 = solve([0, 1, 2], None)
    if np.linalg.cond(N.sum(axis=0)) < 1e6 and se3[2] < 5e-3:
        coef, se, mode = u3, se3, "estimated"
    else:
        u2, se2 = solve([0, 1], axial_m)
        coef, se, mode = np.array([u2[0], u2[1], axial_m]), np.array([se2[0], se2[1], np.nan]), "given"
    return {"estimated_m": (basis @ coef).tolist(), "basis": basis.T.tolist(), "se_m": se.tolist(),
            "axial": mode, "axial_m": float(coef[2]), "windows": int(idx.shape[0])}


def rigid_body_pose(markers: Table, vehicle: Vehicle, params: Any = None) -> Table:
    """Markers artifact with ``rb.*`` columns -> pose table (module docstring).

    Raises
    ------
    ConfigError
        The vehicle has no ``[rigid_body]`` section.
    StageError
        No valid pose; the mean spin axis more than 30° off the vertical.
    """
    rb: RigidBodyFrame | None = vehicle.rigid_body
    if rb is None:
        raise ConfigError("the log holds a rigid body, not markers: the vehicle file needs a [rigid_body] "
                          "section (span_axis, leading_edge_axis, origin_to_cg)", vehicle.path)
    t = np.asarray(markers["t"], dtype=np.float64)
    n = t.size
    frame = np.asarray(markers["frame"], dtype=np.int64)
    segment = np.asarray(markers["segment"], dtype=np.int64) if "segment" in markers else np.zeros(n, np.int64)
    p_o = np.stack([np.asarray(markers[c], dtype=np.float64) for c in RB_COLUMNS[:3]], axis=1)
    q_wt = np.stack([np.asarray(markers[c], dtype=np.float64) for c in RB_COLUMNS[3:]], axis=1)
    q_tb = np.array(rotation_quaternion(rb.rotation_tb))
    q_bt = q_tb * np.array([1.0, -1.0, -1.0, -1.0])
    q_wb = quat_mul(q_wt, q_bt[None])
    summary: dict[str, Any] = {"source": "rigid body", "rigid_body": markers.summary.get("rigid_body"),
                               **spin_axis_summary(q_wb, str(markers.summary.get("up_axis", "z"))),
                               "tracker_to_body": [float(v) for v in q_tb]}
    if summary["spin_axis_body"] is None:
        raise StageError("the rigid body shows no steady rotation: not a spinning samara")
    axis_b = np.asarray(summary["spin_axis_body"])
    e_s = rotate(q_wb, np.array([1.0, 0.0, 0.0]))
    ok = np.isfinite(e_s).all(axis=1)
    psi = np.unwrap(np.arctan2(e_s[ok, 1], e_s[ok, 0]))
    rate = abs(float((psi[-1] - psi[0]) / (t[ok][-1] - t[ok][0])))
    # DESIGN.md §4: the spin sense of the orientation against the circle the tracker origin (an
    # off-axis point, from the positions alone) traces
    sense_check = spin_sense_warning(t, p_o, 2 * np.pi / rate, 1.0 if summary["spin_sense"] == "ccw" else -1.0,
                                     "tracker origin")
    summary["spin_sense_check"] = {k: v for k, v in sense_check.items() if k != "warning"}
    if rb.origin_to_cg_m is None:
        a_t = rb.rotation_tb.T @ axis_b
        est = estimate_origin_to_cg(t, p_o, q_wt, a_t, rb.axial_m, 2 * np.pi / rate)
        c_t = np.asarray(est["estimated_m"])
        est["note"] = ("all three components estimated: flapping makes the axial one observable"
                       if est["axial"] == "estimated" else
                       "the component along the mean spin axis is not observable in this flight: taken as "
                       "given (origin_to_cg_axial)")
        summary["origin_to_cg"] = est
    else:
        c_t = rb.origin_to_cg_m
        summary["origin_to_cg"] = {"given_m": [float(v) for v in c_t]}
    cg = p_o + rotate(q_wt, c_t)
    valid = np.isfinite(cg).all(axis=1) & np.isfinite(q_wb).all(axis=1)
    rms = np.asarray(markers["rb.error"], dtype=np.float64) if "rb.error" in markers else np.full(n, np.nan)
    columns: dict[str, np.ndarray] = {
        "t": t, "frame": frame, "segment": segment, "x": cg[:, 0].copy(), "y": cg[:, 1].copy(), "z": cg[:, 2].copy(),
        "qw": q_wb[:, 0].copy(), "qx": q_wb[:, 1].copy(), "qy": q_wb[:, 2].copy(), "qz": q_wb[:, 3].copy(),
        "rms": rms, "n_markers": np.full(n, -1, dtype=np.int64), "valid": valid,
        "filled": np.zeros(n, bool), "swapped": np.zeros(n, bool), "two_marker": np.zeros(n, bool)}
    units = {"t": "s", "x": "m", "y": "m", "z": "m", "rms": "m"}
    copy_inputs(markers, columns, units, summary)      # every input channel (DESIGN.md §3.1d)
    summary["frames"] = n
    summary["valid"] = int(valid.sum())
    summary["warnings"] = [sense_check["warning"]] if sense_check["warning"] else []
    return stage_table("pose", columns, units, parameters={"vehicle": vehicle.name,
                                                          "rigid_body": rb.to_dict()}, summary=summary)
