"""Fig. 9 model outputs recomputed from model.json's A, B and the trim table's perturbations.

Model outputs (Fig. 9), recomputed here so the figure does not depend on stored histories:

* records: those listed in ``data.records`` (time spans of the trim table), else runs of
  consecutive revolutions with every perturbation finite, split where the reference steady
  segment changes and at gaps longer than 2.5 median periods; each record is resampled to the
  uniform grid ``t0 + k·dt`` (``data.dt_s``, else the median period) by linear interpolation;
* equation error: the measured ẋ is the 5-point quadratic Savitzky–Golay derivative of the
  measured states on that grid (what sysid fits by default); the model's ẋ = A x + B u + bias;
* output error: x̂ from ``scipy.signal.lsim`` with the input linear between samples or held over
  each step, as the model file says sysid simulated it (``parameters.input_hold``; files that do
  not say are taken as zero-order hold), with the record's equation and output biases, per
  output-error segment from its estimated initial state when ``solver.segments`` lists them, else
  per record from the measured first state.

References
----------
.. [1] Klein, V. and Morelli, E. A., "Aircraft System Identification", AIAA, 2006, ch. 5-6, §11.2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.report.model_view import (
    LinearModel,
    biases,
    column_names,
    data_records,
    input_hold,
    linear_model,
    shooting_segments,
    structure,
)


@dataclass(frozen=True)
class FitSeries:
    """Measured vs model per state, on the trim table's revolution times (rows of the records).

    ``x``/``x_model`` (output error) and ``xdot``/``xdot_model`` (equation error) are (n, n_states)
    (``x_model`` NaN outside the shooting segments); ``record`` gives each row's record number;
    ``grid_residuals`` holds each record's residuals on the uniform grid (autocorrelation).
    """

    states: tuple[str, ...]
    t: np.ndarray
    record: np.ndarray
    x: np.ndarray
    x_model: np.ndarray | None
    xdot: np.ndarray
    xdot_model: np.ndarray | None
    dt: float
    grid_residuals: dict[str, list[np.ndarray]]
    units: tuple[str, ...] = ()


def records(t: np.ndarray, data: np.ndarray, segment: np.ndarray | None, min_len: int = 5) -> list[np.ndarray]:
    """Row indices of the records when the model file lists none (see module docstring)."""
    n = len(t)
    ok = np.isfinite(data).all(axis=1) & np.isfinite(t)
    if segment is not None and len(segment) == n:
        last = np.maximum.accumulate(np.where(segment >= 0, np.arange(n), -1))
        ref = np.where(last >= 0, segment[np.maximum(last, 0)], -1)
    else:
        ref = np.zeros(n, np.int64)
    idx = np.flatnonzero(ok)
    if len(idx) < 2:
        return []
    dt = float(np.median(np.diff(t[idx])))
    brk = (np.diff(idx) > 1) | (np.diff(ref[idx]) != 0) | (np.diff(t[idx]) > 2.5 * dt)
    pieces = np.split(idx, np.flatnonzero(brk) + 1)
    return [p for p in pieces if len(p) >= min_len]


def _grid(t0: float, t1: float, dt: float) -> np.ndarray:
    m = max(2, int(np.floor((t1 - t0) / dt + 1e-9)) + 1)
    return t0 + dt * np.arange(m)


def savgol5_derivative(x: np.ndarray, dt: float) -> np.ndarray:
    """Derivative along axis 0 of uniformly sampled ``x``: 5-point quadratic Savitzky–Golay,
    (-2, -1, 0, 1, 2)/(10 dt) inside, the quadratic fitted to the first/last 5 samples at the ends
    (``scipy.signal.savgol_filter(x, 5, 2, deriv=1, delta=dt, mode="interp")``); central
    differences when there are fewer than 5 samples."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    if n < 5:
        return np.gradient(x, dt, axis=0) if n > 1 else np.zeros_like(x)
    d = np.empty_like(x)
    d[2:-2] = (-2 * x[:-4] - x[1:-3] + x[3:-1] + 2 * x[4:]) / (10 * dt)
    # the quadratic fitted to 5 samples k = 0..4 has derivative (c1 + 2 c2 k) / dt at k
    k = np.arange(5.0)
    pinv = np.linalg.pinv(np.column_stack([np.ones(5), k, k * k]))     # (3, 5)
    shape = x.shape[1:]
    c0 = pinv @ x[:5].reshape(5, -1)
    c1 = pinv @ x[-5:].reshape(5, -1)
    for i, (c, kk) in enumerate(((c0, 0), (c0, 1), (c1, 3), (c1, 4))):
        d[(0, 1, n - 2, n - 1)[i]] = ((c[1] + 2 * c[2] * kk) / dt).reshape(shape)
    return d


