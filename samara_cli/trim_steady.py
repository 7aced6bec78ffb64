"""Steady segments, trim statistics and regressions for the ``trim`` stage.

Steadiness (DESIGN.md §4): a window of ``N`` consecutive revolutions is steady when,
for every tested variable, over the window

* the change of its least-squares line across the window, ``D = slope · (t_last − t_first)``,
  is within ``max(n_sigma · sd(D), floor)``, and
* its scatter about that line (RMS, ``N − 2`` degrees of freedom) is within
  ``max(scatter_sigma · σ, floor)``,

where ``σ`` is the variable's per-revolution noise, estimated robustly from the whole
flight from the 25th percentile of ``|Δ²x|`` (second differences remove slow trends, the
low quantile ignores manoeuvres that fill up to three quarters of the flight), and ``sd(D) = σ (t_last − t_first) / √Σ(t − t̄)²`` is what
white noise alone would give. The heading is tested for a constant *rate*: the change
of its local slope across the window from a quadratic fit, ``D = 2 c (t_last − t_first)``.
Floors (absolute, SI) keep a noiseless flight from being split by round-off.
Steady segments are the maximal runs of revolutions covered by steady windows.

Standard errors of segment means (and of the heading slope) account for the serial
correlation of per-revolution values (:func:`estimate_se`): revolutions that share their
boundary samples have errors of opposite sign (mean velocities, crossing times: the
variance of a mean then falls like 1/n²), smoothed series have positively correlated
errors (Newey–West).

References
----------
W. K. Newey and K. D. West, "A simple, positive semi-definite, heteroskedasticity and
    autocorrelation consistent covariance matrix", Econometrica 55(3), 703–708, 1987.
V. Klein and E. A. Morelli, "Aircraft System Identification", AIAA 2006, §5.2 (data
    compatibility, trim).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = ["noise_scale", "WindowTests", "window_tests", "unsteady_reason", "steady_segments", "newey_west_se", "estimate_se", "linear_fit",
           "segment_index"]


#: quantile of |Δ²x| used for the noise scale, and the matching quantile of |N(0, 1)|
NOISE_QUANTILE = 0.25
_ABS_NORMAL_Q25 = 0.31863936396437514


#: consecutive exactly-zero second differences (a value held over HELD_RUN + 2 revolutions) that
#: make a series a held, noiseless signal (a logged input): measured series never show them
HELD_RUN = 8


def _longest_true_run(flag: np.ndarray) -> int:
    """Length of the longest run of consecutive True values (vectorised)."""
    f = np.concatenate([[False], np.asarray(flag, bool), [False]])
    edges = np.flatnonzero(np.diff(f.astype(np.int8)))
    return int((edges[1::2] - edges[::2]).max()) if edges.size else 0


def noise_scale(y: np.ndarray, run: np.ndarray) -> float:
    """Robust per-sample noise of a series from its second differences within runs:
    ``q25(|Δ²y|) / (0.3186 √6)``, the 25th percentile of |Δ²y| scaled to a Gaussian σ
    (a quarter of the flight without manoeuvre is enough for it to be the noise). A series
    held exactly constant over at least a tenth of the flight, or over ``HELD_RUN + 2``
    consecutive revolutions anywhere (a logged input, θ0, with a steady lead-in before a
    manoeuvre that fills the rest), has no noise: 0, so only the floors allow it to change
    in a steady window. A manoeuvre's own spread must never be taken for the input's noise:
    the steady segment would then run on into the manoeuvre.

    Parameters
    ----------
    y : ndarray, shape (n,)
    run : ndarray of int, shape (n,)

    Returns
    -------
    sigma : float
        0 when there are fewer than three usable second differences.
    """
    y = np.asarray(y, float)
    if len(y) < 3:
        return 0.0
    d2 = y[2:] - 2 * y[1:-1] + y[:-2]
    same = (run[2:] == run[:-2])
    d2 = d2[same & np.isfinite(d2)]
    if d2.size < 3:
        return 0.0
    a = np.abs(d2)
    scale = float(np.max(np.abs(y[np.isfinite(y)]))) if np.isfinite(y).any() else 0.0
    if _longest_true_run(a <= 1e-12 * scale) >= HELD_RUN or np.mean(a <= 1e-12 * scale) >= 0.1:
        return 0.0
    return float(np.quantile(a, NOISE_QUANTILE) / (_ABS_NORMAL_Q25 * np.sqrt(6.0)))


def _line_stats(tw: np.ndarray, yw: np.ndarray,
                _times: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of (k, N) windows: trend change D, residual RMS, sd(D) per unit noise.
    ``_times``: a dict kept by the caller for the windows' time terms (the same for every series
    over one ``tw``), formed on the first call."""
    if _times is None or "tc" not in _times:
        tc = tw - tw.mean(1, keepdims=True)
        stt = (tc * tc).sum(1)
        span = tw[:, -1] - tw[:, 0]
        pre = {"tc": tc, "stt": stt, "span": span, "sd": span / np.sqrt(stt)}
        if _times is not None:
            _times.update(pre)
    else:
        pre = _times
    tc, stt, span = pre["tc"], pre["stt"], pre["span"]
    yc = yw - yw.mean(1, keepdims=True)
    slope = (tc * yc).sum(1) / stt
    res = yc - slope[:, None] * tc
    rms = np.sqrt((res * res).sum(1) / max(tw.shape[1] - 2, 1))
    return slope * span, rms, pre["sd"]


