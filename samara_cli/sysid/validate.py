"""Validation of an identified model on other flights: the textbook's prediction case (pure).

Modules: this one (the prediction), :mod:`.validate_stats` (metrics, bias fit, jackknife),
:mod:`.validate_cv` (leave-one-out over a campaign), :mod:`.validate_result` (the typed
``validation.json``). The names of the first three are re-exported here.

The identified model is held fixed and simulated over each record of the new tables from the
input alone, with the measurement model and the options the result stores (records rebuilt
by :func:`~samara_cli.sysid.prepare.prepare_records` with the result's grid, gap rule and
perturbation; the input hold ``result.simulation.input_hold``; interval means and interval
lengths for averaged data; the model file's constants re-evaluated over each new record, as
Klein & Morelli recompute them for the prediction record). Per record only these are
estimated:

- the **biases**: structural parameters whose every term multiplies the constant regressor
  ``"1"`` (the Twin Otter file's ``b_beta`` ... ``b_ay``) and the per-record equation and
  output biases of the model file (``bias = true``);
- the **initial state**, only where the model file says it is estimated
  (``initial_state = "estimate"``, over the shooting segments the result used: whole records
  when it used whole records); ``"zero"`` and ``"first"`` fix it as the identification did
  (the textbook's prediction case fixes it at zero).

The model outputs are affine in all of these (A and C held fixed), so the estimate is exact
linear least squares: the sensitivities are the differences of simulations with each
quantity set to one, and the maximum-likelihood estimate with the diagonal output-noise
covariance R re-estimated alternates weighted least squares and R = diag(mean v²)
(:func:`~samara_cli.sysid.validate_stats.bias_fit`). Standard errors: the Cramér–Rao bound (JᵀR⁻¹J)⁻¹ and Morelli's
colored-residual correction with the residual autocorrelation over all lags (computed in the
frequency domain, :func:`~samara_cli.sysid.validate_stats.colored_middle`).

Per output (:func:`~samara_cli.sysid.validate_stats.output_metrics`): R², the fit percentage of MATLAB's ``compare``
(100·(1 − ‖z − ẑ‖/‖z − z̄‖), the normalised root-mean-square error), Theil's inequality
coefficient U = rms(z − ẑ)/(rms z + rms ẑ), and the residual autocorrelation at lags
0..``max_lag``. The verdict: the model **predicts** an output when fit ≥
``min_fit_percent`` (default 50 %: the prediction error's norm at most half the output's
variation about its mean, R² ≥ 0.75) and U ≤ ``max_theil`` (default 0.3, the upper end of the
0.25–0.3 that Jategaonkar gives for good agreement of model and flight data; U is
scale-free, 0 for a perfect match, 1 for no agreement). Both thresholds are options and are
stated in the result.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.5 and §6.4
(prediction cases, colored residuals), §9.5 (model validation), Example 6.1.
Jategaonkar, R. V., *Flight Vehicle System Identification*, 2nd ed., AIAA, 2015, §12.4
(Theil's inequality coefficient).
Ljung, L., *System Identification Toolbox*, ``compare`` (NRMSE fit percentage).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.model_types import CONSTANT, Model
from samara_cli.sysid.prepare import Record
from samara_cli.sysid.result import IdentificationResult
from samara_cli.sysid.validate_result import (
    BiasValue,
    OutputValidation,
    RecordValidation,
    ValidateOptions,
    ValidationResult,
)
from samara_cli.sysid.validate_stats import BiasFit, bias_fit, colored_middle, output_metrics
from samara_cli.table import Table

__all__ = ["BiasFit", "BiasValue", "OutputValidation", "RecordSeries", "RecordValidation", "ValidateOptions",
           "Validated", "ValidationResult", "bias_fit", "bias_parameters", "colored_middle", "output_metrics",
           "validate", "validate_records", "with_parameters"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class RecordSeries:
    """The measured and predicted outputs of one record (for figures; not in the JSON).

    Attributes
    ----------
    name : str
    t : ndarray (N,)
        Sample times, s (the record's grid).
    outputs : tuple of str
    measured, predicted : ndarray (N, q)
        In the model's units (SI); NaN where the model overflows.
    observed : ndarray of bool (N,)
        Samples with a measurement (the metrics use these).
    inputs : tuple of str
    u : ndarray (N, m)
        The record's inputs.
    """

    name: str
    t: FloatArray
    outputs: tuple[str, ...]
    measured: FloatArray
    predicted: FloatArray
    observed: BoolArray
    inputs: tuple[str, ...]
    u: FloatArray


@dataclass(frozen=True)
class Validated:
    """:func:`validate_records`: the result and the series of each record, in its order."""

    result: ValidationResult
    series: tuple[RecordSeries, ...]


# -- the prediction ---------------------------------------------------------------------------

def bias_parameters(model: Model) -> tuple[str, ...]:
    """Structural parameters that are biases: every term of that name multiplies ``"1"``."""
    terms = [t for e in model.equations for t in e.terms] + [t for o in model.outputs for t in o.terms]
    names = [t.name for t in terms if t.estimated and t.regressor == CONSTANT]
    return tuple(k for k in dict.fromkeys(names)
                 if all(t.regressor == CONSTANT for t in terms if t.name == k and t.estimated))


def _se(cov: FloatArray, k: int) -> float | None:
    v = float(cov[k, k]) if cov.size else float("nan")
    return float(np.sqrt(v)) if np.isfinite(v) and v >= 0 else None


def validate(result: IdentificationResult, tables: Sequence[Table], names: Sequence[str] | None = None,
             options: ValidateOptions | None = None) -> ValidationResult:
    """Predict ``tables`` with the identified model held fixed (see the module docstring).

    Parameters
    ----------
    result : IdentificationResult
        The model (``model.json``): output error's estimates, or equation error's when output
        error was skipped.
    tables : list of Table
        Other flights with the model's columns (trim tables, or any table the model file reads).
    names : list of str, optional
        Table names for records and messages.
    options : ValidateOptions, optional

    Raises
    ------
    IdentificationError
        The model has no states (nothing to simulate), or no usable record.
    """
    return validate_records(result, tables, names, options).result


def validate_records(result: IdentificationResult, tables: Sequence[Table], names: Sequence[str] | None = None,
                     options: ValidateOptions | None = None) -> Validated:
    """:func:`validate`, with the measured and predicted series of every record (figures)."""
    from samara_cli.sysid.blas import single_thread_blas
    from samara_cli.sysid.heap import kept_heap

    # (validation forks nothing: freed memory kept throughout, see .heap)
    with single_thread_blas(), kept_heap():
        return _validate(result, list(tables), None if names is None else list(names), options or ValidateOptions())


@dataclass(frozen=True)
class _Setup:
    """What every record of one validation shares."""

    model: Model
    dt: float
    hold: str
    estimates: dict[str, float]
    biases: tuple[str, ...]
    average: bool
    differenced: tuple[bool, ...]
    seg_len: int | None
    estimated_x0: bool
    outputs: tuple[str, ...]


def _validate(result: IdentificationResult, tables: list[Table], names: list[str] | None,
              o: ValidateOptions) -> Validated:
    from samara_cli.sysid.prepare import prepare_records

    sim = result.simulation
    if sim is None or not result.model.is_state_space:
        raise IdentificationError("validate needs a state model (the model has no states: nothing to simulate)")
    model, p = result.model, result.options
    prep = prepare_records(tables, model, p.dt_s, p.max_gap, p.min_record_samples, p.derivative,
                           p.fourier_cutoff_hz, names, bridge=p.bridge_revolutions)
    warnings = [w for w in prep.warnings if not w.startswith("the constants differ")]
    oe = result.oe
    method = result.ee if oe is None else oe
    if oe is None:
        warnings.append(f"output error was skipped ({result.oe_skipped}): equation error's estimates predict")
    whole = oe is None or len(oe.solver.segments) == len(result.data.records)
    seg_len = None if whole or model.initial_state != "estimate" else (oe.solver.segment_samples if oe else None)
    setup = _Setup(model=model, dt=prep.info.dt_s, hold=sim.input_hold,
                   estimates={k: v.estimate for k, v in method.parameters.items()}, biases=bias_parameters(model),
                   average=model.sampling == "average",
                   differenced=tuple(out.noise == "differenced" for out in model.outputs), seg_len=seg_len,
                   estimated_x0=model.initial_state == "estimate", outputs=tuple(out.name for out in model.outputs))
    records, series = [], []
    for rec in prep.records:
        rv, rs = _predict_record(rec, setup, o, warnings)
        records.append(rv)
        series.append(rs)
    verdicts = {k: ("predicts" if all(r.outputs[k].verdict == "predicts" for r in records) else "does not")
                for k in setup.outputs}
    x0_text = ({"zero": "initial state fixed at zero", "first": "initial state fixed at the first sample"}
               .get(model.initial_state, f"initial state per {'record' if seg_len is None else f'segment of {seg_len} samples'}"))
    per_record = any(e.bias for e in model.equations) or any(x.bias for x in model.outputs)
    estimated = (f"per record: the biases ({', '.join(setup.biases) or 'none'}"
                 f"{', and the per-record equation/output biases' if per_record else ''}); {x0_text}"
                 f"{' (estimated)' if setup.estimated_x0 else ''}; every other parameter held at the model's")
    val = ValidationResult(
        stage="validate", model=model.name, method="output error" if oe is not None else "equation error",
        criterion=o.criterion, options=o, input_hold=sim.input_hold, sampling=model.sampling, estimated=estimated,
        tables=prep.info.tables, records=tuple(records), verdicts=verdicts, warnings=tuple(warnings))
    return Validated(val, tuple(series))


def _predict_record(rec: Record, s: _Setup, o: ValidateOptions,
                    warnings: list[str]) -> tuple[RecordValidation, RecordSeries]:
    """One record: the model's response, the sensitivities to the biases (and initial state),
    their fit, the metrics."""
    from samara_cli.sysid.noise_model import model_ma_roots
    from samara_cli.sysid.oe_problem import split_segments
    from samara_cli.sysid.options import OEOptions
    from samara_cli.sysid.output_error import predict
    from samara_cli.sysid.prepare import fixed_initial_states, input_matrix
    from samara_cli.sysid.prepare_constants import bind_model
    from samara_cli.sysid.statespace import structure

    bound = bind_model(s.model, [rec])          # this record's constants (Klein & Morelli: from f1_014)
    st = structure(bound)
    missing = [k for k in st.names if k not in s.estimates and k not in s.biases]
    if missing:
        raise IdentificationError(f"the model file has no estimate of {', '.join(missing)}")
    th0 = np.array([0.0 if k in s.biases else s.estimates[k] for k in st.names])
    U = [input_matrix(rec, bound, s.hold)]
    Z = np.column_stack([rec.outputs[k] for k in s.outputs])
    segs = split_segments([rec.n], s.seg_len)
    opts = OEOptions(segment_samples=s.seg_len, hold=s.hold, average=s.average, differenced=s.differenced,
                     ma_root=model_ma_roots([rec], bound), initial_state=fixed_initial_states([rec], bound))
    dur = [rec.durations] if s.average else None
    S, n, q = len(segs), st.n, st.q

    def run(th: FloatArray, b: FloatArray | None = None, c: FloatArray | None = None,
            x0: FloatArray | None = None) -> FloatArray:
        y: FloatArray = predict(st, s.dt, U, [Z], th, opts, bias=b, out_bias=c,
                                x0=np.zeros((S, n)) if x0 is None else x0, durations=dur).outputs[0]
        return y

    Y0 = run(th0)
    cols: list[FloatArray] = []
    labels: list[tuple[str, str]] = []          # (kind, name)
    for k in s.biases:
        if k in st.names:
            th = th0.copy()
            th[st.names.index(k)] = 1.0
            cols.append(run(th) - Y0)
            labels.append(("bias", k))
    for i in st.bias_states:
        b = np.zeros((1, n))
        b[0, i] = 1.0
        cols.append(run(th0, b=b) - Y0)
        labels.append(("bias", f"bias_{st.states[i]}"))
    for j in st.bias_outputs:
        c = np.zeros((1, q))
        c[0, j] = 1.0
        cols.append(run(th0, c=c) - Y0)
        labels.append(("bias", f"bias_y_{st.outputs[j]}"))
    if s.estimated_x0:
        for i in range(n):
            x0 = np.zeros((S, n))
            x0[:, i] = 1.0
            resp = run(th0, x0=x0) - Y0
            for _, a, e in segs:
                col = np.zeros_like(resp)
                col[a:e] = resp[a:e]
                cols.append(col)
                labels.append(("x0", f"{st.states[i]}@{rec.t[a]:.6g}s" if S > 1 else st.states[i]))
    J = np.stack(cols, axis=2) if cols else np.zeros((rec.n, q, 0))
    mask = rec.observed & np.all(np.isfinite(Y0), axis=1) & np.all(np.isfinite(J), axis=(1, 2))
    if not np.all(np.isfinite(Y0)):
        warnings.append(f"{rec.name}: the model's simulation overflows over this record")
    fit = bias_fit(np.nan_to_num(Z - Y0), np.nan_to_num(J), mask, o.iterations)
    Yhat = Y0 + np.einsum("ijk,k->ij", np.nan_to_num(J), fit.beta)
    Yhat = np.where(np.isfinite(Y0), Yhat, np.nan)
    ok = rec.observed
    outs = {k: output_metrics(Z[ok, j], Yhat[ok, j], k, o) for j, k in enumerate(s.outputs)}
    bvals: list[BiasValue] = []
    xvals: list[BiasValue] = []
    for idx, (kind, name) in enumerate(labels):
        bv = BiasValue(name, float(fit.beta[idx]), _se(fit.cov, idx), _se(fit.cov_colored, idx),
                       s.estimates.get(name) if kind == "bias" else None)
        (bvals if kind == "bias" else xvals).append(bv)
    rv = RecordValidation(
        name=rec.name, source=rec.source, t_start_s=float(rec.t[0]), t_end_s=float(rec.t[-1]), n=rec.n,
        segments=S, initial_state=s.model.initial_state, biases=tuple(bvals), initial_states=tuple(xvals),
        noise_std={k: float(np.sqrt(fit.R[j])) for j, k in enumerate(s.outputs)}, outputs=outs)
    Uv = np.column_stack([rec.values[v] for v in s.model.inputs]) if s.model.inputs else np.zeros((rec.n, 0))
    rs = RecordSeries(name=rec.name, t=np.asarray(rec.t, dtype=np.float64), outputs=s.outputs,
                      measured=np.asarray(Z, dtype=np.float64), predicted=np.asarray(Yhat, dtype=np.float64),
                      observed=np.asarray(ok, dtype=bool), inputs=tuple(s.model.inputs), u=Uv)
    return rv, rs


def with_parameters(result: IdentificationResult, values: dict[str, float]) -> IdentificationResult:
    """``result`` with some output-error (or, when skipped, equation-error) estimates replaced
    (e.g. the true parameters of a simulated flight, to compare fits)."""
    oe = result.oe
    if oe is not None:
        pars = {k: replace(v, estimate=float(values.get(k, v.estimate))) for k, v in oe.parameters.items()}
        return replace(result, output_error=replace(oe, parameters=pars))
    pars = {k: replace(v, estimate=float(values.get(k, v.estimate))) for k, v in result.ee.parameters.items()}
    return replace(result, equation_error=replace(result.ee, parameters=pars))
