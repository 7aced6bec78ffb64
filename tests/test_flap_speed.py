"""The flap stage's shared work gives the same bits as the plain computation written out here:
revolution means whose columns share one grid of usable samples (samara_cli.revmeans) against
each column's own trapezoid/bridge antiderivative, with and without holes."""

from __future__ import annotations

import numpy as np

from samara_cli.revmeans import smoothed_position, velocity_means, window_means


def _plain_mean(t, f, use, t0, t1, jump=None):
    """The antiderivative of one column formed from scratch (the code before the shared grid)."""
    i = np.flatnonzero(use & np.isfinite(f))
    tt, ff = t[i], f[i]
    inc = 0.5 * (ff[:-1] + ff[1:]) * np.diff(tt)
    bridged = np.zeros(len(inc), bool)
    if jump is not None and len(i) > 1:
        alt = np.diff(jump[i])
        bridged = (np.diff(i) > 1) & np.isfinite(alt)
        inc = np.where(bridged, alt, inc)
    cum = np.concatenate([[0.0], np.cumsum(inc)])

    def g(tau):
        out = np.full(tau.shape, np.nan)
        j = np.searchsorted(tt, tau, side="right") - 1
        ok = np.isfinite(tau) & (j >= 0) & (tau <= tt[-1])
        j = np.clip(j, 0, len(tt) - 2)
        h = tt[j + 1] - tt[j]
        s = (tau - tt[j]) / h
        lin = h * s * (ff[j] + 0.5 * s * (ff[j + 1] - ff[j]))
        out[ok] = (cum[j] + np.where(bridged[j], s * inc[j], lin))[ok]
        return out

    return (g(t1) - g(t0)) / (t1 - t0)


def test_shared_grid_means_are_bitwise_per_column() -> None:
    rng = np.random.default_rng(11)
    n = 5000
    t = np.cumsum(rng.uniform(0.8e-3, 1.2e-3, n))
    pos = tuple(np.cumsum(rng.normal(0, 1e-3, n)) + k for k in range(3))
    vel = tuple(np.gradient(p, t) for p in pos)
    edges = np.linspace(t[3], t[-4], 60)
    t0, t1 = edges[:-1], edges[1:]
    for holes in (False, True):
        use = np.ones(n, bool)
        cols = [p.copy() for p in pos]
        if holes:
            use[rng.choice(n, 300, replace=False)] = False
            use[1200:1260] = False
            cols[1][4000:4010] = np.nan                    # one column with its own mask
        got = window_means(t, tuple(cols), use, t0, t1)
        for g, f in zip(got, cols, strict=True):
            assert np.array_equal(g, _plain_mean(t, f, use, t0, t1), equal_nan=True)
        got = velocity_means(t, tuple(cols), vel, use, t0, t1)
        for g, x, v in zip(got, cols, vel, strict=True):
            assert np.array_equal(g, _plain_mean(t, v, use, t0, t1, smoothed_position(x)), equal_nan=True)
    # and the mean of a straight line over a window is its mid-value
    lin = 2.0 + 3.0 * t
    m = window_means(t, (lin,), np.ones(n, bool), t0, t1)[0]
    assert np.allclose(m, 2.0 + 1.5 * (t0 + t1), rtol=0, atol=1e-12)