def _rate_stats(tw: np.ndarray, yw: np.ndarray,
                _times: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: change of the local rate across the window from a quadratic fit,
    residual RMS, sd of that change per unit noise (``_times`` unused: :func:`_line_stats`'s
    signature)."""
    tc = tw - tw.mean(1, keepdims=True)
    h = np.abs(tc).max(1, keepdims=True)
    s = tc / h
    basis = np.stack([np.ones_like(s), s, s * s], -1)  # (k, N, 3)
    m = np.einsum("kni,knj->kij", basis, basis)
    rhs = np.einsum("kni,kn->ki", basis, yw - yw.mean(1, keepdims=True))
    minv = np.linalg.inv(m)
    c = np.einsum("kij,kj->ki", minv, rhs)
    res = yw - yw.mean(1, keepdims=True) - np.einsum("kni,ki->kn", basis, c)
    rms = np.sqrt((res * res).sum(1) / max(tw.shape[1] - 3, 1))
    # slope(t) = (c1 + 2 c2 s)/h, change across the window (s from s0 to s1)
    ds = (s[:, -1] - s[:, 0])
    change = 2 * c[:, 2] * ds / h[:, 0]
    sd_unit = 2 * np.sqrt(minv[:, 2, 2]) * ds / h[:, 0]
    return change, rms, sd_unit


@dataclass(frozen=True)
class WindowTests:
    """The steadiness tests of every window of ``n_revs`` consecutive revolutions
    (:func:`window_tests`), one array per tested variable.

    Attributes
    ----------
    in_run : ndarray of bool, shape (n - n_revs + 1,)
        Windows (by first revolution) that lie inside one run.
    passed : dict name -> ndarray of bool, shape (n - n_revs + 1,)
        Per tested variable, the windows where it alone is steady (trend and scatter), whatever
        the run; a variable with no finite value is not tested and absent.
    sigma : dict name -> float
        The noise scale used per variable.
    """

    in_run: np.ndarray
    passed: dict[str, np.ndarray]
    sigma: dict[str, float]

    @property
    def steady(self) -> np.ndarray:
        """The steady windows: inside a run and steady in every tested variable."""
        return np.logical_and.reduce([self.in_run, *self.passed.values()])


def window_tests(
    t: np.ndarray,
    run: np.ndarray,
    levels: dict[str, tuple[np.ndarray, float]],
    rates: dict[str, tuple[np.ndarray, float, float]],
    n_revs: int,
    n_sigma: float,
    scatter_sigma: float,
) -> WindowTests:
    """Which windows of ``n_revs`` consecutive revolutions are steady, variable by variable.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Revolution mid-times, s.
    run : ndarray of int, shape (n,)
        Run index (windows never cross a run change).
    levels : dict name -> (values, floor)
        Variables that must stay constant; ``floor`` in the variable's unit.
    rates : dict name -> (values, rate_floor, scatter_floor)
        Variables whose *rate* must stay constant (the heading).
    n_revs : int
    n_sigma, scatter_sigma : float

    Returns
    -------
    WindowTests
        Its ``steady`` are the steady windows by first revolution (empty if n < n_revs).
    """
    n = len(t)
    nw = n - n_revs + 1
    if nw <= 0:
        return WindowTests(np.zeros(0, bool), {}, {})
    tw = sliding_window_view(t, n_revs)
    in_run = run[: nw] == run[n_revs - 1:]
    sigma: dict[str, float] = {}
    passed: dict[str, np.ndarray] = {}
    line_times: dict = {}                     # the time terms of the line fits, formed once
    tests = [(name, y, _line_stats, floor, floor) for name, (y, floor) in levels.items()]
    if n_revs >= 4:
        tests += [(name, y, _rate_stats, rf, sf) for name, (y, rf, sf) in rates.items()]
    for name, y, stats, change_floor, scatter_floor in tests:
        y = np.asarray(y, float)
        if not np.isfinite(y).any():
            continue
        sig = noise_scale(y, run)
        sigma[name] = sig
        yw = sliding_window_view(y, n_revs)
        fin = np.isfinite(yw).all(1)
        yz = np.where(np.isfinite(yw), yw, 0.0)
        d, rms, sd = stats(tw, yz, line_times)
        passed[name] = fin & (np.abs(d) <= np.maximum(n_sigma * sig * sd, change_floor)) \
            & (rms <= max(scatter_sigma * sig, scatter_floor))
    return WindowTests(in_run, passed, sigma)


def _percent(share: float) -> str:
    """A share of windows in whole percent, never rounded to 0 or 100 unless it is exactly that."""
    if 0.0 < share < 0.01:
        return "under 1 %"
    if 0.99 < share < 1.0:
        return "over 99 %"
    return f"{100 * share:.0f} %"


def unsteady_reason(in_run: np.ndarray, passed: dict[str, np.ndarray], n_revs: int) -> str:
    """Why no window is steady, in a few words for a warning: the variable steady alone in the
    fewest windows inside a run, with its share, then the others' (a :class:`WindowTests`' ``in_run``
    and ``passed``).

    Examples: ``"omega is steady in 0 % of the 10-revolution windows (beta1s in 31 %, the other
    variables in at least 94 %)"``; when that variable is steady alone in some windows but no
    window is steady in every variable, ``", but never all at once"`` follows."""
    if not in_run.any():
        return f"no {n_revs} revolutions in a row without a gap"
    share = {k: float(np.mean(v[in_run])) for k, v in passed.items()}
    if not share:
        return "no variable to test"
    order = sorted(share, key=lambda k: share[k])
    low = [k for k in order[1:] if share[k] < 0.5]
    rest = [k for k in order[1:] if k not in low]
    more = [f"{k} in {_percent(share[k])}" for k in low]
    if len(rest) == 1:
        more.append(f"the other variable in {_percent(share[rest[0]])}")
    elif rest:
        more.append(f"the other variables in at least {_percent(min(share[k] for k in rest))}")
    text = f"{order[0]} is steady in {_percent(share[order[0]])} of the {n_revs}-revolution windows"
    if more:
        text += f" ({', '.join(more)})"
    return text + (", but never all at once" if share[order[0]] > 0 else "")


def steady_segments(steady: np.ndarray, n: int, n_revs: int, run: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of revolutions covered by overlapping steady windows (two windows that
    only touch end to end start two segments).

    Parameters
    ----------
    steady : ndarray of bool, shape (n - n_revs + 1,)
    n, n_revs : int
    run : ndarray of int, shape (n,)

    Returns
    -------
    list of (first_row, last_row), inclusive, in time order.
    """
    if steady.size == 0 or not steady.any():
        return []
    c = np.concatenate([[0], np.cumsum(steady.astype(np.int64))])
    rows = np.arange(n)
    lo = np.clip(rows - n_revs + 1, 0, len(steady))
    hi = np.clip(rows + 1, 0, len(steady))
    covered = (c[hi] - c[lo]) > 0
    # rows i and i+1 belong to one segment only if one steady window holds both (windows
    # starting in [i - n_revs + 2, i]): two steady windows that merely touch, at different
    # levels (a held step), are two segments
    lo2 = np.clip(rows[:-1] - n_revs + 2, 0, len(steady))
    hi2 = np.clip(rows[:-1] + 1, 0, len(steady))
    linked = (c[hi2] - c[lo2]) > 0
    cut = (~linked) | (run[1:] != run[:-1])
    brk = np.concatenate([[True], cut])
    start = np.flatnonzero(covered & brk)
    ends = np.flatnonzero(covered & np.concatenate([cut, [True]]))
    return [(int(a), int(b)) for a, b in zip(start, ends, strict=True)]


