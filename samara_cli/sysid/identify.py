"""The sysid stage: tables + model file -> the typed result of ``model.json`` (pure, no I/O).

Order of work: records and smoothed derivatives (:mod:`.prepare`: rows of averaged data
are consecutive intervals, others are resampled onto a uniform grid); modified stepwise
regression per equation, reported beside the model file's structure (:mod:`.stepwise`);
equation error per equation, on regressors matched to the smoothed derivative
(:mod:`.equation_error`); for a state model, output error (:mod:`.output_error`) started
from the equation-error estimates and from instrumental-variable estimates (the more likely
start goes on: with noisy regressors, as in a long log of quiet trim, equation error is
attenuated toward zero), with the measurement model of the model file (interval means,
differenced noise); then, for each method, fits, eigenvalues, transmission zeros and
step/impulse responses (:mod:`.analysis`), assembled into the typed result
(:mod:`.assemble`, :mod:`.result`). Everything runs with one BLAS thread (:mod:`.blas`).

:func:`identify` runs four steps, each a function here: :func:`structure_step` (stepwise
regression beside the model file's structure), :func:`equation_error_step`,
:func:`simulation_setup` (hold, measurement model, segments: resolved once, stored in the
result for replay) with :func:`equation_error_analysis`, and :func:`output_error_step`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.assemble import (
    EE_COLORED_METHOD,
    EE_UNCALIBRATED,
    Measurement,
    analysis,
    bias_entry,
    block_diagonal,
    covariances,
    fits_x,
    fits_xdot,
    output_error_result,
    parameter_entry,
)
from samara_cli.sysid.ee_step import EquationErrorStep
from samara_cli.sysid.ee_step import finite_or_none as _opt
from samara_cli.sysid.excitation import in_time_range, quiet_tail_warnings
from samara_cli.sysid.forked import FORK_SAMPLES, both, will_fork
from samara_cli.sysid.heap import kept_heap
from samara_cli.sysid.model_types import Model
from samara_cli.sysid.noise_model import turn_share_warnings
from samara_cli.sysid.options import MAX_HORIZON_S, OEOptions, SysidParameters
from samara_cli.sysid.prepare import Prepared, Record
from samara_cli.sysid.result import (
    SCHEMA_VERSION,
    EquationErrorResult,
    EquationStats,
    Fits,
    FrequencyDomain,
    IdentificationResult,
    OutputErrorResult,
    ParameterEstimate,
    Simulation,
    Skipped,
    StepwiseStep,
    StructureCheck,
    StructureEquation,
    Summary,
)
from samara_cli.sysid.statespace import Structure
from samara_cli.table import Table

__all__ = ["MAX_HORIZON_S", "ShootingPlan", "SysidParameters", "identify", "resolve_input_hold", "shooting_plan",
           "shooting_segment_samples"]

FloatArray = npt.NDArray[np.float64]


def identify(tables: Sequence[Table], model: Model | None = None, params: SysidParameters | None = None,
             names: Sequence[str] | None = None) -> IdentificationResult:
    """Identify a linear model from data tables (the sysid stage).

    Parameters
    ----------
    tables : list of Table
        One or more tables with the model's columns (trim tables, or any table).
    model : Model, optional
        A loaded model file (default: the shipped Eq. 25 model).
    params : SysidParameters, optional
    names : list of str, optional
        Table names (file names) for records and messages.

    Returns
    -------
    IdentificationResult
        ``result.to_json()`` is the text of ``model.json`` (add the file provenance first with
        :meth:`~samara_cli.sysid.result.IdentificationResult.with_provenance`).

    Raises
    ------
    IdentificationError
        Ill-posed data: too few samples, a regressor without excitation, dependent regressors.
    InputError
        A table lacks a column of the model.
    """
    from samara_cli.sysid.blas import single_thread_blas

    with single_thread_blas():          # small products: BLAS threads only contend (see .blas)
        return _identify(list(tables), model, params, None if names is None else list(names))


# -- structure ------------------------------------------------------------------------------

def structure_step(records: list[Record], model: Model, params: SysidParameters) -> tuple[StructureCheck | None, Model]:
    """Stepwise regression beside the model file's structure, and the model to estimate."""
    from samara_cli.sysid.equation_error import stepwise_structure

    if not params.stepwise:
        return None, model
    sw = stepwise_structure(records, model, params.f_enter, params.f_remove, params.ee_regressors == "matched")
    eqs = {}
    for e in model.equations:
        if e.name not in sw:
            continue
        r = sw[e.name]
        mine = tuple(t.regressor for t in e.estimated_terms)
        eqs[e.name] = StructureEquation(
            model=mine, stepwise=tuple(r.selected), agrees=sorted(mine) == sorted(r.selected),
            added=tuple(x for x in r.selected if x not in mine), dropped=tuple(x for x in mine if x not in r.selected),
            candidates=tuple(e.candidates), partial_f={str(k): float(v) for k, v in r.partial_f.items()},
            r2=_opt(r.r2), pse=_opt(r.pse),
            steps=tuple(StepwiseStep(action=s.action, regressor=s.regressor, F=float(s.F), r2=_opt(s.r2),
                                     pse=_opt(s.pse)) for s in r.steps),
            reason=r.reason)
    check = StructureCheck(f_enter=params.f_enter, f_remove=params.f_remove,
                           estimated="stepwise" if params.use_stepwise_structure else "model", equations=eqs)
    if params.use_stepwise_structure:
        model = model.with_structure({k: list(v.selected) for k, v in sw.items()})
    return check, model


