"""Flap harmonics of Eq. 11, β = β0 + β1s sin ψ + β1c cos ψ, fitted per revolution.

The per-revolution least-squares fit of Eq. 11 assumes the three coefficients constant over
the revolution. In a manoeuvre they are not: when β1s changes by Δ over a revolution, the
constant fit of β0 picks up ``Δ mean(τ sin ψ)/T`` (τ = time from the mid-revolution), about
``Δ cos ψ_mid / 2π`` -- on the sample flights 0.6-1.3 mrad, more than the β0 perturbation
the identification needs. :func:`fit_revolutions` therefore fits the model with each
coefficient linear in time over the revolution, ``c_j(τ) = c_j + ċ_j τ``, taking the rates
ċ_j from the neighbouring revolutions' coefficients (a three-point derivative across
revolutions) rather than fitting them inside the revolution: a within-revolution fit of
the rates removes the same leakage but, because τ sin ψ is nearly collinear with the
constant, multiplies the β0 scatter by 2.3, whereas the neighbours' rates add about
``σ(β1)/(2π√2)`` -- a few per cent in quadrature. The result estimates c_j at the
mid-revolution, which equals the revolution mean of c_j(t) to second order.

All functions are per-revolution sums (``np.add.reduceat``) and batched 3x3 solves: no
loop over revolutions or samples.

References
----------
The note, Eq. 11; W. Johnson, "Helicopter Theory", Dover 1994, §5.1.
"""

from __future__ import annotations

import math

import numpy as np

from samara_cli.revsplit import run_starts, solve_batched


def group_sums(arrays, starts, sel) -> np.ndarray:
    """(k, len(arrays)) per-group sums of 1-D arrays (1-D reduceat each: contiguous, fast)."""
    return np.stack([np.add.reduceat(x, starts)[sel] for x in arrays], -1)