def segment_index(n: int, segments: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Per row: index of the nearest preceding (or containing) segment (−1 before the
    first), and the segment it lies inside (−1 outside every segment)."""
    if not segments:
        return np.full(n, -1, np.int64), np.full(n, -1, np.int64)
    s = np.array([a for a, _ in segments])
    e = np.array([b for _, b in segments])
    rows = np.arange(n)
    prev = np.searchsorted(s, rows, side="right") - 1
    inside = np.where((prev >= 0) & (rows <= e[np.maximum(prev, 0)]), prev, -1)
    return prev.astype(np.int64), inside.astype(np.int64)


def newey_west_se(y: np.ndarray, max_lag: int) -> float:
    """Standard error of the mean of a serially correlated series (Newey–West,
    Bartlett weights ``1 − k/(L+1)``, ``L = min(max_lag, n−1)``). NaN values ignored."""
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    n = y.size
    if n < 2:
        return float("nan")
    e = y - y.mean()
    lags = int(min(max_lag, n - 1))
    var = float(e @ e) / n
    for k in range(1, lags + 1):  # a handful of lags, not a loop over data
        var += 2.0 * (1.0 - k / (lags + 1.0)) * float(e[k:] @ e[:-k]) / n
    return float(np.sqrt(max(var, 0.0) / n))


def estimate_se(c: np.ndarray, resid: np.ndarray, max_lag: int, n_params: int = 1,
                index: np.ndarray | None = None, weights: dict | None = None) -> float:
    """Standard error of a linear estimate ``Σ c_k x_k`` from a serially correlated series.

    ``var = cᵀ Γ c`` with Γ the Toeplitz matrix of the residuals' autocovariances:

    * lag-1 autocorrelation significantly negative (below ``−2/√n``): the errors are taken
      as ``a_k + b_{k+1} − b_k`` (independent parts plus parts shared by neighbours with
      opposite signs, as when revolutions share their boundary samples: mean velocities,
      crossing times). Then ``γ1 = −σ_b²``, ``γ0 = σ_a² + 2σ_b²``, higher lags zero, and the
      variance of a mean falls like ``σ_a²/n + 2σ_b²/n²``;
    * otherwise Newey–West: Bartlett-tapered autocovariances up to ``max_lag`` (positive
      correlation from smoothing or slow wander), scaled by ``n / (n − p − 2 Σ w_k)`` for the
      bias of autocovariances of residuals (``p`` fitted parameters; exact for white noise).

    Parameters
    ----------
    c : ndarray, shape (n,)
        Weights of the estimate (1/n for a mean; LS slope weights for a slope).
    resid : ndarray, shape (n,)
        Residuals of the series about the fitted model (mean or line).
    max_lag : int
    n_params : int
        Parameters fitted to obtain the residuals (1 for a mean, 2 for a line).
    index : ndarray of int, shape (n,), optional
        Revolution number of each value, increasing. Missing revolutions (dropped by the
        flap stage) are absent from the lags: lag k pairs values whose revolution numbers
        differ by k, and the neighbour-shared error parts no longer cancel across a missing
        revolution (each gap adds two unpaired ``b`` terms to a mean), so a segment with
        gaps gets the larger standard error it has. Default: consecutive.
    weights : dict, optional
        A cache of the products of ``c`` with itself (filled on the first call, read on the
        next): pass the same dict only with the same ``c`` and ``index`` (the means of several
        series over one segment), to form them once.

    Returns
    -------
    se : float
    """
    e = np.asarray(resid, float)
    c = np.asarray(c, float)
    n = e.size
    if n < 3:
        return float("nan")
    present = np.ones(n, bool)
    if index is not None:
        pos = np.asarray(index, np.int64) - int(index[0])
        if pos.size != n or np.any(np.diff(pos) <= 0):
            raise ValueError("index must be increasing, one per value")
        span = int(pos[-1]) + 1
        e_full, c_full, present = np.zeros(span), np.zeros(span), np.zeros(span, bool)
        e_full[pos], c_full[pos], present[pos] = e, c, True
        e, c = e_full, c_full
    size = e.size
    full = bool(present.all())
    g = []
    for k in range(min(max_lag, n - 1) + 1):  # a handful of lags, not a loop over data
        # pairs of present values k apart: an exact count (the dot product of the 0/1 flags)
        pairs = float(size - k) if full else float(np.count_nonzero(present[k:] & present[: size - k]))
        g.append(float(e[k:] @ e[: size - k]) / n * ((n - k) / pairs) if pairs > 0 else 0.0)
    g0 = g[0]
    if g0 <= 0:
        return 0.0
    r1 = g[1] / g0 if len(g) > 1 else 0.0
    w = {} if weights is None else weights
    if "cc" not in w:
        w["cc"] = float(c @ c)
    cc = w["cc"]
    if r1 < -2.0 / np.sqrt(n):
        sb2 = min(-g[1], g0 / 2.0)
        sa2 = g0 - 2.0 * sb2
        if "dc" not in w:
            dc = np.diff(np.concatenate([[0.0], c, [0.0]]))
            w["dc"] = float(dc @ dc)
        var = sa2 * cc + sb2 * w["dc"]
    else:
        lags = len(g) - 1
        var = g0 * cc
        wsum = 0.0
        for k in range(1, lags + 1):  # a handful of lags, not a loop over data
            wk = 1.0 - k / (lags + 1.0)
            wsum += wk
            if ("c", k) not in w:
                w["c", k] = float(c[k:] @ c[: size - k])
            var += 2.0 * wk * g[k] * w["c", k]
        var *= n / max(n - n_params - 2.0 * wsum, 1.0)
    return float(np.sqrt(max(var, 0.0)))


def linear_fit(x: np.ndarray, y: np.ndarray) -> dict | None:
    """Ordinary least squares ``y = intercept + slope x`` (numpy lstsq) with conventional
    standard errors and R². Rows with a NaN are left out; None with fewer than 3 rows or
    no spread in x (standard deviation below 1e-9 of its largest magnitude)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    m = np.isfinite(x) & np.isfinite(y)
    x, y = x[m], y[m]
    n = x.size
    if n < 3 or not np.std(x) > 1e-9 * np.max(np.abs(x)):
        return None
    a = np.column_stack([np.ones(n), x])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ coef
    ssr = float(res @ res)
    s2 = ssr / (n - 2)
    cov = s2 * np.linalg.inv(a.T @ a)
    sst = float(((y - y.mean()) ** 2).sum())
    return {
        "slope": float(coef[1]), "slope_se": float(np.sqrt(cov[1, 1])),
        "intercept": float(coef[0]), "intercept_se": float(np.sqrt(cov[0, 0])),
        "r2": float(1.0 - ssr / sst) if sst > 0 else float("nan"), "n": int(n),
    }