def simulate(lm: LinearModel, t: np.ndarray, x0: np.ndarray, u: np.ndarray,
             bias: np.ndarray | None = None, hold: bool = True) -> np.ndarray:
    """x(t) of ẋ = Ax + Bu + bias from ``x0`` for inputs ``u`` (n, ni) at uniform times ``t``
    (``scipy.signal.lsim``; ``hold``: zero-order hold on the input, else linear interpolation)."""
    from scipy.signal import lsim

    ns = len(lm.states)
    bias = lm.bias if bias is None else bias
    b = np.column_stack([lm.b, bias])
    uu = np.column_stack([u, np.ones(len(t))])
    with np.errstate(over="ignore", invalid="ignore"):
        _, _, x = lsim((lm.a, b, np.eye(ns), np.zeros((ns, b.shape[1]))), uu, t - t[0], X0=x0,
                       interp=not hold)
    return np.asarray(x, dtype=np.float64).reshape(len(t), ns)


def model_fits(trim: Any, model: dict | None) -> FitSeries | None:
    """Measured and model time histories (see module docstring); None without the data columns.

    The sysid stage's own replay (:func:`samara_cli.sysid.replay.model_time_histories`: the
    same records, measurement model and input hold as the estimate) is used when it can
    rebuild the model from model.json; otherwise an independent re-simulation on a uniform
    grid with the documented hold (older model files, hand-written ones)."""
    if trim is None or not model:
        return None
    replayed = _replay(trim, model)
    if replayed is not None:
        return replayed
    states, inputs = structure(model)
    cols, tcol = column_names(model)
    need = [cols[v] for v in states + inputs]
    if not all(c in trim for c in need) or tcol not in trim:
        return None
    ee, oe = linear_model(model, "equation_error"), linear_model(model, "output_error")
    t = np.asarray(trim[tcol], dtype=np.float64)
    data = np.column_stack([np.asarray(trim[c], dtype=np.float64) for c in need])
    ns, ni = len(states), len(inputs)
    listed, dt = data_records(model)
    recs: list[tuple[str, np.ndarray]] = []
    ok = np.isfinite(data).all(axis=1) & np.isfinite(t)
    for name, a, b in listed:
        rows = np.flatnonzero(ok & (t >= a - 1e-9) & (t <= b + 1e-9))
        if len(rows) >= 2:
            recs.append((name, rows))
    if not recs:
        seg = np.asarray(trim["segment"]) if "segment" in trim else None
        recs = [(f"record {i}", r) for i, r in enumerate(records(t, data, seg))]
    if not recs:
        return None
    if dt is None:
        dt = float(np.median(np.concatenate([np.diff(t[r]) for _, r in recs])))
    b_ee, b_oe = biases(model, "equation_error"), biases(model, "output_error")
    c_oe = biases(model, "output_error", outputs=True)
    hold = input_hold(model) == "zoh"
    segs = shooting_segments(model)
    rows_all = np.concatenate([r for _, r in recs])
    rec_id = np.concatenate([np.full(len(r), i) for i, (_, r) in enumerate(recs)])
    x, _uin, tr_all = data[rows_all, :ns], data[rows_all, ns:], t[rows_all]
    xdot = np.empty_like(x)
    xdot_ee = np.empty_like(x) if ee is not None else None
    x_oe = np.full_like(x, np.nan) if oe is not None else None
    resid: dict[str, list[np.ndarray]] = {"equation_error": [], "output_error": []}
    pos = 0
    for name, r in recs:
        tr = t[r]
        tg = _grid(tr[0], tr[-1], dt)
        xg = np.column_stack([np.interp(tg, tr, data[r, j]) for j in range(ns)])
        ug = np.column_stack([np.interp(tg, tr, data[r, ns + j]) for j in range(ni)])
        xdg = savgol5_derivative(xg, dt)
        sl = slice(pos, pos + len(r))
        pos += len(r)
        xdot[sl] = np.column_stack([np.interp(tr, tg, xdg[:, j]) for j in range(ns)])
        if ee is not None:
            be = b_ee.get(name, b_ee.get("", np.zeros(ns)))
            resid["equation_error"].append(xdg - (xg @ ee.a.T + ug @ ee.b.T + be))
            xdot_ee[sl] = data[r, :ns] @ ee.a.T + data[r, ns:] @ ee.b.T + be
        if oe is not None:
            bo = b_oe.get(name, b_oe.get("", np.zeros(ns)))
            co = c_oe.get(name, c_oe.get("", np.zeros(ns)))
            mine = [(a, b, x0) for rn, a, b, x0 in segs if rn == name]
            if not mine:
                mine = [(tg[0], tg[-1], xg[0])]
            yg = np.full_like(xg, np.nan)
            xr = np.full((len(r), ns), np.nan)
            for a, b, x0 in mine:
                g = np.flatnonzero((tg >= a - 1e-6 * dt) & (tg <= b + 1e-6 * dt))
                if len(g) < 2:
                    continue
                y = simulate(oe, tg[g], x0, ug[g], bo, hold=hold) + co
                yg[g] = y
                m = (tr >= tg[g[0]] - 1e-9) & (tr <= tg[g[-1]] + 1e-9)
                xr[m] = np.column_stack([np.interp(tr[m], tg[g], y[:, j]) for j in range(ns)])
            x_oe[sl] = xr
            keep = np.isfinite(yg).all(axis=1)
            resid["output_error"].append(np.where(keep[:, None], xg - yg, np.nan)[keep])
    units = tuple(trim.units.get(cols[s], "") if hasattr(trim, "units") else "" for s in states)
    return FitSeries(states, tr_all, rec_id, x, x_oe, xdot, xdot_ee, dt, resid, units)


