"""Host-clock stamps of the real kind (DESIGN.md §3.1c), for any simulated log.

A PC loop receives each tracker frame after a one-sided latency and stamps it with its own
clock: ``arrive = t + base + Exp(jitter)``; the loop stalls now and then (Poisson starts,
uniform lengths up to ``stall_max_s``), sees nothing during a stall, then works through the
queue at ``cost_s`` per packet (``stamp_i = max(arrive_i, stamp_{i-1} + cost_s)``: the catch-up
burst); it sometimes re-reads the latest packet (an exact duplicate row with a later stamp); and
the network loses the odd frame (it never arrives). With the defaults, a 250 Hz stream gives
stamp steps from 0.8 to about 34 ms with no frame lost, as the real monocopter log of issue 13.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.formats.markerlog import MarkerLog


@dataclass(frozen=True)
class HostClock:
    """How the host stamps the frames.

    Attributes
    ----------
    base_latency_s, jitter_s : float
        Minimum latency and the mean of its exponential excess, s.
    stalls_per_s, stall_max_s : float
        Stall rate (1/s) and longest stall (stall lengths uniform in [5 ms, stall_max_s]), s.
    cost_s : float
        Time the loop spends per packet (the spacing of a catch-up burst), s.
    duplicates_per_s : float
        Re-reads of the latest packet per second.
    lost_frames : int
        Frames that never arrive (uniform over the log, not in its first or last second).
    frame_counter : bool
        Whether the written log keeps the tracker's frame numbers (False: stamps only).
    """

    base_latency_s: float = 0.8e-3
    jitter_s: float = 0.2e-3
    stalls_per_s: float = 2.0
    stall_max_s: float = 0.034
    cost_s: float = 0.8e-3
    duplicates_per_s: float = 0.5
    lost_frames: int = 0
    frame_counter: bool = False

    def validate(self) -> None:
        for name in ("base_latency_s", "jitter_s", "stalls_per_s", "cost_s", "duplicates_per_s"):
            if not (getattr(self, name) >= 0 and np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be a finite number >= 0")
        if not self.stall_max_s >= 0.005:
            raise ValueError("stall_max_s must be >= 5 ms")
        if self.lost_frames < 0:
            raise ValueError("lost_frames must be >= 0")


def host_stamps(t_s: np.ndarray, clock: HostClock, seed_seq: np.random.SeedSequence
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stamps of frames sampled at ``t_s`` (module docstring), vectorised.

    Returns
    -------
    stamps : ndarray, shape (k,)
        Non-decreasing host stamps, s (same origin as ``t_s``).
    rows : ndarray of int64, shape (k,)
        The frame of ``t_s`` each stamp carries (a duplicate repeats the previous row's).
    duplicate : ndarray of bool, shape (k,)
    lost : ndarray of int64
        Frames that never arrived.
    """
    clock.validate()
    s_lat, s_stall, s_lost, s_dup = seed_seq.spawn(4)
    t = np.asarray(t_s, dtype=np.float64)
    n = t.shape[0]
    rate = (n - 1) / (t[-1] - t[0]) if n > 1 else 1.0
    margin = min(int(rate), max(0, n // 4))
    pool = np.arange(margin, n - margin)
    rng = np.random.default_rng(s_lost)
    lost = np.sort(rng.choice(pool, min(clock.lost_frames, pool.size), replace=False)) if clock.lost_frames else \
        np.zeros(0, np.int64)
    frames = np.setdiff1d(np.arange(n), lost)
    arrive = t[frames] + clock.base_latency_s + np.random.default_rng(s_lat).exponential(
        clock.jitter_s, frames.size) if clock.jitter_s > 0 else t[frames] + clock.base_latency_s
    rng = np.random.default_rng(s_stall)
    k = rng.poisson(clock.stalls_per_s * (t[-1] - t[0])) if n > 1 else 0
    if k:
        starts = np.sort(rng.uniform(t[0], t[-1], k))
        ends = starts + rng.uniform(0.005, clock.stall_max_s - clock.base_latency_s, k)
        ends = np.maximum.accumulate(ends)                 # overlapping stalls merge
        i = np.searchsorted(starts, arrive, side="right") - 1
        inside = (i >= 0) & (arrive < ends[np.clip(i, 0, None)])
        arrive = np.where(inside, ends[np.clip(i, 0, None)], arrive)
    c = np.arange(frames.size) * clock.cost_s
    stamp = np.maximum.accumulate(arrive - c) + c
    rng = np.random.default_rng(s_dup)
    nd = min(rng.poisson(clock.duplicates_per_s * (t[-1] - t[0])), max(0, frames.size - 2)) if n > 1 else 0
    at = np.sort(rng.choice(np.arange(frames.size - 1), nd, replace=False)) if nd else np.zeros(0, np.int64)
    dup_t = stamp[at] + rng.uniform(0, 1, at.size) * (stamp[at + 1] - stamp[at])
    order = np.argsort(np.concatenate([np.arange(frames.size) * 2, at * 2 + 1]), kind="stable")
    stamps = np.concatenate([stamp, dup_t])[order]
    rows = np.concatenate([frames, frames[at]])[order]
    duplicate = np.concatenate([np.zeros(frames.size, bool), np.ones(at.size, bool)])[order]
    return stamps, rows.astype(np.int64), duplicate, lost.astype(np.int64)


def apply_host_clock(log: MarkerLog, clock: HostClock, seed_seq: np.random.SeedSequence
                     ) -> tuple[MarkerLog, dict[str, Any]]:
    """The log as a host PC would have recorded it, and what was done (for the truth file).

    The returned log's ``t_s`` are the host stamps; ``frame`` the tracker's frame numbers (a
    duplicate repeats its frame's) with ``meta["frame_counter"] = clock.frame_counter``; rows
    of a lost frame are absent.
    """
    stamps, rows, dup, lost = host_stamps(np.asarray(log.t_s), clock, seed_seq)
    res = log.residual_m[rows] if log.residual_m is not None else None
    out = dataclasses.replace(log, t_s=stamps, frame=np.asarray(log.frame)[rows], xyz_m=log.xyz_m[rows],
                              residual_m=res, rate_hz=log.rate_hz if clock.frame_counter else None,
                              meta={**log.meta, "frame_counter": clock.frame_counter, "time_source": "host clock"})
    return out, host_clock_truth(clock, np.asarray(log.t_s), stamps, rows, dup, lost)


def host_clock_truth(clock: HostClock, t_s: np.ndarray, stamps: np.ndarray, rows: np.ndarray, dup: np.ndarray,
                     lost: np.ndarray) -> dict[str, Any]:
    """The truth file's ``host_clock`` section."""
    lat = stamps[~dup] - t_s[rows[~dup]]
    steps = np.diff(stamps[~dup])
    return {"parameters": dataclasses.asdict(clock), "lost_frames": lost.tolist(),
            "duplicates": int(dup.sum()), "rows": int(stamps.size),
            "latency_s": {"min": float(lat.min()), "median": float(np.median(lat)), "max": float(lat.max())},
            "step_s": {"min": float(steps.min()) if steps.size else 0.0,
                       "max": float(steps.max()) if steps.size else 0.0}}