# -- equation error -------------------------------------------------------------------------

def equation_error_step(records: list[Record], model: Model, params: SysidParameters,
                        warnings: list[str]) -> EquationErrorStep:
    """Ordinary least squares per equation (:func:`samara_cli.sysid.equation_error.equation_error`)."""
    from samara_cli.sysid.analysis import fit_metrics
    from samara_cli.sysid.ee_stacked import shared_groups, stacked_equation_error_step
    from samara_cli.sysid.equation_error import bias_name, equation_error

    if shared_groups(model):            # parameters shared between equations: stacked (H11)
        return stacked_equation_error_step(records, model, params, warnings)
    ee = equation_error(records, model, params.ee_regressors == "matched")
    pars: dict[str, ParameterEstimate] = {}
    eqs: dict[str, EquationStats] = {}
    start: dict[str, float] = {}
    bias = np.zeros((len(records), len(model.states)))
    cnames: list[str] = []
    cov_blocks, covc_blocks = [], []
    for est in ee:
        e, res, d = est.equation, est.result, est.design
        se, sec = res.se, res.se_colored
        for k, t in enumerate(e.estimated_terms):
            pars[t.name] = parameter_entry(t, e.name, res.theta[k], se[k], sec[k], params.poor_rel_se)
            start[t.name] = float(res.theta[k])
        biases = []
        if e.bias:
            for r in range(len(records)):
                name = bias_name(e, r)
                k = d.names.index(name)
                biases.append(bias_entry(name, records[r].name, res.theta[k], se[k], sec[k]))
                if e.kind == "state":
                    bias[r, model.states.index(e.lhs)] = res.theta[k]
        eqs[e.name] = EquationStats(lhs=e.lhs, kind=e.kind, r2=_opt(res.r2), s2=_opt(res.s2),
                                    fit_error=_opt(res.fit_error), press=_opt(res.press), pse=_opt(res.pse),
                                    n=int(res.n), p=int(res.p), condition=_opt(res.condition), biases=tuple(biases))
        cnames += list(d.names)
        cov_blocks.append(np.asarray(res.cov, dtype=np.float64))
        covc_blocks.append(np.asarray(res.cov_colored, dtype=np.float64))
        if res.condition > 1e8:
            warnings.append(f"equation {e.name}: regressors nearly dependent (condition {res.condition:.3g});"
                            f" estimates of {', '.join(t.name for t in e.estimated_terms)} are poorly determined")
    response_fits = {est.equation.name: fit_metrics(est.design.lhs, est.fitted)
                     for est in ee if est.equation.kind == "response"}
    return EquationErrorStep(ee, pars, eqs, start, bias, tuple(cnames), block_diagonal(cov_blocks),
                             block_diagonal(covc_blocks), response_fits)


