"""Equation error on parameters shared between equations: the equations stacked, each weighted
by its residual variance (iterated).

When a parameter appears in several equations (the Twin Otter's Cl and Cn derivatives in both
ṗ = ci3·L + ci4·N and ṙ = ci4·L + ci9·N, the side-force derivatives in β̇ and in the output
ay), the equations are one regression. Members: the state and response equations, and the
outputs with an estimated parameter shared with an equation (an output is an algebraic
equation on the measured states and inputs: z = y, regressors the measured values). The
connected groups of members (linked by shared names) are solved one at a time by weighted
least squares,

    θ̂ = argmin Σₑ ‖zₑ − Xₑ θ‖² / sₑ²,    sₑ² = ‖zₑ − Xₑ θ̂‖² / (N − pₑ),

iterated from sₑ² = var(zₑ) until the weights change by less than 1e-10 relative (pₑ the
parameters member e uses; one member alone is ordinary least squares exactly). Conventional
covariance (Σₑ XₑᵀXₑ/sₑ²)⁻¹; colored-residual covariance Morelli's sandwich with the
residuals' auto- and cross-correlations between the members over all lags, within records
(:func:`samara_cli.sysid.regression.colored_sandwich` on the weighted regressor rows).
Members that share nothing are solved as before (:func:`samara_cli.sysid.equation_error.equation_error`).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.1 (least
squares), §5.5 (colored residuals), §6.1 (weighted least squares with estimated weights).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.equation_error import bias_name, design, regressor_values, term_column
from samara_cli.sysid.model_types import Equation, Model, Output, Term
from samara_cli.sysid.regression import check_regressors, colored_sandwich

if TYPE_CHECKING:
    from samara_cli.sysid.ee_step import EquationErrorStep
    from samara_cli.sysid.options import SysidParameters
    from samara_cli.sysid.prepare import Record

FloatArray = npt.NDArray[np.float64]

#: weights converged when no residual variance changes by more than this (relative)
WEIGHT_RTOL = 1e-10
MAX_PASSES = 100


@dataclass(frozen=True)
class Member:
    """One equation of a stacked group: ``name`` (equation name, or ``output <name>``),
    ``kind`` (``state``, ``response`` or ``output``), left side z (N,), model left side
    without the fixed terms, the columns it uses in the group's X, and its X (N, P)."""

    name: str
    kind: str
    lhs_name: str
    lhs: FloatArray
    z: FloatArray
    X: FloatArray
    uses: tuple[int, ...]
    bias_names: tuple[str, ...]


@dataclass(frozen=True)
class StackedResult:
    """Weighted least squares of one group."""

    names: tuple[str, ...]
    members: tuple[Member, ...]
    theta: FloatArray
    cov: FloatArray
    cov_colored: FloatArray
    s2: FloatArray
    residuals: tuple[FloatArray, ...]
    press: FloatArray
    condition: float
    passes: int


def _estimated(ts: Sequence[Term]) -> set[str]:
    return {t.name for t in ts if t.estimated}


