"""The pose stage: markers table -> pose table (CG position, orientation, quality).

Per frame (DESIGN.md §3.2, issue 5):

1. the weighted least-squares rigid fit of the vehicle's marker model
   (:func:`samara_cli.posefit.fit_rigid_columns`, all frames at once, on two threads: the same
   bits as on one); a frame needs 3 valid,
   non-collinear markers;
2. label swaps: frames whose RMS residual, or whose worst inter-marker distance error against the
   model, exceeds ``swap_check_mm`` are refitted with every permutation of the marker labels
   (m <= 4; the transpositions for more markers) — only those frames. The best permutation is kept
   (``swapped``) when its RMS is at most half the original and within ``residual_threshold_mm``;
3. frames whose RMS residual still exceeds ``residual_threshold_mm`` are invalid;
4. frames with exactly two valid markers: the angle about the line through them, which two
   points leave free, bridged from the full fits around them (between the two brackets for a
   short gap, least squares with a once-per-revolution term over about a revolution on each side
   for a long one), for pairs along the span and gaps up to ``two_marker_max_gap_s``
   (:mod:`samara_cli.posepair`; flagged
   ``two_marker``, ``valid``, ``n_markers = 2``);
5. gaps of at most ``max_gap_frames`` invalid frames, inside one segment and with valid frames on
   both sides, are filled (``filled``, ``valid``): CG linearly in time, orientation by slerp;
   longer gaps stay NaN. A gap is never filled across a segment change.

The CG is ``R c + t`` with ``c`` the vehicle's ``cg`` (body frame). Quaternions are body ->
inertial, sign-continuous along the valid frames. Markers have unit weights (a source's
``<name>.residual`` columns are not used).

Noise model (reported in the summary and used by the velocity stage): with independent marker
noise of standard deviation ``σ`` per axis and unit weights, the linearised rigid fit leaves
``3m - 6`` degrees of freedom in the residuals, so ``E[Σ_i |r_i|²] = (3m - 6) σ²`` and, with
``rms² = Σ|r_i|²/m``, ``E[rms²] = σ² (3m - 6)/m`` (= σ² for 3 markers). The pooled estimate over
the fitted frames is ``σ̂² = Σ_k m_k rms_k² / Σ_k (3 m_k - 6)``. The small-angle rotation error
(body frame) has covariance ``σ² M⁻¹``, ``M = Σ_i (|r_i|² I - r_i r_iᵀ)`` with ``r_i = b_i - b̄``
(centred body points); the CG error ``σ² (I/m + [d]ₓ M⁻¹ [d]ₓᵀ)`` with ``d = c - b̄``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli import posefit
from samara_cli.errors import InputError, StageError
from samara_cli.ingest_inputs import copy_inputs
from samara_cli.parallel import default_workers
from samara_cli.posepair import solve_two_marker_frames
from samara_cli.posequality import (
    distance_errors,
    marker_noise_estimate,
    marker_pairs,
    mismatch_hint,
    noise_model,
    pose_summary,
    two_marker_summary,
)
from samara_cli.quaternion import sign_continuous_soa
from samara_cli.table import Table, stage_table
from samara_cli.vehicle import Vehicle

__all__ = ["MIN_VALID_FRACTION", "PoseParams", "distance_errors", "marker_noise_estimate", "marker_pairs",
           "mismatch_hint", "noise_model", "pose_begin", "pose_stage", "slerp"]

REASON_RESIDUAL = 3
_REASON_NAMES = {posefit.REASON_MISSING: "missing_markers", posefit.REASON_COLLINEAR: "collinear",
                 REASON_RESIDUAL: "residual"}


@dataclass(frozen=True)
class PoseParams:
    """Parameters of the pose stage.

    Attributes
    ----------
    residual_threshold_mm : float
        Frames whose RMS marker residual exceeds this (after swap repair) are invalid, mm.
    max_gap_frames : int
        Longest run of invalid frames that is filled by interpolation (0: never fill).
    swap_check_mm : float
        Frames whose RMS residual or worst inter-marker distance error exceeds this are tried
        with permuted marker labels, mm.
    repair_swaps : bool
        Try label permutations at all.
    min_spread_mm : float
        Valid markers closer than this to a common line make a frame collinear (no pose), mm.
    two_marker_max_gap_s : float
        Frames with only two valid markers are solved (:mod:`samara_cli.posepair`) when the
        full fits before and after them are at most this far apart in time, s (0: never).
    two_marker_max_span_angle_deg : float
        Marker pairs whose body axis is within this angle of the span resolve the free angle by
        bridging it from the full fits around the gap (the span then stays within this angle of
        the pair axis),
        degrees; the other pairs by the CG (``two_marker_cg``).
    two_marker_cg : bool
        Resolve the other pairs by the rotation that puts the vehicle's CG nearest the CG
        bridged from the full fits around the gap; False: leave them invalid.
    two_marker_cg_lever_mm : float
        The CG method needs the CG at least this far from the pair's axis, mm.
    """

    residual_threshold_mm: float = 2.0
    max_gap_frames: int = 3
    swap_check_mm: float = 1.0
    repair_swaps: bool = True
    min_spread_mm: float = 1.0
    two_marker_max_gap_s: float = 0.2
    two_marker_max_span_angle_deg: float = 20.0
    two_marker_cg: bool = True
    two_marker_cg_lever_mm: float = 20.0

    def validate(self) -> None:
        """Raise :class:`InputError` for a nonsensical value."""
        for name in ("residual_threshold_mm", "swap_check_mm", "min_spread_mm", "two_marker_cg_lever_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"pose parameter {name} must be a positive number, not {v!r}")
        if not (np.isfinite(self.two_marker_max_gap_s) and self.two_marker_max_gap_s >= 0):
            raise InputError(f"pose parameter two_marker_max_gap_s must be a number >= 0, not "
                             f"{self.two_marker_max_gap_s!r}")
        if not (0 <= self.two_marker_max_span_angle_deg <= 90):
            raise InputError(f"pose parameter two_marker_max_span_angle_deg must be in [0, 90], not "
                             f"{self.two_marker_max_span_angle_deg!r}")
        if int(self.max_gap_frames) != self.max_gap_frames or self.max_gap_frames < 0:
            raise InputError(f"pose parameter max_gap_frames must be an integer >= 0, not {self.max_gap_frames!r}")


# -- inputs -------------------------------------------------------------------------------------


def marker_columns(markers: Table, names: tuple[str, ...]) -> list[list[np.ndarray]]:
    """``[[x_i, y_i, z_i], ...]`` of the vehicle's markers; InputError naming a missing column."""
    cols = []
    for n in names:
        trip = []
        for c in "xyz":
            key = f"{n}.{c}"
            if key not in markers:
                have = sorted({k.rsplit(".", 1)[0] for k in markers.names if k.endswith(".x")})
                raise InputError(f"markers table has no column {key!r}: the vehicle's markers are "
                                 f"{', '.join(names)}; the table has {', '.join(have) or 'none'}")
            trip.append(np.asarray(markers[key], dtype=np.float64))
        cols.append(trip)
    return cols


