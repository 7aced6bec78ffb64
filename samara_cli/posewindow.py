"""Least-squares bridges of two-marker gaps from the full fits around them (:mod:`samara_cli.posepair`).

A quantity bridged across a gap in which one marker is hidden (the hidden marker's angle about
the visible pair's line, or the CG) is not slow on a spinning wing: it carries a component once
per revolution (the tip-path-plane tilt seen by a body-fixed direction, the orbit of a body point
not exactly on the spin axis). Interpolating it in time between the two bracketing full fits
misses that component by an error that is the same over the whole gap, so it does not average
out over a revolution. Here it is fitted instead, per gap, by least squares on the full fits
within ``revs`` revolutions before and after the gap,

    y(t) = Σ c_k τᵏ (k < n_poly) + s sin ψ + c cos ψ,       τ = (t − t_c)/W,

(plus, optionally, extra regressors such as a logged input, each with its coefficient), with
``ψ`` the azimuth of the visible pair's line (measured in the gap frames too; any constant
offset from the wing azimuth is absorbed by ``s`` and ``c``), ``t_c`` the gap's centre and ``W``
the window's half-width beyond the gap. Everything is vectorised over the gaps (ragged windows
flattened, sums by :func:`numpy.add.reduceat`), in chunks of gaps to bound memory.
"""

from __future__ import annotations

import math

import numpy as np

from samara_cli.quaternion import matrix_t_soa

#: rows of flattened windows evaluated at once (memory bound: about 100 bytes per row and column)
CHUNK_ROWS = 1 << 20
#: a side of the window must hold at least this fraction of the frames a full window would
MIN_SIDE_FRACTION = 0.25


def axis_at(qs: np.ndarray, vec_b: np.ndarray) -> np.ndarray:
    """Inertial directions (3, k) of the body vector ``vec_b`` (3,) for quaternions ``qs`` (4, k)."""
    return np.einsum("b,bak->ak", np.asarray(vec_b, float), matrix_t_soa(qs))


def spin_rate(t: np.ndarray, segment: np.ndarray, azimuth_of, fidx: np.ndarray, pos: np.ndarray,
              lag: int) -> np.ndarray:
    """Azimuth rate |dψ/dt| (rad/s) at each gap, from the ``lag`` full fits just before and just
    after it (mean of the two sides that exist in the gap's segment; NaN when neither does).

    ``azimuth_of(frames)`` gives the azimuth (rad) of the pair's line at full-fit frames;
    ``pos`` are the gaps' positions in ``fidx`` (the full fit after the gap)."""
    k = fidx.size
    rates = []
    for a_pos, b_pos in ((pos - 1 - lag, pos - 1), (pos, pos + lag)):
        ok = (a_pos >= 0) & (b_pos <= k - 1)
        fa, fb = fidx[np.clip(a_pos, 0, k - 1)], fidx[np.clip(b_pos, 0, k - 1)]
        ok &= segment[fa] == segment[fb]
        dt = t[fb] - t[fa]
        d = np.remainder(azimuth_of(fb) - azimuth_of(fa) + np.pi, 2.0 * np.pi) - np.pi
        with np.errstate(invalid="ignore", divide="ignore"):
            rates.append(np.where(ok & (dt > 0), np.abs(d) / dt, np.nan))
    r = np.stack(rates)
    n = np.sum(np.isfinite(r), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.nansum(r, axis=0) / np.maximum(n, 1), np.nan)


