"""The chunked linear recurrence and the powers by doubling of output error
(samara_cli.sysid.oe_sensitivity.linear_scan, matrix_powers) against independent references:
scipy.signal.dlsim's state recursion and numpy.linalg.matrix_power, over shapes on both sides of
the chunking thresholds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import samara_cli.sysid.oe_sensitivity as sens
from samara_cli.sysid.oe_sensitivity import linear_scan, matrix_powers


def _stable(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    Phi = rng.normal(size=(n, n))
    return Phi * (radius / max(np.max(np.abs(np.linalg.eigvals(Phi))), 1e-12))


@settings(max_examples=40, deadline=None)
@given(L=st.integers(1, 300), B=st.integers(1, 30), n=st.integers(1, 6), seed=st.integers(0, 2**16),
       radius=st.sampled_from([0.5, 0.99, 1.02]))
def test_linear_scan_is_dlsims_state_recursion(L, B, n, seed, radius):
    from scipy.signal import dlsim

    rng = np.random.default_rng(seed)
    Phi = _stable(rng, n, radius)
    drive = rng.normal(size=(L, B, n))
    x0 = rng.normal(size=(B, n))
    X = linear_scan(Phi, x0, drive)
    ref = np.empty_like(drive)
    for b in range(B):            # x(i+1) = Φ x(i) + I·u(i) with u(i) = drive(i+1)
        u = np.vstack([drive[1:, b], np.zeros((1, n))])
        _, _, xs = dlsim((Phi, np.eye(n), np.eye(n), np.zeros((n, n)), 1.0), u, x0=x0[b])
        ref[:, b] = xs
    scale = np.max(np.abs(ref)) + 1.0
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize(("L", "B", "n"), [(200, 5, 5), (200, 65, 5), (33, 2, 3), (1000, 1, 4), (101, 13, 5)])
def test_linear_scan_both_ways_agree(monkeypatch, L, B, n, dtype):
    """The chunked scan (forced on, whatever the size) against the position-by-position one,
    in double and in the single precision of the iterations' sensitivities (``precise=False``)."""
    rng = np.random.default_rng(L + B)
    Phi = _stable(rng, n, 0.97).astype(dtype)
    drive, x0 = rng.normal(size=(L, B, n)).astype(dtype), rng.normal(size=(B, n)).astype(dtype)
    monkeypatch.setattr(sens, "SCAN_MAX_ROWS", 10**9)
    chunked = linear_scan(Phi, x0, drive)
    monkeypatch.setattr(sens, "SCAN_SEQUENTIAL", 10**9)
    by_position = linear_scan(Phi, x0, drive)
    assert chunked.dtype == by_position.dtype == dtype
    tol = 1e-13 if dtype == np.float64 else 1e-4
    np.testing.assert_allclose(chunked, by_position, rtol=0, atol=tol * (np.max(np.abs(by_position)) + 1.0))


@settings(max_examples=30, deadline=None)
@given(count=st.integers(0, 130), n=st.integers(1, 6), seed=st.integers(0, 2**16))
def test_matrix_powers_are_extended_precision_products(count, n, seed):
    """Against the power-by-power products in 80-bit arithmetic (numpy's longdouble), relative
    to the largest power (doubling rounds a few times more than the power-by-power products)."""
    Phi = _stable(np.random.default_rng(seed), n, 0.98)
    P = matrix_powers(Phi, count)
    assert P.shape == (count, n, n)
    ref = np.empty((count, n, n), dtype=np.longdouble)
    acc = np.eye(n, dtype=np.longdouble)
    for i in range(count):
        ref[i] = acc
        acc = np.asarray(Phi, dtype=np.longdouble) @ acc
    if count:
        scale = float(np.max(np.abs(ref)))
        assert float(np.max(np.abs(P - ref))) <= 1e-11 * scale
        np.testing.assert_array_equal(P[0], np.eye(n))
    if count > 7:
        np.testing.assert_allclose(P[7], np.linalg.matrix_power(Phi, 7), rtol=1e-12, atol=1e-14)
