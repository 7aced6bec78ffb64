"""Turn geometry over sliding windows of revolutions: circle fits, local slopes, derivatives.

Everything here is batched over *all* windows at once: a window is a row of an
``(n, W)`` index matrix into the per-revolution series (centred on each revolution,
clipped to the run of revolutions it belongs to), with a boolean mask for the clipped
places. There is no Python loop over windows or revolutions; the only loop is over a
fixed number of Gauss–Newton iterations, each a batched 3x3 solve.

Windows are gathered rather than formed from cumulative sums so that every window
is centred on its own mean before the moments are taken (cumulative raw moments of
positions several metres from the origin lose digits in the circle fit).

Functions
---------
runs_from_gaps      run index of a time series broken at large gaps
window_index        centred sliding windows clipped to runs, as (index, mask)
circle_fit_kasa     algebraic (Kåsa) circle fit, batched
circle_fit_refine   geometric (orthogonal distance) refinement by Gauss–Newton, batched
sliding_circle      the two above over centred windows of a series of points
sliding_slope       local least-squares slope (and value) over centred windows
sliding_derivative  derivative of a local least-squares quadratic over centred windows
central_difference  second-order derivative on a non-uniform grid, within runs

References
----------
I. Kåsa, "A circle fitting procedure and its error analysis", IEEE Trans. Instrum. Meas.
    IM-25(1), 8–14, 1976.
N. Chernov, "Circular and Linear Regression: Fitting Circles and Lines by Least Squares",
    CRC Press, 2010 (geometric fit, Gauss–Newton on (a, b, R)).
B. Fornberg, "Generation of finite difference formulas on arbitrarily spaced grids",
    Math. Comp. 51(184), 699–706, 1988.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "runs_from_gaps",
    "window_index",
    "circle_fit_kasa",
    "circle_fit_refine",
    "sliding_circle",
    "sliding_slope",
    "sliding_derivative",
    "central_difference",
]


def runs_from_gaps(t_start: np.ndarray, t_end: np.ndarray, max_gap: float) -> np.ndarray:
    """Run index (0, 1, ...) of consecutive intervals, a new run wherever the pause
    between one interval's end and the next one's start exceeds ``max_gap``.

    Parameters
    ----------
    t_start, t_end : ndarray, shape (n,)
        Start and end time of each interval (a revolution), s, time-ordered.
    max_gap : float
        Largest pause, s, that keeps two intervals in one run.

    Returns
    -------
    run : ndarray of int64, shape (n,)
    """
    t_start = np.asarray(t_start, float)
    t_end = np.asarray(t_end, float)
    if t_start.size == 0:
        return np.zeros(0, np.int64)
    pause = t_start[1:] - t_end[:-1]
    brk = ~(pause <= max_gap)  # NaN breaks too
    return np.concatenate([[0], np.cumsum(brk)]).astype(np.int64)


def window_index(n: int, half: int, run: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centred windows ``[i - half, i + half]`` clipped to the run of ``i``.

    Parameters
    ----------
    n : int
        Series length.
    half : int
        Half-width, in samples (window of ``2*half + 1``).
    run : ndarray of int, shape (n,), optional
        Run index, non-decreasing; windows never cross a run change. Default one run.

    Returns
    -------
    index : ndarray of int64, shape (n, 2*half + 1)
        Indices into the series (clipped to ``[0, n-1]`` where masked).
    mask : ndarray of bool, same shape
        True where the index belongs to the window.
    """
    half = int(half)
    if half < 0:
        raise ValueError("half must be >= 0")
    i = np.arange(n)
    if run is None:
        lo = np.zeros(n, np.int64)
        hi = np.full(n, n - 1, np.int64)
    else:
        run = np.asarray(run)
        new = np.concatenate([[True], run[1:] != run[:-1]]) if n else np.zeros(0, bool)
        starts = np.flatnonzero(new)
        ends = np.concatenate([starts[1:], [n]]) - 1
        rid = np.cumsum(new) - 1
        lo = starts[rid]
        hi = ends[rid]
    off = np.arange(-half, half + 1)
    idx = i[:, None] + off[None, :]
    mask = (idx >= lo[:, None]) & (idx <= hi[:, None])
    return np.clip(idx, 0, max(n - 1, 0)), mask