def windows(tf: np.ndarray, seg_f: np.ndarray | None, fidx: np.ndarray, pos: np.ndarray, half_s: np.ndarray,
            dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each gap's window of full fits, as positions ``[lo, hi)`` in ``fidx``, and whether it is
    usable: both sides (before the gap's first bracket, after its last) hold at least
    :data:`MIN_SIDE_FRACTION` of the ``half_s / dt`` frames of a full side in the gap's segment.

    ``tf``: the full fits' times (sorted); ``seg_f``: their segment numbers when non-decreasing
    (the window is then cut at the gap's segment; else None, and the caller weights frames of
    other segments 0)."""
    with np.errstate(invalid="ignore"):
        lo = np.searchsorted(tf, tf[pos - 1] - half_s, side="left")
        hi = np.searchsorted(tf, tf[pos] + half_s, side="right")
    if seg_f is not None:
        sp = seg_f[pos - 1]
        lo = np.maximum(lo, np.searchsorted(seg_f, sp, side="left"))
        hi = np.minimum(hi, np.searchsorted(seg_f, sp, side="right"))
    need = MIN_SIDE_FRACTION * half_s / dt
    ok = np.isfinite(half_s) & (pos - lo >= need) & (hi - pos >= need)
    return lo, hi, ok


def _ragged(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flattened ``[lo_g, hi_g)`` ranges: positions, gap number per row, each gap's first row."""
    n = hi - lo
    starts = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
    gid = np.repeat(np.arange(lo.size), n)
    return np.arange(int(n.sum()), dtype=np.int64) - starts[gid] + lo[gid], gid, starts


def design(tau: np.ndarray, psi: np.ndarray, n_poly: int, extra: np.ndarray | None = None) -> np.ndarray:
    """Regressors (rows, n_poly + 2 [+ e]): ``τ⁰ … τ^(n_poly−1), sin ψ, cos ψ`` and the ``extra``
    columns (rows, e), if any."""
    cols = [np.ones_like(tau)]
    for _ in range(1, n_poly):
        cols.append(cols[-1] * tau)
    X = np.stack([*cols, np.sin(psi), np.cos(psi)], axis=1)
    return X if extra is None else np.concatenate([X, extra], axis=1)


def fit_windows(lo: np.ndarray, hi: np.ndarray, fidx: np.ndarray, t: np.ndarray, t_c: np.ndarray,
                half_s: np.ndarray, sample, n_poly: int, n_extra: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares coefficients per gap (G, n_poly + 2 + n_extra, c) and whether the fit is defined.

    ``sample(frames, gap)`` gives, at full-fit ``frames`` of the windows of gaps ``gap`` (row
    aligned), the pair line's azimuth ψ (rows,), the values y (rows, c) and weights (rows,)
    (0 to leave a frame out), and with ``n_extra > 0`` a fourth item: extra regressors (rows,
    n_extra), e.g. a logged input. An extra regressor need not vary in a window: a tiny ridge
    (1e-10 of its own sum of squares plus 1e-30 of the window's weight) holds its coefficient
    to 0 where it is constant (a zero column), and only the other regressors decide whether the
    fit is well-posed."""
    G = lo.size
    k0 = n_poly + 2
    k = k0 + n_extra
    coef: np.ndarray | None = None
    ok = np.zeros(G, bool)
    rows = hi - lo
    g0 = 0
    while g0 < G:
        cum = np.cumsum(rows[g0:])
        g1 = g0 + max(1, int(np.searchsorted(cum, CHUNK_ROWS, side="right")))
        sl = slice(g0, g1)
        posn, gid, starts = _ragged(lo[sl], hi[sl])
        frames = fidx[posn]
        gabs = gid + g0
        got = sample(frames, gabs)
        psi, y, w = got[0], got[1], got[2]
        X = design((t[frames] - t_c[gabs]) / half_s[gabs], psi, n_poly, got[3] if n_extra else None)
        Xw = X * w[:, None]
        A = np.add.reduceat(np.einsum("ri,rj->rij", Xw, X), starts, axis=0)
        b = np.add.reduceat(np.einsum("ri,rc->ric", Xw, y), starts, axis=0)
        if coef is None:
            coef = np.zeros((G, k, y.shape[1]))
        # well-posed: every regressor seen (a relative ridge keeps the solve finite otherwise)
        scale = np.einsum("gii->g", A[:, :k0, :k0]) / k0
        good = np.linalg.cond(A[:, :k0, :k0]) < 1e8
        A = A + (1e-12 * scale)[:, None, None] * np.eye(k)
        if n_extra:   # a regressor constant in a window (a zero column): its coefficient 0
            ix = np.arange(k0, k)
            A[:, ix, ix] = A[:, ix, ix] * (1.0 + 1e-10) + 1e-30 * A[:, :1, 0]     # A[g, 0, 0] = Σ w
        coef[sl] = np.linalg.solve(A, b)
        ok[sl] = good & np.isfinite(coef[sl]).all(axis=(1, 2))
        g0 = g1
    if coef is None:
        coef = np.zeros((0, k, 1))
    return coef, ok


def half_width_s(rate: np.ndarray, revs: float) -> np.ndarray:
    """Half-width (s) of ``revs`` revolutions at azimuth rate ``rate`` (rad/s)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return revs * 2.0 * math.pi / rate