def equation_error_result(step: EquationErrorStep, fits: Fits, an: object | None) -> EquationErrorResult:
    """The equation-error block (``an``: :class:`~samara_cli.sysid.assemble.Analysis` of a state model)."""
    cov, cov_c, corr = covariances(step.covariance, step.covariance_corrected)
    return EquationErrorResult(
        method="ordinary least squares per equation (SVD pseudo-inverse); colored-residual covariance by "
               "Morelli's double sum (FFT)",
        covariance_corrected_method=EE_COLORED_METHOD, parameters=step.parameters,
        covariance_names=step.covariance_names, covariance=cov, covariance_corrected=cov_c, correlation=corr,
        poorly_identified=tuple(k for k, v in step.parameters.items() if v.poorly_identified), fits=fits,
        A=getattr(an, "A", None), B=getattr(an, "B", None), C=getattr(an, "C", None), D=getattr(an, "D", None),
        eigenvalues=getattr(an, "eigenvalues", None), zeros=getattr(an, "zeros", None),
        responses=getattr(an, "responses", None), equations=step.equations)


# -- simulation setup (shared with replay through the stored result) --------------------------

def resolve_input_hold(model: Model, params: SysidParameters, records: Sequence[Record]) -> str:
    """The input hold ``params.input_hold`` means for this model and data ("auto": legendre for
    interval means whose data carry the moments, else parabolic; linear for point samples)."""
    from samara_cli.sysid.statespace import AVERAGE_HOLDS, POINT_HOLDS

    average = model.sampling == "average"
    with_moments = average and bool(model.inputs) and all(r.moments is not None for r in records)
    from samara_cli.sysid.model_types import DISCRETIZATIONS

    hold = (params.input_hold if params.input_hold != "auto" else
            DISCRETIZATIONS[model.discretization] if model.discretization else
            ("legendre" if with_moments else "parabolic") if average else "linear")
    allowed = AVERAGE_HOLDS if average else POINT_HOLDS
    if hold not in allowed:
        raise IdentificationError(f"input hold {hold!r} does not apply to {'interval means' if average else 'point samples'}"
                                  f" (model sampling {model.sampling!r}; use one of {', '.join(allowed)})")
    return hold


@dataclass(frozen=True)
class ShootingPlan:
    """How a model is simulated over the records: ``segment_samples`` None for whole records,
    and why (the text model.json carries in ``solver.shooting_reason``)."""

    segment_samples: int | None
    reason: str


def shooting_plan(A: FloatArray, dt: float, params: SysidParameters, n_states: int, longest: int) -> ShootingPlan:
    """Whole records or multiple shooting for the model A (the equation-error model).

    ``segment_s`` when given (0: whole records). Otherwise by the free simulation's growth
    over the longest record, G = exp(σ T) with σ the largest real part of A's eigenvalues and
    T the record's duration: G ≤ ``max_growth`` (the simulation stays bounded, within a factor
    10 by default: stable, neutral or slowly divergent modes) gives whole records; a larger G
    gives segments over which the fastest mode grows by at most ``max_growth``
    (log₂(max_growth) doubling times, :func:`samara_cli.sysid.output_error.segment_length`),
    at most ``max_segment_samples``. Cutting a record that simulates stably costs the
    information of the continuity between segments, and moved the Twin Otter estimates by
    up to 12.7 Cramér–Rao standard errors.
    """
    from samara_cli.sysid.output_error import segment_length

    if params.segment_s is not None:
        if params.segment_s > 0:
            L = int(round(params.segment_s / dt))
            return ShootingPlan(L, f"segments of {L} samples ({params.segment_s:g} s), as asked (segment_s)")
        return ShootingPlan(None, "whole records, as asked (segment_s = 0)")
    lam = np.linalg.eigvals(A) if np.all(np.isfinite(A)) else np.array([np.inf])
    sigma = float(np.max(lam.real)) if len(lam) else 0.0
    T = max(longest - 1, 1) * dt
    min_samples = max(10, 2 * n_states)
    if not np.isfinite(sigma):
        return ShootingPlan(min(min_samples, longest), "the equation-error model is not finite: shortest segments")
    growth = float(np.exp(min(sigma * T, 700.0)))
    if growth <= params.max_growth:
        return ShootingPlan(None, (
            f"whole records: the equation-error model's free simulation stays bounded over the records (largest "
            f"real part of its eigenvalues {sigma:.4g} 1/s, growth factor {growth:.3g} over the longest record "
            f"of {T:.4g} s, at most max_growth {params.max_growth:g})"))
    Lg = segment_length(A, dt, params.max_growth, min_samples) or longest
    L = min(Lg, params.max_segment_samples, longest)
    return ShootingPlan(L, (
        f"multiple shooting: the equation-error model's free simulation diverges over the records (fastest "
        f"unstable mode {sigma:.4g} 1/s, time to double {np.log(2.0) / sigma:.3g} s, growth factor {growth:.3g} "
        f"over the longest record of {T:.4g} s, above max_growth {params.max_growth:g}): segments of at most "
        f"{L} samples ({L * dt:.3g} s), over which it grows by at most max_growth"
        + (f" (capped at max_segment_samples {params.max_segment_samples})" if L < Lg else "")))


