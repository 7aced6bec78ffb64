"""The velocity stage: pose table -> kinematics table (CG velocity and acceleration, ψ_w, β, Ω).

Derivatives are taken within *runs*: maximal stretches of consecutive valid frames in one
segment (frames the pose stage filled are valid, and flagged ``filled``). Nothing is
differentiated across an invalid frame or a segment change; the first and last sample of a run
have no central difference and get NaN (no one-sided formula).

``method="central"`` (the note's, default): the three-point formula on the recorded times, exact
for non-uniform steps ``h₁ = t_k - t_{k-1}``, ``h₂ = t_{k+1} - t_k``::

    x'(t_k)  ≈ (h₂ s₋ + h₁ s₊)/(h₁ + h₂),      s₋ = (x_k - x_{k-1})/h₁,  s₊ = (x_{k+1} - x_k)/h₂
    x''(t_k) ≈ 2 (s₊ - s₋)/(h₁ + h₂)

The first is second order (error ``-h₁h₂ x'''/6 + …``; ``h²x'''/6`` for uniform steps), the second
is second order for uniform steps (first order otherwise, error ``(h₂ - h₁) x'''/3``).

``method="savgol"``: Savitzky–Golay derivatives (polynomial of order ``savgol_order`` fitted by
least squares to ``savgol_window`` samples), applied per run: interior samples by correlation with
the fixed coefficients, scaled by the mean step of their window; the first/last
``savgol_window // 2`` samples of a run by the same polynomial fitted to the run's first/last
window evaluated off-centre; runs shorter than the window fall back to central differences.

Angles (DESIGN.md §4): span ``e_s = R[:, 0]``; ``ψ_w = atan2(e_s,y, e_s,x)`` unwrapped, ``β =
asin(e_s,z)``, ``Ω = |dψ_w/dt|`` (same derivative method). Unwrapping: within a run, each step is
taken as the smallest angle (|Δψ| < π per frame: up to 125 Hz spin at 500 Hz). Across a gap
inside a segment the step is ``ω̂ Δt + wrap(Δψ - ω̂ Δt)``, where ``ω̂`` is the rate over up to
``stitch_samples`` steps on each side of the gap, so ψ_w stays continuous within a segment (the flap
stage needs that) as long as the rate is known to better than ``π/Δt``. Across a segment change the
smallest step is used. The spin sense is ``sign(mean dψ_w/dt)``.

Noise (summary): from the marker noise ``σ`` (estimated from the pose residuals, see
:mod:`samara_cli.pose`) and the pose stage's noise model, the CG position noise is
``σ_p = g_cg σ`` per axis and the expected derivative noise for uniform steps ``h`` is
``σ_v = σ_p ‖c₁‖/h``, ``σ_a = σ_p ‖c₂‖/h²`` with the derivative filter coefficients ``c``
(central: ``σ_v = σ_p/(√2 h)``, ``σ_a = √6 σ_p/h²``, white position noise). Measured figures come
from the series themselves: the fourth difference Δ⁴ (removes any cubic) of a series ``y = F x``
has noise variance ``σ_p² ‖Δ⁴ * F‖²``, so ``σ_y = std(Δ⁴y) ‖F‖/‖Δ⁴ * F‖``, with ``std`` the robust
``median(|Δ⁴y|)/0.6745``. Both figures describe the full (three-or-more-marker) fits only: a
window counts when it and every derivative stencil under it lie in one run of frames neither
filled nor solved from two markers; the two-marker frames, noisier by design, get their own
measured figures (``noise.two_marker``, see :func:`noise_figures`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.errors import InputError, StageError
from samara_cli.table import Table, stage_table

_D4 = np.array([1.0, -4.0, 6.0, -4.0, 1.0])
_MAD = 0.6744897501960817


@dataclass(frozen=True)
class VelocityParams:
    """Parameters of the velocity stage.

    Attributes
    ----------
    method : {"central", "savgol"}
        Derivative method (module docstring).
    savgol_window : int
        Savitzky–Golay window, samples (odd, > savgol_order).
    savgol_order : int
        Savitzky–Golay polynomial order (>= 2 for the acceleration).
    stitch_samples : int
        Steps on each side of a gap used to estimate the spin rate when unwrapping ψ_w across it.
    """

    method: str = "central"
    savgol_window: int = 15
    savgol_order: int = 3
    stitch_samples: int = 10

    def validate(self) -> None:
        if self.method not in ("central", "savgol"):
            raise InputError(f"velocity method must be 'central' or 'savgol', not {self.method!r}")
        w, o = self.savgol_window, self.savgol_order
        if self.method == "savgol":
            if int(w) != w or w < 3 or w % 2 == 0:
                raise InputError(f"savgol_window must be an odd integer >= 3, not {w!r}")
            if int(o) != o or not 2 <= o < w:
                raise InputError(f"savgol_order must be an integer in [2, window), not {o!r}")
        if int(self.stitch_samples) != self.stitch_samples or self.stitch_samples < 1:
            raise InputError(f"stitch_samples must be an integer >= 1, not {self.stitch_samples!r}")


# -- runs and derivatives ---------------------------------------------------------------------


def run_ids(valid: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """Run number per sample (consecutive valid samples in one segment); -1 where not valid."""
    valid = np.asarray(valid, dtype=bool)
    n = valid.shape[0]
    start = valid.copy()
    if n > 1:
        start[1:] &= ~valid[:-1] | (segment[1:] != segment[:-1])
    rid = np.cumsum(start) - 1
    return np.where(valid, rid, -1)


def central_derivatives(t: np.ndarray, x: np.ndarray, rid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives by the non-uniform three-point formulas (module docstring).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Time, s (increasing within a run).
    x : ndarray, shape (n,) or (n, j)
        Values; several series at once along axis 1.
    rid : ndarray of int64, shape (n,)
        Run ids (:func:`run_ids`); a sample gets a value only when both neighbours are in its run.

    Returns
    -------
    d1, d2 : ndarray, shape of ``x``
        NaN where not defined.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        pairs = central_derivatives_many(t, [np.ascontiguousarray(x[:, j]) for j in range(x.shape[1])], rid)
        return np.column_stack([p[0] for p in pairs]), np.column_stack([p[1] for p in pairs])
    return central_derivatives_many(t, [x], rid)[0]


def central_derivatives_many(t: np.ndarray, series: list[np.ndarray], rid: np.ndarray,
                             second: list[bool] | None = None) -> list[tuple[np.ndarray, Any]]:
    """:func:`central_derivatives` of several series on one time grid: the grid's steps, their
    sums and the run test are formed once (the same arithmetic per series, the same values).

    ``second[i]`` False: series ``i`` gets no second derivative (None in its place).

    Returns
    -------
    list of (d1, d2), one per series.
    """
    n = t.shape[0]
    want2 = [True] * len(series) if second is None else list(second)
    if n < 3:
        return [(np.full(n, np.nan), np.full(n, np.nan) if w else None) for _, w in zip(series, want2, strict=True)]
    h = np.diff(t)
    h1, h2 = h[:-1], h[1:]
    hs = h1 + h2
    two_hs = 2.0 / hs
    inner = (rid[1:-1] >= 0) & (rid[:-2] == rid[1:-1]) & (rid[2:] == rid[1:-1])
    outer = None if inner.all() else ~inner
    s = np.empty(n - 1)
    tmp = np.empty(n - 2)
    out: list[tuple[np.ndarray, Any]] = []
    with np.errstate(invalid="ignore", divide="ignore"):
        for x, w2 in zip(series, want2, strict=True):
            x = np.asarray(x, dtype=np.float64)
            d1 = np.empty(n)
            d2 = np.empty(n) if w2 else None
            np.subtract(x[1:], x[:-1], out=s)
            s /= h                                          # np.diff(x) / h
            a = d1[1:-1]
            np.multiply(h2, s[:-1], out=a)
            np.multiply(h1, s[1:], out=tmp)
            a += tmp
            a /= hs                                         # (h2 s[:-1] + h1 s[1:]) / hs
            if d2 is not None:
                b = d2[1:-1]
                np.subtract(s[1:], s[:-1], out=b)
                b *= two_hs                                 # (s[1:] - s[:-1]) * (2 / hs)
            for d in (d1, d2):                              # NaN where the stencil leaves the run
                if d is None:
                    continue
                d[0] = d[-1] = np.nan
                if outer is not None:
                    np.copyto(d[1:-1], np.nan, where=outer)
            out.append((d1, d2))
    return out


def savgol_derivatives(t: np.ndarray, x: np.ndarray, rid: np.ndarray, window: int, order: int):
    """Savitzky–Golay first and second derivatives per run (module docstring).

    Same signature and return as :func:`central_derivatives`, plus the window and polynomial order.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        pairs = savgol_derivatives_many(t, [np.ascontiguousarray(x[:, j]) for j in range(x.shape[1])], rid,
                                        window, order)
        return np.column_stack([p[0] for p in pairs]), np.column_stack([p[1] for p in pairs])
    return savgol_derivatives_many(t, [x], rid, window, order)[0]


