"""Leave-one-out cross-validation over a campaign (pure): are the error bounds honest across
flights, not only within one?

For n flights (tables), fold i identifies on every flight but i — the identification
``samara sysid`` does (:func:`samara_cli.sysid.identify`), with the model file's structure and
the options stored in the model given — and predicts flight i with that model held fixed
(:func:`samara_cli.sysid.validate.validate_records`: per record only the biases, and the
initial state where the model file estimates it). The pooled identification on all n flights
gives each parameter's corrected standard error σ̂ (colored-residual corrected Cramér–Rao
bound for output error, Morelli's corrected least-squares bound for equation error).

Per structural parameter (the biases, nuisance per flight, are left out): the jackknife
standard error s_J = √((n−1)/n · Σᵢ (θ₍ᵢ₎ − θ̄)²) (:func:`~samara_cli.sysid.validate_stats.jackknife_se`;
the folds share n−2 flights, so their raw spread understates the scatter by the factor n−1
that the formula restores) against σ̂: the ratio s_J/σ̂. When σ̂ is honest, (n−1)·s_J²/σ² is
about χ²(n−1), so the ratio lies inside the two-sided ``confidence`` interval
√(χ²(n−1)/(n−1)) (:func:`~samara_cli.sysid.validate_stats.ratio_band`) for all but a fraction
1 − confidence of the parameters. A parameter above the band is **optimistic** (its bound
understates the flight-to-flight scatter: unmodelled flight-to-flight variation, residual
colour the correction missed, a structure error), below it **conservative**. The campaign's
bounds are called optimistic across flights when the largest ratio exceeds the Bonferroni
limit over the p parameters (a false alarm at most 1 − confidence of the time for honest
bounds, whatever the correlation between the parameters) or the geometric mean of the ratios
exceeds the band (about (1 − confidence)/2: a mean of ratios scatters no more than one
ratio), else honest across flights (:func:`jackknife_summary`).

The interval is wide for few flights (n = 2: one degree of freedom, 0.03–2.24 at 95 %; n = 5:
0.35–1.67; n = 10: 0.55–1.45): with a handful of flights only a gross failure shows.

References
----------
Efron, B. and Tibshirani, R. J., *An Introduction to the Bootstrap*, Chapman & Hall, 1993,
ch. 11 (the jackknife estimate of standard error).
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §9.5 (model
validation on data not used for identification).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from samara_cli.errors import IdentificationError
from samara_cli.sysid.estimates import MethodResult
from samara_cli.sysid.result import IdentificationResult
from samara_cli.sysid.validate import RecordSeries, bias_parameters, validate_records
from samara_cli.sysid.validate_result import CrossValidation, Fold, JackknifeParameter, ValidateOptions
from samara_cli.sysid.validate_stats import jackknife_se, ratio_band
from samara_cli.table import Table

__all__ = ["CrossValidated", "JackknifeSummary", "family_limit", "fold_parameters", "jackknife_summary",
           "leave_one_out"]


@dataclass(frozen=True)
class CrossValidated:
    """:func:`leave_one_out`: the result, and the series of each fold's predicted records
    (in fold order; for figures)."""

    result: CrossValidation
    series: tuple[RecordSeries, ...]


def _method(res: IdentificationResult, name: str) -> MethodResult | None:
    return res.oe if name == "output error" else res.ee


def fold_parameters(result: IdentificationResult) -> tuple[str, ...]:
    """The parameters compared across folds: the structural parameters of the model (Table 2's
    rows, :attr:`IdentificationResult.parameter_order`) that are not biases."""
    biases = set(bias_parameters(result.model))
    return tuple(k for k in result.parameter_order if k not in biases)


def family_limit(n: int, p: int, confidence: float = 0.95) -> float:
    """Bonferroni limit of the largest of p ratios s_J/σ: √(χ²_{1−(1−c)/p}(n−1)/(n−1)).

    When every bound is honest, the largest ratio exceeds it with probability at most
    1 − confidence whatever the correlation between the parameters (Bonferroni)."""
    from scipy.stats import chi2

    k = n - 1
    return float(np.sqrt(chi2.ppf(1.0 - (1.0 - confidence) / max(p, 1), k) / k))


@dataclass(frozen=True)
class JackknifeSummary:
    """:func:`jackknife_summary`."""

    parameters: dict[str, JackknifeParameter]
    band: tuple[float, float]
    family_limit: float
    geometric_mean_ratio: float | None
    verdict: str
    reason: str


def jackknife_summary(names: Sequence[str], pooled: MethodResult, folds: np.ndarray,
                      confidence: float = 0.95) -> JackknifeSummary:
    """Per parameter s_J, θ̄, the jackknife bias and s_J/σ̂ with its verdict; the campaign's verdict.

    Parameters
    ----------
    names : list of str
        Parameters (columns of ``folds``).
    pooled : MethodResult
        The identification on all n flights (estimates and corrected standard errors).
    folds : ndarray (n, p)
        θ₍ᵢ₎ (NaN: the fold failed).
    confidence : float

    Notes
    -----
    The campaign's bounds are **optimistic across flights** when the largest ratio exceeds
    the Bonferroni limit :func:`family_limit` or the geometric mean of the ratios exceeds the
    band's upper limit (false alarms for honest bounds: at most 1 − confidence for the first,
    whatever the correlation, about (1 − confidence)/2 for the second, since a mean of ratios
    scatters no more than one ratio); else **honest across flights**. Per parameter, the band at ``confidence`` marks each ratio (at 95 %, one honest
    parameter in 40 is marked optimistic by chance).
    """
    n = folds.shape[0]
    lo, hi = ratio_band(n, confidence)
    sj = jackknife_se(folds)
    out: dict[str, JackknifeParameter] = {}
    for k, name in enumerate(names):
        pe = pooled.parameters[name]
        col = folds[:, k]
        ok = bool(np.all(np.isfinite(col)))
        mean = float(col.mean()) if ok else None
        s = float(sj[k]) if np.isfinite(sj[k]) else None
        sec = pe.se_corrected
        ratio = s / sec if s is not None and sec is not None and sec > 0 else None
        verdict = ("undetermined" if ratio is None else "optimistic" if ratio > hi
                   else "conservative" if ratio < lo else "honest")
        out[name] = JackknifeParameter(
            pooled=float(pe.estimate), pooled_se=pe.se, pooled_se_corrected=sec, fold_mean=mean, jackknife_se=s,
            jackknife_bias=(n - 1) * (mean - float(pe.estimate)) if mean is not None else None, ratio=ratio,
            verdict=verdict)
    ratios = np.array([v.ratio for v in out.values() if v.ratio is not None], dtype=np.float64)
    p = len(ratios)
    limit = family_limit(n, p, confidence)
    if not p or not np.all(ratios > 0):
        return JackknifeSummary(out, (lo, hi), limit, None, "undetermined",
                                "no parameter has a positive jackknife and pooled standard error")
    gm = float(np.exp(np.mean(np.log(ratios))))
    worst_name = max((k for k, v in out.items() if v.ratio is not None), key=lambda k: float(out[k].ratio or 0.0))
    n_opt = sum(v.verdict == "optimistic" for v in out.values())
    n_con = sum(v.verdict == "conservative" for v in out.values())
    bad = float(ratios.max()) > limit or gm > hi
    verdict = "optimistic across flights" if bad else "honest across flights"
    reason = (f"largest s_J/σ̂ {ratios.max():.3g} ({worst_name}) {'>' if ratios.max() > limit else '<='} "
              f"{limit:.3g} (Bonferroni over {p}), geometric mean {gm:.3g} {'>' if gm > hi else '<='} {hi:.3g}; "
              f"per parameter ({confidence:.0%} band [{lo:.3g}, {hi:.3g}], χ² with {n - 1} degree(s) of freedom): "
              f"{n_opt} above, {n_con} below")
    return JackknifeSummary(out, (lo, hi), limit, gm, verdict, reason)


def leave_one_out(result: IdentificationResult, tables: Sequence[Table], names: Sequence[str] | None = None,
                  options: ValidateOptions | None = None, confidence: float = 0.95) -> CrossValidated:
    """Leave-one-out over ``tables`` with the structure and options of ``result`` (module docstring).

    Parameters
    ----------
    result : IdentificationResult
        A model file: its structure (``result.model``) and options (``result.options``) are
        used for every identification (stepwise regression is not rerun: the structure is
        held, and the structure check does not change estimates). Its own estimates are not
        used: the pooled identification is redone on ``tables``.
    tables : list of Table
        n ≥ 2 flights.
    names : list of str, optional
    options : ValidateOptions, optional
        Prediction metrics and verdict thresholds of each fold.
    confidence : float
        Of the ratio band.

    Raises
    ------
    IdentificationError
        Fewer than two flights, or the pooled identification fails.
    """
    from samara_cli.sysid.identify import identify

    tabs = list(tables)
    n = len(tabs)
    labels = list(names) if names is not None else [f"table {i}" for i in range(n)]
    if n < 2:
        raise IdentificationError("leave-one-out needs at least two flights")
    if not 0 < confidence < 1:
        raise ValueError("confidence must be in (0, 1)")
    o = options or ValidateOptions()
    params = replace(result.options, stepwise=False, use_stepwise_structure=False)
    ranges = params.time_ranges
    per_table = ranges is not None and len(ranges) > 1
    if per_table and len(ranges or ()) != n:
        raise IdentificationError(f"the model was identified with one time range per table on {len(ranges or ())} "
                                  f"tables: leave-one-out needs those tables, in their order (got {n})")
    pooled = identify(tabs, result.model, params, labels)
    method = "output error" if pooled.oe is not None else "equation error"
    pm = _method(pooled, method)
    assert pm is not None
    pars = tuple(k for k in fold_parameters(pooled) if k in pm.parameters)
    est = np.full((n, len(pars)), np.nan)
    folds: list[Fold] = []
    series: list[RecordSeries] = []
    for i in range(n):
        rest = [t for j, t in enumerate(tabs) if j != i]
        on = tuple(x for j, x in enumerate(labels) if j != i)
        # each fold keeps the time ranges of the tables it is identified on
        fold = replace(params, time_range_s=tuple(v for j, r in enumerate(ranges or ()) if j != i for v in r)) \
            if per_table else params
        try:
            res = identify(rest, result.model, fold, list(on))
            m = _method(res, method)
            if m is None:
                raise IdentificationError(f"{method} did not run ({res.oe_skipped})")
            val = validate_records(res, [tabs[i]], [labels[i]], o)
        except IdentificationError as e:
            folds.append(Fold(left_out=labels[i], identified_on=on, method=method, converged=None, estimates={},
                              predictions=(), error=str(e)))
            continue
        est[i] = [m.parameters[k].estimate for k in pars]
        conv = res.oe.solver.converged if res.oe is not None else None
        folds.append(Fold(left_out=labels[i], identified_on=on, method=method, converged=conv,
                          estimates={k: float(m.parameters[k].estimate) for k in pars},
                          predictions=val.result.records))
        series.extend(val.series)
    js = jackknife_summary(pars, pm, est, confidence)
    verdict, reason = js.verdict, js.reason
    failed = [f.left_out for f in folds if f.error is not None]
    if failed:
        verdict, reason = "undetermined", f"fold(s) without estimates: {', '.join(failed)}; " + reason
    outs = tuple(x.name for x in result.model.outputs)
    verdicts = {k: ("predicts" if not failed and all(r.outputs[k].verdict == "predicts"
                                                     for f in folds for r in f.predictions) else "does not")
                for k in outs}
    cv = CrossValidation(
        n=n, method=method, confidence=confidence, band=js.band,
        band_method="two-sided interval of s_J/σ with (n−1) s_J²/σ² ~ χ²(n−1)", parameters=js.parameters,
        family_limit=js.family_limit, geometric_mean_ratio=js.geometric_mean_ratio, verdict=verdict, reason=reason, folds=tuple(folds), pooled_on=tuple(labels),
        verdicts=verdicts)
    return CrossValidated(cv, tuple(series))
