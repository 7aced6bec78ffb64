"""The pieces of the typed result (:mod:`samara_cli.sysid.result`) from the estimators' outputs:
parameter entries, covariance matrices, fits, the model analysis and the output-error block.
Used by :mod:`samara_cli.sysid.identify`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.analysis import fit_metrics, modes, responses, unavailable_fit, zeros_per_output
from samara_cli.sysid.equation_error import regressor_values
from samara_cli.sysid.model_types import Model, Term
from samara_cli.sysid.noise_model import record_ma_roots
from samara_cli.sysid.output_error import OEResult
from samara_cli.sysid.prepare import Record
from samara_cli.sysid.result import (
    BiasEstimate,
    Channel,
    Fit,
    Fits,
    Mode,
    OutputErrorResult,
    ParameterEstimate,
    Responses,
    Segment,
    SolverDiagnostics,
    correlation,
    finite_or_none,
)
from samara_cli.sysid.statespace import Structure

FloatArray = npt.NDArray[np.float64]

#: why the equation-error standard errors of a state model are flagged uncalibrated (model.json's
#: ``equation_error.calibration``; measured by benchmarks/bench_e2e.py, results_e2e.json)
EE_UNCALIBRATED = (
    "errors-in-variables: the regressors are the measured per-revolution states (noisy) and the "
    "left side a smoothed derivative of them, while least squares treats the regressors as exact; "
    "the estimates are biased toward zero and their s.e. do not cover it. Measured by the "
    "end-to-end Monte Carlo (benchmarks/bench_e2e.py): 33-73 % of the estimates within ±2 "
    "corrected s.e. on the sample flights, 39-71 % at 1-3 deg manoeuvres (95 % expected). "
    "Use the output-error bounds.")

#: the colored-residual correction of equation error
EE_COLORED_METHOD = ("Morelli's double sum over the residual autocorrelation at all lags, within records "
                     "(Klein & Morelli §5.5; SIDPAC m_colores), by FFT")

HOLD_TEXT = {
    (False, "zoh"): "point samples, input held over each step (zero-order hold)",
    (False, "linear"): "point samples, input linear between samples (first-order hold)",
    (False, "cubic"): "point samples, input cubic through the four nearest samples",
    (False, "rk2"): "point samples, SIDPAC's second-order Runge-Kutta step (k1 = A x + B u(i), "
                    "k2 = A (x + dt/2 k1) + B (u(i) + u(i+1))/2, x+ = x + dt k2)",
    (True, "zoh"): "interval means (the model output is the exact mean over each interval), input constant "
                   "over each interval at its mean",
    (True, "quartic"): "interval means (the model output is the exact mean over each interval), input over each "
                       "interval the quartic whose means over it and its four neighbours are the measured means",
    (True, "parabolic"): "interval means (the model output is the exact mean over each interval), input over each "
                         "interval the parabola whose means over it and its two neighbours are the measured means",
    (True, "legendre"): "interval means (the model output is the exact mean over each interval), input over each "
                        "interval the quadratic with its measured mean and shifted-Legendre coefficients (where in "
                        "the interval the input changed)",
}


@dataclass(frozen=True)
class Measurement:
    """The measurement model of the simulation: input hold, interval means, differenced outputs."""

    hold: str
    average: bool
    differenced: tuple[bool, ...]
    #: per record, each output's white share of its differenced noise
    #: (:func:`samara_cli.sysid.noise_model.record_white_shares`; empty: none)
    white_share: tuple[tuple[float, ...], ...] = ()

    @property
    def ma_root(self) -> tuple[tuple[float, ...], ...] | None:
        """Per record, each output's moving-average coefficient (None: no white share anywhere)."""
        if not any(r > 0 for row in self.white_share for r in row):
            return None
        return record_ma_roots(self.white_share)

    def shares_by_output(self, names: Sequence[str]) -> dict[str, tuple[float, ...]] | None:
        """The outputs with a white share: name -> its share in each record (None: none)."""
        out = {n: tuple(float(row[j]) for row in self.white_share) for j, n in enumerate(names)
               if any(row[j] > 0 for row in self.white_share)}
        return out or None