def savgol_derivatives_many(t: np.ndarray, series: list[np.ndarray], rid: np.ndarray, window: int, order: int,
                            second: list[bool] | None = None) -> list[tuple[np.ndarray, Any]]:
    """:func:`savgol_derivatives` of several series on one time grid: the runs, the windows'
    steps and the coefficients are formed once (the same values per series).

    ``second[i]`` False: series ``i`` gets no second derivative (None in its place).
    """
    from scipy.signal import savgol_coeffs

    n = t.shape[0]
    want2 = [True] * len(series) if second is None else list(second)
    half = window // 2
    valid = rid >= 0
    starts = np.flatnonzero(valid & np.r_[True, rid[1:] != rid[:-1]])
    ends = np.flatnonzero(valid & np.r_[rid[1:] != rid[:-1], True])
    long = (ends - starts + 1) >= window
    if n < window or not long.all():                  # central differences for the short runs
        out = central_derivatives_many(t, series, rid, want2)
    else:
        out = [(np.full(n, np.nan), np.full(n, np.nan) if w else None) for w in want2]
    if n < window:
        return out
    c1 = savgol_coeffs(window, order, deriv=1, use="dot")
    c2 = savgol_coeffs(window, order, deriv=2, use="dot")
    # interior samples: the whole window in the sample's run
    rk = rid[half:n - half]
    inner = (rk >= 0) & (rid[:n - 2 * half] == rk) & (rid[2 * half:] == rk)
    every = bool(inner.all())
    step = (t[2 * half:] - t[:n - 2 * half]) / (2 * half)
    inv1 = 1.0 / step
    inv2 = inv1 * inv1
    x0s = []
    for x, (d1, d2) in zip(series, out, strict=True):
        x = np.asarray(x, dtype=np.float64)
        fin = np.isfinite(x)
        x0 = x if fin.all() else np.where(fin, x, 0.0)
        x0s.append(x0)
        for d, c, inv in ((d1, c1, inv1), (d2, c2, inv2)):
            if d is None:
                continue
            v = np.correlate(x0, c, mode="valid")
            v *= inv
            if every:
                d[half:n - half] = v
            else:
                np.copyto(d[half:n - half], v, where=inner)
    # run edges: the polynomial of the run's first / last window, evaluated off-centre
    starts, ends = starts[long], ends[long]
    if starts.size and half:
        pos = np.arange(half)
        e1 = np.stack([savgol_coeffs(window, order, deriv=1, pos=p, use="dot") for p in pos])
        e2 = np.stack([savgol_coeffs(window, order, deriv=2, pos=p, use="dot") for p in pos])
        r1 = np.stack([savgol_coeffs(window, order, deriv=1, pos=window - 1 - p, use="dot") for p in pos])
        r2 = np.stack([savgol_coeffs(window, order, deriv=2, pos=window - 1 - p, use="dot") for p in pos])
        for first, c_1, c_2, off in ((starts, e1, e2, 0), (ends - window + 1, r1, r2, 1)):
            idx = first[:, None] + np.arange(window)              # (runs, window)
            stp = (t[idx[:, -1]] - t[idx[:, 0]]) / (window - 1)
            rows = (first[:, None] + (pos if off == 0 else window - 1 - pos)).ravel()
            for x0, (d1, d2) in zip(x0s, out, strict=True):
                seg = x0[idx]
                d1[rows] = (seg @ c_1.T / stp[:, None]).ravel()
                if d2 is not None:
                    d2[rows] = (seg @ c_2.T / stp[:, None] ** 2).ravel()
    return out


