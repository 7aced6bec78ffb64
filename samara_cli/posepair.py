"""Pose from two markers: the one rotation two points leave free, bridged from the neighbours.

Two visible markers ``i, j`` fix the position and every rotation of the body except the angle
``φ`` about the line through them. This module resolves ``φ`` for frames of the pose stage
(:func:`samara_cli.pose.pose_stage`) that have exactly two valid markers, from the nearest frames
before and after that have a full (three-marker or more) fit, all arrays, no loop over frames.

Geometry. Body side, per pair: the unit axis ``a_b = (b_j - b_i)/|b_j - b_i|``, the missing
marker's direction about it ``u_b`` (the component of ``b_k - b_i`` normal to ``a_b``,
normalised; ``k`` the first marker not in the pair) and ``c_b = a_b × u_b``. Inertial side, per
frame: the measured pair axis ``a`` and the reference ``v``, the vertical ``ẑ`` projected normal
to ``a`` (normalised), ``w = a × v``; ``φ`` is the angle of ``u = R u_b`` from ``v`` about ``a``.
Given ``φ``: ``u = cos φ v + sin φ w`` and ``R = [a, u, a × u] [a_b, u_b, c_b]ᵀ``; the
translation puts the pair's body midpoint on the measured one (each marker's residual is then
half the measured-minus-model distance).

Two ways to get ``φ``, by the pair's angle ``α`` to the span (body x):

* **angle** (``α <= max_span_angle_deg``): from ``φ`` of the full fits (each from its own ``R``
  and ``a = R a_b``). An error ``δφ`` tilts the span ``e_s = R[:, 0]`` by at most ``sin α · δφ``
  (the span stays on a cone of half-angle ``α`` about the pair axis): ψ_w and β = asin(e_s,z)
  within that factor of ``δφ`` (the default vehicle: root-tip_le 8.0°, root-tip_te 14.0°,
  factors 0.14 and 0.24). On a spinning wing ``φ`` is the feathering (pitch) angle, which only
  the collective changes, plus a part once per revolution: the axis is ``α`` off the span, so
  the tip-path plane's tilt (β1c, β1s: 0.03-0.1 rad) shows in ``φ`` as a sinusoid in the wing
  azimuth of about ``sin α`` times that.
* **CG** (the other pairs, e.g. the two tips, 81°: there ``φ`` *is* the flap angle, and
  interpolating it would interpolate β): the ``φ`` that puts the body's CG nearest to the CG
  bridged across the gap. In the pair's frame the CG is ``(α_c, β_c, γ_c)``; it lands at
  ``mid + α_c a + cos φ (β_c v + γ_c w) + sin φ (β_c w - γ_c v)``, so
  ``φ = atan2(g·(β_c w - γ_c v), g·(β_c v + γ_c w))`` with ``g`` the bridged CG minus
  ``mid + α_c a``. Used when the CG is at least ``cg_min_lever_m`` from the pair axis, and only
  where the bridged CG lies within ``threshold_m`` of the circle the pair allows.

Bridging (``φ`` or the CG across a gap between two full fits): a gap shorter than
``short_gap_revs`` of a revolution (the spin rate from the pair line's azimuth at the brackets)
is bridged from its two brackets only: ``φ`` linearly in time (the short way round), the CG by a
cubic Hermite (end velocities from one-sided differences over ``velocity_lag_s`` of full fits
outside the gap). A longer gap (a burst hides a marker for about half a revolution) is fitted by
least squares on the full fits within ``window_revs`` revolutions before and after it
(:mod:`samara_cli.posewindow`): ``φ`` on ``[1, τ, sin ψ, cos ψ]``, the CG per coordinate on
``[1, τ, τ², τ³, sin ψ, cos ψ]`` (the helix's curvature and jerk; the once-per-revolution orbit
of a CG not exactly on the spin axis, e.g. misplaced in the vehicle file), ψ the visible pair
line's azimuth, which the gap frames measure; given the logged collective θ0 (``collective``), ``φ``
has θ0 as one more regressor (the feathering follows it) and the CG its double time integral (the
CG's acceleration follows it). Linear interpolation misses the once-per-revolution
part by an error that is the same over the whole gap and so does not average out over a
revolution (3-5 mrad in β0, β1c, β1s of the revolution, 5 times the normal scatter, on a sample
flight). A long gap whose window holds, on either side, fewer than
:data:`samara_cli.posewindow.MIN_SIDE_FRACTION` of the full fits a complete side would, or whose
fit is ill-conditioned, is not solved (reason ``window``).

Frames are solved only when the bracketing full fits are at most ``max_gap_s`` apart in one
segment, the measured pair distance matches the model within ``threshold_m`` (RMS), and the
pair axis is at least :data:`MIN_TILT_DEG` from the vertical (for the angle method at the
brackets too: the reference must be defined).

Known limit: a label swap of the two visible markers is not detected (their distance is the same
either way; the three-marker swap repair needs a third marker).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from samara_cli.posewindow import axis_at, design, fit_windows, half_width_s, spin_rate, windows
from samara_cli.quaternion import matrix_t_soa

#: smallest angle between a pair axis and the vertical for the reference direction, degrees
MIN_TILT_DEG = 20.0

#: how a frame was solved (``PairSolve.method``): angle interpolated / CG interpolated
METHOD_ANGLE = 0
METHOD_CG = 1
#: time over which the CG's velocity at a bracket is differenced (CG method), s
VELOCITY_LAG_S = 0.01

#: reasons a two-marker frame is not solved (summary keys)
NOT_SOLVED = ("pair_not_accepted", "no_bracket", "gap_too_long", "window", "distance", "near_vertical")
#: full fits used on each side of a long gap, revolutions
WINDOW_REVS = 1.0
#: gaps up to this fraction of a revolution are bridged between their two brackets only
SHORT_GAP_REVS = 0.1
#: polynomial order (terms) in time of the CG's window fit (cubic: the helix's jerk)
CG_POLY = 4


@dataclass(frozen=True)
class PairSolve:
    """Two-marker frames solved by :func:`solve_two_marker_frames`.

    Attributes
    ----------
    frames : ndarray of int64, shape (k,)
        Solved frame indices.
    quat_wxyz : ndarray, shape (4, k)
        Body -> inertial unit quaternions (w, x, y, z) as rows (signs not chained).
    track_m : ndarray, shape (3, k)
        The tracked body point (the CG) in the inertial frame, m.
    residual_m : ndarray, shape (m, k)
        Per-marker residual, m (NaN for the missing markers).
    rms_m : ndarray, shape (k,)
        RMS residual of the two visible markers, m.
    gap_s : ndarray, shape (k,)
        Time between the bracketing fully fitted frames, s.
    pair : ndarray of int64, shape (k,)
        Index of the solved pair in :func:`samara_cli.posequality.marker_pairs` order.
    method : ndarray of int8, shape (k,)
        :data:`METHOD_ANGLE` or :data:`METHOD_CG`.
    not_solved : dict
        Two-marker frames left without a pose, by reason (:data:`NOT_SOLVED`).
    """

    frames: np.ndarray
    quat_wxyz: np.ndarray
    track_m: np.ndarray
    residual_m: np.ndarray
    rms_m: np.ndarray
    gap_s: np.ndarray
    pair: np.ndarray
    method: np.ndarray
    not_solved: dict[str, int]


def span_angle_deg(body_m: np.ndarray, i: int, j: int) -> float:
    """Angle between the body axis of markers ``i -> j`` and the span (body x), degrees, in [0, 90]."""
    d = np.asarray(body_m[j], float) - np.asarray(body_m[i], float)
    c = abs(float(d[0])) / float(np.linalg.norm(d))
    return math.degrees(math.acos(min(c, 1.0)))


def pair_frame(body_m: np.ndarray, i: int, j: int) -> np.ndarray | None:
    """Body frame ``[a_b, u_b, c_b]`` (columns) of pair ``i, j``; None when every other marker is
    on the pair's line (or the pair coincides)."""
    B = np.asarray(body_m, float)
    d = B[j] - B[i]
    L = float(np.linalg.norm(d))
    if not L > 0:
        return None
    a = d / L
    for k in range(B.shape[0]):
        if k in (i, j):
            continue
        r = B[k] - B[i]
        u = r - (r @ a) * a
        nu = float(np.linalg.norm(u))
        if nu > 1e-6 * L:
            u = u / nu
            return np.column_stack([a, u, np.cross(a, u)])
    return None


