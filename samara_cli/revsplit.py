"""Revolutions of a spinning wing: samples grouped into complete 2π turns of ψ_w, and the
times of the 2π crossings (part of the ``flap`` stage, :mod:`samara_cli.flap`).

With the spin sense ``s = sign(mean dψ_w/dt)``, revolution k of a data segment holds the
samples whose ``φ = s ψ_w`` lies in ``[2πk, 2π(k+1))`` (a running maximum of the turn index
keeps noise from splitting a turn); the first and last, partial, turns of a segment are
not revolutions. A crossing of ``φ = 2πk`` is timed by linear interpolation between the two
samples around it, then by the root of a least-squares cubic of φ(t) over ``half_window``
samples on each side (exact for a cubic phase, and averaging the azimuth noise of 2m
samples); samples then belong to the revolution whose start crossing precedes them.
Everything is vectorised: integer running maxima with per-segment offsets, ``searchsorted``
for the sample boundaries, batched 4x4 solves for the crossings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from samara_cli.errors import StageError

TWO_PI = 2.0 * math.pi

__all__ = ["RevolutionIndex", "azimuth_coverage", "find_revolutions", "run_starts", "solve_batched", "turn_numbers",
           "TWO_PI"]


@dataclass(frozen=True)
class RevolutionIndex:
    """Samples grouped into turns of the wing (see :func:`find_revolutions`).

    Attributes
    ----------
    start, stop : ndarray of int64, shape (g,)
        First sample and one past the last sample of each turn (group).
    level : ndarray of int64, shape (g,)
        k such that the group's samples have φ in [2πk, 2π(k+1)).
    candidate : ndarray of bool, shape (g,)
        Not the first or last (partial) group of its segment.
    step_ok : ndarray of bool, shape (g,)
        Entered from level k−1 and left to level k+1 (no skipped turn).
    t_start, t_end : ndarray, shape (g,)
        Interpolated crossing times, s (NaN where a neighbour sample is unusable).
    group : ndarray of int64, shape (n,)
        Group of each sample.
    phi : ndarray, shape (n,)
        ``s * psi_w`` (NaN where unusable).
    spin : int
        +1 counter-clockwise seen from above, −1 clockwise.
    """

    start: np.ndarray
    stop: np.ndarray
    level: np.ndarray
    candidate: np.ndarray
    step_ok: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    group: np.ndarray
    phi: np.ndarray
    spin: int


def run_starts(segment: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(new-run flag per sample, index of each run's first sample, run of each sample)."""
    n = len(segment)
    new = np.ones(n, bool)
    new[1:] = segment[1:] != segment[:-1]
    starts = np.flatnonzero(new)
    return new, starts, np.cumsum(new) - 1


