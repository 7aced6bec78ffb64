"""The per-method part of the identification result (:mod:`samara_cli.sysid.result`): the
estimates with their raw and corrected standard errors, the fits, the modes, zeros and
responses of the identified model, and the output-error solver's diagnostics. Builders:
:mod:`samara_cli.sysid.assemble`, :mod:`samara_cli.sysid.analysis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: a 2-D float array (A, B, C, D, covariance and correlation matrices)
Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ParameterEstimate:
    """One estimated structural parameter of a method.

    Attributes
    ----------
    estimate : float
    se : float or None
        Conventional standard error (Cramér–Rao bound for output error, s²(XᵀX)⁻¹ for
        equation error); None when infinite or undefined.
    se_corrected : float or None
        Standard error corrected for colored residuals (the method's
        ``covariance_corrected_method``); None when infinite or undefined.
    equation : str
        Equation name (``"output <name>"`` for an output-equation parameter).
    regressor : str
    scale : float
        Known factor of the term (the entry is ``estimate × scale``).
    relative_se : float or None
        ``se_corrected / |estimate|`` (None when the estimate is zero).
    identified : {"well", "poorly"}
        ``"poorly"`` when ``relative_se`` exceeds ``SysidParameters.poor_rel_se``.
    """

    estimate: float
    se: float | None
    se_corrected: float | None
    equation: str
    regressor: str
    scale: float
    relative_se: float | None
    identified: str

    @property
    def poorly_identified(self) -> bool:
        return self.identified == "poorly"


@dataclass(frozen=True)
class BiasEstimate:
    """A per-record bias: ``name`` is ``bias_<state>@<r>`` (equation bias of a state equation),
    ``bias_<equation>@<r>`` (a response equation) or ``bias_y_<output>@<r>`` (output bias);
    ``variable`` is the name without ``@<r>``; ``record`` the record's name."""

    name: str
    variable: str
    record: str
    estimate: float
    se: float | None
    se_corrected: float | None


@dataclass(frozen=True)
class EquationStats:
    """Equation-error statistics of one equation (Klein & Morelli §5.1–5.4)."""

    lhs: str
    kind: str
    r2: float | None
    s2: float | None
    fit_error: float | None
    press: float | None
    pse: float | None
    n: int
    p: int
    condition: float | None
    biases: tuple[BiasEstimate, ...]


@dataclass(frozen=True)
class Fit:
    """Fit metrics of one state/output (:func:`samara_cli.sysid.analysis.fit_metrics`); all None
    with a ``note`` when the model cannot be simulated over the data."""

    r2: float | None
    nrmse: float | None
    theil: float | None
    rms_error: float | None
    n: int
    note: str | None = None


@dataclass(frozen=True)
class Fits:
    """``x``: model states/outputs against the measured ones (simulated over the shooting
    segments); ``xdot``: the model's ẋ against the smoothed derivative; ``response``: the
    response equations of a regression model."""

    x: dict[str, Fit] | None = None
    xdot: dict[str, Fit] | None = None
    response: dict[str, Fit] | None = None


@dataclass(frozen=True)
class Mode:
    """An eigenvalue of A: damping ζ = −Re λ/|λ|, ωn = |λ| (rad/s); ``stability`` is
    ``"stable"``, ``"unstable"`` or ``"neutral"`` (|Re λ| ≤ 1e-12: an integrator, neither);
    ``stable`` is ``stability == "stable"``."""

    re: float
    im: float
    natural_frequency_rad_s: float
    damping: float | None
    stable: bool
    stability: str
    time_to_double_s: float | None = None
    time_to_half_s: float | None = None

    @property
    def value(self) -> complex:
        return complex(self.re, self.im)


@dataclass(frozen=True)
class Zero:
    """A transmission zero: ``rhp`` its real part is positive; ``cancels_pole`` it coincides
    with an eigenvalue of A (an uncontrollable or unobservable mode of the channel)."""

    re: float
    im: float
    rhp: bool
    cancels_pole: bool

    @property
    def value(self) -> complex:
        return complex(self.re, self.im)

    @property
    def non_minimum_phase(self) -> bool:
        """A right-half-plane zero that no pole cancels."""
        return self.rhp and not self.cancels_pole