def shared_groups(model: Model) -> list[list[Equation | Output]]:
    """Connected groups (≥ 2 members) of equations and outputs linked by shared parameters."""
    members: list[Equation | Output] = [e for e in model.equations if e.estimated_terms]
    members += [o for o in model.outputs if _estimated(o.terms)]
    sets = [_estimated(m.terms) for m in members]
    parent = list(range(len(members)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(members)):
        for j in range(i):
            if sets[i] & sets[j]:
                parent[find(i)] = find(j)
    groups: dict[int, list[Equation | Output]] = {}
    for i, m in enumerate(members):
        groups.setdefault(find(i), []).append(m)
    return [g for g in groups.values() if len(g) > 1]


def _member(m: Equation | Output, records: Sequence[Record], matched: bool, order: list[str]
            ) -> tuple[Member, dict[str, FloatArray]]:
    """One member without its X, and its columns by parameter name (its biases are appended
    to the group's ``order``)."""
    N = sum(r.n for r in records)
    cols: dict[str, FloatArray]
    if isinstance(m, Equation):
        d = design(m, records, matched=matched)
        cols = {nm: d.X[:, k] for k, nm in enumerate(d.names)}
        name, kind, lhs_name, lhs, z = m.name, m.kind, m.lhs, d.lhs, d.z
        biases = tuple(d.names[d.n_terms:])
    else:
        lhs = np.concatenate([r.outputs[m.name] for r in records])
        fixed = np.zeros(N)
        cols = {}
        for t in m.terms:
            col = term_column(t, records, False, fixed=not t.estimated)
            if t.estimated:
                cols[t.name] = cols[t.name] + col if t.name in cols else col
            else:
                fixed += col
        edges = np.cumsum([0] + [r.n for r in records])
        bl = []
        if m.bias:
            for k in range(len(records)):
                ind = np.zeros(N)
                ind[edges[k]:edges[k + 1]] = 1.0
                cols[f"bias_y_{m.name}@{k}"] = ind
                bl.append(f"bias_y_{m.name}@{k}")
        name, kind, lhs_name, z, biases = f"output {m.name}", "output", m.column, lhs - fixed, tuple(bl)
    for b in biases:
        order.append(b)
    return Member(name, kind, lhs_name, lhs, z, np.zeros((N, 0)), tuple(order.index(nm) for nm in cols), biases), cols


def stacked_least_squares(group: Sequence[Equation | Output], records: Sequence[Record], model: Model,
                          matched: bool) -> StackedResult:
    """Weighted least squares of one group (module docstring)."""
    order = [p for p in model.parameters if any(p in _estimated(m.terms) for m in group)]
    built = [_member(m, records, matched, order) for m in group]
    N = sum(r.n for r in records)
    P = len(order)
    members = []
    for mem, cols in built:
        X = np.zeros((N, P))
        for nm, col in cols.items():
            X[:, order.index(nm)] = col
        members.append(Member(mem.name, mem.kind, mem.lhs_name, mem.lhs, mem.z, X, mem.uses, mem.bias_names))
    where = "equations " + ", ".join(m.name for m in members) + " (shared parameters)"
    s2 = np.array([max(float(np.var(m.z)), 1e-300) for m in members])
    p_e = np.array([len(m.uses) for m in members])
    if N <= int(p_e.max()):
        raise IdentificationError(f"{where}: {N} samples for {int(p_e.max())} parameters: too few samples")
    passes = 0
    for passes in range(1, MAX_PASSES + 1):  # noqa: B007 (reported)
        w = 1.0 / np.sqrt(s2)
        Xw = np.concatenate([m.X * wi for m, wi in zip(members, w, strict=True)])
        zw = np.concatenate([m.z * wi for m, wi in zip(members, w, strict=True)])
        if passes == 1:
            check_regressors(Xw, order, where)
        norms = np.linalg.norm(Xw, axis=0)
        safe = np.where(norms > 0, norms, 1.0)
        U, sv, Vt = np.linalg.svd(Xw / safe, full_matrices=False)
        theta = (Vt.T @ ((U.T @ zw) / sv)) / safe
        res = [m.z - m.X @ theta for m in members]
        new = np.array([max(float(v @ v) / (N - pe), 1e-300) for v, pe in zip(res, p_e, strict=True)])
        done = np.max(np.abs(new / s2 - 1.0)) < WEIGHT_RTOL
        s2 = new
        if done:
            break
    w = 1.0 / np.sqrt(s2)
    Xw = np.concatenate([m.X * wi for m, wi in zip(members, w, strict=True)])
    norms = np.linalg.norm(Xw, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    U, sv, Vt = np.linalg.svd(Xw / safe, full_matrices=False)
    theta = (Vt.T @ ((U.T @ np.concatenate([m.z * wi for m, wi in zip(members, w, strict=True)])) / sv)) / safe
    cov = ((Vt.T / sv**2) @ Vt) / np.outer(safe, safe)
    res = [m.z - m.X @ theta for m in members]
    edges = np.cumsum([0] + [r.n for r in records])
    # colored residuals: rows W(i) = [X_e(i) / s_e²]_e (E, P), residuals v(i) = [v_e(i)]_e
    Wrows = np.stack([m.X / s for m, s in zip(members, s2, strict=True)], axis=1)      # (N, E, P)
    Vrows = np.stack(res, axis=1)                                                       # (N, E)
    mid = colored_sandwich([Wrows[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)],
                           [Vrows[a:b] for a, b in zip(edges[:-1], edges[1:], strict=True)], N)
    cov_c = cov @ mid @ cov
    h = np.einsum("ij,ij->i", U, U).reshape(len(members), N)
    press = np.array([float(np.sum((v / np.where(hh < 1.0, 1.0 - hh, np.inf)) ** 2))
                      for v, hh in zip(res, h, strict=True)])
    return StackedResult(tuple(order), tuple(members), theta, 0.5 * (cov + cov.T), 0.5 * (cov_c + cov_c.T), s2,
                         tuple(res), press, float(sv[0] / sv[-1]), passes)


def stacked_equation_error_step(records: list[Record], model: Model, params: SysidParameters,
                                warnings: list[str]) -> EquationErrorStep:
    """The equation-error step of :func:`samara_cli.sysid.identify.identify` for a model whose
    equations share parameters: the shared groups stacked (:func:`stacked_least_squares`), the
    other equations by ordinary least squares as before."""
    from samara_cli.sysid.analysis import fit_metrics
    from samara_cli.sysid.assemble import bias_entry, block_diagonal, parameter_entry
    from samara_cli.sysid.ee_step import EquationErrorStep
    from samara_cli.sysid.ee_step import finite_or_none as _opt
    from samara_cli.sysid.equation_error import EquationEstimate, equation_error
    from samara_cli.sysid.result import EquationStats, ParameterEstimate

    matched = params.ee_regressors == "matched"
    groups = shared_groups(model)
    in_group = {id(m) for g in groups for m in g}
    single = replace(model, equations=tuple(e for e in model.equations if id(e) not in in_group))
    singles: list[EquationEstimate] = equation_error(records, single, matched)
    pars: dict[str, ParameterEstimate] = {}
    eqs: dict[str, EquationStats] = {}
    start: dict[str, float] = {}
    bias = np.zeros((len(records), len(model.states)))
    cnames: list[str] = []
    cov_blocks, covc_blocks = [], []
    term_of = {t.name: (e.name, t) for e in model.equations for t in e.estimated_terms}
    for o in model.outputs:
        for t in o.terms:
            if t.estimated:
                term_of.setdefault(t.name, (f"output {o.name}", t))
    for est in singles:
        e, res, d = est.equation, est.result, est.design
        for k, name in enumerate(d.names[:d.n_terms]):
            pars[name] = parameter_entry(term_of[name][1], e.name, res.theta[k], res.se[k], res.se_colored[k],
                                         params.poor_rel_se)
            start[name] = float(res.theta[k])
        biases = []
        if e.bias:
            for r in range(len(records)):
                k = d.names.index(bias_name(e, r))
                biases.append(bias_entry(d.names[k], records[r].name, res.theta[k], res.se[k], res.se_colored[k]))
                if e.kind == "state":
                    bias[r, model.states.index(e.lhs)] = res.theta[k]
        eqs[e.name] = EquationStats(lhs=e.lhs, kind=e.kind, r2=_opt(res.r2), s2=_opt(res.s2),
                                    fit_error=_opt(res.fit_error), press=_opt(res.press), pse=_opt(res.pse),
                                    n=int(res.n), p=int(res.p), condition=_opt(res.condition), biases=tuple(biases))
        cnames += list(d.names)
        cov_blocks.append(np.asarray(res.cov, dtype=np.float64))
        covc_blocks.append(np.asarray(res.cov_colored, dtype=np.float64))
    for g in groups:
        sr = stacked_least_squares(g, records, model, matched)
        se = np.sqrt(np.maximum(np.diag(sr.cov), 0.0))
        sec = np.sqrt(np.maximum(np.diag(sr.cov_colored), 0.0))
        joined = ", ".join(m.name for m in sr.members)
        for k, name in enumerate(sr.names):
            if name in term_of:
                pars[name] = parameter_entry(term_of[name][1], joined, sr.theta[k], se[k], sec[k], params.poor_rel_se)
                start[name] = float(sr.theta[k])
        N = sum(r.n for r in records)
        for m, v, s2, press, mem in zip(sr.members, sr.residuals, sr.s2, sr.press, g, strict=True):
            biases = []
            for bname in m.bias_names:
                k = sr.names.index(bname)
                r = int(bname.rsplit("@", 1)[1])
                biases.append(bias_entry(bname, records[r].name, sr.theta[k], se[k], sec[k]))
                if isinstance(mem, Equation) and mem.kind == "state":
                    bias[r, model.states.index(mem.lhs)] = sr.theta[k]
            zc = m.z - np.mean(m.z)
            sst = float(zc @ zc)
            sse = float(v @ v)
            pe = len(m.uses)
            eqs[m.name] = EquationStats(lhs=m.lhs_name, kind=m.kind, r2=_opt(1.0 - sse / sst if sst > 0 else None),
                                        s2=_opt(float(s2)), fit_error=_opt(float(np.sqrt(s2))), press=_opt(float(press)),
                                        pse=_opt(sse / N + sst / N * pe / N), n=N, p=pe, condition=_opt(sr.condition),
                                        biases=tuple(biases))
        cnames += list(sr.names)
        cov_blocks.append(sr.cov)
        covc_blocks.append(sr.cov_colored)
        if sr.passes >= MAX_PASSES:
            warnings.append(f"equation error ({joined}): the residual-variance weights did not settle in "
                            f"{MAX_PASSES} passes")
    response_fits = {est.equation.name: fit_metrics(est.design.lhs, est.fitted)
                     for est in singles if est.equation.kind == "response"}
    return EquationErrorStep(singles, pars, eqs, start, bias, tuple(cnames), block_diagonal(cov_blocks),
                             block_diagonal(covc_blocks), response_fits)


__all__ = ["Member", "StackedResult", "shared_groups", "stacked_equation_error_step", "stacked_least_squares",
           "regressor_values"]
