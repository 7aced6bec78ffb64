"""Equation-error regression: OLS, conventional and colored-residual covariances, PRESS, PSE,
checked against numpy, statsmodels and plain double-sum implementations."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.errors import IdentificationError
from samara_cli.sysid.regression import ols, residual_autocorrelation, toeplitz_quadratic_form


def _data(n=300, seed=0, colored=False):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.02
    X = np.column_stack([np.sin(1.3 * t) + 0.3 * rng.normal(size=n), rng.normal(size=n).cumsum() * 0.1,
                         np.ones(n)])
    v = rng.normal(size=n) * 0.2
    if colored:
        for i in range(1, n):  # AR(1) residuals (test data generation only)
            v[i] += 0.8 * v[i - 1]
    return X, X @ np.array([1.5, -0.7, 0.3]) + v


def _double_sum_cov(X, v, bounds):
    """Plain implementation of Morelli's formula (the reference for the FFT version)."""
    N = len(v)
    K = max(b - a for a, b in bounds)
    r = np.zeros(K)
    for a, b in bounds:
        for k in range(b - a):
            r[k] += sum(v[a + i] * v[a + i + k] for i in range(b - a - k))
    r /= N
    p = X.shape[1]
    mid = np.zeros((p, p))
    for a, b in bounds:
        for i in range(a, b):
            for j in range(a, b):
                mid += np.outer(X[i], X[j]) * r[abs(i - j)]
    xtx = np.linalg.inv(X.T @ X)
    return xtx @ mid @ xtx


