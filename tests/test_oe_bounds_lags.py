"""The pooled residual autocovariance of the colored-residual bounds (oe_bounds) against its
definition summed lag by lag: records of any lengths (shorter than the lags asked for too),
with and without a draws axis."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.sysid.oe_bounds import _first_lags_of_irfft, pooled_autocovariance


def _direct(v_list, n_total, max_lag):
    q = v_list[0].shape[1]
    out = np.zeros((max_lag + 1, q, q))
    for v in v_list:
        v3 = v.reshape(len(v), q, -1)
        for k in range(min(max_lag + 1, len(v))):
            out[k] += np.einsum("nad,nbd->ab", v3[k:], v3[:len(v) - k])
    return out / n_total


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(1, 90), min_size=1, max_size=4), q=st.integers(1, 4),
       draws=st.sampled_from([None, 1, 3]), max_lag=st.integers(0, 30), seed=st.integers(0, 2**16))
def test_pooled_autocovariance_is_the_lagged_sum(lengths, q, draws, max_lag, seed):
    rng = np.random.default_rng(seed)
    shape = (q,) if draws is None else (q, draws)
    v_list = [rng.normal(size=(n, *shape)) for n in lengths]
    n_total = sum(lengths) * (draws or 1)
    got = pooled_autocovariance(v_list, n_total, max_lag)
    want = _direct(v_list, n_total, max_lag)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * max(1.0, np.abs(want).max()))


@given(L=st.integers(1, 300), k=st.integers(1, 40), seed=st.integers(0, 2**16))
def test_first_lags_are_numpys_irfft(L, k, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(L // 2 + 1, 3)) + 1j * rng.normal(size=(L // 2 + 1, 3))
    C, S = _first_lags_of_irfft(L, k)
    k_ = min(k, L)
    np.testing.assert_allclose((C @ X.real - S @ X.imag)[:k_], np.fft.irfft(X, L, axis=0)[:k_], atol=1e-13)
