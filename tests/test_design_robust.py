"""The model-uncertainty pieces of input design (samara_cli/sysid/design_robust.py) against closed
forms: the command-to-applied-input gain of a first-order loop, the order-statistic spread of a
monotone map of Gaussian samples, the moments of the antithetic parameter samples."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from samara_cli.sysid.design_robust import applied_gain, loop_spread, model_samples, quantiles


def _scalar_T(a: float, b: float, k: float, dt: float, f: float) -> float:
    """|T| of x⁺ = F x + G u, u = cmd − k x: T(z) = (z − F)/(z − F + k G), by hand."""
    F = math.exp(a * dt)
    G = (F - 1.0) / a * b
    z = complex(math.cos(2 * math.pi * f * dt), math.sin(2 * math.pi * f * dt))
    return abs((z - F) / (z - F + k * G))


@pytest.mark.parametrize("a, b, k", [(0.9, 114.0, 0.05), (-2.0, 3.0, 1.5), (0.3, -2.0, -4.0)])
def test_applied_gain_first_order_closed_form(a, b, k):
    dt = 0.01
    f = np.array([0.0, 0.1, 0.5, 1.3, 7.0])
    got = applied_gain([[a]], [b], [k], dt, f)
    np.testing.assert_allclose(got, [_scalar_T(a, b, k, dt, fi) for fi in f], rtol=1e-10)
    # at DC the discrete loop keeps the continuous one's gain −a/(k b − a)
    assert got[0] == pytest.approx(abs(-a / (k * b - a)), rel=1e-9)
    assert np.all(applied_gain([[a]], [b], None, dt, f) == 1.0)


def test_applied_gain_unstable_loop_is_inf():
    # u = cmd − k x with k b < a leaves the pole in the right half plane
    assert np.all(np.isinf(applied_gain([[0.9]], [1.0], [0.1], 0.01, [0.0, 1.0])))


def _scalar_view(a: float, theta: float):
    """A duck-typed ModelView of ẋ = a x + θ u (what loop_spread reads: st.matrices)."""
    def matrices(th):
        return np.array([[a]]), np.array([[th[0]]]), np.eye(1), np.zeros((1, 1))
    return SimpleNamespace(st=SimpleNamespace(matrices=matrices), theta=np.array([theta]), names=("b",))


def test_loop_spread_is_the_monotone_map_of_the_sample_quantiles():
    a, k, dt = 0.9, 0.05, 0.01
    b = 114.0 + 6.0 * np.random.default_rng(3).standard_normal(41)
    view = _scalar_view(a, 114.0)
    got = loop_spread(view, [k], b[:, None], dt, [0.0])
    # T(DC) = a/(k b − a) falls with b: its q90 is T at b's q10 and its q10 T at b's q90
    bq10, bq90 = quantiles(b, (0.1, 0.9))
    want = (a / (k * bq10 - a)) / (a / (k * bq90 - a))
    assert got == pytest.approx(want, rel=1e-9)
    # a sample whose loop is unstable makes the spread infinite
    assert loop_spread(view, [k], np.array([[114.0], [10.0]]), dt, [0.0]) == math.inf


def test_model_samples_moments():
    C = np.array([[4.0, 1.2, 0.0], [1.2, 1.0, -0.3], [0.0, -0.3, 0.25]])
    names = ("p", "q", "r")
    order = ("r", "p", "q")                          # the covariance's own order differs from the model's
    perm = [names.index(k) for k in order]
    oe = SimpleNamespace(covariance_names=names, covariance_corrected=C)
    view = SimpleNamespace(result=SimpleNamespace(oe=oe), names=order, theta=np.array([1.0, -2.0, 0.5]))
    S = model_samples(view, n=20000, seed=1)
    assert S.shape == (20000, 3)
    np.testing.assert_allclose(S.mean(axis=0), view.theta, atol=1e-12)        # antithetic pairs
    np.testing.assert_allclose(np.cov(S.T), C[np.ix_(perm, perm)], rtol=0.05, atol=0.01)
    np.testing.assert_array_equal(S, model_samples(view, n=20000, seed=1))      # the same at every run
    # no usable covariance: every sample is the estimate
    bare = SimpleNamespace(result=SimpleNamespace(oe=SimpleNamespace(covariance_names=(), covariance_corrected=
                                                                     np.zeros((0, 0)))), names=order,
                           theta=view.theta)
    np.testing.assert_array_equal(model_samples(bare, n=4), np.tile(view.theta, (4, 1)))


def test_noise_level_draws_follow_the_scaled_inverse_chi_square():
    from scipy.stats import chi2

    from samara_cli.sysid.design_robust import noise_level_draws

    nu = 190.0
    d = noise_level_draws(nu, 100000, 2)
    assert d.shape == (100000, 2)
    for q in (0.1, 0.5, 0.9):
        # σ²/σ̂² = ν/χ²_ν: its q-quantile is ν over the (1 − q)-quantile of χ²_ν
        np.testing.assert_allclose(np.quantile(d, q, axis=0), nu / chi2.ppf(1 - q, nu), rtol=4e-3)
    np.testing.assert_array_equal(noise_level_draws(math.inf, 3, 2), np.ones((3, 2)))