@dataclass(frozen=True)
class Channel:
    """Zeros of one input -> output channel (None with a ``note``: no transmission)."""

    zeros: tuple[Zero, ...] | None
    non_minimum_phase: bool
    dc_gain: float | None
    note: str | None = None


@dataclass(frozen=True)
class Responses:
    """Unit step and impulse responses: ``step[input][output]`` at ``t_s`` (None where an
    unstable model overflows)."""

    t_s: tuple[float, ...]
    step: dict[str, dict[str, tuple[float | None, ...]]]
    impulse: dict[str, dict[str, tuple[float | None, ...]]]


@dataclass(frozen=True)
class Segment:
    """A shooting segment of output error and its estimated initial state (``x0``: the model
    state at the first sample; for interval means, the mean state over the first interval,
    ``x0_interval_start`` the state at its start)."""

    record: str
    t_start_s: float
    t_end_s: float
    n: int
    x0: dict[str, float]
    x0_interval_start: dict[str, float] | None = None


@dataclass(frozen=True)
class SolverStage:
    """One stage of the shooting-horizon continuation (``start``: the chosen starting point of
    the first stage, 0 = equation error, 1.. = the other starts)."""

    segment_samples: int
    segments: int
    iterations: int
    converged: bool
    reason: str
    cost: float
    start: int | None = None


@dataclass(frozen=True)
class ResidualModelInfo:
    """The residual model of the colored-residual correction of output error.

    ``correction``: ``"autoregression"`` (the bounds use the fitted model's autocovariance) or
    ``"all-lag autocorrelation"`` (the model was rejected, ``rejected`` says why, and the
    bounds are Morelli's double sum over the raw residual autocorrelation at all lags);
    ``method`` says the same in words (it is also the block's ``covariance_corrected_method``).
    """

    method: str
    order: int
    max_order: int
    lag0_bias: tuple[float, ...]
    correction: str | None = None
    rejected: str | None = None


@dataclass(frozen=True)
class SolverDiagnostics:
    """Output-error solver diagnostics.

    ``shooting`` says how the records were simulated (whole records, or multiple shooting and
    its segment length); ``segment_samples`` the segment length of the final stage;
    ``segments`` every segment with its initial state (replay simulates exactly these);
    ``shooting_reason`` why: whole records when the equation-error model's free simulation
    stays bounded over the records, else segments set by its unstable mode's doubling time
    (:func:`samara_cli.sysid.identify.shooting_plan`), and any change the solver made as the
    estimate moved. ``white_share``: the differenced outputs whose noise has a white share, and
    its value in each record (:mod:`samara_cli.sysid.noise_model`; absent: none).
    """

    iterations: int
    cost: float
    cost_history: tuple[float, ...]
    converged: bool
    reason: str
    noise_covariance: str
    input_hold: str
    sampling: str
    differenced_outputs: tuple[str, ...]
    shooting: str
    segment_samples: int
    segments: tuple[Segment, ...]
    stages: tuple[SolverStage, ...]
    residual_model: ResidualModelInfo
    shooting_reason: str | None = None
    white_share: dict[str, tuple[float, ...]] | None = None


@dataclass(frozen=True)
class MethodResult:
    """What both methods report.

    Attributes
    ----------
    method : str
        How the estimate was made (text).
    covariance_corrected_method : str
        The colored-residual correction used for ``covariance_corrected`` (named, never
        switched silently).
    parameters : dict of str -> ParameterEstimate
        Structural parameters, in the model's order.
    covariance_names : tuple of str
        Row/column order of the matrices: the structural parameters, then the biases.
    covariance, covariance_corrected, correlation : Matrix
        Conventional and colored-residual-corrected covariance, and the correlation matrix of
        the corrected one (NaN where undefined). Equation error estimates each equation on its
        own: its matrices are block diagonal by equation.
    poorly_identified : tuple of str
    fits : Fits
    A, B, C, D : Matrix or None
        The model's matrices (state models).
    eigenvalues : tuple of Mode or None
    zeros : dict or None
        ``zeros[output][input]``: :class:`Channel`.
    responses : Responses or None
    """

    method: str
    covariance_corrected_method: str
    parameters: dict[str, ParameterEstimate]
    covariance_names: tuple[str, ...]
    covariance: Matrix
    covariance_corrected: Matrix
    correlation: Matrix
    poorly_identified: tuple[str, ...]
    fits: Fits
    A: Matrix | None
    B: Matrix | None
    C: Matrix | None
    D: Matrix | None
    eigenvalues: tuple[Mode, ...] | None
    zeros: dict[str, dict[str, Channel]] | None
    responses: Responses | None


