"""Smoothed numerical derivatives of uniformly sampled records, and the regressors matched to
them (the equation-error left sides of state equations, :mod:`samara_cli.sysid.prepare`).

Two methods:

- ``"savgol5"`` (default): SIDPAC's local smoothed derivative, which is the 5-point
  quadratic Savitzky–Golay derivative (-2, -1, 0, 1, 2)/(10 dt) in the interior; at the two
  ends of a record the quadratic fitted to the first/last 5 points is differentiated
  (what ``scipy.signal.savgol_filter(x, 5, 2, deriv=1, mode="interp")`` computes, to 1e-14:
  tests/test_sysid_prepare.py). Written out here, not called, because importing
  scipy.signal on top of the scipy.linalg/optimize sysid needs costs 0.5-0.9 s per process on
  the 2-core reference machine (measured: 0.82 s -> 1.68 s for the imports), a third to a half
  of the 1.5 s that ``samara sysid`` on a one-hour trim table may take (issue 17).
- ``"fourier"``: global Fourier smoothing (Morelli): the line through the two end points is
  removed, the remainder is expanded in a sine series (DST-I), truncated at
  ``fourier_cutoff_hz`` (default a quarter of the sampling rate, half the Nyquist
  frequency), differentiated term by term (DCT-I) and the line's slope added back. Less
  accurate within a few samples of the record ends (the odd extension has a kink there).

**Matched regressors** (:func:`matched_values`). A smoothed derivative is not the
derivative at the sample: the 5-point derivative is 0.2 × the central difference over ±1
sample plus 0.8 × the one over ±2, and a central difference over ±h is *exactly* the mean
of ẋ over that window. So ẋ = Ax + Bu holds exactly between the derivative and the same
window means of x and u; those are formed by Simpson's rule, weights
(1/15, 3/10, 4/15, 3/10, 1/15) (exact for cubics; at the ends the 5-point quadratic's
value, matching its derivative there). For the Fourier method the matched regressor is
the same truncated series. Regressing the smoothed derivative on raw regressors instead
(SIDPAC's ``lesq`` on ``deriv`` output) mismatches them above a fraction of the sampling
rate: at 3 Hz with 8 samples/s the 5-point derivative keeps −11 % of the slope while a raw
regressor keeps all of it, which biases the estimates; the matched regressors also carry
less noise (variance × 0.27).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification: Theory and Practice*,
AIAA, 2006, §11.2 (smoothing and numerical differentiation).
Morelli, E. A., SIDPAC ``deriv.m`` (local smoothed derivative) and ``smoo.m``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError

FloatArray = npt.NDArray[np.float64]

DERIVATIVE_METHODS = ("savgol5", "fourier")


def smoothed_derivative(x: npt.ArrayLike, dt: float, method: str = "savgol5",
                        cutoff_hz: float | None = None) -> FloatArray:
    """Smoothed numerical time derivative of the columns of ``x``.

    Parameters
    ----------
    x : ndarray (N,) or (N, k)
        Uniformly sampled signals, N >= 5.
    dt : float
        Sample interval, s.
    method : {"savgol5", "fourier"}
        See the module docstring.
    cutoff_hz : float, optional
        Fourier method only: highest frequency kept, Hz (default ``0.25/dt``).

    Returns
    -------
    ndarray, same shape as ``x``: derivative, unit/s.
    """
    x = np.asarray(x, dtype=float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    n = X.shape[0]
    if n < 5:
        raise IdentificationError(f"a record of {n} samples is too short to differentiate (needs 5)")
    if method == "savgol5":
        d = _savgol5_derivative(X, dt)
    elif method == "fourier":
        d = _fourier_derivative(X, dt, cutoff_hz if cutoff_hz is not None else 0.25 / dt)
    else:
        raise ValueError(f"unknown derivative method {method!r}")
    return d[:, 0] if one else d


# 5-point quadratic least squares on x = -2..2: slope b = sum(x y)/10, curvature
# c = sum((x^2 - 2) y)/14; p'(x) = b + 2 c x
_WB = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 10.0
_WC = np.array([2.0, -1.0, -2.0, -1.0, 2.0]) / 14.0


def _savgol5_derivative(X: FloatArray, dt: float) -> FloatArray:
    """Quadratic 5-point Savitzky–Golay derivative; the end points use the quadratic fitted
    to the first (last) 5 points (as ``scipy.signal.savgol_filter(mode="interp")``)."""
    d = np.empty_like(X)
    d[2:-2] = (-2.0 * X[:-4] - X[1:-3] + X[3:-1] + 2.0 * X[4:]) / (10.0 * dt)
    head, tail = X[:5], X[-5:]
    for i, x in ((0, -2.0), (1, -1.0)):
        d[i] = (_WB + 2.0 * x * _WC) @ head / dt
    for i, x in ((-2, 1.0), (-1, 2.0)):
        d[i] = (_WB + 2.0 * x * _WC) @ tail / dt
    return d


#: 5-point matched (Simpson) window-mean weights, interior (see the module docstring)
_WM = np.array([1.0 / 15.0, 0.3, 4.0 / 15.0, 0.3, 1.0 / 15.0])


def matched_values(x: npt.ArrayLike, dt: float, method: str = "savgol5", cutoff_hz: float | None = None) -> FloatArray:
    """Values of the columns of ``x`` filtered to match :func:`smoothed_derivative` (module
    docstring): same shape as ``x``."""
    x = np.asarray(x, dtype=float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    if len(X) < 5:
        raise IdentificationError(f"a record of {len(X)} samples is too short to differentiate (needs 5)")
    if method == "savgol5":
        out = np.empty_like(X)
        out[2:-2] = _WM[0] * (X[:-4] + X[4:]) + _WM[1] * (X[1:-3] + X[3:-1]) + _WM[2] * X[2:-2]
        for i, p in ((0, -2.0), (1, -1.0)):
            out[i] = (0.2 + p * _WB + (p * p - 2.0) * _WC) @ X[:5]
        for i, p in ((-2, 1.0), (-1, 2.0)):
            out[i] = (0.2 + p * _WB + (p * p - 2.0) * _WC) @ X[-5:]
    elif method == "fourier":
        out = _fourier_smooth(X, dt, cutoff_hz if cutoff_hz is not None else 0.25 / dt)
    else:
        raise ValueError(f"unknown derivative method {method!r}")
    return out[:, 0] if one else out


def _fourier_smooth(X: FloatArray, dt: float, cutoff_hz: float) -> FloatArray:
    from scipy.fft import dst

    n = X.shape[0]
    T = (n - 1) * dt
    i = np.arange(n)[:, None]
    line = X[0] + (X[-1] - X[0]) * i / (n - 1)
    b = dst((X - line)[1:-1], type=1, axis=0) / (n - 1)
    k = np.arange(1, n - 1)[:, None]
    b = np.where(k / (2.0 * T) <= cutoff_hz, b, 0.0)
    out: FloatArray = line.copy()
    out[1:-1] += dst(b, type=1, axis=0) / 2.0
    return out


def _fourier_derivative(X: FloatArray, dt: float, cutoff_hz: float) -> FloatArray:
    from scipy.fft import dct, dst

    n = X.shape[0]
    T = (n - 1) * dt
    i = np.arange(n)[:, None]
    slope = (X[-1] - X[0]) / T
    D = X - (X[0] + (X[-1] - X[0]) * i / (n - 1))
    # D[0] = D[-1] = 0: sine series D_i = sum_k b_k sin(pi k i / (n-1)), k = 1..n-2
    b = dst(D[1:-1], type=1, axis=0) / (n - 1)
    k = np.arange(1, n - 1)[:, None]
    freq = k / (2.0 * T)                      # Hz of each sine term
    b = np.where(freq <= cutoff_hz, b, 0.0)
    c = np.zeros_like(X)
    c[1:-1] = b * (np.pi * k / T)
    # sum_k c_k cos(pi k i/(n-1)) = DCT-I(c)/2 with c_0 = c_{n-1} = 0
    d: FloatArray = dct(c, type=1, axis=0) / 2.0 + slope
    return d
