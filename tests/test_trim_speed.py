"""The trim stage's shortcuts give the same bits as the plain computation, written out here the
plain way: the Gauss–Newton circle fit that drops rows at a floating-point fixed point
(samara_cli.turn.circle_fit_refine) against every row taking every step, and the standard
error's cached weight products and exact pair counts (samara_cli.trim_steady.estimate_se)
against fresh dot products."""

from __future__ import annotations

import numpy as np

from samara_cli.trim_steady import estimate_se
from samara_cli.turn import _solve3, circle_fit_kasa, circle_fit_refine, window_index


def _refine_all_steps(x, y, mask, cx, cy, r, iterations=8):
    """Gauss–Newton on every row for every step (the loop before the fixed-point exit)."""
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
    for _ in range(iterations):
        du, dv = u - p[:, 0:1], v - p[:, 1:2]
        d = np.hypot(du, dv)
        res = np.where(m, d - p[:, 2:3], 0.0)
        dsafe = np.where(d > 0, d, 1.0)
        j0 = np.where(m, -du / dsafe, 0.0)
        j1 = np.where(m, -dv / dsafe, 0.0)
        s01, s02, s12 = (j0 * j1).sum(1), -j0.sum(1), -j1.sum(1)
        a = np.stack([np.stack([(j0 * j0).sum(1), s01, s02], -1), np.stack([s01, (j1 * j1).sum(1), s12], -1),
                      np.stack([s02, s12, cnt], -1)], -2)
        g = np.stack([(j0 * res).sum(1), (j1 * res).sum(1), -res.sum(1)], -1)
        step, ok = _solve3(a, -g)
        good &= ok
        p = p + np.where(good[:, None], step, 0.0)
    return p[:, 0] + xm, p[:, 1] + ym, p[:, 2], good


def test_circle_refine_fixed_point_exit_is_bitwise_all_steps() -> None:
    rng = np.random.default_rng(3)
    n = 400
    a = np.cumsum(rng.uniform(0.2, 0.9, n))
    rad = 3.0 + np.cumsum(rng.normal(0, 0.05, n))
    x = rad * np.cos(a) + rng.normal(0, 2e-3, n)
    y = rad * np.sin(a) + rng.normal(0, 2e-3, n)
    x[::37] = np.nan                                   # holes, a straight stretch, short runs
    x[200:230] = np.linspace(0, 30, 30)
    y[200:230] = 1.0
    run = np.repeat(np.arange(5), [3, 150, 90, 2, 155])
    idx, mask = window_index(n, 5, run)
    xw, yw = x[idx], y[idx]
    cx, cy, r = circle_fit_kasa(xw, yw, mask)
    for it in (1, 3, 8, 20):
        got = circle_fit_refine(xw, yw, mask, cx, cy, r, it)
        ex, ey, er, good = _refine_all_steps(xw, yw, mask, cx, cy, r, it)
        good = good & (er > 0)
        for k, ref in (("cx", ex), ("cy", ey), ("r", er)):
            want = np.where(good, ref, np.nan)
            assert np.array_equal(got[k], want, equal_nan=True), (it, k)
    # the fit itself: points on a circle give it back
    t = np.linspace(0, 1.5, 9)[None, :]
    px, py = 1.0 + 2.0 * np.cos(t), -1.0 + 2.0 * np.sin(t)
    m = np.ones_like(px, bool)
    out = circle_fit_refine(px, py, m, *circle_fit_kasa(px, py, m))
    assert abs(out["r"][0] - 2.0) < 1e-12 and abs(out["cx"][0] - 1.0) < 1e-12


def _se_plain(c, e, max_lag, n_params, index):
    """estimate_se's formulas with every product a fresh dot (the code before the cache)."""
    n = e.size
    pos = index - index[0]
    span = int(pos[-1]) + 1
    ef, cf, mf = np.zeros(span), np.zeros(span), np.zeros(span)
    ef[pos], cf[pos], mf[pos] = e, c, 1.0
    g = []
    for k in range(min(max_lag, n - 1) + 1):
        pairs = float(mf[k:] @ mf[: span - k])
        g.append(float(ef[k:] @ ef[: span - k]) / n * ((n - k) / pairs) if pairs > 0 else 0.0)
    cc = float(cf @ cf)
    if g[1] / g[0] < -2.0 / np.sqrt(n):
        sb2 = min(-g[1], g[0] / 2.0)
        dc = np.diff(np.concatenate([[0.0], cf, [0.0]]))
        var = (g[0] - 2.0 * sb2) * cc + sb2 * float(dc @ dc)
    else:
        lags = len(g) - 1
        var, wsum = g[0] * cc, 0.0
        for k in range(1, lags + 1):
            wk = 1.0 - k / (lags + 1.0)
            wsum += wk
            var += 2.0 * wk * g[k] * float(cf[k:] @ cf[: span - k])
        var *= n / max(n - n_params - 2.0 * wsum, 1.0)
    return float(np.sqrt(max(var, 0.0)))


def test_estimate_se_cache_and_counts_are_bitwise_plain() -> None:
    rng = np.random.default_rng(5)
    for n, gaps in ((40, False), (3000, False), (15000, True), (500, True)):
        index = np.arange(n) if not gaps else np.sort(rng.choice(int(1.3 * n), n, replace=False))
        c = np.full(n, 1.0 / n)
        shared: dict = {}
        for kind in range(4):
            w = rng.normal(size=n)
            e = w if kind % 2 else np.diff(np.concatenate([[0.0], w]))   # white, and neighbour-shared
            e = e - e.mean()
            want = _se_plain(c, e, 3, 1, index)
            assert estimate_se(c, e, 3, index=index) == want
            assert estimate_se(c, e, 3, index=index, weights=shared) == want
        assert shared                                     # filled once, then read