def quat_from_matrix_soa(R: Sequence[Sequence[np.ndarray]]) -> np.ndarray:
    """Unit quaternions (4, k) of rotation matrices given as ``R[a][b]`` arrays (k,) (Shepperd's
    method: the largest of ``w², x², y², z²`` picks the stable formula; elementwise only)."""
    r00, r01, r02 = R[0]
    r10, r11, r12 = R[1]
    r20, r21, r22 = R[2]
    tr = r00 + r11 + r22
    cands = np.stack([1.0 + tr, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22])
    best = np.argmax(cands, axis=0)
    q = np.empty((4, tr.shape[0]))
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.sqrt(np.maximum(cands[best, np.arange(tr.shape[0])], 1e-300)) * 2.0   # 4·|component|
        inv = 1.0 / s
        sel = [best == b for b in range(4)]
        q[0] = np.select(sel, [0.25 * s, (r21 - r12) * inv, (r02 - r20) * inv, (r10 - r01) * inv])
        q[1] = np.select(sel, [(r21 - r12) * inv, 0.25 * s, (r01 + r10) * inv, (r02 + r20) * inv])
        q[2] = np.select(sel, [(r02 - r20) * inv, (r01 + r10) * inv, 0.25 * s, (r12 + r21) * inv])
        q[3] = np.select(sel, [(r10 - r01) * inv, (r02 + r20) * inv, (r12 + r21) * inv, 0.25 * s])
    q *= 1.0 / np.sqrt(np.einsum("ik,ik->k", q, q))
    return q