def find_revolutions(
    t: np.ndarray, psi_w: np.ndarray, segment: np.ndarray | None = None, usable: np.ndarray | None = None,
    half_window: int = 10,
) -> RevolutionIndex:
    """Group samples into complete turns of ψ_w, per data segment, both spin senses.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Time, s, increasing.
    psi_w : ndarray, shape (n,)
        Unwrapped wing azimuth, rad (counter-clockwise from above, any spin sense).
    segment : ndarray of int, shape (n,), optional
        Data segment label; a revolution never spans a change. Default one segment.
    usable : ndarray of bool, shape (n,), optional
        Samples whose ψ_w may be used (default: finite ψ_w). Unusable samples take the
        turn index of the last usable one before them.
    half_window : int
        Samples each side of a crossing used to time it (local least-squares cubic of
        φ in time); 0 or 1 = linear interpolation between the two samples around it.

    Returns
    -------
    RevolutionIndex

    Raises
    ------
    StageError
        If ψ_w has no net rotation.
    """
    t = np.asarray(t, float)
    psi_w = np.asarray(psi_w, float)
    n = len(t)
    seg = np.zeros(n, np.int64) if segment is None else np.asarray(segment)
    use = np.isfinite(psi_w) if usable is None else (np.asarray(usable, bool) & np.isfinite(psi_w))
    new_run, rstarts, run = run_starts(seg)
    run_ends = np.concatenate([rstarts[1:], [n]]) - 1
    idx = np.arange(n)
    if use.all():
        ff = bf = fill = idx
    else:
        ff = np.maximum.accumulate(np.where(use, idx, -1))
        bf = np.minimum.accumulate(np.where(use, idx, n)[::-1])[::-1]
        fill = np.where(ff >= rstarts[run], ff, np.where(bf <= run_ends[run], bf, -1))
    first, last = bf[rstarts], ff[run_ends]
    ok = (first <= run_ends) & (last >= rstarts) & (last > first)
    total = float(np.sum(psi_w[last[ok]] - psi_w[first[ok]])) if ok.any() else 0.0
    if not (np.isfinite(total) and total != 0.0):
        raise StageError("the wing azimuth psi_w has no net rotation: no revolution to find")
    spin = 1 if total > 0 else -1
    if fill is idx:                      # every sample usable: the filled azimuth is phi itself
        phi = spin * psi_w
        phi_fill = phi
    else:
        phi = np.where(use, spin * psi_w, np.nan)
        phi_fill = np.where(fill >= 0, spin * psi_w[np.maximum(fill, 0)], 0.0)
    raw = np.floor(phi_fill / TWO_PI).astype(np.int64)
    # running maximum of the turn index inside each run, exact in integers
    lmin = np.minimum.reduceat(raw, rstarts)
    lmax = np.maximum.reduceat(raw, rstarts)
    base = np.concatenate([[0], np.cumsum(lmax - lmin + 1)[:-1]])
    key = np.maximum.accumulate(raw - lmin[run] + base[run])
    level = key - base[run] + lmin[run]
    new_g = new_run.copy()
    new_g[1:] |= level[1:] != level[:-1]
    start = np.flatnonzero(new_g)
    stop = np.concatenate([start[1:], [n]])
    first_in_run = new_run[start]
    last_in_run = np.concatenate([new_run[start[1:]], [True]])
    candidate = ~first_in_run & ~last_in_run
    glev = level[start]
    entry = np.concatenate([[0], np.diff(glev)])
    exit_ = np.concatenate([np.diff(glev), [0]])
    step_ok = candidate & (entry == 1) & (exit_ == 1)
    # crossing times of phi = 2π level at each group start (not first in run): linear
    # interpolation, then a local quadratic over 2m samples around it where possible
    a = np.maximum(start, 1)
    # the usable sample before the crossing: a - 1, or the last usable one before a hole
    # in the same run (a itself is usable: the level only steps at a usable sample)
    prev = ff[a - 1] if not use.all() else a - 1
    prev = np.where((prev >= rstarts[run[a]]) & (prev >= 0), prev, a - 1)
    p0, p1 = phi[prev], phi[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.clip((TWO_PI * glev - p0) / (p1 - p0), 0.0, 1.0)
    tc = np.where(first_in_run, np.nan, t[prev] + frac * (t[a] - t[prev]))
    if half_window > 1:
        tc = np.where(first_in_run, tc, _refine_crossings(t, phi, run, a, prev, glev, tc, half_window))
        # samples belong to the revolution whose (refined) crossing precedes them
        moved = np.searchsorted(t, tc, side="left")
        rs, re = rstarts[run[start]], run_ends[run[start]]
        new_start = np.where(first_in_run | ~np.isfinite(tc), start, np.clip(moved, rs + 1, re))
        if np.all(np.diff(new_start) > 0):  # else (two crossings within a frame) keep the phi split
            start = new_start
            stop = np.concatenate([start[1:], [n]])
    t_end = np.concatenate([tc[1:], [np.nan]])
    t_end = np.where(last_in_run, np.nan, t_end)
    mark = np.zeros(n, np.int64)
    mark[start] = 1
    group = np.cumsum(mark) - 1
    return RevolutionIndex(start, stop, glev, candidate, step_ok, tc, t_end, group, phi, spin)


def _refine_crossings(t, phi, run, a, prev, level, t_lin, m):
    """Crossing times of ``phi = 2π level`` from a least-squares cubic in time over the
    usable samples among the 2m around each linear-interpolation estimate ``t_lin`` (the
    sample ``a`` is the first usable one past it, ``prev`` the last usable one before it).
    Falls back to ``t_lin`` where the window leaves the run, holds fewer than m usable
    samples or fewer than two on either side, or the root is not within two intervals
    ``t[a] - t[prev]``."""
    n = len(t)
    off = np.arange(-m, m)
    idx = a[:, None] + off[None, :]
    inb = ((idx >= 0) & (idx < n)).all(1)
    idx = np.clip(idx, 0, n - 1)
    w = np.isfinite(phi[idx])
    ok = (inb & (run[idx] == run[a][:, None]).all(1) & np.isfinite(t_lin) & (w.sum(1) >= max(m, 4))
          & (w[:, :m].sum(1) >= 2) & (w[:, m:].sum(1) >= 2))
    h = np.maximum(t[np.minimum(a, n - 1)] - t[np.clip(prev, 0, n - 1)], 1e-300)
    s = (t[idx] - np.where(np.isfinite(t_lin), t_lin, 0.0)[:, None]) / h[:, None]
    y = phi[idx] - TWO_PI * level[:, None]
    s = np.where(ok[:, None] & w, s, 0.0)
    y = np.where(ok[:, None] & w, y, 0.0)
    pw = [w.astype(float), s]
    for _ in range(5):
        pw.append(pw[-1] * s)
    p = [x.sum(1) for x in pw]
    m4 = np.stack([np.stack(p[i:i + 4], -1) for i in range(4)], -2)
    rhs = np.stack([(y * pw[k]).sum(1) for k in range(4)], -1)
    c, good = solve_batched(m4[ok], rhs[ok])
    # root of the cubic nearest 0 by Newton from the root of its linear part
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = -c[:, 0] / c[:, 1]
        for _ in range(4):
            val = c[:, 0] + r * (c[:, 1] + r * (c[:, 2] + r * c[:, 3]))
            der = c[:, 1] + r * (2 * c[:, 2] + 3 * r * c[:, 3])
            r = r - val / der
    root = np.full(len(a), np.nan)
    root[ok] = r
    good_all = np.zeros(len(a), bool)
    good_all[np.flatnonzero(ok)[good]] = True
    good_all &= np.abs(root) < 2.0
    return np.where(good_all, t_lin + root * h, t_lin)


def solve_batched(m: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched solve of (k, p, p) systems; singular or non-finite ones give NaN, ok False."""
    out = np.full(rhs.shape, np.nan)
    ok = np.isfinite(m).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1)
    if ok.any():
        det = np.linalg.det(m[ok])
        scale = np.abs(m[ok]).max(axis=(1, 2))
        good = np.abs(det) > 1e-12 * scale ** m.shape[1]
        idx = np.flatnonzero(ok)[good]
        ok[:] = False
        ok[idx] = True
        if idx.size:
            out[idx] = np.linalg.solve(m[idx], rhs[idx][..., None])[..., 0]
    return out, ok


def held_input_moments(t: np.ndarray, u: np.ndarray, group: np.ndarray, starts: np.ndarray, sel: np.ndarray,
                       t_start: np.ndarray, t_end: np.ndarray) -> np.ndarray:
    """Shifted-Legendre coefficients of a held input over each revolution, exactly.

    The input holds each sample's value until the next sample (zero-order hold, as ingest
    attaches θ0 to the frames). Over a revolution, with σ = (t − t_start)/period ∈ [0, 1],
    its least-squares quadratic is ``a0 + a1 (2σ − 1) + a2 (6σ² − 6σ + 1)`` with
    ``a_k = (2k + 1) ∫₀¹ u L_k dσ``: a0 is the exact mean, a1 and a2 say where in the
    revolution the input changed (a step at σ_s of height h: a1 = 3 h σ_s (1 − σ_s)).
    Output error uses them to place an input change inside a revolution.

    Parameters
    ----------
    t, u : ndarray, shape (n,)
        Sample times (s) and held input values.
    group, starts : ndarray of int
        Group of every sample and first sample of every group (the first at sample 0).
    sel : ndarray of int, shape (k,)
        The groups that are revolutions (never the first group of the log).
    t_start, t_end : ndarray, shape (k,)
        Their crossing times, s.

    Returns
    -------
    ndarray, shape (k, 3): a0, a1, a2 in the input's unit (NaN where the input is).
    """
    k = len(sel)
    out = np.full((k, 3), np.nan)
    if k == 0:
        return out
    ts = np.full(len(starts), np.nan)
    te = np.full(len(starts), np.nan)
    ts[sel], te[sel] = t_start, t_end
    T = te - ts
    nxt = np.append(t[1:], np.inf)
    with np.errstate(invalid="ignore"):
        lo = (t - ts[group]) / T[group]
        hi = (np.minimum(nxt, te[group]) - ts[group]) / T[group]

    def F(s):  # antiderivatives of L0, L1, L2 on [0, 1]
        return np.stack([s, s * s - s, 2 * s**3 - 3 * s * s + s], -1)

    def Fk(s, j):  # component j of F, one sample-length array at a time
        return s if j == 0 else (s * s - s if j == 1 else 2 * s**3 - 3 * s * s + s)

    inside = np.isfinite(lo)
    nan_u = np.isnan(u)
    total = np.empty((k, 3))
    for j in range(3):
        piece = np.where(inside, u * (Fk(hi, j) - Fk(lo, j)), 0.0)
        piece[nan_u] = np.nan
        total[:, j] = np.add.reduceat(piece, starts)[sel]
    a = starts[sel]                                   # the sample before a holds over [t_start, t_a)
    total += u[a - 1, None] * (F((t[a] - t_start) / (t_end - t_start)) - F(np.zeros(k)))
    out[:] = total * np.array([1.0, 3.0, 5.0])
    return out


def azimuth_coverage(phi: np.ndarray, group: np.ndarray, use: np.ndarray, n_groups: int) -> np.ndarray:
    """Azimuth coverage of each group from its usable samples: 2π minus the largest azimuth
    step between consecutive usable samples, the step across the group's two ends (from its
    last usable sample round to its first) included.

    Parameters
    ----------
    phi : ndarray, shape (n,)
        ``s ψ_w`` (:attr:`RevolutionIndex.phi`), rad.
    group : ndarray of int, shape (n,)
        Group of every sample (non-decreasing).
    use : ndarray of bool, shape (n,)
        Usable samples (a non-finite ``phi`` is never usable).
    n_groups : int
        Number of groups.

    Returns
    -------
    ndarray, shape (n_groups,)
        Coverage, rad, in [0, 2π] (0 for a group with fewer than two usable samples).
    """
    i = np.flatnonzero(np.asarray(use, bool) & np.isfinite(phi))
    out = np.zeros(n_groups)
    if i.size < 2:
        return out
    gu, ph = group[i], phi[i]
    lo = np.searchsorted(gu, np.arange(n_groups), side="left")
    hi = np.searchsorted(gu, np.arange(n_groups), side="right")
    step = np.append(np.where(gu[1:] == gu[:-1], np.diff(ph), -np.inf), -np.inf)
    inner = np.maximum.reduceat(step, np.minimum(lo, len(step) - 1))
    ok = hi - lo >= 2
    last = np.maximum(hi - 1, 0)
    first = np.minimum(lo, len(ph) - 1)
    wrap = np.maximum(TWO_PI - (ph[last] - ph[first]), 0.0)
    out[ok] = np.clip(TWO_PI - np.maximum(inner[ok], wrap[ok]), 0.0, TWO_PI)
    return out


def turn_numbers(t_start: np.ndarray, t_end: np.ndarray, half_window: int = 5) -> np.ndarray:
    """Revolution numbers of consecutive crossing intervals, counting the turns a hole hides.

    A hole in the pose longer than a turn leaves one interval between two crossings that spans
    several turns (the azimuth's unwrapping across the hole cannot count them, so the wing's
    turn index steps by one there). Its number of turns is its length over the local period, the
    median length of the ``half_window`` intervals each side (and itself), rounded, at least 1;
    the next interval's number is this one's plus its turns. Without such a hole every interval
    is one turn and the numbers are 0, 1, 2, ... Intervals without both crossing times count
    one turn.

    Parameters
    ----------
    t_start, t_end : ndarray, shape (k,)
        Crossing times of the intervals, s, time-ordered (NaN where not timed).
    half_window : int
        Intervals each side in the local period.

    Returns
    -------
    rev : ndarray of int64, shape (k,)
    """
    span = np.asarray(t_end, np.float64) - np.asarray(t_start, np.float64)
    k = span.size
    if k == 0:
        return np.zeros(0, np.int64)
    win = np.lib.stride_tricks.sliding_window_view(np.pad(span, half_window, constant_values=np.nan),
                                                   2 * half_window + 1)
    srt = np.sort(win, axis=1)                       # NaN last
    c = np.isfinite(win).sum(axis=1)
    lo = np.take_along_axis(srt, np.maximum((c - 1) // 2, 0)[:, None], 1)[:, 0]
    hi = np.take_along_axis(srt, np.maximum(c // 2, 0)[:, None], 1)[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        local = np.where(c > 0, 0.5 * (lo + hi), np.nan)
        ratio = span / local
    turns = np.where(np.isfinite(ratio) & (ratio > 0), np.maximum(np.rint(ratio), 1.0), 1.0).astype(np.int64)
    return np.concatenate([[0], np.cumsum(turns)[:-1]]).astype(np.int64)
