"""What the motion-capture system and the flight computer do to the truth.

:class:`Measurement` describes it; :func:`measure_markers` applies it to noiseless marker
trajectories. Each effect draws from its own child of the flight's ``numpy.random.SeedSequence``,
so turning one effect on or off does not change the realisation of the others.

Effects, in the order applied:

1. Gaussian noise, independent per marker, axis and frame, standard deviation ``noise_m``.
2. Label swaps: episodes start at ``swap_rate_hz`` (Poisson, whole log); each exchanges the
   positions of two distinct markers for an exponentially distributed ``swap_mean_s``
   (at least one frame).
3. Burst dropouts: per marker, bursts start at ``burst_rate_hz`` (Poisson) and last an
   exponentially distributed ``burst_mean_s`` (at least one frame): NaN.
4. Random dropouts: each marker sample missing with probability ``dropout_rate``: NaN.

``input_delay_s`` is not applied here: the θ0 log the flight computer records leads the
applied θ0 by it (see :mod:`samara_cli.simulate.truth`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """Measurement model of a simulated flight.

    Attributes
    ----------
    noise_m : float
        Marker noise standard deviation per axis, m (default 0.2 mm).
    dropout_rate : float
        Probability that a marker sample is missing, independently (0 to 1).
    burst_rate_hz : float
        Rate of burst dropouts per marker, 1/s.
    burst_mean_s : float
        Mean burst length, s.
    swap_rate_hz : float
        Rate of label-swap episodes over the whole log, 1/s.
    swap_mean_s : float
        Mean length of a swap episode, s.
    input_delay_s : float
        The θ0 the vehicle feels at time t is what the flight computer logged at
        t − input_delay_s (its log's time stamps lead by this much), s.
    """

    noise_m: float = 0.0002
    dropout_rate: float = 0.0
    burst_rate_hz: float = 0.0
    burst_mean_s: float = 0.05
    swap_rate_hz: float = 0.0
    swap_mean_s: float = 0.02
    input_delay_s: float = 0.0

    @classmethod
    def none(cls) -> Measurement:
        """A perfect measurement: no noise, no dropout, no swap, no delay."""
        return cls(noise_m=0.0)

    @classmethod
    def realistic(cls) -> Measurement:
        """Everything on, at the levels of a good mocap lab: 0.2 mm noise, 0.5 % random and
        0.2/s-per-marker 50 ms burst dropouts, a 20 ms label swap every 20 s, 12 ms input delay."""
        return cls(noise_m=0.0002, dropout_rate=0.005, burst_rate_hz=0.2, burst_mean_s=0.05,
                   swap_rate_hz=0.05, swap_mean_s=0.02, input_delay_s=0.012)

    def validate(self) -> None:
        if not (self.noise_m >= 0 and np.isfinite(self.noise_m)):
            raise ValueError("noise_m must be >= 0")
        if not (0.0 <= self.dropout_rate < 1.0):
            raise ValueError("dropout_rate must be in [0, 1)")
        for name in ("burst_rate_hz", "burst_mean_s", "swap_rate_hz", "swap_mean_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")
        if not np.isfinite(self.input_delay_s):
            raise ValueError("input_delay_s must be finite")


def _episodes(rng: np.random.Generator, rate_hz: float, mean_s: float, n: int, rate_frames_hz: float):
    """Poisson episode starts (frame index) and lengths (frames >= 1) over n frames."""
    if rate_hz <= 0 or n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = rng.poisson(rate_hz * n / rate_frames_hz)
    starts = np.sort(rng.integers(0, n, size=k))
    lengths = np.maximum(1, np.round(rng.exponential(mean_s * rate_frames_hz, size=k))).astype(np.int64)
    return starts.astype(np.int64), lengths


def _interval_mask(starts: np.ndarray, lengths: np.ndarray, n: int) -> np.ndarray:
    """Boolean mask of the union of [start, start+length) intervals, without a loop."""
    d = np.zeros(n + 1, np.int64)
    np.add.at(d, np.clip(starts, 0, n), 1)
    np.add.at(d, np.clip(starts + lengths, 0, n), -1)
    return np.cumsum(d[:n]) > 0


def measure_markers(xyz_m: np.ndarray, meas: Measurement, rate_hz: float,
                    seed_seq: np.random.SeedSequence) -> tuple[np.ndarray, dict]:
    """Apply the measurement model to noiseless marker positions.

    Parameters
    ----------
    xyz_m : ndarray, shape (n, m, 3)
        Noiseless marker positions, m.
    meas : Measurement
    rate_hz : float
        Frame rate, Hz.
    seed_seq : numpy.random.SeedSequence
        Parent seed; four children are spawned (noise, swaps, bursts, dropouts).

    Returns
    -------
    measured : ndarray, shape (n, m, 3)
        Positions with noise, swaps and NaN dropouts, m.
    events : dict
        ``swaps``: list of [marker_i, marker_j, start_frame, n_frames];
        ``bursts``: list of [marker, start_frame, n_frames];
        ``n_random_dropouts``: int; ``missing_fraction``: float.
    """
    meas.validate()
    n, m, _ = xyz_m.shape
    s_noise, s_swap, s_burst, s_drop = seed_seq.spawn(4)
    out = np.array(xyz_m, dtype=np.float64, copy=True)
    if meas.noise_m > 0:
        out += np.random.default_rng(s_noise).normal(0.0, meas.noise_m, size=out.shape)

    swaps: list[list[int]] = []
    if m >= 2 and meas.swap_rate_hz > 0:
        rng = np.random.default_rng(s_swap)
        starts, lengths = _episodes(rng, meas.swap_rate_hz, meas.swap_mean_s, n, rate_hz)
        i = rng.integers(0, m, size=starts.size)
        j = (i + rng.integers(1, m, size=starts.size)) % m
        # one loop over swap episodes (a handful per minute), each a slice exchange
        for a, b, s, ln in zip(i, j, starts, lengths, strict=False):
            sl = slice(int(s), int(min(n, s + ln)))
            tmp = out[sl, a].copy()
            out[sl, a] = out[sl, b]
            out[sl, b] = tmp
            swaps.append([int(a), int(b), int(s), int(sl.stop - sl.start)])

    bursts: list[list[int]] = []
    missing = np.zeros((n, m), dtype=bool)
    if meas.burst_rate_hz > 0:
        rng = np.random.default_rng(s_burst)
        for k in range(m):
            starts, lengths = _episodes(rng, meas.burst_rate_hz, meas.burst_mean_s, n, rate_hz)
            missing[:, k] |= _interval_mask(starts, lengths, n)
            bursts += [[k, int(s), int(min(n, s + ln) - s)] for s, ln in zip(starts, lengths, strict=False)]
    n_random = 0
    if meas.dropout_rate > 0:
        drop = np.random.default_rng(s_drop).random((n, m)) < meas.dropout_rate
        n_random = int(drop.sum())
        missing |= drop
    out[missing] = np.nan
    events = {"swaps": swaps, "bursts": bursts, "n_random_dropouts": n_random,
              "missing_fraction": float(missing.mean()) if missing.size else 0.0}
    return out, events