# -- angles -------------------------------------------------------------------------------------


def span_angles(qw, qx, qy, qz) -> tuple[np.ndarray, np.ndarray]:
    """Raw wing azimuth atan2(e_s,y, e_s,x) in (-π, π] and flap β = asin(e_s,z), e_s = R[:, 0]."""
    if not all(isinstance(q, np.ndarray) and q.ndim and q.dtype == np.float64 for q in (qw, qx, qy, qz)):
        ex = 1.0 - 2.0 * (qy * qy + qz * qz)
        ey = 2.0 * (qx * qy + qw * qz)
        ez = 2.0 * (qx * qz - qw * qy)
        nrm = np.sqrt(ex * ex + ey * ey + ez * ez)
        return np.arctan2(ey, ex), np.arcsin(np.clip(ez / nrm, -1.0, 1.0))
    tmp = np.multiply(qy, qy)                   # arrays: the same operations, in place
    ex = np.multiply(qz, qz)
    ex += tmp
    ex *= -2.0
    ex += 1.0                                   # 1 - 2 (qy² + qz²)
    ey = np.multiply(qx, qy)
    np.multiply(qw, qz, out=tmp)
    ey += tmp
    ey *= 2.0                                   # 2 (qx qy + qw qz)
    ez = np.multiply(qx, qz)
    np.multiply(qw, qy, out=tmp)
    ez -= tmp
    ez *= 2.0                                   # 2 (qx qz - qw qy)
    nrm = np.multiply(ex, ex)
    np.multiply(ey, ey, out=tmp)
    nrm += tmp
    np.multiply(ez, ez, out=tmp)
    nrm += tmp
    np.sqrt(nrm, out=nrm)                       # |e_s|
    psi = np.arctan2(ey, ex, out=tmp)
    np.divide(ez, nrm, out=ez)
    np.clip(ez, -1.0, 1.0, out=ez)
    return psi, np.arcsin(ez, out=ez)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def unwrap_azimuth(t: np.ndarray, psi_raw: np.ndarray, rid: np.ndarray, segment: np.ndarray,
                   stitch_samples: int = 10) -> tuple[np.ndarray, dict]:
    """Unwrap ψ_w within runs and stitch it across gaps inside a segment (module docstring).

    Returns
    -------
    psi : ndarray, shape (n,)
        Unwrapped azimuth, rad; NaN where ``rid < 0``.
    info : dict
        ``stitched_gaps`` (count), ``longest_stitched_gap_s``.
    """
    have = rid >= 0
    every = bool(have.all())
    psi = np.empty(t.shape) if every else np.full(t.shape, np.nan)
    info = {"stitched_gaps": 0, "longest_stitched_gap_s": 0.0}
    if every:                                  # no gathering: the whole log is in runs
        if t.size == 0:
            return psi, info
        a, tv, rv, sv = psi_raw, t, rid, segment
    else:
        idx = np.flatnonzero(have)
        if idx.size == 0:
            return psi, info
        a, tv, rv, sv = psi_raw[idx], t[idx], rid[idx], segment[idx]
    d = np.subtract(a[1:], a[:-1])             # _wrap(np.diff(a)), in place
    d += math.pi
    np.remainder(d, 2.0 * math.pi, out=d)
    d -= math.pi
    dt = np.diff(tv)
    consecutive = rv[1:] == rv[:-1]
    gap = ~consecutive & (sv[1:] == sv[:-1])
    if gap.any():
        dc = np.where(consecutive, d, 0.0)
        tc = np.where(consecutive, dt, 0.0)
        W = np.r_[0.0, np.cumsum(dc)]
        T = np.r_[0.0, np.cumsum(tc)]
        g = np.flatnonzero(gap)               # step g goes from compressed sample g to g + 1
        L = int(stitch_samples)
        lo = np.clip(g - L, 0, None)
        hi = np.clip(g + 1 + L, None, dc.size)
        dW = (W[g] - W[lo]) + (W[hi] - W[g + 1])
        dT = (T[g] - T[lo]) + (T[hi] - T[g + 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(dT > 0, dW / dT, 0.0)
        pred = rate * dt[g]
        d[g] = pred + _wrap(d[g] - pred)
        info = {"stitched_gaps": int(g.size), "longest_stitched_gap_s": float(dt[g].max())}
    out = psi if every else np.empty(a.size)
    out[0] = a[0]
    np.cumsum(d, out=out[1:])
    out[1:] += a[0]
    if not every:
        psi[idx] = out
    return psi, info


# -- noise --------------------------------------------------------------------------------------


def _windows(n: int, rid: np.ndarray, half: int, max_windows: int) -> tuple[int, np.ndarray]:
    """The fourth-difference windows of :func:`_measured_noise`: frames ``k .. k+4`` for
    ``k = 0, step, 2 step, ...`` (at most ``max_windows``), and which of them count (the window
    and ``half`` more frames on each side in one run of ``rid``: the run ids at ``k - half`` and
    ``k + 4 + half`` equal, runs being consecutive frames)."""
    step = max(1, (n - 4) // max_windows)
    k = np.arange(0, n - 4, step)
    ok = (k >= half) & (k + 4 + half < n)
    lo = rid[np.clip(k - half, 0, n - 1)]
    ok &= (lo >= 0) & (lo == rid[np.clip(k + 4 + half, 0, n - 1)])
    return step, ok


def _measured_noise(y, F: np.ndarray, rid: np.ndarray, max_windows: int = 1 << 17, half: int = 0,
                    windows: tuple[int, np.ndarray] | None = None) -> float:
    """Robust noise std of a series y = F * x (x white) from its fourth differences in runs,
    on at most ``max_windows`` windows evenly spread over the log (:func:`_windows`: a window
    counts when it and ``half`` frames on each side, the derivative stencils under it, lie in
    one run of ``rid``; ``windows`` those, when the caller has them)."""
    cols = [np.asarray(c, dtype=np.float64) for c in (y if isinstance(y, (list, tuple)) else [y])]
    n = cols[0].shape[0]
    if n < 5:
        return float("nan")
    step, ok = _windows(n, rid, half, max_windows) if windows is None else windows
    m = ok.size
    hs = []
    for c in cols:   # the windows' frames as strided views (k = 0, step, ...), no gathering
        v = [c[j:j + (m - 1) * step + 1:step] for j in range(5)]
        hs.append((v[0] - 4 * v[1] + 6 * v[2] - 4 * v[3] + v[4])[ok])
    h = np.concatenate(hs)
    h = h[np.isfinite(h)]
    if h.size < 10:
        return float("nan")
    s = np.median(np.abs(h, out=h), overwrite_input=True) / _MAD
    return float(s * np.linalg.norm(F) / np.linalg.norm(np.convolve(_D4, F)))


def _filters(params: VelocityParams) -> tuple[np.ndarray, np.ndarray]:
    """Derivative filter coefficients for unit step (first, second derivative)."""
    if params.method == "central":
        return np.array([-0.5, 0.0, 0.5]), np.array([1.0, -2.0, 1.0])
    from scipy.signal import savgol_coeffs

    return (savgol_coeffs(params.savgol_window, params.savgol_order, deriv=1, use="dot"),
            savgol_coeffs(params.savgol_window, params.savgol_order, deriv=2, use="dot"))


#: each noise figure: the series, its gain in the pose stage's noise model, the derivative order
_FIGURES = {"position_m": ("pos", "cg_gain", 0), "velocity_m_s": ("vel", "cg_gain", 1),
            "acceleration_m_s2": ("acc", "cg_gain", 2), "psi_w_rad": ("psi", "psi_gain_per_m", 0),
            "omega_rad_s": ("dpsi", "psi_gain_per_m", 1), "beta_rad": ("beta", "beta_gain_per_m", 0)}


def _measured_figures(series: dict, use: np.ndarray, segment: np.ndarray, filters: tuple) -> dict[str, float]:
    """The measured noise of each output on the ``use`` frames only: each window of the fourth
    difference, and each derivative stencil under it (``(len(F) - 1) // 2`` frames on each
    side), inside one run of such frames."""
    rid = run_ids(use, segment)
    n = rid.shape[0]
    halves = [(len(F) - 1) // 2 for F in filters]
    windows = {h: _windows(n, rid, h, 1 << 17) for h in set(halves)} if n >= 5 else {}
    return {k: _measured_noise(series[s], filters[p], rid, half=halves[p], windows=windows.get(halves[p]))
            for k, (s, _, p) in _FIGURES.items()}


def noise_figures(pose: Table, params: VelocityParams, h: float, series: dict, valid: np.ndarray,
                  segment: np.ndarray) -> dict:
    """Expected (from the marker noise and rate) and measured noise of each output (module doc).

    Both describe the *full fits* only: the ``valid`` frames neither filled (interpolated,
    smoother than measured) nor solved from two markers (pose column ``two_marker``: noisier by
    design, by an amount that depends on the pair and the gap). The expected figures come from
    the full marker set's noise model, so the measured ones are taken on the same frames to be
    comparable, and two-marker stretches do not inflate the figures of the bulk of the flight.
    The two-marker frames are reported on their own, so that their extra noise shows rather
    than averages in: ``two_marker`` holds their number and measured figures (NaN, None in the
    summary, with fewer than 10 windows). ``series``: ``pos``, ``vel``, ``acc`` (lists of 3
    arrays), ``psi``, ``dpsi``, ``beta``; ``h`` the median step, s.
    """
    from samara_cli.pose import marker_noise_estimate

    n = valid.shape[0]
    filled = np.asarray(pose["filled"], dtype=bool) if "filled" in pose else np.zeros(n, dtype=bool)
    two = np.asarray(pose["two_marker"], dtype=bool) if "two_marker" in pose else np.zeros(n, dtype=bool)
    full = valid & ~filled & ~two
    every = bool(full.all())
    sigma = marker_noise_estimate(*(np.asarray(pose[c]) if every else np.asarray(pose[c])[full]
                                    for c in ("rms", "n_markers"))) \
        if "rms" in pose and "n_markers" in pose else float("nan")
    nm = pose.summary.get("noise_model")
    nm = nm if isinstance(nm, dict) else {}      # the provenance is data: a damaged one gives no expectation

    def expected(key: str, F: np.ndarray, p: int) -> float | None:
        g = nm.get(key)
        if not isinstance(g, (int, float)) or isinstance(g, bool) or not np.isfinite(sigma):
            return None
        return float(g * sigma * np.linalg.norm(F) / h**p)

    filters = (np.array([1.0]), *_filters(params))
    measured = _measured_figures(series, full, segment, filters)
    out: dict[str, Any] = {"marker_noise_m": sigma, "step_s": h, "frames": int(full.sum())}
    for k, (_, key, p) in _FIGURES.items():
        out[k] = {"expected": expected(key, filters[p], p), "measured": measured[k]}
    pair = valid & ~filled & two
    n_pair = int(pair.sum())   # none: no window counts, every figure NaN
    out["two_marker"] = {"frames": n_pair, **(_measured_figures(series, pair, segment, filters) if n_pair else
                                              dict.fromkeys(_FIGURES, float("nan")))}
    return out


# -- the stage ------------------------------------------------------------------------------------


def velocity_stage(pose: Table, params: VelocityParams | None = None, expected_spin: str = "auto") -> Table:
    """Pose table -> kinematics table (module docstring).

    Parameters
    ----------
    pose : Table
        The pose stage's table (``t, frame, segment, x, y, z, qw..qz, valid`` at least).
    params : VelocityParams
    expected_spin : {"auto", "ccw", "cw"}
        The vehicle's stated spin; a different measured sense gives a warning.

    Returns
    -------
    Table
        Stage ``kinematics``: the pose columns + ``vx, vy, vz`` (m/s), ``ax, ay, az`` (m/s²),
        ``psi_w`` (rad, unwrapped), ``beta`` (rad), ``omega`` (rad/s).

    Raises
    ------
    InputError
        A table from another stage, missing columns or time not increasing within a segment.
    StageError
        No run of three valid frames.
    """
    params = params or VelocityParams()
    params.validate()
    if pose.stage not in (None, "pose"):
        raise InputError(f"this is a {pose.stage} table; velocity reads a pose table (from samara pose)")
    for c in ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "valid"):
        if c not in pose:
            raise InputError(f"pose table has no column {c!r} (is it a pose table?)")
    t = np.asarray(pose["t"], dtype=np.float64)
    n = t.shape[0]
    segment = np.asarray(pose["segment"], dtype=np.int64) if "segment" in pose else np.zeros(n, np.int64)
    pos = [np.asarray(pose[c], dtype=np.float64) for c in ("x", "y", "z")]
    qw, qx, qy, qz = (np.asarray(pose[c], dtype=np.float64) for c in ("qw", "qx", "qy", "qz"))
    valid = np.asarray(pose["valid"], dtype=bool) & np.isfinite(pos[0] + pos[1] + pos[2] + qw)
    rid = run_ids(valid, segment)
    same = (rid[1:] >= 0) & (rid[1:] == rid[:-1])
    dt = np.diff(t)
    bad = np.flatnonzero(same & ~(dt > 0))
    if bad.size:
        where = f"frame {int(pose['frame'][bad[0] + 1])}" if "frame" in pose else f"row {bad[0] + 1}"
        raise InputError("time is not increasing within the segment", where=where)

    psi_raw, beta = span_angles(qw, qx, qy, qz)
    if not valid.all():
        np.copyto(beta, np.nan, where=~valid)
    psi, stitch = unwrap_azimuth(t, psi_raw, rid, segment, params.stitch_samples)
    series = [pos[0], pos[1], pos[2], psi]
    second = [True, True, True, False]                     # ψ_w: the rate only
    if params.method == "central":
        out = central_derivatives_many(t, series, rid, second)
    else:
        out = savgol_derivatives_many(t, series, rid, int(params.savgol_window), int(params.savgol_order), second)
    vel = [o[0] for o in out[:3]]
    acc = [o[1] for o in out[:3]]
    dpsi = out[3][0]
    have = np.isfinite(vel[0])
    if not have.any():
        raise StageError("no run of 3 consecutive valid frames: nothing to differentiate")
    omega = np.abs(dpsi)

    # spin sense and rate summary
    mean_rate = float(np.mean(dpsi[have]))
    sense = "ccw" if mean_rate > 0 else "cw"
    warnings = []
    if expected_spin in ("ccw", "cw") and expected_spin != sense:
        warnings.append(f"measured spin is {sense} (mean dψ_w/dt = {mean_rate:.3g} rad/s) but the vehicle "
                        f"says {expected_spin}")
    steps = dt if same.all() else dt[same]
    h = float(np.median(steps)) if steps.size else float("nan")
    if steps.size and (steps.max() > 1.01 * h or steps.min() < 0.99 * h):
        note = "central differences use each step exactly" if params.method == "central" else \
            "Savitzky–Golay uses each window's mean step"
        warnings.append(f"time steps vary from {steps.min():.6g} to {steps.max():.6g} s within runs ({note})")
    noise = noise_figures(pose, params, h, {"pos": pos, "vel": vel, "acc": acc, "psi": psi, "dpsi": dpsi,
                                             "beta": beta}, valid, segment)
    columns = dict(pose.columns)
    units = dict(pose.units)
    new = {"vx": vel[0], "vy": vel[1], "vz": vel[2], "ax": acc[0], "ay": acc[1], "az": acc[2],
           "psi_w": psi, "beta": beta, "omega": omega}
    columns.update(new)
    units.update({"vx": "m/s", "vy": "m/s", "vz": "m/s", "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2",
                  "psi_w": "rad", "beta": "rad", "omega": "rad/s"})
    n_runs = int(rid.max()) + 1 if (rid >= 0).any() else 0
    omega_have = omega[have]
    omega_mean = float(np.mean(omega_have))
    summary = {
        "frames": n,
        "valid": int(valid.sum()),
        "with_velocity": int(have.sum()),
        "runs": n_runs,
        "method": params.method,
        "savgol": ({"window": int(params.savgol_window), "order": int(params.savgol_order)}
                   if params.method == "savgol" else None),
        "step_s": {"median": h, "min": float(steps.min()) if steps.size else None,
                   "max": float(steps.max()) if steps.size else None},
        "spin": sense,
        "mean_dpsi_dt_rad_s": mean_rate,
        "omega_rad_s": {"median": float(np.median(omega_have, overwrite_input=True)), "mean": omega_mean},
        "psi_stitching": stitch,
        "noise": noise,
        "vehicle": pose.summary.get("vehicle"),
        "warnings": warnings,
    }
    if pose.summary.get("inputs"):    # the input channels (copied with the pose columns)
        summary["inputs"] = pose.summary["inputs"]
    return stage_table("kinematics", columns, units, parameters=params, summary=summary)
