"""Clock repair: the tracker's sample time of every frame, from what the log's time column holds.

DESIGN.md §3.1c. Time ``t`` must be the tracker's sample time. A log stamped by the host PC
(a ROS 2 node, a logging loop) is late by a one-sided, varying latency: steps of 0.8–34 ms on a
250 Hz stream with no frame lost, stalls followed by catch-up bursts, the same packet read twice.
Differentiating such stamps biases Ω and cuts the log into spurious segments. One of three clocks
is used per log (:func:`repair_clock`), and the choice is reported:

``frames``
    The file has a frame counter: ``t = (frame − frame₀)·T`` with ``T`` = 1/stated rate, or,
    without a stated rate, ``T`` fitted to the lower envelope of the stamps (below). A gap is a
    jump in the counter.
``fitted``
    No counter: exact duplicate samples (a loop that re-read the latest packet) are dropped, then
    each sample is given a frame index ``j`` and a line ``s ≈ off + j·T`` is fitted to the
    **lower envelope** of the stamps ``s`` (latency is never negative). A lost frame is a lasting
    one-period step up of ``s − j·T``; it increments ``j`` and is the only thing that makes a gap.
``stamps``
    The stamps as they are; a gap is a step above ``max_gap_factor`` median periods. ``auto``
    falls back to it when the fitted clock is not believable: more than 5 % of the frames lost,
    or a median latency above 2 periods (the samples are not on a clock).

Fitted clock, in detail (:func:`fit_clock`), all vectorised:

1. Period estimate ``T₁``: the mean step, corrected by the median slope of block minima of
   ``s − k·T`` (robust to the few blocks holding a lost frame).
2. Candidate lost frames: with ``r = s − k·T₁``, the minimum of ``r`` over the ``W`` samples
   after ``k`` minus the minimum over the ``W`` samples before ``k``, in periods, rounded; each
   rise of that count is a lost frame (``W`` is at least four times the longest stall, so either
   window always holds samples of normal latency).
3. Exact fit (first on the samples at least ``W`` from a candidate, then on all): ``(T, off)`` minimise ``Σ (s − off − j·T)`` subject to ``s − off − j·T ≥ 0`` (a
   linear program whose optimum is the lower-convex-hull edge over the mean index; solved
   exactly by walking the hull, :func:`lower_envelope_line`).
4. Exact assignment: ``j_k = k + min_{i ≥ k} ⌊(s_i − off)/T + θ⌋ − i`` (θ = 10⁻⁶): every sample
   gets the latest frame index that keeps the latencies non-negative and the indices
   increasing, so a step counts only if it lasts. (A loss is placed before any run of samples
   that were all at least a period late: the stamps cannot tell; this keeps the least latency.) Steps 3–4 repeat until ``j`` is unchanged.
   A step supported by fewer than ``W/2`` samples at the very end of the log (a final stall) is
   not a loss.

The recovered times are ``off + j·T`` on the stamps' own time base: later than the true sample
times by the (unobservable) minimum latency, a constant that drops out of ``t − t₀``, so input
logs stamped by the same host clock can be held onto the frames directly.

References
----------
The lower-envelope (one-sided) fit of a clock line is the linear-programming skew estimate of
S. B. Moon, P. Skelly and D. Towsley, "Estimation and removal of clock skew from network delay
measurements", Proc. IEEE INFOCOM 1999, pp. 227–234.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.common import usable_rate

CLOCKS = ("auto", "frames", "fitted", "stamps")
#: rounding slack of the exact assignment, in periods (a sample is one frame later only if its
#: latency above the envelope is at least one period)
THETA = 1e-6
#: the same slack for the first assignment, from a line fitted to a subset of the samples
FIRST_THETA = 0.05
MIN_WINDOW = 64
#: above these the fitted clock is not believed (auto falls back to the stamps)
MAX_LOST_FRACTION = 0.05
MAX_LATENCY_PERIODS = 1000.0
MAX_MEDIAN_LATENCY_PERIODS = 2.0


@dataclass(frozen=True)
class ClockOptions:
    """Options of the clock repair.

    Attributes
    ----------
    clock : {"auto", "frames", "fitted", "stamps"}
        Which clock to use; "auto": frames with a frame counter, else fitted, else stamps.
    max_gap_factor : float
        Stamps used as they are: a step above this many median periods is a gap.
    """

    clock: str = "auto"
    max_gap_factor: float = 1.5


@dataclass(frozen=True)
class Clock:
    """The repaired clock of a log.

    Attributes
    ----------
    method : {"frames", "fitted", "stamps"}
    keep : ndarray of bool, shape (n,)
        Sample kept (False: an exact duplicate of the previous sample, dropped).
    t_s : ndarray, shape (n_kept,)
        Recovered sample time of each kept sample, s, on the stamps' time base.
    index : ndarray of int64, shape (n_kept,)
        Frame index from the first kept sample (a jump > 1 = frames lost).
    segment : ndarray of int64, shape (n_kept,)
        Starts at 0, increments at every gap.
    period_s, offset_s : float
        ``t_s = offset_s + index·period_s`` (frames/fitted).
    breaks : list of dict
        ``kind``, ``index`` (kept-sample index), ``lost_frames``, ``gap_s``.
    summary : dict
        What was done: method and why, period, duplicates dropped, lost frames, latency
        statistics (median, p99, max, s; latency = stamp − recovered time, min 0 by construction).
    """

    method: str
    keep: np.ndarray
    t_s: np.ndarray
    index: np.ndarray
    segment: np.ndarray
    period_s: float
    offset_s: float
    breaks: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


# --- building blocks ---------------------------------------------------------------------------

def duplicate_rows(values: np.ndarray) -> np.ndarray:
    """Rows equal to the previous row in every column (NaN equal to NaN), with at least one
    finite value: a loop that re-read the latest packet.

    Parameters
    ----------
    values : ndarray, shape (n, k)

    Returns
    -------
    ndarray of bool, shape (n,)
        ``out[0]`` is False.
    """
    v = np.asarray(values, dtype=np.float64).reshape(values.shape[0], -1)
    out = np.zeros(v.shape[0], dtype=bool)
    if v.shape[0] < 2 or v.shape[1] == 0:
        return out
    a, b = v[1:], v[:-1]
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    out[1:] = same.all(axis=1) & np.isfinite(a).any(axis=1)
    return out


def sliding_min_forward(x: np.ndarray, w: int) -> np.ndarray:
    """``y[k] = min(x[k : k + w])`` (truncated at the end), O(n) (van Herk / Gil–Werman)."""
    n = x.shape[0]
    w = max(1, min(int(w), n))
    nb = -(-n // w)
    pad = np.full(nb * w + w, np.inf)
    pad[:n] = x
    blocks = pad[: (nb + 1) * w].reshape(nb + 1, w)
    pre = np.minimum.accumulate(blocks, axis=1).ravel()                 # min from block start to i
    suf = np.minimum.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].ravel()  # min from i to block end
    k = np.arange(n)
    return np.minimum(suf[k], pre[k + w - 1])


def sliding_min_backward(x: np.ndarray, w: int) -> np.ndarray:
    """``y[k] = min(x[k - w : k])`` (truncated at the start; ``+inf`` at k = 0)."""
    rev = sliding_min_forward(x[::-1], w)[::-1]      # rev[k] = min(x[k - w + 1 : k + 1])
    out = np.empty_like(rev)
    out[0] = np.inf
    out[1:] = rev[:-1]
    return out


def lower_envelope_line(x: np.ndarray, y: np.ndarray, slope0: float | None = None) -> tuple[float, float]:
    """The line below every point ``(x, y)`` closest to them in the mean: the linear program

    ``maximise Σ (a + b·x_i)  subject to  a + b·x_i ≤ y_i``,

    whose optimum is the edge of the lower convex hull over ``mean(x)``. Solved exactly by walking
    the hull from the support point of ``slope0`` towards the mean (each step one vectorised pass).

    Parameters
    ----------
    x, y : ndarray, shape (n,)
        ``x`` need not be sorted; n ≥ 2 with at least two distinct ``x``.
    slope0 : float, optional
        Starting slope (default: the chord from the first to the last point).

    Returns
    -------
    slope, intercept : float
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.size < 2 or x.min() == x.max():
        raise ValueError("the lower envelope needs points at two distinct x")
    xbar = float(x.mean())
    b = float((y[-1] - y[0]) / (x[-1] - x[0])) if slope0 is None else float(slope0)
    p = int(np.argmin(y - b * x))
    for _ in range(10_000):
        if x[p] <= xbar:
            sel = np.flatnonzero(x > x[p])
            sl = (y[sel] - y[p]) / (x[sel] - x[p])
            b = float(sl.min())
            ties = sel[sl <= b + 1e-12 * max(1.0, abs(b))]
            q = int(ties[np.argmax(x[ties])])
            if x[q] >= xbar:
                return b, float(y[p] - b * x[p])
        else:
            sel = np.flatnonzero(x < x[p])
            sl = (y[p] - y[sel]) / (x[p] - x[sel])
            b = float(sl.max())
            ties = sel[sl >= b - 1e-12 * max(1.0, abs(b))]
            q = int(ties[np.argmin(x[ties])])
            if x[q] <= xbar:
                return b, float(y[p] - b * x[p])
        p = q
    raise RuntimeError("lower envelope: hull walk did not converge")  # pragma: no cover


