"""Repeated integrals of a held input, exact for the zero-order hold: the input terms of the
flap spline (:mod:`samara_cli.flap_spline`: Θ1 = ∫ (θ0 − θ_ref) dt carries the rate kinks of
the harmonics, Θ2 = ∫ Θ1 dt the curvature kinks) and their exact revolution means."""

from __future__ import annotations

import numpy as np

__all__ = ["input_integrals", "integral_at"]

_FACT = (1.0, 1.0, 2.0, 6.0, 24.0)


def input_integrals(t: np.ndarray, u: np.ndarray, orders: int = 3) -> np.ndarray:
    """Repeated integrals of a held input from t[0], exact for the hold.

    The input holds each sample's value until the next one (zero-order hold); non-finite values
    hold the previous finite one. It is taken about its median (any constant gives the same fit).
    ``orders``: the highest integral (3: Θ1..Θ3, what the spline of ``INPUT_ORDERS = 2`` uses:
    Θ3 gives Θ2's exact revolution means).

    Returns
    -------
    ndarray, shape (orders + 1, n)
        Row 0 the held input minus its median; row m its m-th integral Θm (input unit × s^m):
        Θm(t_k + h) = Σ_{i=0..m} Θ_{m−i}(t_k) h^i / i!.
    """
    u = np.asarray(u, float)
    fin = np.isfinite(u)
    idx = np.where(fin, np.arange(len(u)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(fin))
    held = np.where(np.arange(len(u)) < first, u[first], u[idx])
    out = np.zeros((orders + 1, len(u)))
    out[0] = held - float(np.median(held))
    h = np.diff(t)
    hp = {i: h**i for i in range(1, orders + 1)}        # each power once (the same values)
    for m in range(1, orders + 1):
        out[m, 1:] = np.cumsum(sum(out[m - i, :-1] * hp[i] / _FACT[i] for i in range(1, m + 1)))
    return out


def integral_at(t: np.ndarray, ints: np.ndarray, m: int, tq: np.ndarray) -> np.ndarray:
    """Θm (row m of :func:`input_integrals`) at times ``tq`` inside the samples, exactly."""
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 1)
    tau = tq - t[k]
    out: np.ndarray = np.asarray(sum(ints[m - i, k] * tau**i / _FACT[i] for i in range(m + 1)), dtype=float)
    return out
