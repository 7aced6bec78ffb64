"""Collective-input shapes for simulated manoeuvres (perturbation dθ0 about trim, rad).

Every shape starts at ``start_s`` and is zero before it. ``pulse_s`` is the shape's time
unit: the pulse width of an impulse, each half of a doublet, the unit of a 3-2-1-1.

=========  ==============================================================
shape      dθ0(τ), τ = t − start_s
=========  ==============================================================
none       0
step       a for τ ≥ 0
impulse    a for 0 ≤ τ < p                       (p default 0.1 s)
doublet    +a on [0, p), −a on [p, 2p)             (p default 0.4 s)
3211       +a 3p, −a 2p, +a p, −a p                (p default 0.25 s)
multisine  Schroeder-phased sum of the harmonics k/T in [f_min, f_max] over
           the manoeuvre length T, scaled to peak |a|, zero after T
schedule   θ0_schedule(τ) − θ0_trim: a played θ0 schedule
           (:class:`~samara_cli.simulate.schedule.InputSchedule`, absolute θ0,
           zero-order hold; its length is the manoeuvre's; a and p unused)
=========  ==============================================================

References
----------
.. [1] M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences with low
   autocorrelation", IEEE Trans. Information Theory 16(1), 1970.
.. [2] E. A. Morelli, V. Klein, *Aircraft System Identification*, 2nd ed., ch. 9 (input design).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from samara_cli.simulate.schedule import InputSchedule

SHAPES = ("none", "step", "impulse", "doublet", "3211", "multisine", "schedule")
DEFAULT_PULSE_S = {"none": 0.0, "step": 0.0, "impulse": 0.1, "doublet": 0.4, "3211": 0.25, "multisine": 0.0,
                   "schedule": 0.0}


def multisine_frequencies(length_s: float, f_min_hz: float, f_max_hz: float) -> np.ndarray:
    """Harmonics k/length_s inside [f_min_hz, f_max_hz], Hz (at least one)."""
    k0 = max(1, int(np.ceil(f_min_hz * length_s - 1e-9)))
    k1 = max(k0, int(np.floor(f_max_hz * length_s + 1e-9)))
    return np.arange(k0, k1 + 1) / length_s


def input_shape(t_s: np.ndarray, shape: str, amplitude_rad: float, start_s: float, pulse_s: float | None = None,
                length_s: float = 4.0, f_min_hz: float = 0.2, f_max_hz: float = 2.0,
                schedule: InputSchedule | None = None, theta0_trim_rad: float = 0.0) -> np.ndarray:
    """Perturbation input dθ0 at times ``t_s``.

    Parameters
    ----------
    t_s : ndarray, shape (k,)
        Sample times, s (the controller grid).
    shape : {"none", "step", "impulse", "doublet", "3211", "multisine", "schedule"}
    amplitude_rad : float
        a, rad (peak for the multisine).
    start_s : float
        Start of the manoeuvre, s.
    pulse_s : float, optional
        Time unit p of the shape, s; None for the shape's default.
    length_s : float
        Manoeuvre length T, s (the multisine period).
    f_min_hz, f_max_hz : float
        Multisine band, Hz.
    schedule : InputSchedule, optional
        The played θ0 schedule (``shape="schedule"``), time 0 at ``start_s``.
    theta0_trim_rad : float
        Trim θ0, rad (``shape="schedule"``: dθ0 = θ0_schedule − θ0_trim).

    Returns
    -------
    dtheta0 : ndarray, shape (k,), rad
    """
    if shape not in SHAPES:
        raise ValueError(f"unknown input shape {shape!r} (one of {', '.join(SHAPES)})")
    t = np.asarray(t_s, dtype=np.float64)
    tau = t - start_s
    a = float(amplitude_rad)
    p = DEFAULT_PULSE_S[shape] if pulse_s is None else float(pulse_s)
    out = np.zeros_like(t)
    eps = 1e-9  # grid times are exact multiples; keep edges on the intended side
    if shape == "schedule":
        if schedule is None:
            raise ValueError("input shape 'schedule' needs a schedule")
        return schedule.perturbation_at(tau, theta0_trim_rad)
    if shape == "none" or a == 0.0:
        return out
    if shape == "step":
        out[tau >= -eps] = a
    elif shape == "impulse":
        out[(tau >= -eps) & (tau < p - eps)] = a
    elif shape == "doublet":
        out[(tau >= -eps) & (tau < p - eps)] = a
        out[(tau >= p - eps) & (tau < 2 * p - eps)] = -a
    elif shape == "3211":
        edges = np.array([0, 3, 5, 6, 7]) * p
        signs = (1.0, -1.0, 1.0, -1.0)
        for k, s in enumerate(signs):
            out[(tau >= edges[k] - eps) & (tau < edges[k + 1] - eps)] = s * a
    elif shape == "multisine":
        inside = (tau >= -eps) & (tau < length_s - eps)
        out[inside] = a * _multisine(np.clip(tau[inside], 0.0, None), length_s, f_min_hz, f_max_hz)
    return out


#: a multisine is summed directly (times × harmonics in one array) up to this many terms; a
#: longer one (a manoeuvre of many minutes has thousands of harmonics) by inverse FFT
_DIRECT_TERMS = 4_000_000


def _multisine(ti: np.ndarray, length_s: float, f_min_hz: float, f_max_hz: float) -> np.ndarray:
    """Schroeder-phased sum of the harmonics k/T in the band at times ``ti`` (in [0, T)), divided
    by its peak over one period (found on a grid of max(4096, 64 k_max) points per period)."""
    f = multisine_frequencies(length_s, f_min_hz, f_max_hz)
    K = f.size
    harm = np.arange(1, K + 1)
    phase = -np.pi * harm * (harm - 1) / K
    if 4096 * K <= _DIRECT_TERMS and ti.size * K <= _DIRECT_TERMS:
        # peak normalisation on a fine grid of one period (independent of the sample grid)
        tg = np.linspace(0.0, length_s, 4096, endpoint=False)
        peak = np.max(np.abs(np.cos(2 * np.pi * f[None] * tg[:, None] + phase).sum(axis=1)))
        return np.asarray(np.cos(2 * np.pi * f[None] * ti[:, None] + phase).sum(axis=1) / peak)
    k = np.rint(f * length_s).astype(np.int64)          # harmonic numbers

    def period(M: int) -> np.ndarray:
        """The sum at the M points n T / M of one period (exact: an inverse real FFT)."""
        X = np.zeros(M // 2 + 1, dtype=np.complex128)
        X[k] = 0.5 * M * np.exp(1j * phase)
        return np.fft.irfft(X, M)

    M = max(4096, 64 * int(k[-1]))
    peak = float(np.max(np.abs(period(M))))
    if ti.size > 1:
        step = float(np.median(np.diff(ti)))
        m0 = length_s / step if step > 0 else 0.0
        pos = ti / step if step > 0 else ti
        if m0 > 2 * k[-1] and abs(m0 - round(m0)) < 1e-6 and np.all(np.abs(pos - np.rint(pos)) < 1e-6):
            # times on a grid that divides the period (the controller's): its own exact period
            return period(int(round(m0)))[np.rint(pos).astype(np.int64) % int(round(m0))] / peak
    out = np.empty(ti.size)
    rows = max(1, _DIRECT_TERMS // K)
    for a in range(0, ti.size, rows):       # over chunks of times: bounded memory
        out[a:a + rows] = np.cos(2 * np.pi * f[None] * ti[a:a + rows, None] + phase).sum(axis=1)
    return out / peak


def shape_duration_s(shape: str, pulse_s: float | None, length_s: float,
                     schedule: InputSchedule | None = None) -> float:
    """How long the shape is non-zero after its start (inf for a step), s (a schedule: its
    length)."""
    if shape == "schedule":
        return float(schedule.duration_s) if schedule is not None else 0.0
    p = DEFAULT_PULSE_S[shape] if pulse_s is None else float(pulse_s)
    return {"none": 0.0, "step": np.inf, "impulse": p, "doublet": 2 * p, "3211": 7 * p,
            "multisine": length_s}[shape]