def test_estimates_equal_numpy_lstsq():
    X, z = _data()
    res = ols(X, z, ["a", "b", "c"])
    ref = np.linalg.lstsq(X, z, rcond=None)[0]
    np.testing.assert_allclose(res.theta, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(res.residuals, z - X @ ref, atol=1e-12)


def test_conventional_statistics_equal_statsmodels():
    import statsmodels.api as sm  # a dev dependency: its absence is a broken environment, not a skip
    X, z = _data(seed=3)
    res = ols(X, z)
    fit = sm.OLS(z, X).fit()
    np.testing.assert_allclose(res.theta, fit.params, rtol=1e-12)
    np.testing.assert_allclose(res.se, fit.bse, rtol=1e-10)
    np.testing.assert_allclose(res.s2, fit.scale, rtol=1e-12)
    np.testing.assert_allclose(res.r2, fit.rsquared, rtol=1e-12)
    # PRESS from statsmodels' leave-one-out (influence) residuals
    press = np.sum(fit.get_influence().resid_press ** 2)
    np.testing.assert_allclose(res.press, press, rtol=1e-10)


def test_press_is_leave_one_out():
    X, z = _data(n=40, seed=4)
    res = ols(X, z)
    loo = 0.0
    for i in range(len(z)):
        keep = np.arange(len(z)) != i
        th = np.linalg.lstsq(X[keep], z[keep], rcond=None)[0]
        loo += (z[i] - X[i] @ th) ** 2
    np.testing.assert_allclose(res.press, loo, rtol=1e-10)


def test_pse_definition():
    X, z = _data(n=80, seed=5)
    res = ols(X, z)
    n, p = X.shape
    sse = float(res.residuals @ res.residuals)
    np.testing.assert_allclose(res.pse, sse / n + np.var(z) * p / n, rtol=1e-12)


@pytest.mark.parametrize("colored", [False, True])
def test_colored_covariance_equals_double_sum(colored):
    X, z = _data(n=60, seed=1, colored=colored)
    res = ols(X, z)
    ref = _double_sum_cov(X, res.residuals, [(0, len(z))])
    np.testing.assert_allclose(res.cov_colored, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_colored_covariance_equals_double_sum_over_records():
    X, z = _data(n=70, seed=2, colored=True)
    bounds = [(0, 25), (25, 31), (31, 70)]
    res = ols(X, z, bounds=bounds)
    ref = _double_sum_cov(X, res.residuals, bounds)
    np.testing.assert_allclose(res.cov_colored, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_residual_autocorrelation_matches_correlate():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(50, 2))
    R = residual_autocorrelation(v)
    for a in range(2):
        for b in range(2):
            full = np.correlate(v[:, a], v[:, b], mode="full") / 50  # c[k] = sum v_a(n+k) v_b(n)
            np.testing.assert_allclose(R[:, a, b], full[49:], atol=1e-13)


def test_toeplitz_quadratic_form_matrix_case():
    rng = np.random.default_rng(8)
    n, m, p = 30, 2, 3
    W = rng.normal(size=(n, m, p))
    R = rng.normal(size=(n, m, m)) / (1 + np.arange(n))[:, None, None]
    ref = np.zeros((p, p))
    for i in range(n):
        for j in range(n):
            Rij = R[i - j] if i >= j else R[j - i].T
            ref += W[i].T @ Rij @ W[j]
    ref = 0.5 * (ref + ref.T)
    np.testing.assert_allclose(toeplitz_quadratic_form(W, R), ref, rtol=1e-11, atol=1e-11)


def test_white_residuals_corrected_agrees_with_conventional():
    """Broadband regressors, white residuals: the corrected standard errors agree with the
    conventional ones within the estimator's sampling error (a few % at N = 2000)."""
    rng = np.random.default_rng(11)
    n = 2000
    X = rng.normal(size=(n, 3))
    z = X @ np.array([1.0, 2.0, -1.0]) + 0.1 * rng.normal(size=n)
    res = ols(X, z)
    np.testing.assert_allclose(res.se_colored / res.se, 1.0, atol=0.08)


def test_colored_residuals_inflate_the_bounds():
    """AR(1) residuals and smooth regressors: the corrected errors are several times the
    conventional ones and near the spread of the estimates over replications (somewhat below
    it: the all-lags estimator is biased low when the regressors are narrow-band, because the
    OLS residuals are orthogonal to them)."""
    rng = np.random.default_rng(12)
    n, reps = 400, 150
    t = np.arange(n) * 0.05
    X = np.column_stack([np.sin(0.9 * t), np.cos(0.4 * t) * (1 + 0.1 * t)])
    from scipy.signal import lfilter

    est, sec, se = [], [], []
    for _ in range(reps):
        v = lfilter([1.0], [1.0, -0.9], rng.normal(size=n)) * 0.05
        r = ols(X, X @ np.array([1.0, -2.0]) + v)
        est.append(r.theta)
        sec.append(r.se_colored)
        se.append(r.se)
    spread = np.std(est, axis=0)
    assert np.all(np.mean(se, axis=0) < 0.5 * spread)           # conventional: far too small
    rms_sec = np.sqrt(np.mean(np.square(sec), axis=0))
    assert np.all(rms_sec > 0.6 * spread) and np.all(rms_sec < 1.3 * spread)
    assert np.all(rms_sec > 3.0 * np.mean(se, axis=0))


def test_ill_posed_regressions_name_the_parameters():
    X, z = _data(n=50)
    with pytest.raises(IdentificationError, match="X_q.*identically zero"):
        ols(np.column_stack([X, np.zeros(50)]), z, ["a", "b", "c", "X_q"])
    with pytest.raises(IdentificationError, match="linearly dependent") as e:
        ols(np.column_stack([X, 2 * X[:, 0]]), z, ["a", "b", "c", "dup"])
    assert "a" in e.value.message and "dup" in e.value.message
    with pytest.raises(IdentificationError, match="too few samples"):
        ols(X[:3], z[:3], ["a", "b", "c"])


def test_colored_sandwich_equals_the_toeplitz_double_sum():
    """Σᵢ Σⱼ W(i)ᵀ R̂(i−j) W(j) with the pooled biased R̂ of the residuals themselves, through the
    cross-correlation of W and v, equals the explicit double sum (one and several records)."""
    from samara_cli.sysid.regression import colored_sandwich

    rng = np.random.default_rng(31)
    W = rng.normal(size=(40, 3, 4))
    v = rng.normal(size=(40, 3))
    N = len(v)

    def R(k):
        return sum(np.outer(v[n + k], v[n]) for n in range(N - k)) / N if k >= 0 else R(-k).T

    ref = sum(W[i].T @ R(i - j) @ W[j] for i in range(N) for j in range(N))
    np.testing.assert_allclose(colored_sandwich([W], [v]), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    Ws = [rng.normal(size=(n, 3, 2)) for n in (30, 17, 6)]
    vs = [rng.normal(size=(n, 3)) for n in (30, 17, 6)]
    edges = np.cumsum([0, 30, 17, 6])
    Rp = residual_autocorrelation(np.concatenate(vs), list(zip(edges[:-1], edges[1:], strict=True)))
    ref = sum(toeplitz_quadratic_form(w, Rp) for w in Ws)
    np.testing.assert_allclose(colored_sandwich(Ws, vs), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_fft_length_is_5_smooth():
    from scipy.fft import next_fast_len

    from samara_cli.sysid.regression import fft_length

    for n in (1, 2, 7, 97, 1001, 57624, 86433, 2**20 + 1):
        assert fft_length(n) == next_fast_len(n, real=True)