@dataclass(frozen=True)
class Analysis:
    """A, B, C, D of a method and what follows from them."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    eigenvalues: tuple[Mode, ...]
    zeros: dict[str, dict[str, Channel]]
    responses: Responses


def parameter_entry(term: Term, eq_name: str, est: float, se: float, sec: float,
                    poor_rel_se: float) -> ParameterEstimate:
    """One parameter of a method (relative s.e. from the corrected one)."""
    rel = float(sec) / abs(float(est)) if est != 0 else float("inf")
    return ParameterEstimate(estimate=float(est), se=finite_or_none(se), se_corrected=finite_or_none(sec),
                             equation=eq_name, regressor=term.regressor, scale=float(term.scale),
                             relative_se=finite_or_none(rel),
                             identified="well" if rel <= poor_rel_se else "poorly")


def bias_entry(name: str, record: str, est: float, se: float, sec: float) -> BiasEstimate:
    return BiasEstimate(name=name, variable=name.rsplit("@", 1)[0], record=record, estimate=float(est),
                        se=finite_or_none(se), se_corrected=finite_or_none(sec))


def block_diagonal(blocks: Sequence[FloatArray]) -> FloatArray:
    """Block-diagonal matrix of square blocks."""
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    o = 0
    for b in blocks:
        k = b.shape[0]
        out[o:o + k, o:o + k] = b
        o += k
    return out


def covariances(cov: FloatArray, cov_c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(raw, corrected, correlation of the corrected) as float arrays."""
    c = np.asarray(cov, dtype=np.float64)
    cc = np.asarray(cov_c, dtype=np.float64)
    return c, cc, correlation(cc)


def analysis(A: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray, model: Model, horizon: float,
             points: int) -> Analysis:
    outs = [o.name for o in model.outputs]
    return Analysis(A, B, C, D, modes(A), zeros_per_output(A, B, C, D, outs, list(model.inputs)),
                    responses(A, B, C, D, horizon, points, outs, list(model.inputs)))


def fits_x(records: Sequence[Record], model: Model, outputs_hat: Sequence[FloatArray]) -> dict[str, Fit]:
    """R² etc. of the simulated outputs against the measured ones."""
    out = {}
    for j, o in enumerate(model.outputs):
        z = np.concatenate([r.outputs[o.name] for r in records])
        zh = np.concatenate([y[:, j] for y in outputs_hat])
        out[o.name] = (fit_metrics(z, zh) if np.all(np.isfinite(zh)) else
                       unavailable_fit(len(z), "the simulation overflows (unstable over a segment)"))
    return out


def fits_xdot(records: Sequence[Record], model: Model, A: FloatArray, B: FloatArray, bias: FloatArray,
              matched: bool = False) -> dict[str, Fit]:
    """R² etc. of the smoothed derivative against the model's ẋ from the regressors used by
    equation error (matched window means, or the raw samples)."""
    out = {}
    for i, s in enumerate(model.states):
        z = np.concatenate([r.derivatives[s] for r in records])
        zh = np.concatenate([
            np.column_stack([regressor_values(r, v, matched) for v in model.states]) @ A[i]
            + (np.column_stack([regressor_values(r, v, matched) for v in model.inputs]) @ B[i] if model.inputs else 0.0)
            + bias[k, i] for k, r in enumerate(records)])
        out[s] = fit_metrics(z, zh)
    return out


def oe_method_text(model: Model, meas: Measurement) -> str:
    diff = [o.name for o, d in zip(model.outputs, meas.differenced, strict=True) if d]
    shared = sorted(meas.shares_by_output([o.name for o in model.outputs]) or ())
    return ("maximum likelihood output error, residual covariance re-estimated each iteration; "
            "Levenberg-Marquardt with analytic sensitivities; exact discretisation; "
            + HOLD_TEXT[(meas.average, meas.hold)]
            + ("; differenced measurement noise of " + ", ".join(diff) + " whitened by running sums, each run after a "
               "missing revolution with its own free offset" if diff else "")
            + ("; with a white share in " + ", ".join(shared) + " (leaky running sums of the first-order moving "
               "average)" if shared else ""))


