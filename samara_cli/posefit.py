"""Batched weighted least-squares rigid fit of a marker model: every frame at once.

For each frame the fit finds the rotation ``R`` (body -> inertial) and translation ``t``
minimising ``Σ_i w_i |R b_i + t - p_i|²`` over the markers ``i`` (body points ``b_i``,
measured points ``p_i``, weights ``w_i``; a missing marker has weight 0). It is Horn's
closed-form unit-quaternion solution [1]_ computed the way Theobald's QCP method [2]_ does,
with elementwise array operations only, so a log of millions of frames needs no Python loop
over frames:

1. weighted centroids ``b̄``, ``p̄`` and the cross-covariance ``S = Σ w_i (b_i - b̄)(p_i - p̄)ᵀ``,
   scaled by ``G = (Σw|b-b̄|² + Σw|p-p̄|²)/2`` so that the largest eigenvalue is ``<= 1``;
2. Horn's symmetric traceless 4x4 key matrix ``N(S)``; its largest eigenvalue ``λ`` is the largest
   root of ``λ⁴ + c₂λ² + c₁λ + c₀`` (``c₂ = -2‖S‖²_F``, ``c₁ = -8 det S``, ``c₀ = det N``), found
   by Newton's method started at the upper bound 1. The quartic is increasing and convex right of
   its largest root, so Newton converges monotonically from above (quadratically for a simple
   root; a perfect fit starts *at* the root). Frames still moving after 3 steps (near-double
   roots) are iterated on their own;
3. the eigenvector, the optimal quaternion, is any non-zero column of
   ``adj(N - λI) = Π_{j≠1}(λ_j - λ) v vᵀ``: column 0 or column 3, whichever is longer (squared
   norm >= 0.1 in scaled units, accurate to ~1e-13 rad; a spin about an axis near z always has
   one); the other frames (half turns about a horizontal axis, small eigen-gaps) take the column
   with the largest diagonal entry, which has the largest norm (at least half the largest
   possible);
4. frames whose eigen-gap is too small for the cofactors (adjugate column norm² below 1e-6 in
   scaled units: the orientation is nearly undetermined) are recomputed with LAPACK ``eigh`` on
   that subset only.

Frames with a missing marker in chunks that are mostly complete are fitted after all chunks,
together (the general per-frame-centroid path), so that its many small array operations are paid
once per log, not once per chunk; quaternion signs are made continuous at the end.

A unit quaternion is always a proper rotation, so ``det R = +1`` whatever the data (no reflection
can come out, unlike an SVD without the determinant guard). The work is done in chunks of frames
(default 16384) so that the temporary vectors stay in cache; this is what makes the method about
10x faster than a batched LAPACK SVD of the (n, 3, 3) stack.

References
----------
.. [1] B. K. P. Horn, "Closed-form solution of absolute orientation using unit quaternions",
       J. Opt. Soc. Am. A 4(4), 629-642, 1987.
.. [2] D. L. Theobald, "Rapid calculation of RMSDs using a quaternion-based characteristic
       polynomial", Acta Cryst. A61, 478-480, 2005.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from samara_cli.posefit_horn import horn_quaternion
from samara_cli.quaternion import chain_signs, matrix_t_soa

#: reasons a frame has no pose (``RigidFit.reason``); the pose stage adds its own after these
REASON_OK = 0
REASON_MISSING = 1      # fewer than 3 valid markers
REASON_COLLINEAR = 2    # valid markers (nearly) on a line: rotation about it undetermined

DEFAULT_CHUNK_FRAMES = 16384


@dataclass(frozen=True)
class RigidFit:
    """Per-frame result of :func:`fit_rigid`.

    Attributes
    ----------
    quat_wxyz : ndarray, shape (n, 4)
        Unit quaternion (w, x, y, z), body -> inertial (``p = R b + t``), sign-continuous from one
        valid frame to the next (the first has ``w >= 0``); NaN where ``valid`` is false.
    translation_m : ndarray, shape (n, 3)
        Body-frame origin in the inertial frame, m; NaN where not valid.
    residual_m : ndarray, shape (n, m)
        ``|R b_i + t - p_i|`` per marker, m; NaN for missing markers and invalid frames.
    rms_m : ndarray, shape (n,)
        Weighted RMS residual ``sqrt(Σ w_i |r_i|² / Σ w_i)``, m (with unit weights: the RMS over
        the valid markers); NaN where not valid.
    n_markers : ndarray of int64, shape (n,)
        Markers used (finite and weight > 0).
    valid : ndarray of bool, shape (n,)
    reason : ndarray of int8, shape (n,)
        ``REASON_OK``, ``REASON_MISSING`` or ``REASON_COLLINEAR``.
    track_m : ndarray, shape (n, j, 3), or None
        The ``track_m`` body points (e.g. the CG) in the inertial frame, ``R c + t``, m.

    Arrays are transposed views of contiguous per-component rows (``quat_wxyz.T[0]`` is the
    contiguous w column, ``track_m.transpose(1, 2, 0)`` the (j, 3, n) rows).
    """

    quat_wxyz: np.ndarray
    translation_m: np.ndarray
    residual_m: np.ndarray
    rms_m: np.ndarray
    n_markers: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    track_m: np.ndarray | None = None


def fit_rigid(
    body_m: np.ndarray,
    points_m: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    min_spread_m: float = 1e-3,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    continuous: bool = True,
    track_m: np.ndarray | None = None,
) -> RigidFit:
    """Weighted least-squares rigid fit of a body marker model to every frame.

    Parameters
    ----------
    body_m : array_like, shape (m, 3)
        Marker positions in the body frame, m (m >= 3).
    points_m : array_like, shape (n, m, 3)
        Measured marker positions per frame, m (inertial); NaN where a marker is missing.
    weights : array_like, shape (n, m) or (m,), optional
        Non-negative weights (e.g. ``1/σ_i²``); default 1. Missing markers get 0.
    min_spread_m : float
        A frame is ``REASON_COLLINEAR`` when the spread of its valid body points about their
        best-fit line, ``sqrt(e₂/tr)`` of their weighted normalised second-moment matrix (within a
        factor √3 of its second principal RMS radius), is below this, m.
    chunk_frames : int
        Frames per chunk (cache blocking; the result does not depend on it).
    continuous : bool
        Make quaternion signs continuous along the valid frames.
    track_m : array_like, shape (j, 3), optional
        Body points to carry to the inertial frame per frame (``RigidFit.track_m``), m.

    Returns
    -------
    RigidFit

    See Also
    --------
    fit_rigid_columns : the same on per-marker coordinate columns (no (n, m, 3) array needed).
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"points must have shape (n, m, 3), got {p.shape}")
    cols = [[p[:, i, c] for c in range(3)] for i in range(p.shape[1])]
    wcols = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim == 1:
            w = np.broadcast_to(w, (p.shape[0], w.shape[0]))
        wcols = [w[:, i] for i in range(w.shape[1])]
    return fit_rigid_columns(body_m, cols, wcols, min_spread_m=min_spread_m,
                             chunk_frames=chunk_frames, continuous=continuous, track_m=track_m)