def shooting_segment_samples(A: FloatArray, dt: float, params: SysidParameters, n_states: int,
                             longest: int) -> int | None:
    """Segment length (samples) of :func:`shooting_plan` (None: whole records)."""
    return shooting_plan(A, dt, params, n_states, longest).segment_samples


@dataclass(frozen=True)
class SimulationSetup:
    """Everything the simulations of a state model share."""

    st: Structure
    theta_ee: FloatArray
    meas: Measurement
    inputs: list[FloatArray]
    outputs: list[FloatArray]
    durations: list[FloatArray | None] | None
    segment_ee: int | None
    horizon: float
    shooting_reason: str = ""


def simulation_setup(records: list[Record], model: Model, params: SysidParameters, dt: float,
                     ee: EquationErrorStep) -> SimulationSetup:
    from samara_cli.sysid.noise_model import record_white_shares
    from samara_cli.sysid.prepare import input_matrix
    from samara_cli.sysid.statespace import structure as ss_structure

    st = ss_structure(model)
    start = dict(ee.start)
    for o in model.outputs:
        for t in o.terms:
            if t.estimated and t.name not in start:
                start[t.name] = t.start if t.start is not None else 1.0
    th_ee = np.array([start[k] for k in st.names])
    A = st.matrices(th_ee)[0]
    horizon = params.response_horizon_s or min(max(r.t[-1] - r.t[0] for r in records), MAX_HORIZON_S)
    hold = resolve_input_hold(model, params, records)
    average = model.sampling == "average"
    meas = Measurement(hold, average, tuple(o.noise == "differenced" for o in model.outputs),
                       record_white_shares(records, model))
    plan = shooting_plan(A, dt, params, len(model.states), max(r.n for r in records))
    return SimulationSetup(
        st=st, theta_ee=th_ee, meas=meas, inputs=[input_matrix(r, model, hold) for r in records],
        outputs=[np.column_stack([r.outputs[o.name] for o in model.outputs]) for r in records],
        durations=[r.durations for r in records] if average else None,
        segment_ee=plan.segment_samples, horizon=float(horizon), shooting_reason=plan.reason)


def equation_error_analysis(records: list[Record], model: Model, params: SysidParameters, dt: float,
                            ee: EquationErrorStep, sim: SimulationSetup) -> EquationErrorResult:
    """Fits (ẋ and the simulated x), modes, zeros and responses of the equation-error model."""
    from samara_cli.sysid.output_error import predict

    A, B, C, D = sim.st.matrices(sim.theta_ee)
    from samara_cli.sysid.prepare import fixed_initial_states

    opts = OEOptions(segment_samples=sim.segment_ee, hold=sim.meas.hold, average=sim.meas.average,
                     differenced=sim.meas.differenced, ma_root=sim.meas.ma_root,
                     initial_state=fixed_initial_states(records, model))
    pred = predict(sim.st, dt, sim.inputs, sim.outputs, sim.theta_ee, opts, bias=ee.bias, durations=sim.durations)
    fits = Fits(x=fits_x(records, model, pred.outputs),
                xdot=fits_xdot(records, model, A, B, ee.bias, params.ee_regressors == "matched"),
                response=ee.response_fits or None)
    return equation_error_result(ee, fits, analysis(A, B, C, D, model, sim.horizon, params.response_points))