def r_squared(measured: np.ndarray, model: np.ndarray) -> np.ndarray:
    """Per column 1 - Σ(z - ẑ)² / Σ(z - z̄)² over finite rows."""
    ok = np.isfinite(measured) & np.isfinite(model)
    out = np.full(measured.shape[1], np.nan)
    for j in range(measured.shape[1]):
        z, zh = measured[ok[:, j], j], model[ok[:, j], j]
        ss = np.sum((z - z.mean()) ** 2) if len(z) else 0.0
        if ss > 0:
            out[j] = 1.0 - np.sum((z - zh) ** 2) / ss
    return out


def autocorrelation(series: list[np.ndarray], max_lag: int) -> tuple[np.ndarray, int]:
    """Normalised biased autocorrelation per column, pooled over records (FFT).

    r(k) = Σ_rec Σ_i e_i e_(i+k) / Σ_rec Σ_i e_i², each record's mean removed; lags 0..max_lag.
    Returns (r (max_lag+1, n_cols), total samples).
    """
    cols = series[0].shape[1]
    num = np.zeros((max_lag + 1, cols))
    total = 0
    for e in series:
        e = e - np.nanmean(e, axis=0)
        e = np.nan_to_num(e)
        n = len(e)
        total += n
        nfft = 1 << int(np.ceil(np.log2(2 * n)))
        f = np.fft.rfft(e, nfft, axis=0)
        ac = np.fft.irfft(f * np.conj(f), nfft, axis=0)[: max_lag + 1]
        if n <= max_lag:
            ac[n:] = 0.0
        num += ac
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / num[0], total


def _replay(trim: Any, model: dict) -> FitSeries | None:
    try:
        from samara_cli.sysid.replay import model_time_histories

        h = model_time_histories([trim], model)
    except Exception:  # an older or hand-written model.json: fall back to re-simulation
        return None
    recs = h.get("records") or []
    if not recs:
        return None
    states = tuple(h["states"])
    cat = lambda key: np.concatenate([np.asarray(r[key], dtype=np.float64) for r in recs])  # noqa: E731
    x, xdot = cat("x"), cat("xdot")
    has_oe = all(r.get("x_output_error") is not None for r in recs)
    x_oe = cat("x_output_error") if has_oe else None
    xdot_ee = cat("xdot_equation_error")
    if x_oe is not None and x_oe.shape != x.shape:
        return None
    resid = {"equation_error": [np.asarray(r["xdot"]) - np.asarray(r["xdot_equation_error"]) for r in recs],
             "output_error": ([np.asarray(r["x"]) - np.asarray(r["x_output_error"]) for r in recs] if has_oe else [])}
    resid = {k: [v[np.isfinite(v).all(axis=1)] for v in vs] for k, vs in resid.items()}
    rec_id = np.concatenate([np.full(len(r["t"]), i) for i, r in enumerate(recs)])
    cols, _ = column_names(model)
    units = tuple(trim.units.get(cols.get(s, s), "") if hasattr(trim, "units") else "" for s in states)
    return FitSeries(states, cat("t"), rec_id, x, x_oe, xdot, xdot_ee, float(h["dt_s"]), resid, units)