def fit_rigid_columns(
    body_m: np.ndarray,
    columns: Sequence[Sequence[np.ndarray]],
    weights: Sequence[np.ndarray] | None = None,
    *,
    min_spread_m: float = 1e-3,
    chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    continuous: bool = True,
    track_m: np.ndarray | None = None,
    workers: int = 1,
) -> RigidFit:
    """:func:`fit_rigid` on columns: ``columns[i] = (x_i, y_i, z_i)``, each shape (n,), m.

    ``weights[i]`` (shape (n,)) optional. This is the form the markers table has; it avoids
    building an (n, m, 3) copy of a long log.

    ``workers`` > 1 fits the chunks on that many threads (numpy releases the GIL in its loops),
    each a contiguous run of whole chunks: every chunk is computed exactly as on one thread,
    so the result has the same bits whatever ``workers`` is.
    """
    B = np.asarray(body_m, dtype=np.float64)
    m = B.shape[0]
    if B.ndim != 2 or B.shape[1] != 3 or m < 3:
        raise ValueError(f"body model must have shape (m >= 3, 3), got {B.shape}")
    if len(columns) != m or any(len(c) != 3 for c in columns):
        raise ValueError(f"expected {m} markers x 3 coordinate columns")
    n = int(np.shape(columns[0][0])[0])
    T = None if track_m is None else np.asarray(track_m, dtype=np.float64).reshape(-1, 3)
    quat, trans, res = np.empty((4, n)), np.empty((3, n)), np.empty((m, n))
    track = np.empty((0 if T is None else T.shape[0], 3, n))
    rms = np.empty(n)
    nmk = np.empty(n, dtype=np.int64)
    reason = np.empty(n, dtype=np.int8)
    chunk = max(int(chunk_frames), 1)
    starts = list(range(0, n, chunk))

    def fit_chunks(part: list[int]) -> list[np.ndarray]:
        """Fit the chunks starting at ``part`` into the outputs; the frames deferred."""
        X = np.empty((m, 3, min(chunk, max(n, 1))))
        Wt = np.empty((m, X.shape[2])) if weights is not None else None
        deferred = []
        for s in part:
            e = min(s + chunk, n)
            Xc = X[:, :, : e - s]
            for i in range(m):
                for c in range(3):
                    Xc[i, c] = columns[i][c][s:e]
            Wc = None
            if Wt is not None:
                assert weights is not None    # Wt is built from them
                Wc = Wt[:, : e - s]
                for i in range(m):
                    Wc[i] = weights[i][s:e]
            outs = (quat[:, s:e], trans[:, s:e], res[:, s:e], rms[s:e], track[:, :, s:e], T)
            rest = _fit_chunk(B, Xc, Wc, min_spread_m, outs, nmk[s:e], reason[s:e])
            if rest is not None:
                deferred.append(rest + s)
        return deferred

    k = max(1, min(int(workers), len(starts)))
    if k == 1:
        deferred = fit_chunks(starts)
    else:   # contiguous runs of chunks, in order: the deferred frames stay sorted
        from samara_cli.parallel import thread_map

        cuts = [round(j * len(starts) / k) for j in range(k + 1)]
        parts = thread_map(fit_chunks, [starts[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)], workers=k)
        deferred = [d for part in parts for d in part]
    if deferred:
        _fit_deferred(B, columns, np.concatenate(deferred), min_spread_m, chunk,
                      (quat, trans, res, rms, track, T), nmk, reason)
    if continuous:
        _chain_valid(quat, reason == REASON_OK, chunk)
    return RigidFit(quat.T, trans.T, res.T, rms, nmk, reason == REASON_OK, reason,
                    None if T is None else track.transpose(2, 0, 1))