def _reference(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``v`` (vertical projected normal to the unit axes ``a`` (3, k)), ``w = a × v``, ``|a_z|``."""
    az = a[2]
    v = -az * a
    v[2] += 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        v *= 1.0 / np.sqrt(np.einsum("ik,ik->k", v, v))
    return v, np.cross(a, v, axis=0), np.abs(az)


def _phi_at(qs: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle φ of the body direction ``F[:, 1]`` about ``R F[:, 0]`` from the projected vertical,
    and ``|a_z|``, for quaternions ``qs`` (4, k)."""
    RT = matrix_t_soa(qs)                                     # RT[b, a] = R[a, b]
    a = np.einsum("b,bak->ak", F[:, 0], RT)
    u = np.einsum("b,bak->ak", F[:, 1], RT)
    v, w, az = _reference(a)
    return np.arctan2(np.einsum("ik,ik->k", u, w), np.einsum("ik,ik->k", u, v)), az


def _hermite_cg(t: np.ndarray, segment: np.ndarray, track: np.ndarray, fidx: np.ndarray, pos: np.ndarray,
                f: np.ndarray, lag: int) -> np.ndarray:
    """The tracked point (CG) at frames ``f``, cubic Hermite in time between the bracketing full
    fits ``fidx[pos - 1]``, ``fidx[pos]``, with end velocities from one-sided differences over
    ``lag`` full fits outside the gap (linear where those are not in the segment or not close)."""
    k = fidx.size
    p, q = fidx[pos - 1], fidx[pos]
    pp = fidx[np.clip(pos - 1 - lag, 0, k - 1)]
    qq = fidx[np.clip(pos + lag, 0, k - 1)]
    T = t[q] - t[p]
    P0, P1 = track[:, p], track[:, q]
    chord = (P1 - P0) / T
    with np.errstate(invalid="ignore", divide="ignore"):
        dtp, dtq = t[p] - t[pp], t[qq] - t[q]
        okp = (pos - 1 - lag >= 0) & (segment[pp] == segment[p]) & (dtp > 0) & (dtp <= T)
        okq = (pos + lag <= k - 1) & (segment[qq] == segment[q]) & (dtq > 0) & (dtq <= T)
        V0 = np.where(okp, (P0 - track[:, pp]) / dtp, chord)
        V1 = np.where(okq, (track[:, qq] - P1) / dtq, chord)
    x = (t[f] - t[p]) / T
    x2, x3 = x * x, x * x * x
    return ((2 * x3 - 3 * x2 + 1) * P0 + (x3 - 2 * x2 + x) * T * V0 + (3 * x2 - 2 * x3) * P1
            + (x3 - x2) * T * V1)


def collective_double_integral(t: np.ndarray, collective: np.ndarray) -> np.ndarray:
    """``∬ (θ0 − θ̃0) dt²`` from the first frame (rad·s²; θ̃0 the median, unknown values held
    at it), the input held from each frame to the next as ingest attaches it.

    The CG's acceleration follows the collective (the thrust changes with it at once), so over
    a window the CG is a smooth polynomial in time plus a multiple of this; any part linear or
    quadratic in time is the polynomial's. Differences over a window are exact to rounding
    (the integrand is centred, so the sums grow with the deviations only)."""
    th = np.asarray(collective, dtype=np.float64)
    fin = np.isfinite(th)
    d = np.zeros_like(th)
    if fin.any():
        d[fin] = th[fin] - float(np.median(th[fin]))
    h = np.diff(t)
    c1 = np.concatenate([[0.0], np.cumsum(d[:-1] * h)])                       # ∫ of the held input
    return np.concatenate([[0.0], np.cumsum(c1[:-1] * h + 0.5 * d[:-1] * h * h)])


def _bridge_angle(quats: np.ndarray, t: np.ndarray, segment: np.ndarray, fidx: np.ndarray, gpos: np.ndarray,
                  gl: np.ndarray, lo: np.ndarray, hi: np.ndarray, t_c: np.ndarray, half: np.ndarray, F: np.ndarray,
                  tilt_cos: float, f: np.ndarray, ginv: np.ndarray, psi_f: np.ndarray,
                  collective: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """φ at the frames ``f`` of the long gaps ``gl`` (indices into the gaps ``gpos``), fitted on
    ``[1, τ, sin ψ, cos ψ]`` (and the logged ``collective``, when given) over each gap's window
    of full fits (:mod:`samara_cli.posewindow`), relative to φ at the gap's first bracket; and
    which frames got one."""
    gP = fidx[gpos - 1]
    phi_P = _phi_at(quats[:, gP], F)[0]
    n_extra = 0 if collective is None else 1

    def extra(fr: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The collective at ``fr`` relative to its value at the first bracket (0 where unknown)."""
        assert collective is not None
        d = collective[fr] - collective[ref]
        return np.where(np.isfinite(d), d, 0.0)[:, None]

    def sample(fr: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, ...]:
        RT = matrix_t_soa(quats[:, fr])
        ax = np.einsum("b,bak->ak", F[:, 0], RT)
        ux = np.einsum("b,bak->ak", F[:, 1], RT)
        vv, ww, azz = _reference(ax)
        ph = np.arctan2(np.einsum("ik,ik->k", ux, ww), np.einsum("ik,ik->k", ux, vv))
        y = np.remainder(ph - phi_P[gl[g]] + np.pi, 2.0 * np.pi) - np.pi
        wt = (azz <= tilt_cos) & (segment[fr] == segment[gP[gl[g]]])
        out = (np.arctan2(ax[1], ax[0]), np.where(wt, y, 0.0)[:, None], wt.astype(float))
        return out if collective is None else (*out, extra(fr, gP[gl[g]]))

    coef, ok_c = fit_windows(lo[gl], hi[gl], fidx, t, t_c[gl], half[gl], sample, 2, n_extra)
    good = np.zeros(gpos.size, bool)
    good[gl] = ok_c
    cfull = np.zeros((gpos.size, 4 + n_extra))
    cfull[gl] = coef[:, :, 0]
    X = design((t[f] - t_c[ginv]) / half[ginv], psi_f, 2, None if collective is None else extra(f, gP[ginv]))
    return phi_P[ginv] + np.einsum("ki,ki->k", X, cfull[ginv]), good[ginv]


def _bridge_cg(quats: np.ndarray, track: np.ndarray, t: np.ndarray, segment: np.ndarray, fidx: np.ndarray,
               gpos: np.ndarray, gl: np.ndarray, lo: np.ndarray, hi: np.ndarray, t_c: np.ndarray, half: np.ndarray,
               F: np.ndarray, f: np.ndarray, ginv: np.ndarray, psi_f: np.ndarray,
               collective: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The CG (3, k) at the frames ``f`` of the long gaps ``gl``, fitted per coordinate on
    ``[1, τ, τ², τ³, sin ψ, cos ψ]`` (:data:`CG_POLY`) and, with the logged ``collective``, its
    double time integral (:func:`collective_double_integral`) over each gap's window of full
    fits; and which frames got one."""
    gP = fidx[gpos - 1]
    n_extra = 0 if collective is None else 1
    c2 = None if collective is None else collective_double_integral(t, collective)

    def extra(fr: np.ndarray, ref: np.ndarray, gi: np.ndarray) -> np.ndarray:
        """∬ of the collective from the gap's first bracket, over the window's half-width²."""
        assert c2 is not None
        return ((c2[fr] - c2[ref]) / (half[gi] * half[gi]))[:, None]

    def sample(fr: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, ...]:
        ax = axis_at(quats[:, fr], F[:, 0])
        wt = (segment[fr] == segment[gP[gl[g]]]) & np.isfinite(track[0, fr])
        y = np.where(wt, track[:, fr] - track[:, gP[gl[g]]], 0.0).T
        out = (np.arctan2(ax[1], ax[0]), y, wt.astype(float))
        return out if c2 is None else (*out, extra(fr, gP[gl[g]], gl[g]))

    coef, ok_c = fit_windows(lo[gl], hi[gl], fidx, t, t_c[gl], half[gl], sample, CG_POLY, n_extra)
    good = np.zeros(gpos.size, bool)
    good[gl] = ok_c
    cfull = np.zeros((gpos.size, CG_POLY + 2 + n_extra, 3))
    cfull[gl] = coef
    X = design((t[f] - t_c[ginv]) / half[ginv], psi_f, CG_POLY, None if c2 is None else extra(f, gP[ginv], ginv))
    return track[:, gP[ginv]] + np.einsum("ki,kic->ck", X, cfull[ginv]), good[ginv]


def solve_two_marker_frames(body_m: np.ndarray, columns: Sequence[Sequence[np.ndarray]], t: np.ndarray,
                            segment: np.ndarray, quats: np.ndarray, track: np.ndarray, fitted: np.ndarray,
                            candidates: np.ndarray, track_body_m: np.ndarray, *, threshold_m: float,
                            max_gap_s: float, max_span_angle_deg: float, cg_min_lever_m: float | None,
                            velocity_lag_s: float = VELOCITY_LAG_S, window_revs: float = WINDOW_REVS,
                            short_gap_revs: float = SHORT_GAP_REVS, collective: np.ndarray | None = None,
                            ) -> PairSolve:
    """Solve the ``candidates`` (frames with exactly two valid markers) as the module says.

    Parameters
    ----------
    body_m : ndarray, shape (m, 3)
        The vehicle's marker model, m.
    columns : sequence of (x, y, z) arrays, shape (n,)
        Measured marker positions, m (NaN missing).
    t, segment : ndarray, shape (n,)
        Frame times (s) and segment numbers.
    quats : ndarray, shape (4, n)
        The full fits' quaternions (rows w, x, y, z), body -> inertial; finite where ``fitted``.
    track : ndarray, shape (3, n)
        The full fits' tracked body point (the CG), m.
    fitted : ndarray of bool, shape (n,)
        Frames with a full fit (the brackets).
    candidates : ndarray of int64
        Frames with exactly two valid markers.
    track_body_m : ndarray, shape (3,)
        The tracked body point (the CG) in the body frame, m.
    threshold_m : float
        Largest RMS residual (half the pair's distance error; for the CG method also the CG's
        distance from the circle the pair allows), m.
    max_gap_s : float
        Longest time between the bracketing full fits, s.
    max_span_angle_deg : float
        Pairs whose body axis is within this angle of the span use the angle method, degrees.
    cg_min_lever_m : float or None
        The other pairs use the CG method when the CG is at least this far from the pair axis,
        m (None: never; those frames stay without a pose).
    velocity_lag_s : float
        Time over which the CG's end velocities are differenced (CG method, short gaps), and the
        pair line's azimuth rate at the brackets, s.
    window_revs : float
        Full fits used on each side of a long gap, revolutions.
    short_gap_revs : float
        Gaps up to this fraction of a revolution are bridged from their two brackets only
        (``math.inf``: every gap, the method before the window fit).
    collective : ndarray, shape (n,), optional
        The logged collective θ0 per frame, rad (NaN where unknown): a fifth regressor of the
        angle method's window fit (the feathering follows it) and, as its double time integral
        (:func:`collective_double_integral`), a seventh of the CG method's, gains fitted per
        window. Without it a θ0 step in the window but outside the gap bends the fit off the
        gap (on a 3-2-1-1 flight φ 0.66° off, β0 4.3 times the normal scatter; on a multisine
        flight the CG 0.27 mm low over 1.5 revolutions, β0 7.9 times).

    Returns
    -------
    PairSolve
    """
    B = np.asarray(body_m, float)
    m = B.shape[0]
    cgb = np.asarray(track_body_m, float).reshape(3)
    not_solved = dict.fromkeys(NOT_SOLVED, 0)
    empty = PairSolve(np.empty(0, np.int64), np.empty((4, 0)), np.empty((3, 0)), np.empty((m, 0)),
                      np.empty(0), np.empty(0), np.empty(0, np.int64), np.empty(0, np.int8), not_solved)
    cand = np.asarray(candidates, np.int64)
    fidx = np.flatnonzero(fitted)
    if cand.size == 0 or fidx.size == 0:
        not_solved["no_bracket"] += int(cand.size)
        return empty
    vis = np.stack([np.isfinite(c[0][cand]) & np.isfinite(c[1][cand]) & np.isfinite(c[2][cand]) for c in columns])
    pos = np.searchsorted(fidx, cand)
    has = (pos > 0) & (pos < fidx.size)
    p = fidx[np.clip(pos - 1, 0, fidx.size - 1)]
    q = fidx[np.clip(pos, 0, fidx.size - 1)]
    has &= (segment[p] == segment[cand]) & (segment[q] == segment[cand])
    gap = t[q] - t[p]
    same = segment[1:] == segment[:-1]
    dt = float(np.median(np.diff(t)[same])) if same.any() else 1.0
    lag = max(1, int(round(velocity_lag_s / dt)))
    tilt_cos = math.cos(math.radians(MIN_TILT_DEG))
    tf = t[fidx]
    seg_f: np.ndarray | None = segment[fidx]
    if seg_f is not None and not np.all(seg_f[1:] >= seg_f[:-1]):
        seg_f = None
    outs: list[tuple[np.ndarray, ...]] = []
    k_pair = 0
    for i in range(m):
        for j in range(i + 1, m):
            this = k_pair
            k_pair += 1
            sel = vis[i] & vis[j]
            if not sel.any():
                continue
            F = pair_frame(B, i, j)
            mid_b = 0.5 * (B[i] + B[j])
            along = F is not None and span_angle_deg(B, i, j) <= max_span_angle_deg
            cg_b = np.zeros(3) if F is None else F.T @ (cgb - mid_b)   # CG in the pair frame (a, u, c)
            lever = float(np.hypot(cg_b[1], cg_b[2]))                  # its distance from the pair axis
            if F is None or not (along or (cg_min_lever_m is not None and lever >= cg_min_lever_m)):
                not_solved["pair_not_accepted"] += int(sel.sum())
                continue
            assert F is not None
            not_solved["no_bracket"] += int(np.sum(sel & ~has))
            sel &= has
            lg = sel & ~(gap <= max_gap_s)
            not_solved["gap_too_long"] += int(lg.sum())
            sel &= ~lg
            s = np.flatnonzero(sel)
            if s.size == 0:
                continue
            f, fp, fq, fpos = cand[s], p[s], q[s], pos[s]
            Pi = np.stack([columns[i][c][f] for c in range(3)])
            Pj = np.stack([columns[j][c][f] for c in range(3)])
            d = Pj - Pi
            L = np.sqrt(np.einsum("ik,ik->k", d, d))
            rms = 0.5 * np.abs(L - float(np.linalg.norm(B[j] - B[i])))
            a = d / L
            v, w, az = _reference(a)
            mid_p = 0.5 * (Pi + Pj)
            ok_d = rms <= threshold_m
            # gaps (runs between two full fits), their spin rate and whether they are long
            gpos, ginv = np.unique(fpos, return_inverse=True)
            gP, gQ = fidx[gpos - 1], fidx[gpos]

            def azimuth_of(fr: np.ndarray, F: np.ndarray = F) -> np.ndarray:
                ax = axis_at(quats[:, fr], F[:, 0])
                return np.arctan2(ax[1], ax[0])

            rate = spin_rate(t, segment, azimuth_of, fidx, gpos, lag)
            half = half_width_s(rate, window_revs)
            t_c = 0.5 * (t[gP] + t[gQ])
            long_g = ~((t[gQ] - t[gP]) * rate <= 2.0 * math.pi * short_gap_revs)
            lo, hi, ok_w = windows(tf, seg_f, fidx, gpos, half, dt)
            long_f = long_g[ginv]
            psi_f = np.arctan2(a[1], a[0])
            ok_win = ~long_f
            if along:    # the angle about the pair axis, from the vertical
                phi_p, azp = _phi_at(quats[:, fp], F)
                phi_q, azq = _phi_at(quats[:, fq], F)
                ok_v = (az <= tilt_cos) & (azp <= tilt_cos) & (azq <= tilt_cos)
                frac = (t[f] - t[fp]) / (t[fq] - t[fp])
                dphi = np.remainder(phi_q - phi_p + np.pi, 2.0 * np.pi) - np.pi
                phi = phi_p + frac * dphi                     # short gaps: linear in time
                gl = np.flatnonzero(long_g & ok_w)          # long gaps: fitted on the window
                if gl.size:
                    phi_l, use = _bridge_angle(quats, t, segment, fidx, gpos, gl, lo, hi, t_c, half, F, tilt_cos,
                                               f, ginv, psi_f, collective)
                    phi = np.where(use, phi_l, phi)
                    ok_win |= use
            else:        # the rotation that puts the CG nearest its interpolation
                cg_i = _hermite_cg(t, segment, track, fidx, fpos, f, lag)   # short gaps: Hermite in time
                gl = np.flatnonzero(long_g & ok_w)          # long gaps: fitted on the window
                if gl.size:
                    cg_l, use = _bridge_cg(quats, track, t, segment, fidx, gpos, gl, lo, hi, t_c, half, F,
                                           f, ginv, psi_f, collective)
                    cg_i = np.where(use, cg_l, cg_i)
                    ok_win |= use
                g = cg_i - mid_p - cg_b[0] * a
                cv, cw = cg_b[1] * v + cg_b[2] * w, cg_b[1] * w - cg_b[2] * v
                phi = np.arctan2(np.einsum("ik,ik->k", g, cw), np.einsum("ik,ik->k", g, cv))
                off = g - np.cos(phi) * cv - np.sin(phi) * cw     # CG's distance from the circle
                ok_d &= np.sqrt(np.einsum("ik,ik->k", off, off)) <= threshold_m
                ok_v = az <= tilt_cos
            not_solved["window"] += int(np.sum(~ok_win))
            ok_d &= ok_win
            not_solved["distance"] += int(np.sum(ok_win & ~ok_d))
            not_solved["near_vertical"] += int(np.sum(ok_d & ~ok_v))
            ok = ok_d & ok_v
            if not ok.any():
                continue
            f, fp, fq, L, rms, a, v, w, phi, mid_p = (f[ok], fp[ok], fq[ok], L[ok], rms[ok], a[:, ok], v[:, ok],
                                                      w[:, ok], phi[ok], mid_p[:, ok])
            u = np.cos(phi) * v + np.sin(phi) * w
            c = np.cross(a, u, axis=0)
            # R[α][β] = a_α a_b,β + u_α u_b,β + c_α c_b,β
            R = [[a[al] * F[be, 0] + u[al] * F[be, 1] + c[al] * F[be, 2] for be in range(3)] for al in range(3)]
            trans = mid_p - np.stack([R[al][0] * mid_b[0] + R[al][1] * mid_b[1] + R[al][2] * mid_b[2]
                                      for al in range(3)])
            tr = trans + np.stack([R[al][0] * cgb[0] + R[al][1] * cgb[1] + R[al][2] * cgb[2] for al in range(3)])
            res = np.full((m, f.size), np.nan)
            res[i] = res[j] = rms
            outs.append((f, quat_from_matrix_soa(R), tr, res, rms, t[fq] - t[fp], np.full(f.size, this, np.int64),
                         np.full(f.size, METHOD_ANGLE if along else METHOD_CG, np.int8)))
    if not outs:
        return empty                      # its not_solved is the dict counted above
    cat = [np.concatenate([o[k] for o in outs], axis=-1) for k in range(8)]
    return PairSolve(cat[0], cat[1], cat[2], cat[3], cat[4], cat[5], cat[6], cat[7], not_solved)
