"""The velocity stage's faster forms give the same bits as the plain definitions.

References written here from the definitions (module docstring of samara_cli.velocity): the
noise windows by the stencil runs (a run of the frames whose whole stencil is in one run, then
windows inside one such run, gathered frame by frame), span angles by the formulas on scalars,
Savitzky–Golay per column; on a log with dropouts, segments and host-clock jitter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.velocity import (
    _D4,
    _MAD,
    _measured_noise,
    _windows,
    central_derivatives_many,
    run_ids,
    savgol_derivatives,
    savgol_derivatives_many,
    span_angles,
)


@pytest.fixture(scope="module")
def log():
    rng = np.random.default_rng(11)
    n = 6000
    t = np.cumsum(0.002 + 2e-5 * rng.standard_normal(n))          # jittered host clock
    valid = rng.random(n) > 0.03
    for s0 in rng.integers(0, n - 40, 25):                          # burst dropouts
        valid[s0:s0 + rng.integers(2, 30)] = False
    segment = (np.arange(n) >= 2500).astype(np.int64) + (np.arange(n) >= 4100)
    x = np.sin(40 * t) + 1e-4 * rng.standard_normal(n)
    x[~valid] = np.nan
    return t, x, valid, segment


def _reference_noise(y: list[np.ndarray], F: np.ndarray, use: np.ndarray, segment: np.ndarray,
                     max_windows: int = 1 << 17) -> float:
    """The definition: frames whose stencil (half each side) lies in one run of ``use``, their
    runs, and the windows k..k+4 inside one such run; gathered frame by frame."""
    half = (len(F) - 1) // 2
    rid = run_ids(use, segment)
    if half:
        ok = np.zeros(rid.size, dtype=bool)
        for j in range(half, rid.size - half):
            ok[j] = rid[j] >= 0 and rid[j - half] == rid[j] == rid[j + half]
        rid = run_ids(ok, segment)
    n = rid.size
    k = np.arange(0, n - 4, max(1, (n - 4) // max_windows))
    k = k[(rid[k] >= 0) & (rid[k] == rid[k + 4])]
    h = np.concatenate([c[k] - 4 * c[k + 1] + 6 * c[k + 2] - 4 * c[k + 3] + c[k + 4] for c in y])
    h = h[np.isfinite(h)]
    if h.size < 10:
        return float("nan")
    return float(np.median(np.abs(h)) / _MAD * np.linalg.norm(F) / np.linalg.norm(np.convolve(_D4, F)))


@pytest.mark.parametrize("F", [np.array([1.0]), np.array([-0.5, 0.0, 0.5]), np.ones(15) / 15])
@pytest.mark.parametrize("max_windows", [1 << 17, 500])
def test_noise_windows_are_the_stencil_runs(log, F, max_windows):
    t, x, valid, segment = log
    y = [x, np.cos(x)]
    ref = _reference_noise(y, F, valid, segment, max_windows)
    half = (len(F) - 1) // 2
    rid = run_ids(valid, segment)
    got = _measured_noise(y, F, rid, max_windows, half=half)
    shared = _measured_noise(y, F, rid, half=half, windows=_windows(t.size, rid, half, max_windows))
    assert math.isfinite(ref) and got == ref
    if max_windows == 1 << 17:
        assert shared == ref


def test_span_angles_arrays_equal_the_scalar_formulas():
    rng = np.random.default_rng(3)
    q = rng.standard_normal((4, 500))
    q /= np.linalg.norm(q, axis=0)
    psi, beta = span_angles(*q)
    for i in range(0, 500, 37):
        a, b = span_angles(*(float(c) for c in q[:, i]))
        assert psi[i] == a and beta[i] == b


def test_savgol_many_equals_per_column(log):
    t, x, valid, segment = log
    rid = run_ids(valid, segment)
    y = np.where(valid, np.cos(3 * x), np.nan)
    both = savgol_derivatives(t, np.column_stack([x, y]), rid, 15, 3)
    many = savgol_derivatives_many(t, [x, y], rid, 15, 3, second=[True, False])
    assert many[1][1] is None
    for j, (d1, d2) in enumerate(many):
        assert d1.tobytes() == np.ascontiguousarray(both[0][:, j]).tobytes()
        if d2 is not None:
            assert d2.tobytes() == np.ascontiguousarray(both[1][:, j]).tobytes()
    one = central_derivatives_many(t, [x], rid, second=[False])[0]
    assert one[1] is None and one[0].tobytes() == central_derivatives_many(t, [x], rid)[0][0].tobytes()
