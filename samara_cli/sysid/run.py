"""The sysid stage: tables + model file -> the content of ``model.json`` (pure, no I/O).

Order of work: records on a uniform grid and smoothed derivatives (:mod:`.prepare`);
modified stepwise regression per equation, reported beside the model file's structure
(:mod:`.stepwise`); equation error per equation (:mod:`.equation_error`); for a state model,
output error started from the equation-error estimates (:mod:`.output_error`); then, for
each method, fits, eigenvalues, transmission zeros and step/impulse responses
(:mod:`.analysis`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samara_cli.errors import IdentificationError
from samara_cli.table import jsonable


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
    fourier_cutoff_hz : float or None
        Cutoff of the Fourier method, Hz (default a quarter of the sampling rate).
    dt_s : float or None
        Uniform grid interval, s (default the median sample interval).
    max_gap : float
        Time step, in median steps, above which a record is split.
    min_record_samples : int
        Shorter records are not used.
    output_error : bool
        Run output error (state models only).
    input_hold : {"linear", "zoh"}
        Inputs between samples for output error and simulation: linear (first-order hold, the
        default: per-revolution θ0 values are averages over a revolution, and the grid is
        linearly interpolated) or held (zero-order hold: inputs applied as steps at the samples).
    segment_s : float or None
        Output-error shooting segment length, s; None chooses it from the equation-error
        model's fastest unstable mode and ``max_growth`` (whole records when stable);
        0 forces whole records.
    max_growth : float
        Largest growth of an unstable mode over one segment (automatic segments).
    max_iterations : int
        Output-error iteration limit.
    tolerance : float
        Output-error convergence: step below this many standard deviations.
    noise_covariance : {"diagonal", "full"}
        Output-error residual covariance form.
    response_horizon_s : float or None
        Step/impulse response length, s (default the longest record).
    response_points : int
    """

    stepwise: bool = True
    f_enter: float = 20.0
    f_remove: float = 20.0
    use_stepwise_structure: bool = False
    derivative: str = "savgol5"
    fourier_cutoff_hz: float | None = None
    dt_s: float | None = None
    max_gap: float = 3.0
    min_record_samples: int = 10
    output_error: bool = True
    input_hold: str = "linear"
    segment_s: float | None = None
    max_growth: float = 10.0
    max_iterations: int = 50
    tolerance: float = 1e-3
    noise_covariance: str = "diagonal"
    response_horizon_s: float | None = None
    response_points: int = 201

    def __post_init__(self):
        if self.derivative not in ("savgol5", "fourier"):
            raise ValueError("derivative must be 'savgol5' or 'fourier'")
        if self.input_hold not in ("linear", "zoh"):
            raise ValueError("input_hold must be 'linear' or 'zoh'")
        if self.noise_covariance not in ("diagonal", "full"):
            raise ValueError("noise_covariance must be 'diagonal' or 'full'")
        if self.f_enter <= 0 or self.f_remove <= 0 or self.f_remove > self.f_enter:
            raise ValueError("need 0 < f_remove <= f_enter")


def _param_entry(name, term, eq_name, est, se, sec) -> dict:
    return {"estimate": float(est), "se": float(se), "se_corrected": float(sec), "equation": eq_name,
            "regressor": term.regressor, "scale": term.scale}


def _analysis(A, B, C, D, model, horizon, points) -> dict:
    from samara_cli.sysid.analysis import modes, responses, zeros_per_output

    outs = [o.name for o in model.outputs]
    return {"A": A, "B": B, "C": C, "D": D,
            "eigenvalues": modes(A),
            "zeros": zeros_per_output(A, B, C, D, outs, list(model.inputs)),
            "responses": responses(A, B, C, D, horizon, points, outs, list(model.inputs))}


def _fits_x(records, model, outputs_hat) -> dict:
    from samara_cli.sysid.analysis import fit_metrics

    out = {}
    for j, o in enumerate(model.outputs):
        z = np.concatenate([r.outputs[o.name] for r in records])
        zh = np.concatenate([y[:, j] for y in outputs_hat])
        out[o.name] = fit_metrics(z, zh) if np.all(np.isfinite(zh)) else {
            "r2": None, "nrmse": None, "theil": None, "rms_error": None, "n": int(len(z)),
            "note": "the simulation overflows (unstable over a segment)"}
    return out


def _fits_xdot(records, model, A, B, bias) -> dict:
    from samara_cli.sysid.analysis import fit_metrics

    out = {}
    for i, s in enumerate(model.states):
        z = np.concatenate([r.derivatives[s] for r in records])
        zh = np.concatenate([
            np.column_stack([r.values[v] for v in model.states]) @ A[i]
            + (np.column_stack([r.values[v] for v in model.inputs]) @ B[i] if model.inputs else 0.0)
            + bias[k, i] for k, r in enumerate(records)])
        out[s] = fit_metrics(z, zh)
    return out