# -- geometry helpers ---------------------------------------------------------------------------


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions, vectorised.

    Parameters
    ----------
    q0, q1 : ndarray, shape (n, 4)
    u : ndarray, shape (n,)
        Fraction from ``q0`` (0) to ``q1`` (1).

    Returns
    -------
    ndarray, shape (n, 4)
        Unit quaternions on the shorter arc (``q1`` is sign-aligned with ``q0`` first).
    """
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where((d < 0)[:, None], -q1, q1)
    d = np.clip(np.abs(d), -1.0, 1.0)
    th = np.arccos(d)
    s = np.sin(th)
    small = s < 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(small, 1.0 - u, np.sin((1.0 - u) * th) / s)
        b = np.where(small, u, np.sin(u * th) / s)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# -- swaps and gaps -----------------------------------------------------------------------------


def _permutations(m: int) -> list[tuple[int, ...]]:
    ident = tuple(range(m))
    if m <= 4:
        return [p for p in itertools.permutations(range(m)) if p != ident]
    out = []
    for i, j in marker_pairs(m):
        p = list(ident)
        p[i], p[j] = j, i
        out.append(tuple(p))
    return out


def repair_swaps(body_m, columns, fit: posefit.RigidFit, suspect: np.ndarray, threshold_m: float,
                 min_spread_m: float, track_m: np.ndarray | None = None):
    """Refit the ``suspect`` frames with permuted marker labels; keep improvements.

    Returns
    -------
    perm : ndarray of int64, shape (k, m)
        The label permutation applied to each repaired frame (measured column ``perm[j]`` is model
        marker ``j``).
    frames : ndarray of int64, shape (k,)
        Repaired frame indices.
    sub : posefit.RigidFit
        The fits of those frames (with the permutation applied; ``track_m`` carried).
    """
    idx = np.flatnonzero(suspect)
    m = len(columns)
    if idx.size == 0:
        return np.empty((0, m), np.int64), idx, None
    sub_cols = [[c[idx] for c in trip] for trip in columns]
    best_rms = fit.rms_m[idx].copy()
    best_rms[~np.isfinite(best_rms)] = np.inf
    best_perm = np.full(idx.size, -1)
    perms = _permutations(m)
    fits = []
    for pi, p in enumerate(perms):
        f = posefit.fit_rigid_columns(body_m, [sub_cols[p[j]] for j in range(m)],
                                      min_spread_m=min_spread_m, continuous=False, track_m=track_m)
        fits.append(f)
        better = np.isfinite(f.rms_m) & (f.rms_m <= 0.5 * best_rms) & (f.rms_m <= threshold_m)
        better &= (best_perm < 0) | (f.rms_m < best_rms)
        best_rms = np.where(better, f.rms_m, best_rms)
        best_perm = np.where(better, pi, best_perm)
    keep = best_perm >= 0
    frames = idx[keep]
    bp = best_perm[keep]
    if frames.size == 0:
        return np.empty((0, m), np.int64), frames, None
    sel = np.flatnonzero(keep)
    q = np.empty((frames.size, 4))
    t = np.empty((frames.size, 3))
    res = np.empty((frames.size, m))
    rms = np.empty(frames.size)
    nmk = np.empty(frames.size, np.int64)
    ftrk = fits[0].track_m
    trk = None if track_m is None or ftrk is None else np.empty((frames.size,) + ftrk.shape[1:])
    for pi in np.unique(bp):
        here = bp == pi
        f = fits[pi]
        rows = sel[here]
        q[here], t[here], res[here] = f.quat_wxyz[rows], f.translation_m[rows], f.residual_m[rows]
        rms[here], nmk[here] = f.rms_m[rows], f.n_markers[rows]
        if trk is not None and f.track_m is not None:
            trk[here] = f.track_m[rows]
    sub = posefit.RigidFit(q, t, res, rms, nmk, np.ones(frames.size, bool),
                           np.zeros(frames.size, np.int8), trk)
    return np.array([perms[i] for i in bp], dtype=np.int64).reshape(-1, m), frames, sub


def gap_fill_plan(valid: np.ndarray, segment: np.ndarray, max_gap_frames: int):
    """Which invalid frames can be filled, and from which neighbours.

    A frame is filled when it lies in a run of at most ``max_gap_frames`` invalid frames with a
    valid frame on each side, all in one segment.

    Returns
    -------
    frames, prev, nxt : ndarray of int64, shape (k,)
        The frames to fill, and the valid frame before / after each.
    """
    empty = np.empty(0, np.int64)
    inv = np.flatnonzero(~valid)
    if inv.size == 0 or max_gap_frames <= 0:
        return empty, empty, empty
    vidx = np.flatnonzero(valid)
    if vidx.size == 0:
        return empty, empty, empty
    pos = np.searchsorted(vidx, inv)
    p = vidx[np.clip(pos - 1, 0, None)]
    q = vidx[np.clip(pos, None, vidx.size - 1)]
    ok = (pos > 0) & (pos < vidx.size) & (q - p - 1 <= max_gap_frames)
    ok &= (segment[p] == segment[q]) & (segment[inv] == segment[p])
    return inv[ok], p[ok], q[ok]


# -- the stage ------------------------------------------------------------------------------------


def pose_stage(markers: Table, vehicle: Vehicle, params: PoseParams | None = None) -> Table:
    """Markers table -> pose table (see module docstring; :func:`pose_begin` in two parts).

    Parameters
    ----------
    markers : Table
        ``t`` (s), ``frame``, optional ``segment``, ``<name>.x/.y/.z`` (m, z-up; NaN missing) for
        every vehicle marker, optional ``theta0`` (rad).
    vehicle : Vehicle
    params : PoseParams

    Returns
    -------
    Table
        Stage ``pose``: ``t, frame, segment, x, y, z`` (CG, m), ``qw, qx, qy, qz``, ``rms`` (m),
        ``n_markers``, ``valid``, ``filled``, ``swapped``, ``two_marker``, ``theta0`` (if given),
        ``<name>.res`` (m). The summary counts frames dropped by reason (no full fit), frames
        solved from two markers (``two_marker``), swaps repaired, gaps filled, the RMS
        distribution, distance errors, the marker-noise estimate and the noise model.

    Raises
    ------
    InputError
        A table from another stage, missing columns, time not increasing within a segment.
    StageError
        Not one frame could be fitted, or fewer than :data:`MIN_VALID_FRACTION` of the frames
        have a pose (the message names the marker pair the vehicle file gets most wrong).
    """
    _, finish = pose_begin(markers, vehicle, params)
    return finish()


def pose_begin(markers: Table, vehicle: Vehicle,
               params: PoseParams | None = None) -> tuple[Table, Callable[[], Table]]:
    """:func:`pose_stage` in two parts: the pose table's columns, then its summary.

    Returns
    -------
    columns : Table
        The pose table's columns and units (``meta`` only ``stage``), final: a thread can write
        them while ``finish`` computes the summary (RMS and distance-error percentiles, the
        noise estimate, the spin axis: about a quarter of the stage on a long log).
    finish : callable
        ``finish()`` -> the pose table of :func:`pose_stage`, with the same column arrays
        (read only: neither part changes them). Raises what :func:`pose_stage` raises from
        the summary (a spin axis far off vertical).

    Errors about the frames (none fitted, too few valid) are raised here.
    """
    params = params or PoseParams()
    params.validate()
    if all(c in markers for c in ("rb.x", "rb.qw")):      # a rigid-body log (DESIGN.md §3.1b)
        from samara_cli.rigidpose import rigid_body_pose

        whole = rigid_body_pose(markers, vehicle, params)
        return Table(whole.columns, whole.units, {"stage": "pose"}), lambda: whole
    if markers.stage not in (None, "markers", "ingest"):
        raise InputError(f"this is a {markers.stage} table; pose reads a markers table (from samara ingest)")
    for c in ("t", "frame"):
        if c not in markers:
            raise InputError(f"markers table has no column {c!r} (is it a markers table?)")
    t = np.asarray(markers["t"], dtype=np.float64)
    n = t.shape[0]
    frame = np.asarray(markers["frame"], dtype=np.int64)
    segment = (np.asarray(markers["segment"], dtype=np.int64) if "segment" in markers
               else np.zeros(n, np.int64))
    finite = np.isfinite(t)
    if finite.all():
        bad_t = np.flatnonzero((segment[1:] == segment[:-1]) & ~(np.diff(t) > 0)) + 1
    else:
        bad_t = np.flatnonzero(~finite)
    if bad_t.size:
        k = int(bad_t[0])
        raise InputError("time is not finite and increasing within the segment", where=f"frame {frame[k]}")
    names = tuple(vehicle.marker_names)
    B = np.asarray(vehicle.markers_body_m, dtype=np.float64)
    cols = marker_columns(markers, names)
    thr = params.residual_threshold_mm * 1e-3
    spread = params.min_spread_mm * 1e-3
    cgb = np.asarray(vehicle.cg_body_m, dtype=np.float64)[None, :]
    fit = posefit.fit_rigid_columns(B, cols, min_spread_m=spread, track_m=cgb, workers=default_workers())
    # work on the fit's own contiguous per-component rows, in place
    qs = fit.quat_wxyz.T                                      # (4, n)
    assert fit.track_m is not None
    cgs = fit.track_m.transpose(1, 2, 0)[0]                   # (3, n)
    res, rms, nmk, reason = fit.residual_m, fit.rms_m, fit.n_markers, fit.reason

    derr, worst = distance_errors(B, cols)
    swapped = np.zeros(n, bool)
    if params.repair_swaps:
        check = params.swap_check_mm * 1e-3
        with np.errstate(invalid="ignore"):
            suspect = (nmk >= 3) & ((rms > check) | (worst > check) | (reason == posefit.REASON_COLLINEAR))
        _, rep, sub = repair_swaps(B, cols, fit, suspect, thr, spread, cgb)
        if rep.size:
            qs[:, rep], cgs[:, rep], res[rep] = sub.quat_wxyz.T, sub.track_m[:, 0].T, sub.residual_m
            rms[rep], nmk[rep], reason[rep] = sub.rms_m, sub.n_markers, posefit.REASON_OK
            swapped[rep] = True
    with np.errstate(invalid="ignore"):
        over = np.flatnonzero((reason == posefit.REASON_OK) & ~(rms <= thr))
    reason[over] = REASON_RESIDUAL
    qs[:, over] = np.nan
    cgs[:, over] = np.nan
    fitted = reason == posefit.REASON_OK
    if not fitted.any():
        counts = {v: int(np.sum(reason == k)) for k, v in _REASON_NAMES.items()}
        raise StageError(f"no frame could be fitted (frames without a pose: {counts})"
                         + mismatch_hint(derr, names, params.residual_threshold_mm))
    dropped = {v: int(np.sum(reason == k)) for k, v in _REASON_NAMES.items()}
    two = np.zeros(n, bool)
    cand = np.flatnonzero((nmk == 2) & (reason == posefit.REASON_MISSING))
    two_summary = two_marker_summary(None, names, cand.size, enabled=params.two_marker_max_gap_s > 0)
    if params.two_marker_max_gap_s > 0:   # frames with two valid markers (samara_cli.posepair)
        if cand.size:
            lever = params.two_marker_cg_lever_mm * 1e-3 if params.two_marker_cg else None
            collective = (np.asarray(markers["theta0"], dtype=np.float64) if "theta0" in markers
                          else None)     # the feathering follows it (samara_cli.posepair)
            sol = solve_two_marker_frames(B, cols, t, segment, qs, cgs, fitted, cand, cgb[0], threshold_m=thr,
                                          max_gap_s=float(params.two_marker_max_gap_s),
                                          max_span_angle_deg=float(params.two_marker_max_span_angle_deg),
                                          cg_min_lever_m=lever, collective=collective)
            f2 = sol.frames
            qs[:, f2], cgs[:, f2], res[f2], rms[f2] = sol.quat_wxyz, sol.track_m, sol.residual_m.T, sol.rms_m
            two[f2] = True
            two_summary = two_marker_summary(sol, names, cand.size)
    if swapped.any() or over.size or two.any():   # the fit's chain of signs was broken: chain again
        sign_continuous_soa(qs, fitted | two)

    f, p, nx = gap_fill_plan(fitted | two, segment, int(params.max_gap_frames))
    fill = np.zeros(n, bool)
    if f.size:   # slerp keeps the sign of the frame before: the chain stays continuous
        fill[f] = True
        u = (t[f] - t[p]) / (t[nx] - t[p])
        cgs[:, f] = cgs[:, p] + u * (cgs[:, nx] - cgs[:, p])
        qs[:, f] = slerp(qs[:, p].T, qs[:, nx].T, u).T
    valid = fitted | two | fill
    if valid.sum() < MIN_VALID_FRACTION * n:   # fail here, naming the cause, not later in velocity
        raise StageError(f"only {int(valid.sum())} of {n} frames have a pose (dropped: {dropped})"
                         + mismatch_hint(derr, names, params.residual_threshold_mm))
    n_gaps = int(np.sum(fill[1:] & ~fill[:-1]) + (fill[0] if n else 0))

    columns = {"t": t, "frame": frame, "segment": segment,
               "x": cgs[0], "y": cgs[1], "z": cgs[2],
               "qw": qs[0], "qx": qs[1], "qy": qs[2], "qz": qs[3],
               "rms": rms, "n_markers": nmk, "valid": valid, "filled": fill, "swapped": swapped,
               "two_marker": two}
    units = {"t": "s", "x": "m", "y": "m", "z": "m", "rms": "m"}
    in_summary: dict[str, Any] = {}
    copy_inputs(markers, columns, units, in_summary)       # every input channel (DESIGN.md §3.1d)
    for i, name in enumerate(names):
        columns[f"{name}.res"] = res[:, i]
        units[f"{name}.res"] = "m"
    out = Table(columns, units, {"stage": "pose"})   # read-only views: the summary changes nothing
    up = str(markers.summary.get("up_axis", "z"))

    def finish() -> Table:
        summary = pose_summary(fit, names, out["rms"], out["n_markers"], fitted, out["valid"], out["filled"],
                               n_gaps, out["swapped"], dropped, derr, vehicle, params)
        if valid.sum() >= 2:  # mean spin axis (body axes), implied β0; > 30° off vertical = a wrong --up
            from samara_cli.rigidpose import spin_axis_summary

            summary.update(spin_axis_summary(qs.T, up))          # reads the rows only
        summary["two_marker"] = two_summary
        summary.update(in_summary)
        return stage_table("pose", out.columns, out.units, parameters=params, summary=summary)

    return out, finish


#: fewer valid frames than this fraction fail the stage (StageError naming the worst marker pair)
MIN_VALID_FRACTION = 0.1
