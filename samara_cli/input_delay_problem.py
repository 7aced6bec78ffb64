"""The least-squares problem of the input-delay estimate (:mod:`samara_cli.input_delay`):
its rows (one-revolution windows of the flight that the delayed input log covers for every
delay searched), the response and base regressors on them, and the input terms and per-block
normal equations at a whole grid of delays at once.

The input terms at a delay ``d`` are the one-revolution means of the input's repeated
integrals, exact (the m-th integral of the zero-order hold is a polynomial between the log's
samples), evaluated for every delay of a grid in one pass over the rows (the sample index of
each window end carried from one delay to the next); every number is computed by the same
operations as one delay at a time, so a grid gives the same costs to the last bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: evaluation rows at most (the averaged signals are smooth: a regular subsample loses nothing)
MAX_ROWS = 40_000
#: longest piece of flight with one set of integration constants, s
CHUNK_S = 10.0
#: the regressors of one batch of delays take at most this many float64 values (~16 MB)
BATCH_VALUES = 1 << 21


def _runs(t: np.ndarray, segment: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Run id of each usable frame: a new run at a segment change or after an unusable frame."""
    brk = np.ones(t.size, bool)
    brk[1:] = (segment[1:] != segment[:-1]) | ~usable[:-1]
    return np.cumsum(brk)[usable]


