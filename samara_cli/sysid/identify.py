"""The sysid stage: tables + model file -> the content of ``model.json`` (pure, no I/O).

Order of work: records and smoothed derivatives (:mod:`.prepare`: rows of averaged data
are consecutive intervals, others are resampled onto a uniform grid); modified stepwise
regression per equation, reported beside the model file's structure (:mod:`.stepwise`);
equation error per equation, on regressors matched to the smoothed derivative
(:mod:`.equation_error`); for a state model, output error (:mod:`.output_error`) started
from the equation-error estimates and from instrumental-variable estimates (the more likely
start goes on: with noisy regressors, as in a long log of quiet trim, equation error is
attenuated toward zero), with the measurement model of the model file (interval means,
differenced noise); then, for each method, fits, eigenvalues, transmission zeros and
step/impulse responses (:mod:`.analysis`). Everything runs with one BLAS thread
(:mod:`.blas`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samara_cli.errors import IdentificationError
from samara_cli.table import jsonable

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
        Time step, in median steps, above which a record is split (1.5: at every missing
        revolution). Larger values bridge short gaps with inserted unobserved intervals
        whose input is interpolated; measured on simulated flights with marker dropouts
        (benchmarks/bench_e2e.py, 30 flights) that biases output error -- the missing θ0
        and, for differenced outputs, the running-sum whitening across the inserted
        interval -- (multisine flight: X_u sd 1.77 with 3.0, 0.10 with 1.5; coverage of
        the well-excited parameters 0.67 -> 0.87), while a split costs little: the
        shooting segments have free initial states anyway.
    min_record_samples : int
        Shorter records are not used.
    output_error : bool
        Run output error (state models only).
    input_hold : {"auto", "zoh", "linear", "cubic", "parabolic", "quartic", "legendre"}
        Inputs between samples for output error and simulation. Point samples (model
        ``sampling = "sample"``): held (zero-order hold), linear between samples (first-order
        hold) or the cubic through the four nearest samples. Interval means (``"average"``,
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
        Output-error convergence: undamped Gauss–Newton step below this many standard deviations.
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
    min_record_samples: int = 10
    output_error: bool = True
    input_hold: str = "auto"
    segment_s: float | None = None
    max_growth: float = 10.0
    max_segment_samples: int = 256
    start_segment_samples: int | None = None
    iv_lags: int = 10
    max_iterations: int = 50
    tolerance: float = 1e-3
    noise_covariance: str = "diagonal"
    response_horizon_s: float | None = None
    response_points: int = 201
    poor_rel_se: float = 0.25

    def __post_init__(self):
        if self.derivative not in ("savgol5", "fourier"):
            raise ValueError("derivative must be 'savgol5' or 'fourier'")
        if self.ee_regressors not in ("matched", "raw"):
            raise ValueError("ee_regressors must be 'matched' or 'raw'")
        if self.input_hold not in ("auto", "zoh", "linear", "cubic", "parabolic", "quartic", "legendre"):
            raise ValueError("input_hold must be 'auto', 'zoh', 'linear', 'cubic', 'parabolic', 'quartic' or 'legendre'")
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


def _param_entry(name, term, eq_name, est, se, sec, poor_rel_se: float) -> dict:
    rel = float(sec) / abs(float(est)) if est != 0 else float("inf")
    return {"estimate": float(est), "se": float(se), "se_corrected": float(sec), "equation": eq_name,
            "regressor": term.regressor, "scale": term.scale, "relative_se": rel,
            "identified": "well" if rel <= poor_rel_se else "poorly"}


def poorly_identified(block: dict) -> list[str]:
    """Names of a method block's parameters marked poorly identified (model file order)."""
    return [k for k, v in (block.get("parameters") or {}).items() if v.get("identified") == "poorly"]


def _name_poorly_identified(result: dict, params: SysidParameters, warnings: list[str]) -> None:
    for method, label in (("equation_error", "equation error"), ("output_error", "output error")):
        block = result.get(method) or {}
        if "parameters" not in block:
            continue
        poor = poorly_identified(block)
        block["poorly_identified"] = poor
        if poor:
            warnings.append(f"{label}: poorly identified (corrected s.e. over {100 * params.poor_rel_se:.0f} % "
                            f"of the estimate): {', '.join(poor)}")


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