# -- output error ----------------------------------------------------------------------------

def output_error_step(records: list[Record], model: Model, params: SysidParameters, dt: float,
                      ee: EquationErrorStep, sim: SimulationSetup,
                      warnings: list[str]) -> OutputErrorResult | Skipped:
    """Output error from the equation-error (and instrumental-variable) start, or why not."""
    from samara_cli.sysid.equation_error import bias_name, instrumental_variables
    from samara_cli.sysid.output_error import output_error
    from samara_cli.sysid.prepare import fixed_initial_states

    if not params.output_error:
        return Skipped("disabled (--no-output-error)")
    matched = params.ee_regressors == "matched"
    st, nrec = sim.st, len(records)
    n = len(model.states)
    alt = []
    iv = instrumental_variables(records, model, params.iv_lags, matched) if params.iv_lags else None
    if iv is not None:
        th_iv = np.array([iv.get(k, float(sim.theta_ee[i])) for i, k in enumerate(st.names)])
        b_iv = ee.bias.copy()
        for e in model.equations:
            if e.kind == "state" and e.bias:
                for r in range(nrec):
                    b_iv[r, model.states.index(e.lhs)] = iv[bias_name(e, r)]
        alt.append((th_iv, b_iv))
    auto = params.segment_s is None
    seg = sim.segment_ee
    opts = OEOptions(
        # auto: whole records when the start's simulation stays bounded, else the growth rule
        # (following the estimate) within max_segment_samples
        segment_samples=(None if seg is None else params.max_segment_samples) if auto else seg,
        max_iterations=params.max_iterations,
        tol=params.tolerance, noise=params.noise_covariance, hold=sim.meas.hold, average=sim.meas.average,
        differenced=sim.meas.differenced, ma_root=sim.meas.ma_root, max_growth=params.max_growth if auto else None,
        start_segment_samples=params.start_segment_samples if seg is None or
        (params.start_segment_samples or 0) < seg else None,
        min_segment_samples=max(10, 2 * n), initial_state=fixed_initial_states(records, model))
    try:
        oe = output_error(st, dt, sim.inputs, sim.outputs, sim.theta_ee, opts, bias0=ee.bias,
                          observed=[r.observed for r in records], starts=alt, durations=sim.durations)
    except IdentificationError as exc:
        warnings.append(exc.message)
        return Skipped(exc.message)
    warnings.extend(oe.warnings)
    return output_error_result(oe, st, model, records, dt, sim.horizon, params.response_points, params.poor_rel_se,
                               params.noise_covariance, matched, sim.meas, sim.shooting_reason)


# -- frequency domain --------------------------------------------------------------------------

def frequency_domain_step(records: list[Record], model: Model, params: SysidParameters, sim: SimulationSetup,
                          warnings: list[str]) -> FrequencyDomain:
    """Frequency-domain equation error and output error (:func:`samara_cli.sysid.fd_step.frequency_step`)."""
    from samara_cli.sysid.fd_step import frequency_step

    return frequency_step(records, model, params, sim.st, sim.theta_ee, sim.meas, sim.inputs, sim.horizon, warnings)


# -- the stage --------------------------------------------------------------------------------

