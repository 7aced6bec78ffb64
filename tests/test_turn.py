"""Turn geometry (samara_cli.turn) against closed forms, scipy and brute-force loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.turn import (
    central_difference,
    circle_fit_kasa,
    circle_fit_refine,
    runs_from_gaps,
    sliding_circle,
    sliding_derivative,
    sliding_slope,
    window_index,
)


def arc(cx, cy, r, a0, span, n, noise=0.0, seed=0):
    a = a0 + np.linspace(0, span, n)
    rng = np.random.default_rng(seed)
    return cx + r * np.cos(a) + rng.normal(0, noise, n), cy + r * np.sin(a) + rng.normal(0, noise, n)


@settings(max_examples=60, deadline=None)
@given(cx=st.floats(-20, 20), cy=st.floats(-20, 20), r=st.floats(0.1, 10), a0=st.floats(-4, 4),
       span=st.floats(0.3, 6.0), n=st.integers(3, 40), turn=st.sampled_from([1, -1]))
def test_noiseless_arcs_are_recovered_exactly(cx, cy, r, a0, span, n, turn):
    x, y = arc(cx, cy, r, a0, turn * span, n)
    m = np.ones((1, n), bool)
    k = circle_fit_kasa(x[None], y[None], m)
    out = circle_fit_refine(x[None], y[None], m, *k)
    scale = r + abs(cx) + abs(cy)
    assert abs(k[2][0] - r) < 1e-8 * scale
    assert abs(out["r"][0] - r) < 1e-8 * scale
    assert abs(out["cx"][0] - cx) < 1e-8 * scale and abs(out["cy"][0] - cy) < 1e-8 * scale
    assert out["side"][0] == turn


def test_geometric_fit_matches_scipy_least_squares():
    from scipy.optimize import least_squares

    rng = np.random.default_rng(3)
    xs, ys = [], []
    for i in range(20):
        x, y = arc(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0.5, 3), rng.uniform(-3, 3),
                   rng.uniform(0.5, 2.0), 15, noise=0.01, seed=i)
        xs.append(x)
        ys.append(y)
    X, Y = np.array(xs), np.array(ys)
    m = np.ones(X.shape, bool)
    out = circle_fit_refine(X, Y, m, *circle_fit_kasa(X, Y, m))
    for i in range(len(X)):
        def res(p, i=i):
            return np.hypot(X[i] - p[0], Y[i] - p[1]) - p[2]
        sol = least_squares(res, [out["cx"][i] + 0.05, out["cy"][i] - 0.05, out["r"][i] * 1.02], xtol=1e-15,
                            ftol=1e-15, gtol=1e-15)
        ours = np.array([out["cx"][i], out["cy"][i], out["r"][i]])
        # same minimum: equal cost to round-off, parameters to the flatness of the minimum
        assert float(res(ours) @ res(ours)) <= float(res(sol.x) @ res(sol.x)) * (1 + 1e-10)
        assert np.allclose(ours, sol.x, rtol=0, atol=1e-6)
        # standard error of r: the Gauss-Newton covariance, as scipy's Jacobian gives it
        J = sol.jac
        s2 = float(res(sol.x) @ res(sol.x)) / (len(X[i]) - 3)
        assert out["se_r"][i] == pytest.approx(math.sqrt(s2 * np.linalg.inv(J.T @ J)[2, 2]), rel=1e-5)


@settings(max_examples=40, deadline=None)
@given(ang=st.floats(-math.pi, math.pi), dx=st.floats(-50, 50), dy=st.floats(-50, 50), seed=st.integers(0, 1000))
def test_circle_fit_is_invariant_under_rigid_motion(ang, dx, dy, seed):
    x, y = arc(0.3, -0.2, 1.5, 0.4, 1.2, 12, noise=0.002, seed=seed)
    c, s = math.cos(ang), math.sin(ang)
    x2, y2 = c * x - s * y + dx, s * x + c * y + dy
    m = np.ones((1, 12), bool)
    a = circle_fit_refine(x[None], y[None], m, *circle_fit_kasa(x[None], y[None], m))
    b = circle_fit_refine(x2[None], y2[None], m, *circle_fit_kasa(x2[None], y2[None], m))
    assert b["r"][0] == pytest.approx(a["r"][0], rel=1e-9)
    assert b["cx"][0] == pytest.approx(c * a["cx"][0] - s * a["cy"][0] + dx, abs=1e-8)
    assert b["cy"][0] == pytest.approx(s * a["cx"][0] + c * a["cy"][0] + dy, abs=1e-8)


def test_collinear_and_short_windows_are_nan():
    x = np.linspace(0, 1, 7)[None]
    m = np.ones_like(x, bool)
    cx, cy, r = circle_fit_kasa(x, 2 * x, m)
    assert np.isnan(r[0])
    m2 = np.zeros_like(m)
    m2[0, :2] = True
    assert np.isnan(circle_fit_kasa(x, x**2, m2)[2][0])


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 40), half=st.integers(0, 6), cuts=st.lists(st.integers(1, 39), max_size=4))
def test_window_index_matches_brute_force(n, half, cuts):
    run = np.zeros(n, np.int64)
    for c in cuts:
        if c < n:
            run[c:] += 1
    idx, mask = window_index(n, half, run)
    for i in range(n):
        want = [j for j in range(i - half, i + half + 1) if 0 <= j < n and run[j] == run[i]]
        assert list(idx[i][mask[i]]) == want


def test_sliding_circle_matches_per_window_loop():
    from scipy.optimize import least_squares

    x, y = arc(1.0, 2.0, 1.3, 0.0, 4.0, 60, noise=0.001, seed=5)
    run = np.zeros(60, np.int64)
    run[35:] = 1
    out = sliding_circle(x, y, 4, run)
    for i in range(60):
        lo = max(i - 4, 0 if i < 35 else 35)
        hi = min(i + 4, 34 if i < 35 else 59)
        xs, ys = x[lo:hi + 1], y[lo:hi + 1]
        sol = least_squares(lambda p, xs=xs, ys=ys: np.hypot(xs - p[0], ys - p[1]) - p[2], [1.0, 2.0, 1.3], xtol=1e-15,
                            ftol=1e-15, gtol=1e-15)
        assert np.allclose([out["cx"][i], out["cy"][i], out["r"][i]], sol.x, atol=1e-6)


def test_sliding_slope_matches_polyfit_loop():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.09, 0.11, 50))
    y = np.sin(t) + rng.normal(0, 0.01, 50)
    y[17] = np.nan
    run = (t > 3.0).astype(np.int64)
    slope, value, se = sliding_slope(t, y, 3, run)
    for i in range(50):
        j = [k for k in range(i - 3, i + 4) if 0 <= k < 50 and run[k] == run[i] and np.isfinite(y[k])]
        p, cov = np.polyfit(t[j] - t[i], y[j], 1, cov="unscaled")
        assert slope[i] == pytest.approx(p[0], rel=1e-9, abs=1e-12)
        assert value[i] == pytest.approx(p[1], rel=1e-9, abs=1e-12)
        res = y[j] - np.polyval(p, t[j] - t[i])
        assert se[i] == pytest.approx(math.sqrt(res @ res / (len(j) - 2) * cov[0, 0]), rel=1e-7)


def test_sliding_derivative_matches_quadratic_polyfit_loop():
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.uniform(0.09, 0.11, 40))
    y = np.cos(1.3 * t) + rng.normal(0, 0.01, 40)
    run = (t > 2.0).astype(np.int64)
    for half in (1, 2, 4):
        d, v = sliding_derivative(t, y, half, run)
        for i in range(40):
            j = [k for k in range(i - half, i + half + 1) if 0 <= k < 40 and run[k] == run[i]]
            p = np.polyfit(t[j] - t[i], y[j], min(2, len(j) - 1))
            assert d[i] == pytest.approx(p[-2], rel=1e-8, abs=1e-10)
            assert v[i] == pytest.approx(p[-1], rel=1e-8, abs=1e-10)
    # three points: the three-point central difference
    d, _ = sliding_derivative(t, y, 1)
    assert np.allclose(d, central_difference(t, y), atol=1e-10)


def test_central_difference_exact_for_quadratics_and_equals_numpy_gradient():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.05, 0.15, 30))
    y = 3 - 2 * t + 0.7 * t**2
    d = central_difference(t, y)
    assert np.allclose(d[1:-1], -2 + 1.4 * t[1:-1], rtol=0, atol=1e-10)
    assert np.allclose(d, np.gradient(y, t), atol=1e-12)  # numpy: same formula, first order at the ends
    run = (t > t[12]).astype(np.int64)
    d2 = central_difference(t, y, run)
    assert np.allclose(d2[:13], np.gradient(y[:13], t[:13])) and np.allclose(d2[13:], np.gradient(y[13:], t[13:]))
    assert np.isnan(central_difference(t[:1], y[:1])).all()


def test_runs_from_gaps():
    ts = np.array([0.0, 0.1, 0.2, 0.9, 1.0])
    te = ts + 0.1
    assert list(runs_from_gaps(ts, te, 0.3)) == [0, 0, 0, 1, 1]