@dataclass(frozen=True)
class EquationErrorResult(MethodResult):
    """Equation error: also the statistics of every equation (with its per-record biases).

    ``calibrated``: whether the standard errors were shown by Monte Carlo to cover the truth as
    stated (False: they do not, ``calibration`` says why and what was measured; None: not
    measured for this kind of model). Optional, additive: older files read as None."""

    equations: dict[str, EquationStats]
    calibrated: bool | None = None
    calibration: str | None = None

    def state_biases(self, states: tuple[str, ...], records: tuple[str, ...]) -> npt.NDArray[np.float64]:
        """Equation biases (R, n) of the state equations, records × states."""
        out = np.zeros((len(records), len(states)))
        for e in self.equations.values():
            if e.kind != "state":
                continue
            for b in e.biases:
                out[records.index(b.record), states.index(e.lhs)] = b.estimate
        return out


@dataclass(frozen=True)
class OutputErrorResult(MethodResult):
    """Output error: also the per-record biases, the residual covariance R and the solver."""

    biases: tuple[BiasEstimate, ...]
    noise_covariance: Matrix
    solver: SolverDiagnostics

    def bias_matrix(self, prefix: str, names: tuple[str, ...], records: tuple[str, ...]) -> npt.NDArray[np.float64]:
        """Biases (R, len(names)) whose variable is ``prefix + name`` (``"bias_"``: state
        equations, ``"bias_y_"``: outputs)."""
        out = np.zeros((len(records), len(names)))
        for b in self.biases:
            key = b.variable[len(prefix):] if b.variable.startswith(prefix) else None
            if key in names and not (prefix == "bias_" and b.variable.startswith("bias_y_")):
                out[records.index(b.record), names.index(key)] = b.estimate
        return out



@dataclass(frozen=True)
class FrequencyMethodResult(MethodResult):
    """A frequency-domain estimate (equation error or output error, :mod:`samara_cli.sysid.fd_step`).

    Attributes
    ----------
    n_frequencies : int
        Frequencies used, all records (each a complex equation per state or output).
    fixed : tuple of str
        Structural parameters not estimated by this method (no sensitivity in the band: only on
        the constant regressor, or, for equation error, in no state equation), held at their
        start values; their standard errors are None.
    noise_covariance : Matrix or None
        Output error: the residual spectral covariance S (of the whitened residuals, output
        units² s²); equation error: the residual variance of each state equation on the diagonal.
    iterations, converged, reason : optional
        Output error's Levenberg–Marquardt iteration.
    cost_history : tuple of float or None
        Output error: Σ vᴴ S⁻¹ v per iteration.
    transients : dict or None
        Output error: per record, the estimated end-point term x(0) − x(T) of each state (the
        transient of a record that is not periodic, state units).
    start : str or None
        Output error: which start the estimate went on from.
    """

    n_frequencies: int
    fixed: tuple[str, ...]
    noise_covariance: Matrix | None = None
    iterations: int | None = None
    converged: bool | None = None
    reason: str | None = None
    cost_history: tuple[float, ...] | None = None
    transients: dict[str, dict[str, float]] | None = None
    start: str | None = None

def finite_or_none(x: float) -> float | None:
    """``x`` as a float, None when not finite (how the result stores an infinite bound)."""
    f = float(x)
    return f if math.isfinite(f) else None


def correlation(cov: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Correlation matrix of a covariance (NaN where a variance is not finite and positive)."""
    d = np.sqrt(np.where(np.isfinite(np.diag(cov)) & (np.diag(cov) > 0), np.diag(cov), np.nan))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = cov / np.outer(d, d)
    out = np.where(np.isfinite(out), out, np.nan)
    np.fill_diagonal(out, np.where(np.isfinite(d), 1.0, np.nan))
    return np.asarray(out, dtype=np.float64)