def _integral(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral of y(t), starting at 0."""
    out = np.zeros(t.size)
    np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t), out=out[1:])
    return out


def _starts(run: np.ndarray) -> np.ndarray:
    """First row of each run of equal ids."""
    return np.flatnonzero(np.concatenate([[True], run[1:] != run[:-1]]))


def _hold_knots(s: np.ndarray, u: np.ndarray, m: int) -> list[np.ndarray]:
    """[u, I₁, …, I_m] at the sample times ``s``: the zero-order hold of ``u`` and its
    repeated integrals (0 at ``s[0]``), exact: I_j(s_{k+1}) = Σ_i I_{j−i}(s_k) Δ^i / i!."""
    ds = np.diff(s)
    out = [np.asarray(u, dtype=np.float64)]
    for j in range(1, m + 1):
        inc = np.zeros(ds.size)
        for i in range(1, j + 1):
            inc += out[j - i][:-1] * ds ** i / math.factorial(i)
        big = np.zeros(s.size)
        big[1:] = np.cumsum(inc)
        # I_j(s_{k+1}) = I_j(s_k) + Σ_{i≥1} I_{j−i}(s_k) Δ^i/i!: the cumulative sum of the increments
        out.append(big)
    return out


def _hold_integral_grid(s: np.ndarray, knots: list[np.ndarray], m: int, t_win: np.ndarray,
                        grid: np.ndarray) -> np.ndarray:
    """``I_m(t_win − d)`` at every delay ``d`` of ``grid``, shape (G, n), exact: the m-th
    integral of the zero-order hold is the polynomial ``Σ_{i=0..m} I_{m−i}(s_k) x^i / i!`` in
    ``x = τ − s_k`` from the last sample ``s_k`` at or before τ (the first sample before it),
    its terms added in that order.

    Along an increasing grid τ only decreases, so each τ's sample index is carried from the
    previous delay and stepped back past the samples τ passed (a binary search only at the
    first delay, where the grid goes back, or when ``s`` is not in order); by a single step
    when the grid moved less than the closest two samples."""
    kst = np.ascontiguousarray(np.column_stack([knots[m - i] for i in range(m + 1)]))
    below = np.array(s, dtype=np.float64)
    below[0] = -math.inf                      # never step back before the first sample
    gap = float(np.min(np.diff(s))) if s.size > 1 else math.inf
    ordered = gap >= 0                        # else (times not in order, NaN) a binary search every time
    # rounding of τ = t − d: far below any sample spacing that makes the single step exact
    slack = 1e-9 + 8 * np.finfo(np.float64).eps * (float(np.max(np.abs(t_win), initial=0.0))
                                                   + float(np.max(np.abs(grid), initial=0.0)))
    out = np.empty((grid.size, t_win.size))
    k = np.empty(0, np.int64)
    d_prev = math.inf
    for g, d in enumerate(grid.tolist()):
        tau = t_win - d
        if d < d_prev or not ordered:
            k = np.searchsorted(s, tau, side="right") - 1
            np.maximum(k, 0, out=k)
        elif d - d_prev + slack < gap:        # past one sample at most
            k -= np.take(below, k) > tau
        else:
            while True:
                back = np.take(below, k) > tau
                if not back.any():
                    break
                k -= back
        d_prev = d
        kn = np.take(kst, k, axis=0)
        x = tau - np.take(s, k)
        row = out[g]
        np.add(kn[:, 0], 0.0, out=row)        # 0 + the i = 0 term
        for i in range(1, m + 1):
            term = kn[:, i] * (x if i == 1 else x ** i)
            if i > 1:
                term /= math.factorial(i)
            row += term
    return out


def _block_stats(x: np.ndarray, y: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-block normal equations: XᵀX (K, p, p), Xᵀy (K, p), yᵀy (K,)."""
    k = bounds.size - 1
    p = x.shape[1]
    xtx, xty, yty = np.empty((k, p, p)), np.empty((k, p)), np.empty(k)
    for i in range(k):
        a, b = bounds[i], bounds[i + 1]
        xb, yb = x[a:b], y[a:b]
        xtx[i], xty[i], yty[i] = xb.T @ xb, xb.T @ yb, yb @ yb
    return xtx, xty, yty


def _cost(xtx: np.ndarray, xty: np.ndarray, yty: float) -> float:
    """Residual sum of squares of the least-squares fit from its normal equations."""
    scale = np.sqrt(np.maximum(np.diag(xtx), 1e-300))
    a = xtx / np.outer(scale, scale)
    c = np.linalg.lstsq(a, xty / scale, rcond=1e-12)[0]
    return float(yty - c @ (xty / scale))


def _within(x: np.ndarray, st: np.ndarray, cnt: np.ndarray, dt: np.ndarray, stt: np.ndarray,
            axis: int) -> np.ndarray:
    """Columns (rows along ``axis``: 0 of (rows, k), 1 of (G, rows, k)) less their per-run
    straight line in t (two integration constants per run): runs start at ``st`` and hold
    ``cnt`` rows, ``dt`` is each row's time less its run's mean, ``stt`` (runs, 1) the runs'
    Σdt² (1 where 0)."""
    xm = np.add.reduceat(x, st, axis=axis) / cnt[:, None]
    xc = x - np.repeat(xm, cnt, axis=axis)
    slope = np.add.reduceat(dt[:, None] * xc, st, axis=axis) / stt
    return xc - dt[:, None] * np.repeat(slope, cnt, axis=axis)


@dataclass(frozen=True, eq=False)
class DelayProblem:
    """The rows and regressors of the input-delay fit (:func:`delay_problem`).

    Attributes
    ----------
    s : ndarray, shape (k,)
        The input log's sample times, s (before any delay).
    holds : dict of str to list of ndarray
        Per varying input, its zero-order hold and repeated integrals at ``s``.
    order : dict of str to int
        Per input, the number of integrations between it and the response.
    te, ta, tb, span : ndarray, shape (n,)
        Each row's time, its one-revolution window ``[ta, tb]`` and ``tb − ta``, s.
    run, t_run : ndarray, shape (n,)
        Each row's piece of flight (its own integration constants) and time from the piece's start, s.
    y : ndarray, shape (n,)
        The response (one-revolution means, each piece's straight line in t removed).
    base : ndarray, shape (n, q)
        The regressors without the input terms: an orthonormal basis × √n.
    bounds : ndarray, shape (blocks + 1,)
        Row bounds of the jackknife blocks.
    response : str
        ``omega`` or ``beta``.
    h, window_s : float
        The frame period and one revolution, s.
    """

    s: np.ndarray
    holds: dict[str, list[np.ndarray]]
    order: dict[str, int]
    te: np.ndarray
    ta: np.ndarray
    tb: np.ndarray
    span: np.ndarray
    run: np.ndarray
    t_run: np.ndarray
    y: np.ndarray
    base: np.ndarray
    bounds: np.ndarray
    response: str
    h: float
    window_s: float
    _within: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

    @property
    def blocks(self) -> int:
        return int(self.bounds.size - 1)

    def within(self, x: np.ndarray, axis: int = 0) -> np.ndarray:
        """``x`` less each piece's straight line in t along ``axis`` (the rows)."""
        return _within(x, *self._within, axis)

    def inputs_at(self, grid: np.ndarray) -> np.ndarray:
        """The input terms at every delay of ``grid`` (increasing, s), before the per-piece
        lines and the base are removed: shape (G, n, inputs)."""
        x = np.empty((grid.size, self.te.size, len(self.holds)))
        for c, (name, kn) in enumerate(self.holds.items()):
            v = _hold_integral_grid(self.s, kn, self.order[name] + 1, self.tb, grid)
            v -= _hold_integral_grid(self.s, kn, self.order[name] + 1, self.ta, grid)
            v /= self.span
            x[:, :, c] = v
        return x

    def design(self, grid: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The regressors ``[base, input terms]`` at every delay of ``grid``, shape (G, n, p),
        the input terms less what the base spans; into ``out`` (at least G deep, its base
        columns set already) when given."""
        q, n = self.base.shape[1], self.te.size
        x = self.within(self.inputs_at(grid), axis=1)
        x -= np.matmul(self.base, np.matmul(self.base.T, x)) / n   # the part the base does not span
        if out is None:
            out = np.empty((grid.size, n, q + x.shape[2]))
            out[:, :, :q] = self.base
        full = out[:grid.size]
        full[:, :, q:] = x
        return full

    def block_stats(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-block normal equations at every delay of ``grid``: XᵀX (G, K, p, p), Xᵀy (G, K, p),
        and yᵀy (K,) (the same for every delay)."""
        q, n, k = self.base.shape[1], self.te.size, self.blocks
        p = q + len(self.holds)
        bd = self.bounds
        xtx, xty = np.empty((grid.size, k, p, p)), np.empty((grid.size, k, p))
        batch = max(1, BATCH_VALUES // (n * p))
        buf = np.empty((min(batch, grid.size), n, p))
        buf[:, :, :q] = self.base
        for g0 in range(0, grid.size, batch):
            des = self.design(grid[g0:g0 + batch], buf)
            for i in range(k):
                fb = des[:, bd[i]:bd[i + 1]]
                fbt = fb.transpose(0, 2, 1)
                xtx[g0:g0 + batch, i] = fbt @ fb
                xty[g0:g0 + batch, i] = fbt @ self.y[bd[i]:bd[i + 1]]
        yty = np.array([self.y[bd[i]:bd[i + 1]] @ self.y[bd[i]:bd[i + 1]] for i in range(k)])
        return xtx, xty, yty

    def costs(self, grid: np.ndarray) -> np.ndarray:
        """The cost J (residual sum of squares of the fit on every row) at every delay of ``grid``."""
        xtx, xty, yty = self.block_stats(grid)
        ysum = float(yty.sum())
        return np.array([_cost(xtx[g].sum(0), xty[g].sum(0), ysum) for g in range(grid.size)])


def delay_problem(kin: Mapping[str, Any], t_in: np.ndarray, inputs: Mapping[str, np.ndarray],
                  applied_delay_s: float = 0.0, max_delay_s: float = 0.25, blocks: int = 10,
                  response: str | None = None) -> tuple[DelayProblem | None, dict[str, Any]]:
    """The fit's rows and regressors (parameters as :func:`samara_cli.input_delay.estimate_input_delay`).

    Returns
    -------
    problem : DelayProblem or None
        None when there is nothing to fit (the dict says why).
    out : dict
        The estimate's result so far: ``applied_s``, ``method``; with ``identified`` False and
        a ``reason`` when ``problem`` is None.
    """
    out: dict[str, Any] = {"applied_s": float(applied_delay_s), "method": "cross-correlation, then least squares "
                           "on a grid (one-revolution means of the spin rate), jackknife s.e."}
    s = np.asarray(t_in, dtype=np.float64)
    chans = {k: np.asarray(v, dtype=np.float64) for k, v in inputs.items()
             if np.size(v) > 1 and np.nanmax(v) > np.nanmin(v)}
    if not chans or s.size < 2:
        return None, {**out, "identified": False, "reason": "no input varies"}
    t = np.asarray(kin["t"], dtype=np.float64)
    beta = np.asarray(kin["beta"], dtype=np.float64)
    omega = np.abs(np.asarray(kin["omega"], dtype=np.float64))
    valid = np.asarray(kin["valid"], bool) if "valid" in kin else np.ones(t.size, bool)
    seg = np.asarray(kin["segment"], np.int64) if "segment" in kin else np.zeros(t.size, np.int64)
    usable = valid & np.isfinite(beta) & np.isfinite(omega) & np.isfinite(t)
    if usable.sum() < 100:
        return None, {**out, "identified": False, "reason": "too few valid frames"}
    rid = _runs(t, seg, usable)
    tu, bu, ou = t[usable], beta[usable], omega[usable]
    h = float(np.median(np.diff(tu)))
    w = 2 * math.pi / float(np.median(ou))
    if "psi_w" in kin:     # the spin angle, made increasing: windows of exactly one revolution
        psi = np.asarray(kin["psi_w"], dtype=np.float64)[usable]
        psi = psi * (1.0 if psi[-1] >= psi[0] else -1.0)
    else:                  # no spin angle: from Ω (a user's table)
        psi = _integral(tu, ou)
    lo_in, hi_in = float(s[0]), float(s[-1])
    d_a = float(applied_delay_s)
    # rows whose one-revolution window lies in one run (ψ increasing through it) and whose
    # delayed input window is in the log for every delay searched (the same rows for every d)
    stride = max(1, tu.size // MAX_ROWS)
    idx = np.arange(0, tu.size, stride)
    te, pe, r_e = tu[idx], psi[idx], rid[idx]
    ta = np.interp(pe - math.pi, psi, tu)
    tb = np.interp(pe + math.pi, psi, tu)
    ia = np.clip(np.searchsorted(tu, ta), 0, tu.size - 1)
    ib = np.clip(np.searchsorted(tu, tb) - 1, 0, tu.size - 1)
    mono = np.concatenate([[True], np.diff(psi) > 0])
    bad_run = np.zeros(int(rid.max()) + 2, bool)
    bad_run[rid[~mono]] = True
    ok = ((rid[ia] == r_e) & (rid[ib] == r_e) & (pe - math.pi > psi[0]) & (pe + math.pi < psi[-1])
          & ~bad_run[r_e] & (tb > ta)
          & (ta - d_a - max_delay_s >= lo_in) & (tb - d_a + max_delay_s <= hi_in))
    te, ta, tb, run = te[ok], ta[ok], tb[ok], r_e[ok]
    # pieces of at most CHUNK_S, each with its own integration constants (a slow drift over
    # minutes is not the input's), and only those in which an input changes
    if te.size:
        st = _starts(run)
        t_first = np.repeat(te[st], np.diff(np.concatenate([st, [run.size]])))
        run = run * 100_000 + np.floor((te - t_first) / CHUNK_S).astype(np.int64)
        st = _starts(run)
        en = np.concatenate([st[1:], [run.size]]) - 1
        lo_t, hi_t = ta[st] - d_a - max_delay_s, tb[en] - d_a + max_delay_s
        active = np.zeros(st.size, bool)
        for v in chans.values():
            n_changes = np.concatenate([[0], np.cumsum(np.diff(v) != 0)])
            i0 = np.clip(np.searchsorted(s, lo_t, side="right") - 1, 0, s.size - 1)
            i1 = np.clip(np.searchsorted(s, hi_t, side="right") - 1, 0, s.size - 1)
            active |= n_changes[i1] > n_changes[i0]
        keep = np.repeat(active, en - st + 1)
        te, ta, tb, run = te[keep], ta[keep], tb[keep], run[keep]
    if te.size < 20 * blocks:
        return None, {**out, "identified": False, "reason": "too little flight inside the input log"}
    span = tb - ta

    def avg(y_int: np.ndarray) -> np.ndarray:
        """Mean over each row's revolution of the series whose integral (per frame) is ``y_int``."""
        return (np.interp(tb, tu, y_int) - np.interp(ta, tu, y_int)) / span

    t_run = te - np.repeat(te[_starts(run)], np.diff(np.concatenate([_starts(run), [run.size]])))

    st_w = _starts(run)
    cnt_w = np.diff(np.concatenate([st_w, [run.size]]))
    dt_w = t_run - np.repeat(np.add.reduceat(t_run, st_w) / cnt_w, cnt_w)
    stt_w = np.add.reduceat(dt_w * dt_w, st_w)
    stt_w = np.where(stt_w > 0, stt_w, 1.0)[:, None]

    def within(x: np.ndarray) -> np.ndarray:
        return _within(x, st_w, cnt_w, dt_w, stt_w, 0)

    resp = response or "omega"
    t0 = float(te[0])       # MA[t] = (t_a + t_b)/2 differs from the row time where Ω varies: its own column
    # ψ less its mean rate (the same model: the difference is in the t and t² columns), for conditioning
    ipsi = _integral(tu, psi - psi[0] - (tu - tu[0]) * (psi[-1] - psi[0]) / (tu[-1] - tu[0]))
    if resp == "omega":      # Ω̄ over the revolution is 2π / its duration; ψ = ∫Ω
        y = 2 * math.pi / span if "psi_w" in kin else avg(_integral(tu, ou))
        base = within(np.column_stack([0.5 * (ta + tb) - t0, ((tb - t0) ** 3 - (ta - t0) ** 3) / (3 * span),
                                       avg(ipsi), avg(_integral(tu, ipsi))]))
        # relative degree of Ω to each input: 2 for θ0 (through the coning β0), 1 for the rest (a motor torque)
        order = {k: (2 if k == "theta0" else 1) for k in chans}
    else:
        ib_ = _integral(tu, bu)
        y = avg(ib_)
        base = within(np.column_stack([0.5 * (ta + tb) - t0, avg(_integral(tu, ib_)), avg(ipsi)]))
        order = {k: 1 for k in chans}
    y = within(y[:, None])[:, 0]
    # an orthonormal basis of the same columns (the fits, hence J(d), are the same): the raw
    # columns (t², ∫ψ over minutes) are nearly collinear and their normal equations ill-conditioned
    base = np.linalg.qr(base / np.maximum(np.linalg.norm(base, axis=0), 1e-300))[0] * math.sqrt(te.size)
    holds = {k: _hold_knots(s, v - v[0], order[k] + 1) for k, v in chans.items()}
    bounds = np.linspace(0, te.size, blocks + 1).astype(np.int64)
    prob = DelayProblem(s=s, holds=holds, order=order, te=te, ta=ta, tb=tb, span=span, run=run, t_run=t_run,
                        y=y, base=base, bounds=bounds, response=resp, h=h, window_s=w,
                        _within=(st_w, cnt_w, dt_w, stt_w))
    return prob, out