def _identify(tables: list[Table], model: Model | None, params: SysidParameters | None,
              names: list[str] | None) -> IdentificationResult:
    from samara_cli.sysid.model_file import default_model
    from samara_cli.sysid.prepare import prepare_records

    model = model or default_model()
    params = params or SysidParameters()
    if params.time_ranges is not None:
        tables = in_time_range(tables, params.time_ranges, model.time, names)
    prep = prepare_records(tables, model, params.dt_s, params.max_gap, params.min_record_samples,
                           params.derivative, params.fourier_cutoff_hz, names, bridge=params.bridge_revolutions)
    # freed memory kept in the process unless the identification forks (see .heap): only the
    # time-domain fits of records of FORK_SAMPLES samples and more do
    forks = params.method != "frequency" and will_fork(sum(r.n for r in prep.records))
    with kept_heap(not forks):
        return _identify_prepared(prep, model, params)


def _identify_prepared(prep: Prepared, model: Model, params: SysidParameters) -> IdentificationResult:
    """:func:`_identify` from the prepared records."""
    records = prep.records
    warnings = (list(prep.warnings) + quiet_tail_warnings(records, model, prep.info.tables)
                + turn_share_warnings(records, model, prep.info.tables))
    dt = prep.info.dt_s
    model = prep.model or model          # the model file's constants evaluated over the records
    if model.initial_state != "estimate" and (params.segment_s != 0 or params.start_segment_samples):
        if params.segment_s or params.start_segment_samples:
            warnings.append(f"initial_state = {model.initial_state!r} fixes each record's initial state: output "
                            "error on whole records (shooting segments ignored)")
        params = replace(params, segment_s=0.0, start_segment_samples=None)
    structure, est_model = structure_step(records, model, params)
    ee = equation_error_step(records, est_model, params, warnings)
    oe: OutputErrorResult | Skipped
    simulation: Simulation | None = None
    fd: FrequencyDomain | None = None
    if est_model.is_state_space:
        sim = simulation_setup(records, est_model, params, dt, ee)
        if params.method != "frequency":
            # (on long records the equation-error model's fits and analysis, which output error
            # does not use, in a forked child while output error runs: :mod:`.forked`)
            oe, ee_result = both(lambda: output_error_step(records, est_model, params, dt, ee, sim, warnings),
                                 lambda: equation_error_analysis(records, est_model, params, dt, ee, sim),
                                 fork=sum(r.n for r in records) >= FORK_SAMPLES)
        else:
            ee_result = equation_error_analysis(records, est_model, params, dt, ee, sim)
            oe = Skipped("method 'frequency': the frequency-domain estimates (frequency_domain) instead")
        ee_result = replace(ee_result, calibrated=False, calibration=EE_UNCALIBRATED)
        if params.method in ("frequency", "both"):
            fd = frequency_domain_step(records, est_model, params, sim, warnings)
        simulation = Simulation(input_hold=sim.meas.hold, equation_error_segment_samples=sim.segment_ee,
                                response_horizon_s=sim.horizon)
    else:
        ee_result = equation_error_result(ee, Fits(response=ee.response_fits or None), None)
        oe = Skipped("the model has no states (regression equations only)")
        if params.method != "time":
            warnings.append("the frequency-domain estimates need a state model: not run (regression equations only)")
    for block, label in ((ee_result, "equation error"), (oe, "output error")):
        if isinstance(block, Skipped) or not block.poorly_identified:
            continue
        warnings.append(f"{label}: poorly identified (corrected s.e. over {100 * params.poor_rel_se:.0f} % "
                        f"of the estimate): {', '.join(block.poorly_identified)}")
    summary = Summary(
        records=len(records), samples=int(sum(r.n for r in records)), dt_s=dt,
        parameters=len(est_model.parameters),
        equation_error_r2={k: v.r2 for k, v in ee.equations.items()},
        output_error="skipped" if isinstance(oe, Skipped) else "done",
        converged=None if isinstance(oe, Skipped) else oe.solver.converged,
        iterations=None if isinstance(oe, Skipped) else oe.solver.iterations,
        warnings=len(warnings))
    return IdentificationResult(
        schema_version=SCHEMA_VERSION, stage="sysid", model=replace(est_model, path="", source={}),
        options=params, parameter_order=tuple(est_model.parameters), data=prep.info, structure=structure,
        equation_error=ee_result, output_error=oe, simulation=simulation, summary=summary,
        warnings=tuple(warnings), frequency_domain=fd)