def output_error_result(oe: OEResult, st: Structure, model: Model, records: Sequence[Record], dt: float,
                        horizon: float, points: int, poor_rel_se: float, noise_form: str, matched: bool,
                        meas: Measurement, shooting_reason: str = "") -> OutputErrorResult:
    """The output-error block of the result (``shooting_reason``: why whole records or
    segments were chosen, completed with the solver's own changes of the segments)."""
    K = oe.n_structural
    se, sec = oe.se, oe.se_colored
    terms = {t.name: (e.name, t) for e in model.equations for t in e.estimated_terms}
    terms.update({t.name: (f"output {o.name}", t) for o in model.outputs for t in o.terms if t.estimated})
    pars = {}
    for k, name in enumerate(st.names):
        eq_name, t = terms[name]
        pars[name] = parameter_entry(t, eq_name, oe.theta[k], se[k], sec[k], poor_rel_se)
    biases = tuple(bias_entry(oe.names[k], records[int(oe.names[k].rsplit("@", 1)[1])].name,
                              oe.theta[k], se[k], sec[k]) for k in range(K, len(oe.names)))
    A, B, C, D = st.matrices(oe.theta[:K])
    seg = oe.segment_samples
    x0b = oe.x0_boundary if oe.x0_boundary is not None else oe.x0
    segs = tuple(Segment(record=records[r].name, t_start_s=float(records[r].t[a]), t_end_s=float(records[r].t[b - 1]),
                         n=b - a, x0={s: float(v) for s, v in zip(model.states, oe.x0[i], strict=True)},
                         x0_interval_start=({s: float(v) for s, v in zip(model.states, x0b[i], strict=True)}
                                            if meas.average else None))
                 for i, (r, a, b) in enumerate(oe.segments))
    assert oe.noise_model is not None
    solver = SolverDiagnostics(
        iterations=oe.iterations, cost=float(oe.cost), cost_history=tuple(float(c) for c in oe.cost_history),
        converged=bool(oe.converged), reason=oe.reason, noise_covariance=noise_form, input_hold=meas.hold,
        sampling="average" if meas.average else "sample",
        differenced_outputs=tuple(o.name for o, d in zip(model.outputs, meas.differenced, strict=True) if d),
        white_share=meas.shares_by_output([o.name for o in model.outputs]),
        shooting=("whole records, one initial state each" if len(oe.segments) == len(records) else
                  f"multiple shooting without continuity constraints: records cut into segments of "
                  f"at most {seg} samples ({seg * dt:.3g} s), each with its own initial state"),
        segment_samples=seg, segments=segs, stages=tuple(oe.stages), residual_model=oe.noise_model,
        shooting_reason="; ".join([x for x in [shooting_reason, *oe.shooting_notes] if x]) or None)
    an = analysis(A, B, C, D, model, horizon, points)
    cov, cov_c, corr = covariances(oe.cov, oe.cov_colored)
    return OutputErrorResult(
        method=oe_method_text(model, meas), covariance_corrected_method=oe.noise_model.method,
        parameters=pars, covariance_names=tuple(oe.names), covariance=cov, covariance_corrected=cov_c,
        correlation=corr, poorly_identified=tuple(k for k, v in pars.items() if v.poorly_identified),
        fits=Fits(x=fits_x(records, model, oe.outputs), xdot=fits_xdot(records, model, A, B, oe.bias, matched)),
        A=an.A, B=an.B, C=an.C, D=an.D, eigenvalues=an.eigenvalues, zeros=an.zeros, responses=an.responses,
        biases=biases, noise_covariance=np.asarray(oe.R, dtype=np.float64), solver=solver)