def _fit_chunk(B, X, W, min_spread, outs, n_out, reason_out):
    """Fit one chunk, writing ``outs`` (quat, trans, res, rms, track views; track points) and
    ``n_out``, ``reason_out`` in place; return the chunk indices of frames left to
    :func:`_fit_deferred`, or None.

    X (m, 3, k) is overwritten. Unit-weight frames with every marker (the usual case) take the
    fast path with constant centred body points; the others (weights, missing markers) the
    general one. In a mostly complete unit-weight chunk the incomplete frames are fitted later,
    all chunks' together, so that their many small array operations are paid once per log, not
    once per chunk.
    """
    m, _, k = X.shape
    if W is None:
        # marker sums (the centroids' numerators) are finite exactly where every marker is
        psum = _marker_sum(X)
        full = np.isfinite(psum[0] + psum[1] + psum[2])
        n_full = int(np.count_nonzero(full))
        if n_full == k:
            n_out[:] = m
            _set_reasons(_fit_group(B, X, None, None, min_spread, True, outs, psum=psum), n_out, reason_out, outs,
                         None)
            return None
        if 2 * n_full >= k:
            # mostly complete: the fast path on the whole chunk, the incomplete frames again,
            # properly, in _fit_deferred. For the first pass their missing markers are
            # stand-ins at the centroid of the present ones plus the unrotated body offset:
            # finite, and a benign eigenproblem (zeros would put the root far below Newton's
            # start).
            rest = np.flatnonzero(~full)
            Xr = X[:, :, rest]
            vr = np.isfinite(Xr).all(axis=1)
            n_out[:] = m
            n_out[rest] = vr.sum(axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                centre = np.where(vr[:, None, :], Xr, 0.0).sum(axis=0) / vr.sum(axis=0)
            centre[~np.isfinite(centre)] = 0.0
            Xs = np.where(vr[:, None, :], Xr, centre + (B - B.mean(axis=0))[:, :, None])
            X[:, :, rest] = Xs
            psum[:, rest] = _marker_sum(Xs)
            ok = _fit_group(B, X, None, None, min_spread, True, outs, provisional=rest, psum=psum)
            _set_reasons(ok, n_out, reason_out, outs, None)   # the deferred frames': set again later
            return rest
    valid = np.isfinite(X).all(axis=1)                        # (m, k)
    if W is not None:
        valid &= W > 0
    n_out[:] = valid.sum(axis=0)
    ok = _fit_group(B, X, W, valid, min_spread, False, outs)
    _set_reasons(ok, n_out, reason_out, outs, None)
    return None


def _marker_sum(X):
    """Sum over the markers of (m, 3, k) points, (3, k), in marker order."""
    s = X[0] + X[1]
    for i in range(2, X.shape[0]):
        s += X[i]
    return s


def _set_reasons(ok, n_out, reason_out, outs, where):
    """Reasons of the fitted frames (``where``: their indices in the outputs, None: all) and NaN
    outputs for the frames without a fit."""
    if ok.all():
        if where is None:
            reason_out[:] = REASON_OK
        else:
            reason_out[where] = REASON_OK
        return
    nk = n_out if where is None else n_out[where]
    r = np.where(nk >= 3, np.where(ok, REASON_OK, REASON_COLLINEAR), REASON_MISSING)
    bad = np.flatnonzero(~ok)
    if where is None:
        reason_out[:] = r
    else:
        reason_out[where] = r
        bad = where[bad]
    for out in outs[:5]:
        out[..., bad] = np.nan


def _fit_deferred(B, columns, idx, min_spread, chunk, outs, n_out, reason_out):
    """The general (per-frame weights and centroids) fit of the frames ``idx`` of the whole log,
    chunk by chunk, into the full outputs."""
    m = B.shape[0]
    for s in range(0, idx.size, chunk):
        g = idx[s:s + chunk]
        X = np.empty((m, 3, g.size))
        for i in range(m):
            for c in range(3):
                X[i, c] = np.asarray(columns[i][c])[g]
        valid = np.isfinite(X).all(axis=1)
        ok = _fit_group(B, X, None, valid, min_spread, False, outs, g)
        _set_reasons(ok, n_out, reason_out, outs, g)


def _chain_valid(quat, ok, chunk):
    """Quaternion signs continuous along the valid frames (``ok``) of (4, n) rows, in place.

    The same flips as :func:`samara_cli.quaternion.chain_signs` on the valid frames alone,
    without gathering them: a valid frame after invalid ones (NaN) is compared with the last
    valid one before them.
    """
    prev = None
    n = quat.shape[1]
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        q = quat[:, s:e]
        okc = ok[s:e]
        if okc.all():
            prev = chain_signs(q, prev)
            continue
        sel = np.flatnonzero(okc)
        if sel.size == 0:
            continue
        neg = np.zeros(e - s, dtype=np.int8)
        dot = q[0, 1:] * q[0, :-1]
        for i in range(1, 4):
            dot += q[i, 1:] * q[i, :-1]
        np.less(dot, 0.0, out=neg[1:])                       # NaN (an invalid neighbour): no flip
        after_gap = np.flatnonzero(np.diff(sel) > 1)
        if after_gap.size:
            a, b = sel[after_gap], sel[after_gap + 1]
            neg[b] = np.einsum("ik,ik->k", q[:, a], q[:, b]) < 0.0
        first = sel[0]
        neg[first] = (q[0, first] < 0) if prev is None else (q[:, first] @ prev < 0)
        flip = np.bitwise_xor.accumulate(neg).view(bool)
        if flip.any():
            q *= 1.0 - 2.0 * flip
        prev = q[:, sel[-1]].copy()


def _fit_group(B, X, W, valid, min_spread, unit, outs, where=None, provisional=None, psum=None):
    """Fit frames X (m, 3, j) and write them to the outputs at ``where`` (None: all); return ok.

    ``provisional``: indices of frames fitted again later (their accuracy does not matter);
    ``psum``: the marker sums of X (unit weights), when the caller has them."""
    q_out, t_out, r_out, rms_out, tr_out, T = outs
    m = X.shape[0]
    if unit:
        S, inv_scale, ok, pbar, bbar, bc, w, inv_w = _prepare_unit(B, X, min_spread, psum)
    else:
        S, inv_scale, ok, pbar, bbar, bc, w, inv_w = _prepare_weighted(B, X, W, valid, min_spread)
    if not ok.any():
        return ok
    if not ok.all():   # compute on the fitted frames only
        sel = np.flatnonzero(ok)
        where = sel if where is None else where[sel]
        X = X[:, :, sel]
        S, inv_scale, pbar = S[:, :, sel], inv_scale[sel], pbar[:, sel]
        if bbar.ndim == 2:
            bbar, bc, w, inv_w = bbar[:, sel], bc[:, :, sel], w[:, sel], inv_w[sel]
    S *= inv_scale                                            # scaled: λ_max <= 1
    qv = horn_quaternion(S, provisional)                      # (4, j), unit
    RT = matrix_t_soa(qv)                                    # RT[b, a] = R[a, b]
    if bc.ndim == 2:   # constant centred body points (unit weights, all markers): one BLAS call
        pts = np.vstack([bc, bbar] + ([] if T is None else [T]))
        Rb = np.tensordot(pts, RT, axes=(1, 0))                       # (m + 1 + j, 3, k)
        tv = pbar - Rb[m]
        tracked = Rb[m + 1:] + tv if T is not None else None
        Rb = Rb[:m]
    else:
        Rb = np.einsum("bak,mbk->mak", RT, bc)
        tv = pbar - np.einsum("bak,bk->ak", RT, bbar)
        tracked = np.tensordot(T, RT, axes=(1, 0)) + tv if T is not None else None
    Rb -= X                                                   # r_i = R (b_i - b̄) - (p_i - p̄)
    r2 = np.einsum("mck,mck->mk", Rb, Rb)
    if w is None and where is None:   # the fast path: straight into the outputs
        q_out[:], t_out[:] = qv, tv
        if T is not None:
            tr_out[:] = tracked
        np.sqrt(r2, out=r_out)
        rsum = r2.sum(axis=0)
        rsum *= 1.0 / m
        np.sqrt(rsum, out=rms_out)
        return ok
    if w is None:
        rms = np.sqrt(r2.sum(axis=0) * (1.0 / m))
    else:
        rms = np.sqrt(np.einsum("mk,mk->k", w, r2) * inv_w)
    r = np.sqrt(r2)
    if w is not None:
        r[w == 0] = np.nan
    if where is None:
        q_out[:], t_out[:], rms_out[:], r_out[:] = qv, tv, rms, r
        if T is not None:
            tr_out[:] = tracked
    else:
        q_out[:, where], t_out[:, where], rms_out[where], r_out[:, where] = qv, tv, rms, r
        if T is not None:
            tr_out[:, :, where] = tracked
    return ok


def _prepare_unit(B, X, min_spread, psum=None):
    """Unit weights and every marker present: the centred body points are constants."""
    m, _, k = X.shape
    bbar = B.mean(axis=0)
    bc = B - bbar
    pbar = (_marker_sum(X) if psum is None else psum) * (1.0 / m)
    X -= pbar
    S = np.tensordot(bc, X, axes=(0, 0))                      # (3, 3, k)
    ga = float(np.sum(bc * bc))
    gb = np.einsum("mck,mck->k", X, X)
    inv_scale = 2.0 / (ga + gb)
    spread2 = _spread2((bc.T @ bc / m)[:, :, None])[0]
    ok = np.full(k, bool(spread2 >= min_spread * min_spread))
    return S, inv_scale, ok, pbar, bbar, bc, None, None


def _prepare_weighted(B, X, W, valid, min_spread):
    """General case: per-frame weights (missing markers weight 0)."""
    w = valid.astype(np.float64) if W is None else np.where(valid, W, 0.0)
    if not valid.all():
        np.copyto(X, 0.0, where=~valid[:, None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = 1.0 / w.sum(axis=0)
        pbar = np.einsum("mk,mck->ck", w, X) * inv_w          # (3, k)
        bbar = (B.T @ w) * inv_w                              # (3, k)
        X -= pbar
        X *= valid[:, None, :]                                # missing markers: exactly 0
        bc = B[:, :, None] - bbar                             # (m, 3, k) centred body points
        bc *= valid[:, None, :]
        wbc = bc * w[:, None, :]
        S = np.einsum("mak,mbk->abk", wbc, X)                 # (3, 3, k) cross-covariance
        ga = np.einsum("mck,mck->k", wbc, bc)
        gb = np.einsum("mck,mck->k", X * w[:, None, :], X)
        inv_scale = 2.0 / (ga + gb)
        spread2 = _spread2(np.einsum("mak,mbk->abk", wbc, bc) * inv_w)
    ok = (valid.sum(axis=0) >= 3) & (spread2 >= min_spread * min_spread) & np.isfinite(inv_scale)
    return S, inv_scale, ok, pbar, bbar, bc, w, inv_w


def _spread2(C):
    """e₂/tr of symmetric PSD (3, 3, k): within [σ₂/3, 3σ₂] of the second eigenvalue σ₂."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    e2 = (C[0, 0] * C[1, 1] - C[0, 1] ** 2 + C[0, 0] * C[2, 2] - C[0, 2] ** 2
          + C[1, 1] * C[2, 2] - C[1, 2] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return e2 / tr
