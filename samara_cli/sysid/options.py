"""Option objects of the identification: :class:`SysidParameters` (the options of
``samara sysid``, stored in model.json as ``parameters``) and :class:`OEOptions` (the options of
one :func:`samara_cli.sysid.output_error.output_error` call).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

#: longest default step/impulse response, s
MAX_HORIZON_S = 20.0


@dataclass(frozen=True)
class SysidParameters:
    """Parameters of ``samara sysid`` (defaults are SIDPAC's where it has one).

    Attributes
    ----------
    stepwise : bool
        Run modified stepwise regression on every equation with candidates.
    f_enter, f_remove : float
        Partial F to enter / to remove (SIDPAC 20; textbook 4).
    use_stepwise_structure : bool
        Estimate the structure chosen by stepwise regression instead of the model file's.
    derivative : {"savgol5", "fourier"}
        Smoothed differentiation (see :mod:`samara_cli.sysid.prepare`).
    ee_regressors : {"matched", "raw"}
        Regressors of the state equations in equation error (and stepwise regression): the
        window means that match the smoothed derivative (exact identity; default), or the raw
        samples (SIDPAC's ``lesq`` on ``deriv``; biased where the derivative smooths).
    fourier_cutoff_hz : float or None
        Cutoff of the Fourier method, Hz (default a quarter of the sampling rate).
    dt_s : float or None
        Uniform grid interval, s (default the median sample interval).
    max_gap : float
        Time step, in median steps, above which a record of point samples is split (1.5: at
        every missing sample). Averaged (per-revolution) data split above
        ``max(max_gap, bridge_revolutions + 1.5)`` median steps.
    bridge_revolutions : int
        Averaged data: a gap of up to this many missing revolutions does not split the record
        where the input can be bridged across it (its jump matches the slopes at both ends;
        a step or pulse edge inside the gap still splits): output error propagates the state
        through the missing intervals with the bridged input and has no residual there (3;
        0 splits at every missing revolution, as before).
    min_record_samples : int
        Shorter records are not used.
    time_range_s : tuple of float or None
        Use only the rows with ``t`` in [start, end], s (a long log's excited part: the unexcited
        rest biases the estimates, :mod:`samara_cli.sysid.excitation`): ``(start, end)`` for
        every table, or ``(start1, end1, start2, end2, ...)``, one pair per table in their order
        (given as a flat tuple or as pairs; kept flat, :attr:`time_ranges` gives the pairs).
        None uses every row.
    output_error : bool
        Run output error (state models only).
    input_hold : {"auto", "zoh", "linear", "cubic", "parabolic", "quartic", "legendre", "rk2"}
        Inputs between samples for output error and simulation. Point samples (model
        ``sampling = "sample"``): held (zero-order hold), linear between samples (first-order
        hold), the cubic through the four nearest samples, or SIDPAC's second-order
        Runge–Kutta step with the input averaged over the step (``"rk2"``); ``"auto"`` takes
        the model file's ``discretization`` when it names one. Interval means (``"average"``,
        the per-revolution trim table): constant over each interval at its mean (``"zoh"``),
        the parabola whose means over the interval and its two neighbours are their measured
        means (``"parabolic"``; every interval keeps its mean), or the quadratic with the
        interval's own mean and shifted-Legendre coefficients from the data (``"legendre"``,
        the model's ``[moments]`` columns: a θ0 step inside a revolution stays where it was;
        the parabola from the neighbours spreads it over three revolutions, which biased X_θ0
        by −3 to −4 sd on the doublet flight). ``"auto"``: legendre for interval means where the
        data has the moments, else parabolic; linear for point samples.
    segment_s : float or None
        Output-error shooting segment length, s; None chooses it from the fastest unstable
        mode of the estimate (re-checked as the estimate moves) and ``max_growth``, at most
        ``max_segment_samples``; 0 forces whole records.
    max_growth : float
        Largest growth of an unstable mode over one segment (automatic segments).
    max_segment_samples : int
        Longest automatic segment, samples (a stable model still gets segments of this length:
        the n initial states per segment cost little information, and a long log is simulated
        as many segments in parallel).
    start_segment_samples : int or None
        Output error starts on segments this short and doubles them up to the target
        (continuation in the shooting horizon, robust to a poor equation-error start); None
        starts on the target segments.
    iv_lags : int
        Output error is also started from instrumental-variable estimates of the state
        equations (inputs at lags −p..p as instruments; 0: not), and goes on from the more
        likely of the two starts (equation error is biased toward zero by noisy regressors,
        badly so when most of the data is quiet trim).
    max_iterations : int
        Output-error iteration limit.
    tolerance : float
        Output-error convergence: undamped Gauss–Newton step below this many standard deviations
        (0.01: the estimate within 1 % of a standard error of the optimum; 1e-3 costs one
        iteration more, on five records of 200 samples and on a one-hour log, for estimates
        that move by less than 0.01 standard error).
    noise_covariance : {"diagonal", "full"}
        Output-error residual covariance form.
    response_horizon_s : float or None
        Step/impulse response length, s (default the longest record, at most
        ``MAX_HORIZON_S``).
    response_points : int
    poor_rel_se : float
        A parameter is named poorly identified when its corrected standard error exceeds this
        fraction of its estimate's magnitude (0.25, i.e. |θ̂|/s(θ̂) < 4): its value is not
        determined by the data, whatever the fit (Klein & Morelli, §5.4, the relative
        standard error as the measure of identifiability).
    method : {"time", "frequency", "both"}
        Estimators after equation error: time-domain output error (``"time"``), the
        frequency-domain equation error and output error (``"frequency"``: time-domain output
        error not run), or all of them (``"both"``) (:mod:`samara_cli.sysid.fd_step`).
    fd_f_min_hz, fd_f_max_hz : float, float or None
        Band of the frequency-domain estimates, Hz (default 0.1 Hz to a sixth of the sample
        rate: f_rev/6 for one sample per revolution, DESIGN.md §5).
    fd_spacing : int
        Frequency-domain estimates use every ``fd_spacing``-th DFT bin k/T of each record (1:
        spacing 1/T; finer spacing would correlate the frequency points).
    """

    stepwise: bool = True
    f_enter: float = 20.0
    f_remove: float = 20.0
    use_stepwise_structure: bool = False
    derivative: str = "savgol5"
    ee_regressors: str = "matched"
    fourier_cutoff_hz: float | None = None
    dt_s: float | None = None
    max_gap: float = 1.5
    bridge_revolutions: int = 3
    min_record_samples: int = 10
    time_range_s: tuple[float, ...] | None = None
    output_error: bool = True
    input_hold: str = "auto"
    segment_s: float | None = None
    max_growth: float = 10.0
    max_segment_samples: int = 256
    start_segment_samples: int | None = None
    iv_lags: int = 10
    max_iterations: int = 50
    tolerance: float = 1e-2
    noise_covariance: str = "diagonal"
    response_horizon_s: float | None = None
    response_points: int = 201
    poor_rel_se: float = 0.25
    method: str = "time"
    fd_f_min_hz: float = 0.1
    fd_f_max_hz: float | None = None
    fd_spacing: int = 1

    def __post_init__(self) -> None:
        if self.derivative not in ("savgol5", "fourier"):
            raise ValueError("derivative must be 'savgol5' or 'fourier'")
        if self.ee_regressors not in ("matched", "raw"):
            raise ValueError("ee_regressors must be 'matched' or 'raw'")
        if self.bridge_revolutions < 0:
            raise ValueError("bridge_revolutions must be >= 0")
        if self.input_hold not in ("auto", "zoh", "linear", "cubic", "parabolic", "quartic", "legendre", "rk2"):
            raise ValueError("input_hold must be 'auto', 'zoh', 'linear', 'cubic', 'parabolic', 'quartic', "
                             "'legendre' or 'rk2'")
        if self.noise_covariance not in ("diagonal", "full"):
            raise ValueError("noise_covariance must be 'diagonal' or 'full'")
        if self.f_enter <= 0 or self.f_remove <= 0 or self.f_remove > self.f_enter:
            raise ValueError("need 0 < f_remove <= f_enter")
        if self.max_segment_samples < 2 or (self.start_segment_samples is not None and self.start_segment_samples < 2):
            raise ValueError("shooting segments need at least 2 samples")
        if self.iv_lags < 0:
            raise ValueError("iv_lags must be >= 0")
        if not self.poor_rel_se > 0:
            raise ValueError("poor_rel_se must be > 0")
        if self.method not in ("time", "frequency", "both"):
            raise ValueError("method must be 'time', 'frequency' or 'both'")
        if not self.fd_f_min_hz >= 0 or (self.fd_f_max_hz is not None and not self.fd_f_max_hz > self.fd_f_min_hz):
            raise ValueError("need 0 <= fd_f_min_hz < fd_f_max_hz")
        if self.fd_spacing < 1:
            raise ValueError("fd_spacing must be >= 1")
        if self.time_range_s is not None:
            given: tuple[Any, ...] = tuple(self.time_range_s)   # flat, or (start, end) pairs
            flat = tuple(v for pair in given for v in pair) if given and all(
                isinstance(pair, (tuple, list)) for pair in given) else given
            if not flat or len(flat) % 2:
                raise ValueError(f"the time range needs a start and an end, s: pairs of them (got {given!r})")
            for a, b in zip(flat[::2], flat[1::2], strict=True):
                if not (math.isfinite(a) and math.isfinite(b) and a < b):
                    raise ValueError(f"the time range needs a finite start before its end, s (got {(a, b)!r})")
            object.__setattr__(self, "time_range_s", tuple(float(v) for v in flat))

    @property
    def time_ranges(self) -> tuple[tuple[float, float], ...] | None:
        """``time_range_s`` as (start, end) pairs, s: one for every table, or one per table."""
        r = self.time_range_s
        return None if r is None else tuple((r[i], r[i + 1]) for i in range(0, len(r), 2))


@dataclass(frozen=True)
class OEOptions:
    """Options of one output-error estimate (:func:`samara_cli.sysid.output_error.output_error`).

    Attributes
    ----------
    segment_samples : int or None
        Longest shooting segment, samples (None: whole records).
    max_iterations : int
        Iteration limit of the final fit (each continuation stage gets half of it).
    tol : float
        Convergence when the undamped Gauss–Newton step is below ``tol`` standard deviations
        (see :class:`SysidParameters` ``tolerance``).
    noise : {"diagonal", "full"}
        Form of the residual covariance R.
    hold : str
        Input between samples (:func:`samara_cli.sysid.statespace.discretize`).
    average : bool
        Samples are interval means (:mod:`samara_cli.sysid.oe_problem`).
    differenced : tuple of bool or None
        Outputs whose noise is differenced (whitened by running sums); None: none.
    ma_root : tuple of (tuple of float) or None
        Per record, each output's moving-average coefficient of its differenced noise (1: purely
        differenced; below 1 with a white share, whitened by a leaky running sum,
        :mod:`samara_cli.sysid.noise_model`); None: 1 everywhere.
    max_growth : float or None
        Segments follow the estimate: at most ``segment_length(A(θ̂), dt, max_growth)`` samples.
    start_segment_samples : int or None
        Continuation: the first fit on segments this short, then doubled up to the target.
    min_segment_samples : int
        Shortest segment the growth rule may ask for.
    initial_state : tuple of (tuple of float) or None
        Fixed initial state of every record (model ``initial_state`` ``"zero"`` or
        ``"first"``; whole records); None: estimated per segment.
    """

    segment_samples: int | None = None
    max_iterations: int = 50
    tol: float = 1e-2
    noise: str = "diagonal"
    hold: str = "zoh"
    average: bool = False
    differenced: tuple[bool, ...] | None = None
    ma_root: tuple[tuple[float, ...], ...] | None = None
    max_growth: float | None = None
    start_segment_samples: int | None = None
    min_segment_samples: int = 10
    initial_state: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.noise not in ("diagonal", "full"):
            raise ValueError("noise must be 'diagonal' or 'full'")
        if self.differenced is not None:
            object.__setattr__(self, "differenced", tuple(bool(d) for d in self.differenced))