def identify(tables: list, model=None, params: SysidParameters | None = None,
             names: list[str] | None = None) -> dict:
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
    dict
        The content of ``model.json`` (DESIGN.md §3.2), plain JSON types. Keys:
        ``stage``, ``model`` (structure estimated), ``parameters`` (these settings),
        ``parameter_order``, ``data`` (preparation method, records), ``structure``
        (stepwise beside the model file's), ``equation_error``, ``output_error`` (or a
        ``skipped`` reason), ``summary`` (a few headline numbers), ``warnings``.

    Raises
    ------
    IdentificationError
        Ill-posed data: too few samples, a regressor without excitation, dependent regressors.
    InputError
        A table lacks a column of the model.
    """
    from samara_cli.sysid.equation_error import bias_name, equation_error, stepwise_structure
    from samara_cli.sysid.model import default_model
    from samara_cli.sysid.prepare import prepare_records

    model = model or default_model()
    params = params or SysidParameters()
    records, prep = prepare_records(tables, model, params.dt_s, params.max_gap, params.min_record_samples,
                                    params.derivative, params.fourier_cutoff_hz, names)
    warnings = list(prep.pop("warnings"))
    dt = prep["dt_s"]
    nrec = len(records)

    # -- structure: stepwise beside the model file's ---------------------------------------
    structure = None
    est_model = model
    if params.stepwise:
        sw = stepwise_structure(records, model, params.f_enter, params.f_remove)
        eqs = {}
        for e in model.equations:
            if e.name not in sw:
                continue
            r = sw[e.name]
            mine = [t.regressor for t in e.estimated_terms]
            eqs[e.name] = {"model": mine, "stepwise": list(r.selected),
                           "agrees": sorted(mine) == sorted(r.selected),
                           "added": [x for x in r.selected if x not in mine],
                           "dropped": [x for x in mine if x not in r.selected],
                           "candidates": list(e.candidates), "partial_f": r.partial_f,
                           "r2": r.r2, "pse": r.pse, "steps": r.steps, "reason": r.reason}
        structure = {"f_enter": params.f_enter, "f_remove": params.f_remove,
                     "estimated": "stepwise" if params.use_stepwise_structure else "model",
                     "equations": eqs}
        if params.use_stepwise_structure:
            est_model = model.with_structure({k: list(v.selected) for k, v in sw.items()})

    # -- equation error --------------------------------------------------------------------
    ee = equation_error(records, est_model)
    ee_params, ee_eqs = {}, {}
    start: dict[str, float] = {}
    n = len(est_model.states)
    ee_bias = np.zeros((nrec, n))
    for est in ee:
        e, res, d = est.equation, est.result, est.design
        se, sec = res.se, res.se_colored
        for k, t in enumerate(e.estimated_terms):
            ee_params[t.name] = _param_entry(t.name, t, e.name, res.theta[k], se[k], sec[k])
            start[t.name] = float(res.theta[k])
        biases = []
        if e.bias:
            for r in range(nrec):
                k = d.names.index(bias_name(e, r))
                biases.append({"record": records[r].name, "estimate": float(res.theta[k]),
                               "se": float(se[k]), "se_corrected": float(sec[k])})
                if e.kind == "state":
                    ee_bias[r, est_model.states.index(e.lhs)] = res.theta[k]
        ee_eqs[e.name] = {"lhs": e.lhs, "kind": e.kind, "r2": res.r2, "s2": res.s2,
                          "fit_error": res.fit_error, "press": res.press, "pse": res.pse,
                          "n": res.n, "p": res.p, "condition": res.condition, "biases": biases}
        if res.condition > 1e8:
            warnings.append(f"equation {e.name}: regressors nearly dependent (condition {res.condition:.3g});"
                            f" estimates of {', '.join(t.name for t in e.estimated_terms)} are poorly determined")
    equation_error_out: dict = {"method": "ordinary least squares per equation (SVD pseudo-inverse); "
                                "colored-residual covariance by Morelli's double sum (FFT)",
                                "parameters": ee_params, "equations": ee_eqs}
    response_fits = {}
    from samara_cli.sysid.analysis import fit_metrics
    for est in ee:
        if est.equation.kind == "response":
            response_fits[est.equation.name] = fit_metrics(est.design.lhs, est.fitted)
    equation_error_out["fits"] = {"response": response_fits} if response_fits else {}

    result: dict = {"stage": "sysid", "model": est_model.to_dict(), "parameters": params,
                    "parameter_order": list(est_model.parameters), "data": prep,
                    "structure": structure, "equation_error": equation_error_out}

    # -- state models: EE analysis, then output error ---------------------------------------
    if est_model.is_state_space:
        from samara_cli.sysid.output_error import output_error, predict, segment_length
        from samara_cli.sysid.statespace import structure as ss_structure

        st = ss_structure(est_model)
        missing = [k for k in st.names if k not in start]
        for o in est_model.outputs:
            for t in o.terms:
                if t.estimated and t.name in missing:
                    start[t.name] = t.start if t.start is not None else 1.0
        th_ee = np.array([start[k] for k in st.names])
        A, B, C, D = st.matrices(th_ee)
        horizon = params.response_horizon_s or max(r.t[-1] - r.t[0] for r in records)
        ins = [np.column_stack([r.values[v] for v in est_model.inputs]) if est_model.inputs
               else np.zeros((r.n, 0)) for r in records]
        outs = [np.column_stack([r.outputs[o.name] for o in est_model.outputs]) for r in records]
        if params.segment_s is not None:
            seg = int(round(params.segment_s / dt)) if params.segment_s > 0 else None
        else:
            seg = segment_length(A, dt, params.max_growth, max(10, 2 * n))
        _, yhat_ee = predict(st, dt, ins, outs, th_ee, ee_bias, None, seg, hold=params.input_hold)
        equation_error_out["fits"].update({"xdot": _fits_xdot(records, est_model, A, B, ee_bias),
                                           "x": _fits_x(records, est_model, yhat_ee)})
        equation_error_out.update(_analysis(A, B, C, D, est_model, horizon, params.response_points))
        if not params.output_error:
            result["output_error"] = {"skipped": "disabled (--no-output-error)"}
        else:
            try:
                oe = output_error(st, dt, ins, outs, th_ee, ee_bias, None, seg, params.max_iterations,
                                  params.tolerance, params.noise_covariance, hold=params.input_hold)
            except IdentificationError as exc:
                warnings.append(exc.message)
                result["output_error"] = {"skipped": exc.message}
            else:
                result["output_error"] = _oe_out(oe, st, est_model, records, dt, seg, horizon, params)
                warnings.extend(oe.warnings)
    else:
        result["output_error"] = {"skipped": "the model has no states (regression equations only)"}
    result["warnings"] = warnings
    oe_doc = result["output_error"]
    result["summary"] = {
        "records": nrec, "samples": int(sum(r.n for r in records)), "dt_s": dt,
        "parameters": len(est_model.parameters),
        "equation_error_r2": {k: v["r2"] for k, v in ee_eqs.items()},
        "output_error": "skipped" if "skipped" in oe_doc else "done",
        "converged": oe_doc["solver"]["converged"] if "solver" in oe_doc else None,
        "iterations": oe_doc["solver"]["iterations"] if "solver" in oe_doc else None,
        "warnings": len(warnings),
    }
    return jsonable(result)


def _oe_out(oe, st, model, records, dt, seg, horizon, params) -> dict:
    K = oe.n_structural
    se, sec = oe.se, oe.se_colored
    terms = {t.name: (e.name, t) for e in model.equations for t in e.estimated_terms}
    terms.update({t.name: (f"output {o.name}", t) for o in model.outputs for t in o.terms if t.estimated})
    pars = {}
    for k, name in enumerate(st.names):
        eq_name, t = terms[name]
        pars[name] = _param_entry(name, t, eq_name, oe.theta[k], se[k], sec[k])
    biases = []
    for k in range(K, len(oe.names)):
        name = oe.names[k]
        var, r = name.rsplit("@", 1)
        biases.append({"name": name, "record": records[int(r)].name, "variable": var,
                       "estimate": float(oe.theta[k]), "se": float(se[k]), "se_corrected": float(sec[k])})
    A, B, C, D = st.matrices(oe.theta[:K])
    segs = [{"record": records[r].name, "t_start_s": float(records[r].t[a]), "t_end_s": float(records[r].t[b - 1]),
             "n": b - a, "x0": {s: float(v) for s, v in zip(model.states, oe.x0[i], strict=True)}}
            for i, (r, a, b) in enumerate(oe.segments)]
    out = {
        "method": "maximum likelihood output error, residual covariance re-estimated each iteration; "
                  "Levenberg-Marquardt with analytic sensitivities; exact discretisation, input "
                  + ("linear between samples (first-order hold)" if params.input_hold == "linear"
                     else "held over each step (zero-order hold)"),
        "parameters": pars, "biases": biases,
        "noise_covariance": oe.R,
        "fits": {"x": _fits_x(records, model, oe.outputs),
                 "xdot": _fits_xdot(records, model, A, B, oe.bias)},
        "solver": {"iterations": oe.iterations, "cost": oe.cost, "cost_history": oe.cost_history,
                   "converged": oe.converged, "reason": oe.reason,
                   "noise_covariance": params.noise_covariance, "input_hold": params.input_hold,
                   "shooting": ("whole records, one initial state each" if seg is None else
                                f"multiple shooting without continuity constraints: records cut into segments of "
                                f"about {seg} samples ({seg * dt:.3g} s), each with its own initial state"),
                   "segment_samples": seg, "segments": segs},
    }
    out.update(_analysis(A, B, C, D, model, horizon, params.response_points))
    return out