def _fits_xdot(records, model, A, B, bias, matched: bool = False) -> dict:
    """R² etc. of the smoothed derivative against the model's ẋ from the regressors used by
    equation error (matched window means, or the raw samples)."""
    from samara_cli.sysid.analysis import fit_metrics
    from samara_cli.sysid.equation_error import _reg

    out = {}
    for i, s in enumerate(model.states):
        z = np.concatenate([r.derivatives[s] for r in records])
        zh = np.concatenate([
            np.column_stack([_reg(r, v, matched) for v in model.states]) @ A[i]
            + (np.column_stack([_reg(r, v, matched) for v in model.inputs]) @ B[i] if model.inputs else 0.0)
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
    from samara_cli.sysid.blas import single_thread_blas

    with single_thread_blas():          # small products: BLAS threads only contend (see .blas)
        return _identify(tables, model, params, names)


def _identify(tables, model, params, names) -> dict:
    from samara_cli.sysid.equation_error import bias_name, equation_error, stepwise_structure
    from samara_cli.sysid.model_file import default_model
    from samara_cli.sysid.prepare import input_matrix, prepare_records

    model = model or default_model()
    params = params or SysidParameters()
    records, prep = prepare_records(tables, model, params.dt_s, params.max_gap, params.min_record_samples,
                                    params.derivative, params.fourier_cutoff_hz, names)
    warnings = list(prep.pop("warnings"))
    matched = params.ee_regressors == "matched"
    dt = prep["dt_s"]
    nrec = len(records)

    # -- structure: stepwise beside the model file's ---------------------------------------
    structure = None
    est_model = model
    if params.stepwise:
        sw = stepwise_structure(records, model, params.f_enter, params.f_remove, matched)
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
    ee = equation_error(records, est_model, matched)
    ee_params, ee_eqs = {}, {}
    start: dict[str, float] = {}
    n = len(est_model.states)
    ee_bias = np.zeros((nrec, n))
    for est in ee:
        e, res, d = est.equation, est.result, est.design
        se, sec = res.se, res.se_colored
        for k, t in enumerate(e.estimated_terms):
            ee_params[t.name] = _param_entry(t.name, t, e.name, res.theta[k], se[k], sec[k], params.poor_rel_se)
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
        from samara_cli.sysid.statespace import AVERAGE_HOLDS, POINT_HOLDS
        from samara_cli.sysid.statespace import structure as ss_structure

        st = ss_structure(est_model)
        missing = [k for k in st.names if k not in start]
        for o in est_model.outputs:
            for t in o.terms:
                if t.estimated and t.name in missing:
                    start[t.name] = t.start if t.start is not None else 1.0
        th_ee = np.array([start[k] for k in st.names])
        A, B, C, D = st.matrices(th_ee)
        horizon = params.response_horizon_s or min(max(r.t[-1] - r.t[0] for r in records), MAX_HORIZON_S)
        outs = [np.column_stack([r.outputs[o.name] for o in est_model.outputs]) for r in records]
        longest = max(r.n for r in records)
        auto = params.segment_s is None
        if not auto:
            seg = int(round(params.segment_s / dt)) if params.segment_s > 0 else None
        else:
            seg = min(segment_length(A, dt, params.max_growth, max(10, 2 * n)) or longest,
                      params.max_segment_samples)
        average = est_model.sampling == "average"
        with_moments = average and bool(est_model.inputs) and all(r.moments is not None for r in records)
        hold = (params.input_hold if params.input_hold != "auto" else
                ("legendre" if with_moments else "parabolic") if average else "linear")
        allowed = AVERAGE_HOLDS if average else POINT_HOLDS
        if hold not in allowed:
            raise IdentificationError(f"input hold {hold!r} does not apply to {'interval means' if average else 'point samples'}"
                                      f" (model sampling {est_model.sampling!r}; use one of {', '.join(allowed)})")
        differenced = [o.noise == "differenced" for o in est_model.outputs]
        meas = {"hold": hold, "average": average, "differenced": differenced}
        ins = [input_matrix(r, est_model, hold) for r in records]
        durations = [r.durations for r in records] if average else None
        _, yhat_ee = predict(st, dt, ins, outs, th_ee, ee_bias, None, seg, durations=durations, **meas)
        observed = [r.observed for r in records]
        equation_error_out["fits"].update({"xdot": _fits_xdot(records, est_model, A, B, ee_bias, matched),
                                           "x": _fits_x(records, est_model, yhat_ee)})
        equation_error_out.update(_analysis(A, B, C, D, est_model, horizon, params.response_points))
        if not params.output_error:
            result["output_error"] = {"skipped": "disabled (--no-output-error)"}
        else:
            from samara_cli.sysid.equation_error import instrumental_variables

            alt = []
            iv = instrumental_variables(records, est_model, params.iv_lags, matched) if params.iv_lags else None
            if iv is not None:
                th_iv = np.array([iv.get(k, start[k]) for k in st.names])
                b_iv = ee_bias.copy()
                for e in est_model.equations:
                    if e.kind == "state" and e.bias:
                        for r in range(nrec):
                            b_iv[r, est_model.states.index(e.lhs)] = iv[bias_name(e, r)]
                alt.append((th_iv, b_iv))
            try:
                oe = output_error(st, dt, ins, outs, th_ee, ee_bias, None,
                                  params.max_segment_samples if auto else seg, params.max_iterations,
                                  params.tolerance, params.noise_covariance, **meas,
                                  observed=observed, max_growth=params.max_growth if auto else None,
                                  start_segment_samples=params.start_segment_samples if seg is None or
                                  (params.start_segment_samples or 0) < seg else None,
                                  min_segment_samples=max(10, 2 * n), starts=alt,
                                  durations=durations)
            except IdentificationError as exc:
                warnings.append(exc.message)
                result["output_error"] = {"skipped": exc.message}
            else:
                result["output_error"] = _oe_out(oe, st, est_model, records, dt, horizon, params, meas)
                warnings.extend(oe.warnings)
    else:
        result["output_error"] = {"skipped": "the model has no states (regression equations only)"}
    _name_poorly_identified(result, params, warnings)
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


HOLD_TEXT = {
    (False, "zoh"): "point samples, input held over each step (zero-order hold)",
    (False, "linear"): "point samples, input linear between samples (first-order hold)",
    (False, "cubic"): "point samples, input cubic through the four nearest samples",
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


def _oe_out(oe, st, model, records, dt, horizon, params, meas) -> dict:
    K = oe.n_structural
    se, sec = oe.se, oe.se_colored
    terms = {t.name: (e.name, t) for e in model.equations for t in e.estimated_terms}
    terms.update({t.name: (f"output {o.name}", t) for o in model.outputs for t in o.terms if t.estimated})
    pars = {}
    for k, name in enumerate(st.names):
        eq_name, t = terms[name]
        pars[name] = _param_entry(name, t, eq_name, oe.theta[k], se[k], sec[k], params.poor_rel_se)
    biases = []
    for k in range(K, len(oe.names)):
        name = oe.names[k]
        var, r = name.rsplit("@", 1)
        biases.append({"name": name, "record": records[int(r)].name, "variable": var,
                       "estimate": float(oe.theta[k]), "se": float(se[k]), "se_corrected": float(sec[k])})
    A, B, C, D = st.matrices(oe.theta[:K])
    seg = oe.segment_samples
    segs = [{"record": records[r].name, "t_start_s": float(records[r].t[a]), "t_end_s": float(records[r].t[b - 1]),
             "n": b - a, "x0": {s: float(v) for s, v in zip(model.states, oe.x0[i], strict=True)},
             **({"x0_interval_start": {s: float(v) for s, v in zip(model.states, oe.x0_boundary[i], strict=True)}}
                if meas["average"] else {})}
            for i, (r, a, b) in enumerate(oe.segments)]
    out = {
        "method": "maximum likelihood output error, residual covariance re-estimated each iteration; "
                  "Levenberg-Marquardt with analytic sensitivities; exact discretisation; "
                  + HOLD_TEXT[(meas["average"], meas["hold"])]
                  + ("; differenced measurement noise of " + ", ".join(o.name for o, d in zip(model.outputs, meas["differenced"], strict=True) if d)
                     + " whitened by running sums" if any(meas["differenced"]) else ""),
        "parameters": pars, "biases": biases,
        "noise_covariance": oe.R,
        "fits": {"x": _fits_x(records, model, oe.outputs),
                 "xdot": _fits_xdot(records, model, A, B, oe.bias, params.ee_regressors == "matched")},
        "solver": {"iterations": oe.iterations, "cost": oe.cost, "cost_history": oe.cost_history,
                   "converged": oe.converged, "reason": oe.reason,
                   "noise_covariance": params.noise_covariance, "input_hold": meas["hold"],
                   "sampling": "average" if meas["average"] else "sample",
                   "differenced_outputs": [o.name for o, d in zip(model.outputs, meas["differenced"], strict=True) if d],
                   "shooting": ("whole records, one initial state each" if len(oe.segments) == len(records) else
                                f"multiple shooting without continuity constraints: records cut into segments of "
                                f"at most {seg} samples ({seg * dt:.3g} s), each with its own initial state"),
                   "segment_samples": seg, "segments": segs, "stages": oe.stages,
                   "residual_model": dict(oe.noise_model, method=oe.noise_model.get("method", "")
                                          + "; the corrected bounds use its autocovariance over all lags")},
    }
    out.update(_analysis(A, B, C, D, model, horizon, params.response_points))
    return out