def normal3(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k, 9) sums [1, a, b, aa, ab, bb, y, ya, yb] -> 3x3 normal matrix and right side."""
    return _sym3(s[:, :6]), s[:, 6:9]


def _sym3(s: np.ndarray) -> np.ndarray:
    """(k, 6) sums [11, 1a, 1b, aa, ab, bb] -> (k, 3, 3) symmetric matrices."""
    return np.stack([np.stack([s[:, 0], s[:, 1], s[:, 2]], -1),
                     np.stack([s[:, 1], s[:, 3], s[:, 4]], -1),
                     np.stack([s[:, 2], s[:, 4], s[:, 5]], -1)], -2)


def rates_across(c: np.ndarray, t: np.ndarray, prev_ok: np.ndarray, next_ok: np.ndarray) -> np.ndarray:
    """Time derivative of per-revolution values from their neighbours.

    Three-point (non-uniform) derivative where both neighbours exist, one-sided difference
    where only one does, zero where neither does.

    Parameters
    ----------
    c : ndarray, shape (k, m)
        Values per revolution (NaN rows are never used as neighbours).
    t : ndarray, shape (k,)
        Revolution mid-times, s.
    prev_ok, next_ok : ndarray of bool, shape (k,)
        Whether revolution i−1 (i+1) is the contiguous neighbour of revolution i.

    Returns
    -------
    ndarray, shape (k, m): dc/dt at the mid-times, units of c per s.
    """
    k = len(t)
    d = np.zeros_like(c)
    if k < 2:
        return d
    h0 = np.full(k, np.nan)
    h1 = np.full(k, np.nan)
    h0[1:] = t[1:] - t[:-1]
    h1[:-1] = t[1:] - t[:-1]
    cp = np.full_like(c, np.nan)
    cn = np.full_like(c, np.nan)
    cp[1:] = c[:-1]
    cn[:-1] = c[1:]
    fin = np.isfinite(c).all(axis=1)
    p = prev_ok & np.isfinite(cp).all(axis=1) & fin
    q = next_ok & np.isfinite(cn).all(axis=1) & fin
    both, only_p, only_n = p & q, p & ~q, q & ~p
    if both.any():
        a, b = h0[both, None], h1[both, None]
        d[both] = (-b / (a * (a + b)) * cp[both] + (b - a) / (a * b) * c[both] + a / (b * (a + b)) * cn[both])
    d[only_p] = (c[only_p] - cp[only_p]) / h0[only_p, None]
    d[only_n] = (cn[only_n] - c[only_n]) / h1[only_n, None]
    return d


def fit_revolutions(t, beta, psi, group, starts, sel, fit, tmid, contiguous, passes: int = 8, tol: float = 1e-13,
                    use: np.ndarray | None = None):
    """Per-revolution Eq. 11 coefficients, corrected for their change within the revolution.

    Parameters
    ----------
    t, beta, psi : ndarray, shape (n,)
        Sample times (s), flap angle β and relative azimuth ψ = ψ_w − ψ_cg (rad). Samples
        outside the selected groups may hold anything finite.
    group : ndarray of int, shape (n,)
        Group of every sample (consecutive groups, the first starting at sample 0).
    starts : ndarray of int
        First sample of every group (``np.add.reduceat`` indices).
    sel : ndarray of int, shape (k,)
        The groups that are revolutions.
    fit : ndarray of bool, shape (k,)
        Revolutions to fit (others give NaN).
    tmid : ndarray, shape (k,)
        Mid-times of the revolutions, s.
    contiguous : ndarray of bool, shape (k − 1,)
        Whether revolution i+1 starts where revolution i ends (a shared crossing).
    passes : int
        Most rate re-estimates from the corrected coefficients (0 = the plain constant fit).
    tol : float
        Stop re-estimating when no coefficient changes by more, rad.
    use : ndarray of bool, shape (n,), optional
        Samples that enter the fit (default: all); the others (invalid frames) count for
        nothing and get a NaN residual.

    Returns
    -------
    coef : ndarray, shape (k, 3)
        β0, β1s, β1c at the mid-revolution, rad (NaN where not fitted).
    rates : ndarray, shape (k, 3)
        Their rates from the neighbours, rad/s.
    ok : ndarray of bool, shape (k,)
        ``fit`` and the normal equations were not singular.
    resid : ndarray, shape (n,)
        β minus the fitted model (with the rates) at every sample of a fitted revolution.
    """
    n = len(t)
    k = len(sel)
    gid = group
    pos = np.full(len(starts), -1)
    pos[sel] = np.arange(k)
    j = pos[gid]
    tm = np.zeros(len(starts))
    tm[sel] = tmid
    tau = np.where(j >= 0, t - tm[gid], 0.0)
    use = np.ones(n, bool) if use is None else np.asarray(use, bool) & np.isfinite(beta) & np.isfinite(psi)
    s_ = np.where(use, np.sin(np.where(use, psi, 0.0)), 0.0)
    c_ = np.where(use, np.cos(np.where(use, psi, 0.0)), 0.0)
    one = use.astype(float)
    bz = np.where(use, beta, 0.0)
    tau = tau * one
    sums = group_sums((one, s_, c_, s_ * s_, s_ * c_, c_ * c_, bz, bz * s_, bz * c_), starts, sel)
    # Σ τ x_i x_j: the response of the constant fit to a unit rate of each coefficient
    tsums = group_sums((tau, tau * s_, tau * c_, tau * s_ * s_, tau * s_ * c_, tau * c_ * c_), starts, sel)
    coef = np.full((k, 3), np.nan)
    leak = np.full((k, 3, 3), np.nan)
    ok = fit.copy()
    if ok.any():
        m, rhs = normal3(sums[ok])
        sol, good = solve_batched(m, rhs)
        idx = np.flatnonzero(ok)
        ok[idx[~good]] = False
        idx = idx[good]
        coef[idx] = sol[good]
        leak[idx] = np.linalg.solve(m[good], _sym3(tsums[idx]))
    raw = coef.copy()
    rates = np.zeros((k, 3))
    prev_ok = np.zeros(k, bool)
    next_ok = np.zeros(k, bool)
    prev_ok[1:] = contiguous & ok[1:] & ok[:-1]
    next_ok[:-1] = prev_ok[1:]
    leak = np.nan_to_num(leak)
    for _ in range(passes):  # a contraction: each pass shrinks the error by about ψ̇_cg T / 2π
        rates = rates_across(coef, tmid, prev_ok, next_ok)
        new = np.where(ok[:, None], raw - np.einsum("kij,kj->ki", leak, rates), np.nan)
        change = np.nanmax(np.abs(new - coef), initial=0.0)
        coef = new
        if change < tol:
            break
    cg = np.full((len(starts), 3), np.nan)
    rg = np.zeros((len(starts), 3))
    cg[sel], rg[sel] = coef, rates
    cj = cg[gid] + rg[gid] * tau[:, None]
    resid = np.where(use, beta - (cj[:, 0] + cj[:, 1] * s_ + cj[:, 2] * c_), np.nan)
    return coef, rates, ok, resid


def heading_at(t: np.ndarray, t_rev: np.ndarray, psi_rev: np.ndarray) -> np.ndarray:
    """Heading at times ``t``: linear in time between revolution headings, linear
    extrapolation beyond the first and last (constant if there is only one).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Times (s).
    t_rev, psi_rev : ndarray, shape (k,), k >= 1
        Revolution mid-times (s, increasing) and headings (rad, unwrapped).

    Returns
    -------
    ndarray, shape (n,)
        Heading (rad).
    """
    if len(t_rev) == 1:
        return np.full(len(t), psi_rev[0])
    out = np.interp(t, t_rev, psi_rev)
    lo = t < t_rev[0]
    hi = t > t_rev[-1]
    s0 = (psi_rev[1] - psi_rev[0]) / (t_rev[1] - t_rev[0])
    s1 = (psi_rev[-1] - psi_rev[-2]) / (t_rev[-1] - t_rev[-2])
    out[lo] = psi_rev[0] + s0 * (t[lo] - t_rev[0])
    out[hi] = psi_rev[-1] + s1 * (t[hi] - t_rev[-1])
    return out


def smooth_harmonics(
    t: np.ndarray,
    psi_w: np.ndarray,
    beta: np.ndarray,
    t_rev: np.ndarray,
    psi_cg_rev: np.ndarray,
    segment: np.ndarray | None = None,
    usable: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Per-sample β0, β1s, β1c from a sliding one-revolution window (for plots).

    For each sample, the least-squares fit of Eq. 11 to the samples whose azimuth lies
    within ±π of its own, in the same segment, by cumulative sums and ``searchsorted``.
    Samples whose window reaches a segment end or holds an unusable sample are NaN.

    Parameters
    ----------
    t, psi_w, beta : ndarray, shape (n,)
        Kinematics columns.
    t_rev, psi_cg_rev : ndarray, shape (k,)
        Revolution mid-times and headings (a revolutions table's ``t``, ``psi_cg``).
    segment, usable : ndarray, shape (n,), optional

    Returns
    -------
    dict with ``beta0, beta1s, beta1c`` (rad), shape (n,).
    """
    t = np.asarray(t, float)
    n = len(t)
    seg = np.zeros(n, np.int64) if segment is None else np.asarray(segment)
    use = np.isfinite(psi_w) & np.isfinite(beta) & (True if usable is None else np.asarray(usable, bool))
    spin = 1.0 if np.nansum(np.diff(psi_w)) >= 0 else -1.0
    phi = spin * np.where(use, psi_w, np.nan)
    new, starts, run = run_starts(seg)
    # a globally increasing key: runs stacked one after another with a 4π margin
    p0 = np.fmin.reduceat(phi, starts)
    p1 = np.fmax.reduceat(phi, starts)
    span = np.where(np.isfinite(p1 - p0), p1 - p0, 0.0) + 4 * math.pi
    base = np.concatenate([[0.0], np.cumsum(span)[:-1]])
    key = np.maximum.accumulate(np.where(use, phi - p0[run] + base[run], -np.inf))
    lo = np.searchsorted(key, key - math.pi, side="left")
    hi = np.searchsorted(key, key + math.pi, side="left")
    psi = psi_w - heading_at(t, np.asarray(t_rev, float), np.asarray(psi_cg_rev, float))
    s_, c_ = np.sin(psi), np.cos(psi)
    bz = np.where(use, beta, 0.0)
    w = use.astype(float)
    cols = np.column_stack([w, w * s_, w * c_, w * s_ * s_, w * s_ * c_, w * c_ * c_, bz, bz * s_, bz * c_])
    cols = np.where(np.isfinite(cols), cols, 0.0)
    cum = np.vstack([np.zeros((1, 9)), np.cumsum(cols, axis=0)])
    sums = cum[hi] - cum[lo]
    nbad = np.concatenate([[0], np.cumsum(~use)])
    ok = use & (hi - lo >= 3) & (nbad[hi] == nbad[lo]) & (run[np.maximum(lo, 0)] == run) & (run[np.maximum(hi - 1, 0)] == run)
    ok &= (key - math.pi >= base[run]) & (key + math.pi <= base[run] + span[run] - 4 * math.pi)
    out = np.full((n, 3), np.nan)
    m, rhs = normal3(sums[ok])
    out[ok] = solve_batched(m, rhs)[0]
    return {"beta0": out[:, 0], "beta1s": out[:, 1], "beta1c": out[:, 2]}