def _block_minima(r: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    n = r.shape[0]
    nb = n // w
    if nb == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    blk = r[: nb * w].reshape(nb, w)
    arg = np.argmin(blk, axis=1)
    return blk[np.arange(nb), arg], arg + np.arange(nb) * w


def _assign(s: np.ndarray, period: float, off: float, theta: float = THETA) -> np.ndarray:
    """Exact assignment (step 4 of the module docstring): j_k = k + suffix-min of ⌊(s−off)/T + θ⌋ − k."""
    k = np.arange(s.shape[0], dtype=np.int64)
    h = np.floor((s - off) / period + theta).astype(np.int64) - k
    return k + np.minimum.accumulate(h[::-1])[::-1]


def _drop_unsupported_tail(j: np.ndarray, support: int) -> np.ndarray:
    """Undo steps of ``j − k`` that fewer than ``support`` samples follow (a stall at the end)."""
    lost = j - np.arange(j.shape[0])
    steps = np.flatnonzero(np.diff(lost) > 0) + 1
    tail = steps[steps > j.shape[0] - support]
    if tail.size:
        first = int(tail[0])
        j = j.copy()
        j[first:] = j[first - 1] + 1 + np.arange(j.shape[0] - first)
    return j


def fit_clock(stamps: np.ndarray, *, max_iter: int = 8) -> tuple[np.ndarray, float, float]:
    """Frame indices and clock line of host-stamped samples (no duplicates; module docstring).

    Parameters
    ----------
    stamps : ndarray, shape (n,)
        Non-decreasing stamps, s (n ≥ 3).

    Returns
    -------
    index : ndarray of int64, shape (n,)
        Frame index of each sample, ``index[0] = 0``; a step > 1 = frames lost.
    period_s, offset_s : float
        The lower-envelope line ``stamp ≈ offset_s + index·period_s`` (relative to ``stamps``'
        own origin: ``offset_s`` includes ``stamps[0]``).
    """
    s0 = float(stamps[0])
    s = np.asarray(stamps, dtype=np.float64) - s0
    n = s.shape[0]
    k = np.arange(n, dtype=np.float64)
    if n < 3 or s[-1] <= 0:
        raise InputError("the fitted clock needs at least 3 samples spanning a positive time")
    period = float(s[-1] / (n - 1))
    longest = float(np.diff(s).max())
    w = int(min(max(MIN_WINDOW, 4 * int(np.ceil(longest / period))), max(2, n // 2)))
    for _ in range(3):                       # 1. robust period: median slope of block minima
        e, pos = _block_minima(s - k * period, w)
        if e.size < 3:
            break
        period += float(np.median(np.diff(e) / np.diff(pos)))
    r = s - k * period                       # 2. candidate lost frames: lasting steps of the envelope
    jump = sliding_min_forward(r, w) - sliding_min_backward(r, w)
    jump[0] = 0.0
    count = np.maximum(np.rint(jump / period), 0.0).astype(np.int64)
    rises = np.maximum(np.diff(count), 0)
    j = np.arange(n, dtype=np.int64)
    j[1:] += np.cumsum(rises)
    j = _drop_unsupported_tail(j, w // 2)
    # the first exact fit uses only samples at least W from a candidate step (where the
    # candidate's place within a run of late samples cannot bias the line)
    near = np.zeros(n + 1, dtype=np.int64)
    at = np.flatnonzero(rises) + 1
    np.add.at(near, np.clip(at - w, 0, n), 1)
    np.add.at(near, np.clip(at + w, 0, n), -1)
    trusted = np.cumsum(near[:n]) == 0
    jt = j[trusted]
    if jt.size < 2 or jt[0] == jt[-1]:
        trusted[:] = True
    period, off = lower_envelope_line(j[trusted].astype(np.float64), s[trusted], period)
    # slack for the samples the subset did not see (the line may pass a hair above them)
    j = _drop_unsupported_tail(_assign(s, period, off, FIRST_THETA), w // 2)
    for _ in range(max_iter):                # 3-4. exact envelope and assignment, to a fixed point
        period, off = lower_envelope_line(j.astype(np.float64), s, period)
        j_new = _drop_unsupported_tail(_assign(s, period, off), w // 2)
        if np.array_equal(j_new, j):
            break
        j = j_new
    off += float(j[0]) * period
    return j - j[0], float(period), float(off + s0)


def latency_stats(latency_s: np.ndarray) -> dict[str, float]:
    """Median, 99th percentile and maximum of a latency series, s."""
    if latency_s.size == 0:
        return {"median_s": 0.0, "p99_s": 0.0, "max_s": 0.0}
    q = np.quantile(latency_s, [0.5, 0.99])
    return {"median_s": float(q[0]), "p99_s": float(q[1]), "max_s": float(latency_s.max())}


def _segments_from_index(index: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, list[dict[str, Any]]]:
    d = np.diff(index)
    is_break = d > 1
    segment = np.concatenate([[0], np.cumsum(is_break)]).astype(np.int64)
    breaks = [{"kind": "frames lost", "index": int(i + 1), "lost_frames": int(d[i] - 1),
               "gap_s": float(t[i + 1] - t[i])} for i in np.flatnonzero(is_break)[:50].tolist()]
    return segment, breaks


def nominal_period(stamps: np.ndarray) -> float:
    """Median positive step of a time series, s (0 if none)."""
    d = np.diff(stamps)
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.0


# --- the repair ----------------------------------------------------------------------------------

def repair_clock(stamps: np.ndarray, frame: np.ndarray | None, rate_hz: float | None,
                 duplicates: np.ndarray | None = None, options: ClockOptions = ClockOptions(),
                 path: str | None = None) -> Clock:
    """Choose and apply the clock of one log (module docstring).

    Parameters
    ----------
    stamps : ndarray, shape (n,)
        The time column as read, s.
    frame : ndarray of int64, shape (n,), or None
        A genuine frame counter, or None when the file has none.
    rate_hz : float or None
        The rate the file states (one that is not finite and positive is taken as none).
    duplicates : ndarray of bool, shape (n,), optional
        Exact duplicate samples (:func:`duplicate_rows` of the data); dropped by every clock.
    options : ClockOptions
    path : str, optional
        For error messages.

    Returns
    -------
    Clock

    Raises
    ------
    InputError
        ``clock="frames"`` without a frame counter; too few samples to fit.
    FormatError
        Time going backwards (fitted, stamps); a frame counter repeated on different data or
        going backwards.
    """
    if options.clock not in CLOCKS:
        raise InputError(f"--clock must be one of {', '.join(CLOCKS)}, not {options.clock!r}", path)
    rate_hz = usable_rate(rate_hz)          # (a stated rate of 0 or -500 is none: the readers warn of it)
    s_all = np.asarray(stamps, dtype=np.float64)
    n_all = s_all.shape[0]
    dup = np.zeros(n_all, dtype=bool) if duplicates is None else np.asarray(duplicates, dtype=bool)
    if frame is not None:
        f_all = np.asarray(frame, dtype=np.int64)
        dup = dup & (np.concatenate([[False], np.diff(f_all) == 0]))   # a re-read repeats its frame number
    keep = ~dup
    s = s_all[keep]
    n = s.shape[0]
    why: str
    method = options.clock
    if method == "auto":
        method = "frames" if frame is not None else ("fitted" if n >= 3 else "stamps")
        why = ("the file has a frame counter" if method == "frames"
               else "no frame counter: a clock fitted to the lower envelope of the stamps")
    else:
        why = "forced (--clock)"
    if method == "frames" and frame is None:
        raise InputError("--clock frames: the file has no frame counter (use fitted or stamps)", path)
    base = {"duplicates_dropped": int(dup.sum()), "why": why}
    if method != "frames" and n > 1 and (np.diff(s) < 0).any():
        i = int(np.flatnonzero(np.diff(s) < 0)[0]) + 1
        raise FormatError(f"time goes backwards at sample {i} ({s[i]:.6f} s after {s[i - 1]:.6f} s)", path)

    if method == "frames":
        assert frame is not None
        f = np.asarray(frame, dtype=np.int64)[keep]
        df = np.diff(f)
        if (df <= 0).any():
            i = int(np.flatnonzero(df <= 0)[0]) + 1
            what = "duplicated frame" if df[i - 1] == 0 else "frame number goes backwards:"
            raise FormatError(f"{what} {int(f[i])} after {int(f[i - 1])}", path, f"frame {int(f[i])}")
        index = f - f[0]
        if rate_hz:
            period = 1.0 / float(rate_hz)
            off = float(np.min(s - index * period)) if n else 0.0
            source = "stated rate"
        elif n >= 2 and index[-1] > 0:
            period, off = lower_envelope_line(index.astype(np.float64), s - s[0])
            off += float(s[0])
            source = "fitted to the lower envelope of the stamps"
        else:
            raise InputError("the file has a frame counter but no rate and too few frames to fit one", path)
        t = off + index * period
        segment, breaks = _segments_from_index(index, t)
        for b in breaks:
            b["kind"] = "frame jump"
        fsum: dict[str, Any] = {"method": "frames", "period_s": period, "period_source": source, **base,
                                "lost_frames": int(index[-1] + 1 - n) if n else 0, "latency": latency_stats(s - t)}
        return Clock("frames", keep, t, index, segment, period, off, breaks, fsum)

    if method == "fitted":
        index, period, off = fit_clock(s)
        t = off + index * period
        lat = s - t
        lost = int(index[-1] + 1 - n)
        lat_s = latency_stats(lat)
        summary: dict[str, Any] = {"method": "fitted", "period_s": period, "rate_hz": 1.0 / period, **base,
                                   "lost_frames": lost, "latency": lat_s}
        if options.clock == "auto" and (lost > MAX_LOST_FRACTION * n or lat_s["p99_s"] > MAX_LATENCY_PERIODS * period
                                        or lat_s["median_s"] > MAX_MEDIAN_LATENCY_PERIODS * period):
            why = (f"the fitted clock was rejected ({lost} lost frames, latency median "
                   f"{lat_s['median_s'] * 1e3:.3g} ms, p99 {lat_s['p99_s'] * 1e3:.3g} ms, period "
                   f"{period * 1e3:.3g} ms): the stamps are used as they are")
            return _stamps_clock(s, keep, options, {**base, "why": why}, path)
        if rate_hz and abs(period * rate_hz - 1.0) > 1e-3:
            summary["warning"] = (f"the fitted clock's rate {1.0 / period:.6g} Hz differs from the stated "
                                  f"{rate_hz:.6g} Hz")
        segment, breaks = _segments_from_index(index, t)
        return Clock("fitted", keep, t, index, segment, period, off, breaks, summary)

    return _stamps_clock(s, keep, options, base, path)


def _stamps_clock(s: np.ndarray, keep: np.ndarray, options: ClockOptions, base: dict[str, Any],
                  path: str | None) -> Clock:
    n = s.shape[0]
    nominal = nominal_period(s)
    dt = np.diff(s)
    gap = dt > options.max_gap_factor * nominal if nominal > 0 else np.zeros(max(n - 1, 0), dtype=bool)
    same = dt == 0
    is_break = gap | same
    segment = np.concatenate([[0], np.cumsum(is_break)]).astype(np.int64) if n else np.zeros(0, np.int64)
    breaks = [{"kind": "duplicated time" if same[i] else "time gap", "index": int(i + 1),
               "gap_s": float(dt[i])} for i in np.flatnonzero(is_break)[:50].tolist()]
    index = np.arange(n, dtype=np.int64)
    summary = {"method": "stamps", "period_s": nominal, **base, "max_gap_factor": options.max_gap_factor,
               "latency": None}
    return Clock("stamps", keep, s.copy(), index, segment, nominal, float(s[0]) if n else 0.0, breaks, summary)