def _solve3(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched 3x3 solve; singular or non-finite systems give NaN (and ok False)."""
    k = a.shape[0]
    out = np.full((k, 3), np.nan)
    finite = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=1)
    scale = np.abs(a).max(axis=(1, 2), initial=0.0)
    det = np.zeros(k)
    if finite.any():
        det[finite] = np.linalg.det(a[finite])
    ok = finite & (np.abs(det) > 1e-13 * np.maximum(scale, 1e-300) ** 3)
    if ok.any():
        out[ok] = np.linalg.solve(a[ok], b[ok][..., None])[..., 0]
    return out, ok


def circle_fit_kasa(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Algebraic (Kåsa) circle fit of each row of points.

    Minimises ``sum (x² + y² + D x + E y + F)²`` over the masked points of each row
    (after centring the row on its mean), a linear least-squares problem.

    Parameters
    ----------
    x, y : ndarray, shape (k, W)
        Point coordinates, m; values where ``mask`` is False are ignored.
    mask : ndarray of bool, shape (k, W)

    Returns
    -------
    cx, cy, r : ndarray, shape (k,)
        Centre and radius, m. NaN for rows with fewer than 3 points or collinear points.
    """
    m = mask & np.isfinite(x) & np.isfinite(y)
    w = m.astype(float)
    cnt = w.sum(axis=1)
    safe = np.maximum(cnt, 1.0)
    xm = np.where(m, x, 0.0).sum(axis=1) / safe
    ym = np.where(m, y, 0.0).sum(axis=1) / safe
    u = np.where(m, x - xm[:, None], 0.0)
    v = np.where(m, y - ym[:, None], 0.0)
    z = u * u + v * v
    suu, svv, suv = (u * u).sum(1), (v * v).sum(1), (u * v).sum(1)
    su, sv = u.sum(1), v.sum(1)
    a = np.stack([np.stack([suu, suv, su], -1), np.stack([suv, svv, sv], -1), np.stack([su, sv, cnt], -1)], -2)
    b = -np.stack([(z * u).sum(1), (z * v).sum(1), z.sum(1)], -1)
    sol, ok = _solve3(a, b)
    ok &= cnt >= 3
    a0 = -sol[:, 0] / 2.0
    b0 = -sol[:, 1] / 2.0
    r2 = a0 * a0 + b0 * b0 - sol[:, 2]
    ok &= r2 > 0
    r = np.where(ok, np.sqrt(np.where(ok, r2, 1.0)), np.nan)
    return np.where(ok, a0 + xm, np.nan), np.where(ok, b0 + ym, np.nan), r


def circle_fit_refine(
    x: np.ndarray,
    y: np.ndarray,
    mask: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    r: np.ndarray,
    iterations: int = 8,
) -> dict[str, np.ndarray]:
    """Geometric circle fit: minimise ``sum (|p_i - c| - r)²`` by Gauss–Newton, all rows at once.

    Parameters
    ----------
    x, y, mask : ndarray, shape (k, W)
        Points (m) and which of them belong to each row.
    cx, cy, r : ndarray, shape (k,)
        Starting centre and radius (e.g. :func:`circle_fit_kasa`), m. NaN rows stay NaN.
    iterations : int
        Gauss–Newton steps (each a batched 3x3 solve). Convergence is quadratic near the
        solution; 8 steps reach machine precision from a Kåsa start on any arc that is
        not almost straight.

    Returns
    -------
    dict with ``cx, cy, r`` (m), ``rms`` (orthogonal residual RMS, m), ``n`` (points),
    ``se_r`` (standard error of r from ``rms² (JᵀJ)⁻¹``, m), ``side`` (+1 if most
    points' successive motion goes counter-clockwise about the centre, -1 clockwise).
    """
    m = mask & np.isfinite(x) & np.isfinite(y)
    cnt = m.sum(axis=1).astype(float)
    safe = np.maximum(cnt, 1.0)
    xm = np.where(m, x, 0.0).sum(1) / safe
    ym = np.where(m, y, 0.0).sum(1) / safe
    u = np.where(m, x - xm[:, None], 0.0)
    v = np.where(m, y - ym[:, None], 0.0)
    p = np.stack([cx - xm, cy - ym, r], -1)
    good = np.isfinite(p).all(axis=1) & (cnt >= 3)
    p = np.where(good[:, None], p, 0.0)
    def normal(du, dv, m, cnt, res=None):
        d = np.hypot(du, dv)
        dsafe = np.where(d > 0, d, 1.0)
        j0 = np.where(m, -du / dsafe, 0.0)
        j1 = np.where(m, -dv / dsafe, 0.0)
        s01 = (j0 * j1).sum(1)
        s02 = -j0.sum(1)
        s12 = -j1.sum(1)
        a = np.stack([np.stack([(j0 * j0).sum(1), s01, s02], -1), np.stack([s01, (j1 * j1).sum(1), s12], -1),
                      np.stack([s02, s12, cnt], -1)], -2)
        if res is None:
            return a, None, d
        g = np.stack([(j0 * res).sum(1), (j1 * res).sum(1), -res.sum(1)], -1)
        return a, g, d

    # Gauss-Newton, row by row independent: a row whose step no longer changes it (a fixed point
    # in floating point) or that failed would repeat the same step, so it leaves the batch --
    # the same numbers as every row taking all the steps, at the cost of the rows still moving
    act = np.flatnonzero(good)
    for _ in range(int(iterations)):
        if act.size == 0:
            break
        pa, ma = p[act], m[act]
        du = u[act] - pa[:, 0:1]
        dv = v[act] - pa[:, 1:2]
        res = np.where(ma, np.hypot(du, dv) - pa[:, 2:3], 0.0)
        jtj, jtr, _ = normal(du, dv, ma, cnt[act], res)
        step, ok = _solve3(jtj, -jtr)
        pn = pa + np.where(ok[:, None], step, 0.0)
        good[act] = ok
        p[act] = pn
        act = act[ok & ~(pn == pa).all(1)]
    du = u - p[:, 0:1]
    dv = v - p[:, 1:2]
    jtj, _, d = normal(du, dv, m, cnt)
    res = np.where(m, d - p[:, 2:3], 0.0)
    dof = np.maximum(cnt - 3, 1.0)
    rms = np.sqrt((res * res).sum(1) / dof)
    inv_rr, ok = _solve3(jtj, np.broadcast_to(np.array([0.0, 0.0, 1.0]), (len(cnt), 3)).copy())
    se_r = np.sqrt(np.abs(inv_rr[:, 2])) * rms
    # sense of motion about the centre: sign of the summed cross products of successive radii
    cross = du[:, :-1] * dv[:, 1:] - dv[:, :-1] * du[:, 1:]
    cross = np.where(m[:, :-1] & m[:, 1:], cross, 0.0).sum(1)
    good &= p[:, 2] > 0
    nan = np.where(good, 1.0, np.nan)
    return {
        "cx": (p[:, 0] + xm) * nan,
        "cy": (p[:, 1] + ym) * nan,
        "r": p[:, 2] * nan,
        "rms": rms * nan,
        "n": cnt.astype(np.int64),
        "se_r": se_r * nan,
        "side": np.where(good, np.sign(cross), 0.0),
    }


def sliding_circle(
    x: np.ndarray,
    y: np.ndarray,
    half: int,
    run: np.ndarray | None = None,
    iterations: int = 8,
    max_radius: float = np.inf,
) -> dict[str, np.ndarray]:
    """Circle fitted to the points of a centred sliding window around each point.

    Algebraic (Kåsa) fit, then geometric refinement (:func:`circle_fit_refine`).

    Parameters
    ----------
    x, y : ndarray, shape (n,)
        Horizontal positions, m, in time order.
    half : int
        Window half-width in points (window ``2*half + 1``), clipped at run ends.
    run : ndarray of int, shape (n,), optional
        Run index; windows do not cross run changes.
    iterations : int
        Gauss–Newton steps.
    max_radius : float
        Fits with a larger radius (an almost straight path), m, are returned as NaN.

    Returns
    -------
    dict as :func:`circle_fit_refine`, one entry per point.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    idx, mask = window_index(len(x), half, run)
    xw, yw = x[idx], y[idx]
    cx, cy, r = circle_fit_kasa(xw, yw, mask)
    out = circle_fit_refine(xw, yw, mask, cx, cy, r, iterations)
    big = ~(out["r"] <= max_radius)
    for k in ("cx", "cy", "r", "rms", "se_r"):
        out[k] = np.where(big, np.nan, out[k])
    out["side"] = np.where(big, 0.0, out["side"])
    return out


def sliding_slope(
    t: np.ndarray, y: np.ndarray, half: int, run: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares straight line through a centred window around each point.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
        Abscissa (s) and values; NaN values are left out of the windows they fall in.
    half : int
        Half-width in points, clipped at run ends.
    run : ndarray of int, shape (n,), optional
        Run index; windows do not cross run changes.

    Returns
    -------
    slope : ndarray, shape (n,)
        dy/dt of the local line (NaN with fewer than 2 points).
    value : ndarray, shape (n,)
        The local line evaluated at ``t[i]`` (a smoothed ``y``).
    se : ndarray, shape (n,)
        Standard error of the slope from the window residuals (NaN with < 3 points).
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    idx, mask = window_index(len(t), half, run)
    m = mask & np.isfinite(y[idx]) & np.isfinite(t[idx])
    cnt = m.sum(1).astype(float)
    safe = np.maximum(cnt, 1.0)
    tc = np.where(m, t[idx] - t[:, None], 0.0)
    yw = np.where(m, y[idx], 0.0)
    tm = tc.sum(1) / safe
    ym = yw.sum(1) / safe
    dt = np.where(m, tc - tm[:, None], 0.0)
    dy = np.where(m, yw - ym[:, None], 0.0)
    stt = (dt * dt).sum(1)
    ok = (cnt >= 2) & (stt > 0)
    slope = np.where(ok, (dt * dy).sum(1) / np.where(ok, stt, 1.0), np.nan)
    value = ym - slope * tm
    res = np.where(m, dy - slope[:, None] * dt, 0.0)
    dof = cnt - 2
    se = np.where(ok & (dof > 0), np.sqrt((res * res).sum(1) / np.maximum(dof, 1) / np.where(ok, stt, 1.0)), np.nan)
    return slope, value, se


def sliding_derivative(
    t: np.ndarray, y: np.ndarray, half: int, run: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """dy/dt at each point from a least-squares quadratic over a centred window.

    On a uniform symmetric window the derivative equals the straight-line slope (the
    quadratic term is orthogonal to it), so the noise is the same; on a non-uniform grid it
    stays exact for quadratics (with 3 points it is the three-point central difference).
    Windows with 2 points (run ends) use the straight line; 1 point gives NaN.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
    half : int
        Half-width in points, clipped at run ends.
    run : ndarray of int, shape (n,), optional

    Returns
    -------
    dydt : ndarray, shape (n,)
    value : ndarray, shape (n,)
        The local polynomial at ``t[i]``.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    slope, value, _ = sliding_slope(t, y, half, run)
    idx, mask = window_index(len(t), half, run)
    m = mask & np.isfinite(y[idx]) & np.isfinite(t[idx])
    cnt = m.sum(1)
    tc = np.where(m, t[idx] - t[:, None], 0.0)
    scale = np.max(np.abs(tc), axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    s = tc / scale[:, None]
    w = m.astype(float)
    mom = [(w * s**k).sum(1) for k in range(5)]
    a = np.stack([np.stack(mom[0:3], -1), np.stack(mom[1:4], -1), np.stack(mom[2:5], -1)], -2)
    yw = np.where(m, y[idx], 0.0)
    b = np.stack([(yw * s**k).sum(1) for k in range(3)], -1)
    q = cnt >= 3
    sol, ok = _solve3(a[q], b[q])
    qi = np.flatnonzero(q)[ok]
    slope[qi] = sol[ok, 1] / scale[qi]
    value[qi] = sol[ok, 0]
    return slope, value


def central_difference(t: np.ndarray, y: np.ndarray, run: np.ndarray | None = None) -> np.ndarray:
    """dy/dt on a non-uniform grid: the three-point second-order formula inside each run,
    one-sided first-order differences at run ends, NaN for runs of one point.

    For neighbours at distances ``h1`` (before) and ``h2`` (after),
    ``y' = [h1² y₊ − h2² y₋ + (h2² − h1²) y₀] / (h1 h2 (h1 + h2))``, exact for quadratics.

    Parameters
    ----------
    t, y : ndarray, shape (n,)
    run : ndarray of int, shape (n,), optional

    Returns
    -------
    dydt : ndarray, shape (n,)
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n = len(t)
    out = np.full(n, np.nan)
    if n < 2:
        return out
    run = np.zeros(n, np.int64) if run is None else np.asarray(run)
    same_prev = np.concatenate([[False], run[1:] == run[:-1]])
    same_next = np.concatenate([run[:-1] == run[1:], [False]])
    yp = np.concatenate([[np.nan], y[:-1]])
    yn = np.concatenate([y[1:], [np.nan]])
    tp = np.concatenate([[np.nan], t[:-1]])
    tn = np.concatenate([t[1:], [np.nan]])
    h1 = t - tp
    h2 = tn - t
    with np.errstate(invalid="ignore", divide="ignore"):
        mid = (h1 * h1 * yn - h2 * h2 * yp + (h2 * h2 - h1 * h1) * y) / (h1 * h2 * (h1 + h2))
        fwd = (yn - y) / h2
        bwd = (y - yp) / h1
    both = same_prev & same_next
    out = np.where(both, mid, np.where(same_next, fwd, np.where(same_prev, bwd, np.nan)))
    return out
