"""Input design for the next flight, from the current model (``samara design``).

:func:`design_input` plans a collective manoeuvre for a model identified by output error:

1. **Loop.** When the model is open-loop unstable (an eigenvalue of A with positive real
   part) the manoeuvre is planned *in closed loop*: the flight computer applies
   θ0 = θ0_trim + dθ_cmd − K x at the control rate, the law of the simulator's
   ``--loop stabilised``. K is the gain given (the flight computer's; vehicle files carry none),
   else designed the simulator's way on the *current model*: a discrete LQR at the control
   rate with Bryson weights (:func:`samara_cli.sysid.design_loop.lqr_gain`; for the states of
   Eq. 25 the simulator's scales ``FlightSpec.loop_state_scale`` and
   ``loop_input_scale_rad`` with the flap states' scales relaxed to the factor whose flight the
   model predicts best, :func:`samara_cli.sysid.design_robust.robust_lqr`; otherwise the state
   and input limits). The applied input, which the flight logs, is what output error will be
   given.
2. **Band.** From the features of the model as flown: the magnitudes |s|/2π of its poles
   (open and closed loop) and of the transmission zeros of every output (poles cancelled by a
   zero and the origin excluded); f_lo = max(1/T, ½ min), f_hi = min(f_rev·``rev_fraction``,
   2 max), with f_rev = 1/Δ the revolution rate of the model's grid. The per-revolution
   averaging must hold: no component above f_rev/6 (DESIGN.md §5; ``rev_fraction``).
3. **Multisine.** Harmonics k/T of the manoeuvre length T in the band, flat power, Schroeder
   phases then peak-factor minimisation (:mod:`.design_multisine`, Morelli's method), starting
   and ending at zero.
4. **Amplitude.** The model is linear, so the predicted peak of every limited variable (the
   states at the control instants, and the applied |dθ0|) scales with the amplitude: the
   amplitude is the largest that keeps every peak inside its limit (:mod:`.design_limits`);
   the variable whose limit binds is reported.
5. **Prediction.** The Cramér–Rao standard error of every parameter for the planned record
   (steady lead-in + manoeuvre), from the output sensitivities of the current model and its
   residual levels (:mod:`.design_information`), the residual covariance scaled by today's
   degrees-of-freedom factor Nq/(Nq − p) (R̂ of a fit is low by that share); next to today's
   corrected standard errors at equal duration (scaled by √(T_today/T_plan)). It assumes the
   vehicle flies as the current model and white residuals at today's levels; the planned
   command flown on parameter sets drawn from the model's corrected covariance gives the
   10–90 % range of each prediction (:func:`samara_cli.sysid.design_robust.prediction_band`).
6. **Candidates.** Doublet and 3-2-1-1 (time units from the band's centre f_c: 0.37/f_c for
   the doublet's pulse, the peak of its spectrum, and 0.23/f_c for the 3-2-1-1's unit) and the
   multisine, each flown in the same loop, over the same record and at its own largest
   amplitude inside the limits (the same peak perturbation); the best is the one with the
   lowest median over the parameters of its standard error relative to today's.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, ch. 9 (input design:
doublets, 3-2-1-1, optimal multisines).
Morelli, E. A., "Flight test maneuvers for efficient aerodynamic modeling", J. Aircraft 49(6),
2012.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from samara_cli.errors import ConfigError, IdentificationError
from samara_cli.sysid.design_information import (
    ModelView,
    PredictedBounds,
    closed_loop,
    model_view,
    predicted_bounds,
    revolution_inputs,
)
from samara_cli.sysid.design_limits import Limit, TrimInfo, resolve_limits
from samara_cli.sysid.design_loop import LoopPlan, band, loop_plan
from samara_cli.sysid.design_multisine import Multisine
from samara_cli.sysid.design_robust import PredictionBand, model_samples, prediction_band
from samara_cli.sysid.result import IdentificationResult

FloatArray = npt.NDArray[np.float64]

__all__ = ["CANDIDATES", "Candidate", "DesignOptions", "DesignResult", "LoopPlan", "design_input", "schedule_points",
           "summary_rows"]

CANDIDATES = ("doublet", "3211", "multisine")


@dataclass(frozen=True)
class DesignOptions:
    """Options of :func:`design_input`.

    Attributes
    ----------
    duration_s : float
        Manoeuvre length T, s (the multisine's period; the record adds the lead-in).
    band_hz : (float, float) or None
        Multisine band, Hz (None: from the model's poles and zeros).
    lead_in_revolutions : int
        Steady trim before the manoeuvre, revolutions (the trim stage needs ≥ 10 steady ones).
    control_rate_hz : float
        Flight-computer rate: the schedule's sample rate and the loop's, Hz.
    loop : {"auto", "open", "stabilised"}
        "auto": stabilised when the model is open-loop unstable.
    loop_gain : tuple of float or None
        The flight computer's state-feedback gain (rad per state unit); None: designed (LQR).
    limits : tuple of str
        ``--max`` specs (:func:`samara_cli.sysid.design_limits.parse_limit`).
    candidates : tuple of str
        Inputs to compare (subset of :data:`CANDIDATES`).
    rev_fraction : float
        Highest frequency as a fraction of the revolution rate (1/6, DESIGN.md §5).
    starts : int
        Starts of the phase optimisation.
    """

    duration_s: float = 8.0
    band_hz: tuple[float, float] | None = None
    lead_in_revolutions: int = 20
    control_rate_hz: float = 100.0
    loop: str = "auto"
    loop_gain: tuple[float, ...] | None = None
    limits: tuple[str, ...] = ()
    candidates: tuple[str, ...] = CANDIDATES
    rev_fraction: float = 1.0 / 6.0
    starts: int = 6

    def validate(self) -> None:
        def bad(why: str) -> None:
            raise ConfigError(f"design: {why}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            bad(f"duration must be positive, not {self.duration_s!r}")
        if not (math.isfinite(self.control_rate_hz) and self.control_rate_hz > 0):
            bad("control rate must be positive")
        if self.lead_in_revolutions < 10:
            bad(f"lead-in of {self.lead_in_revolutions} revolutions: the trim stage needs at least 10 steady ones")
        if self.loop not in ("auto", "open", "stabilised"):
            bad(f"loop must be auto, open or stabilised, not {self.loop!r}")
        unknown = [c for c in self.candidates if c not in CANDIDATES]
        if unknown or not self.candidates:
            bad(f"unknown candidate input {', '.join(unknown) or '(none)'} (one of {', '.join(CANDIDATES)})")
        if self.band_hz is not None:
            lo, hi = self.band_hz
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                bad(f"band must be 0 < F1 < F2, not {lo:g},{hi:g}")
        if not 0 < self.rev_fraction <= 0.5:
            bad("rev_fraction must be in (0, 0.5]")


@dataclass(frozen=True)
class Candidate:
    """One input, flown over the planned record at its largest amplitude inside the limits.

    Attributes
    ----------
    name : str
    amplitude_rad : float
        Peak of the commanded dθ_cmd, rad.
    pulse_s : float or None
        Time unit of a doublet or 3-2-1-1, s.
    peak : dict
        Predicted peak |perturbation| per limited variable (states, ``<input>`` applied).
    binding : str
        The variable whose limit sets the amplitude.
    se : dict
        Predicted Cramér–Rao standard error per parameter.
    median_relative_se : float
        Median over the parameters of se / (today's corrected se at equal duration).
    command_rad : ndarray
        dθ_cmd on the control grid over the manoeuvre (from the schedule start), rad.
    applied_rad : ndarray
        Predicted applied dθ0 over lead-in + manoeuvre, rad.
    rpf : float
        Relative peak factor of the command.
    bounds : PredictedBounds
    """

    name: str
    amplitude_rad: float
    pulse_s: float | None
    peak: dict[str, float]
    binding: str
    se: dict[str, float]
    median_relative_se: float
    command_rad: FloatArray
    applied_rad: FloatArray
    rpf: float
    bounds: PredictedBounds


@dataclass(frozen=True)
class DesignResult:
    """What :func:`design_input` returns (see the module docstring); ``to_dict`` is the
    ``--json`` form."""

    options: DesignOptions
    parameters: tuple[str, ...]
    input_name: str
    dt_rev_s: float
    f_rev_hz: float
    f_max_hz: float
    band_hz: tuple[float, float]
    band_reason: str
    lead_in_s: float
    record_s: float
    n_revolutions: int
    loop: LoopPlan
    limits: dict[str, Limit]
    multisine: Multisine | None
    candidates: dict[str, Candidate]
    best: str
    se_today: dict[str, float]
    se_today_equal: dict[str, float]
    duration_today_s: float
    dof_factor: float
    theta0_trim_rad: float | None
    warnings: tuple[str, ...] = field(default_factory=tuple)
    revolution_source: str = ""
    uncertainty: PredictionBand | None = None

    @property
    def planned(self) -> Candidate:
        """The multisine when designed, else the best candidate."""
        return self.candidates.get("multisine") or self.candidates[self.best]

    def to_dict(self) -> dict[str, Any]:
        def fin(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        cands = {k: {"amplitude_rad": c.amplitude_rad, "amplitude_deg": math.degrees(c.amplitude_rad),
                     "pulse_s": c.pulse_s, "peak": {a: fin(b) for a, b in c.peak.items()}, "binding": c.binding,
                     "se": {a: fin(b) for a, b in c.se.items()}, "median_relative_se": fin(c.median_relative_se),
                     "relative_peak_factor": fin(c.rpf), "segment_samples": c.bounds.segment_samples,
                     "warnings": list(c.bounds.warnings)}
                 for k, c in self.candidates.items()}
        ms = None if self.multisine is None else {
            "period_s": self.multisine.period_s, "harmonics": list(self.multisine.harmonics),
            "frequencies_hz": self.multisine.frequencies_hz.tolist(), "phases_rad": list(self.multisine.phases_rad),
            "relative_peak_factor": self.multisine.rpf, "relative_peak_factor_schroeder": self.multisine.rpf_schroeder}
        return {
            "stage": "design", "input": self.input_name, "parameters": list(self.parameters),
            "revolution": {"dt_s": self.dt_rev_s, "source": self.revolution_source, "f_rev_hz": self.f_rev_hz,
                           "f_max_hz": self.f_max_hz,
                           "limit": f"f <= f_rev * {self.options.rev_fraction:.4g} (per-revolution averaging)"},
            "band_hz": list(self.band_hz), "band_reason": self.band_reason,
            "lead_in_s": self.lead_in_s, "manoeuvre_s": self.options.duration_s, "record_s": self.record_s,
            "n_revolutions": self.n_revolutions, "control_rate_hz": self.options.control_rate_hz,
            "loop": {"law": self.loop.law, "gain": None if self.loop.gain is None else list(self.loop.gain),
                     "source": self.loop.source, "open_loop_unstable": self.loop.open_loop_unstable,
                     "eigenvalues": [[e.real, e.imag] for e in self.loop.eigenvalues]},
            "limits": {k: {"value": v.value, "source": v.source} for k, v in self.limits.items()},
            "multisine": ms, "candidates": cands, "best": self.best, "planned": self.planned.name,
            "theta0_trim_rad": self.theta0_trim_rad,
            "today": {"se_corrected": {k: fin(v) for k, v in self.se_today.items()},
                      "se_at_equal_duration": {k: fin(v) for k, v in self.se_today_equal.items()},
                      "duration_s": self.duration_today_s},
            "prediction": {"method": "Cramér–Rao bound M^-1, M = sum S^T R^-1 S (output-error sensitivities of the "
                                     "current model; R = today's residual covariance times today's Nq/(Nq-p))",
                           "assumes": "the vehicle flies as the current model (its estimates), the residuals of the "
                                      "next flight are white at today's levels (R); the colored-residual factor "
                                      "of a flown record is not predicted (1)",
                           "dof_factor": self.dof_factor,
                           "over_model_uncertainty": None if self.uncertainty is None else {
                               "method": f"the planned command flown on {self.uncertainty.samples} parameter sets "
                                         "drawn from the model's corrected covariance, each with residual "
                                         "variances R_jj nu/chi2_nu (nu = (Nq - p)/q today's residual degrees of "
                                         "freedom per output; fixed seed): quantiles of the predicted s.e.",
                               "residual_dof": fin(self.uncertainty.residual_dof),
                               "candidate": self.planned.name, "unstable": self.uncertainty.unstable,
                               "se_q10": {k: fin(v) for k, v in self.uncertainty.se_q10.items()},
                               "se_q50": {k: fin(v) for k, v in self.uncertainty.se_q50.items()},
                               "se_q90": {k: fin(v) for k, v in self.uncertainty.se_q90.items()},
                               "peak_over_limit_q90": fin(self.uncertainty.peak_q90)}},
            "warnings": list(self.warnings),
        }


# -- the pieces ------------------------------------------------------------------------------------

def _unit_command(name: str, tau: FloatArray, ms: Multisine | None, pulse: float | None) -> FloatArray:
    if name == "multisine":
        assert ms is not None
        out: FloatArray = ms.at(tau)
        return out
    # doublet +1, −1 over p each; 3-2-1-1 +1 3p, −1 2p, +1 p, −1 p (as samara_cli.simulate.inputs)
    assert pulse is not None
    edges, signs = ((0, 1, 2), (1.0, -1.0)) if name == "doublet" else ((0, 3, 5, 6, 7), (1.0, -1.0, 1.0, -1.0))
    cmd = np.zeros_like(tau)
    eps = 1e-9
    for k, sgn in enumerate(signs):
        cmd[(tau >= edges[k] * pulse - eps) & (tau < edges[k + 1] * pulse - eps)] = sgn
    return cmd


def _candidate(view: ModelView, name: str, unit_cmd: FloatArray, J0: int, dt_c: float, loop: LoopPlan,
               limits: Mapping[str, Limit], n_rev: int, R: FloatArray, se_ref: Mapping[str, float],
               pulse: float | None) -> Candidate:
    from samara_cli.sysid.design_multisine import relative_peak_factor

    cmd_full = np.concatenate([np.zeros(J0), unit_cmd])
    X, u = closed_loop(view.A, view.B, cmd_full, dt_c, loop.gain)
    if not np.all(np.isfinite(X)):
        raise IdentificationError(f"design: the model's response to the {name} overflows")
    peaks = {s: float(np.max(np.abs(X[:, i]))) for i, s in enumerate(view.st.states)}
    peaks[view.st.inputs[0]] = float(np.max(np.abs(u)))
    ratios = {k: limits[k].value / p for k, p in peaks.items() if k in limits and p > 0}
    if not ratios:
        raise ConfigError("design: no limit applies (give --max, or --trim for the defaults)")
    binding = min(ratios, key=lambda k: ratios[k])
    scale = ratios[binding]
    applied = scale * u
    u_rev = revolution_inputs(applied, dt_c, view.dt_s, n_rev)
    pb = predicted_bounds(view, u_rev, R=R)
    rel = [pb.se[k] / se_ref[k] for k in view.names if math.isfinite(se_ref.get(k, math.nan)) and se_ref[k] > 0]
    return Candidate(name=name, amplitude_rad=float(scale), pulse_s=pulse,
                     peak={k: scale * p for k, p in peaks.items()}, binding=binding, se=pb.se,
                     median_relative_se=float(np.median(rel)) if rel else math.nan,
                     command_rad=scale * unit_cmd, applied_rad=applied,
                     rpf=relative_peak_factor(unit_cmd[np.abs(unit_cmd) > 0]) if np.any(unit_cmd) else math.nan,
                     bounds=pb)


def _dof_factor(view: ModelView) -> float:
    """Today's Nq/(Nq − p): R̂ = Σvvᵀ/N of the fit is low by this factor."""
    return _dof(view)[0]


def _dof(view: ModelView) -> tuple[float, float]:
    """(Nq/(Nq − p), (Nq − p)/q): today's degrees-of-freedom factor and residual degrees of
    freedom per output."""
    oe = view.result.oe
    assert oe is not None
    st = view.st
    N = int(sum(r.n - r.unobserved for r in view.result.data.records))
    nrec = len(view.result.data.records)
    nl = st.n + sum(view.differenced) if view.initial_state == "estimate" else sum(view.differenced)
    p = len(st.names) + nrec * (len(st.bias_states) + len(st.bias_outputs)) + len(oe.solver.segments) * nl
    Nq = N * st.q
    return (float(Nq / (Nq - p)), float((Nq - p) / st.q)) if Nq > p else (1.0, math.inf)


# -- the plan --------------------------------------------------------------------------------------

def design_input(result: IdentificationResult, options: DesignOptions | None = None,
                 trim: TrimInfo | None = None) -> DesignResult:
    """Plan the next flight's excitation from the current model (see the module docstring).

    Parameters
    ----------
    result : IdentificationResult
        The current model (``model.json``), with an output-error estimate.
    options : DesignOptions, optional
    trim : TrimInfo, optional
        The trim the flight will fly about (default limits, θ0_trim of the schedule).

    Returns
    -------
    DesignResult

    Raises
    ------
    ConfigError
        Bad options or limits.
    IdentificationError
        A model that cannot be planned for (no output error, several inputs, overflow).
    """
    import dataclasses

    opts = options or DesignOptions()
    opts.validate()
    view = model_view(result)
    dt_note = f"the model's grid interval ({view.dt_s:.4g} s)"
    omega0 = None if trim is None else trim.values.get("omega")
    if omega0 and math.isfinite(omega0) and omega0 > 0 and "omega" in view.st.states:
        view = dataclasses.replace(view, dt_s=2 * math.pi / omega0)
        dt_note = f"the trim's rotation rate ({omega0:.4g} rad/s)"
    inp = view.st.inputs[0]
    limits = resolve_limits(opts.limits, (*view.st.states, inp), trim)
    loop = loop_plan(view, opts.loop, opts.loop_gain, opts.control_rate_hz, limits, opts.rev_fraction / view.dt_s)
    (lo, hi), reason, f_max = band(view, loop, opts.duration_s, opts.band_hz, opts.rev_fraction)
    dt_c = 1.0 / opts.control_rate_hz
    J0 = int(math.ceil(opts.lead_in_revolutions * view.dt_s / dt_c - 1e-9))
    J1 = int(round(opts.duration_s / dt_c))
    n_rev = int(math.floor((J0 + J1) * dt_c / view.dt_s + 1e-9))
    record_s = n_rev * view.dt_s
    tau = np.arange(J1, dtype=np.float64) * dt_c
    warnings: list[str] = []
    ms = None
    if "multisine" in opts.candidates:
        try:
            ms = Multisine.design(opts.duration_s, lo, hi, starts=opts.starts)
        except ValueError as e:
            raise ConfigError(f"design: {e}") from None
        if len(ms.harmonics) < 3:
            warnings.append(f"only {len(ms.harmonics)} harmonics of 1/T in the band: lengthen the manoeuvre")
    fc = math.sqrt(lo * hi)
    pulses = {"doublet": 0.37 / fc, "3211": 0.23 / fc, "multisine": None}
    dof, nu = _dof(view)
    R = view.R * dof
    scale_today = math.sqrt(view.duration_today_s / record_s)
    se_eq = {k: v * scale_today for k, v in view.se_today.items()}
    cands: dict[str, Candidate] = {}
    for name in opts.candidates:
        p = pulses[name]
        if p is not None and (7 if name == "3211" else 2) * p > opts.duration_s:
            warnings.append(f"{name}: its {(7 if name == '3211' else 2) * p:.3g} s do not fit in the manoeuvre; "
                            "skipped")
            continue
        unit = _unit_command(name, tau, ms, p)
        cands[name] = _candidate(view, name, unit, J0, dt_c, loop, limits, n_rev, R, se_eq, p)
    if not cands:
        raise ConfigError("design: no candidate input fits the manoeuvre (lengthen --duration)")
    best = min(cands, key=lambda k: cands[k].median_relative_se if math.isfinite(cands[k].median_relative_se)
               else math.inf)
    theta0_trim = None if trim is None else trim.values.get(inp)
    planned = cands.get("multisine") or cands[best]
    unc = prediction_band(view, np.concatenate([np.zeros(J0), planned.command_rad]), dt_c, loop.gain, n_rev, R,
                          {k: v.value for k, v in limits.items()}, model_samples(view), nu)
    if math.isfinite(unc.peak_q90) and unc.peak_q90 > 1.25:
        warnings.append(f"{planned.name}: over the model's uncertainty its peak reaches {unc.peak_q90:.2f} times "
                        "the limits (q90)")
    if unc.unstable:
        warnings.append(f"{planned.name}: {unc.unstable} of {unc.samples} parameter sets drawn from the model's "
                        "covariance diverge in the planned loop")
    return DesignResult(options=opts, parameters=view.names, input_name=inp, dt_rev_s=view.dt_s,
                        f_rev_hz=1.0 / view.dt_s, f_max_hz=f_max, band_hz=(lo, hi), band_reason=reason,
                        lead_in_s=J0 * dt_c, record_s=record_s, n_revolutions=n_rev, loop=loop, limits=limits,
                        multisine=ms, candidates=cands, best=best, se_today=view.se_today, se_today_equal=se_eq,
                        duration_today_s=view.duration_today_s, dof_factor=dof, theta0_trim_rad=theta0_trim,
                        warnings=tuple(warnings), revolution_source=dt_note, uncertainty=unc)


def schedule_points(candidate: Candidate, control_rate_hz: float) -> tuple[FloatArray, FloatArray]:
    """(t, dθ_cmd) of a candidate's command: one point per control period from the schedule
    start, and a last point back at zero at the end of the manoeuvre."""
    d = np.asarray(candidate.command_rad, dtype=np.float64)
    t = np.arange(d.size + 1) / control_rate_hz
    return t, np.append(d, 0.0)


def summary_rows(res: DesignResult, names: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Per parameter: today's corrected s.e., today's at equal duration, each candidate's
    predicted s.e. and the planned one's improvement factor (today's at equal duration over
    predicted)."""
    rows = []
    planned = res.planned
    for k in names or res.parameters:
        row: dict[str, Any] = {"parameter": k, "today": res.se_today.get(k), "today_equal": res.se_today_equal.get(k)}
        for c in res.candidates.values():
            row[c.name] = c.se.get(k)
        se = planned.se.get(k, math.nan)
        row["gain"] = res.se_today_equal[k] / se if se and math.isfinite(se) and se > 0 else None
        rows.append(row)
    return rows
