"""Equation error: one least-squares regression per model equation, over all records.

For an equation with left side z (a smoothed state derivative or a measured response),
estimated terms θₖ sₖ xₖ, fixed terms vₗ sₗ xₗ and a bias per record:

    z − Σₗ vₗ sₗ xₗ = Σₖ θₖ (sₖ xₖ) + Σ_r b_r 1_r + v,

where 1_r is the indicator of record r. Records are stacked; the colored-residual double sum
runs within each record (:func:`samara_cli.sysid.regression.ols`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samara_cli.sysid.regression import OLSResult, ols
from samara_cli.sysid.stepwise import StepwiseResult, stepwise


def bias_name(eq, r: int) -> str:
    """Name of the bias of equation ``eq`` in record ``r`` (``bias_<state>@r`` for a state equation)."""
    return f"bias_{eq.lhs if eq.kind == 'state' else eq.name}@{r}"


@dataclass(frozen=True)
class Design:
    """Stacked regression data of one equation.

    Attributes
    ----------
    X : ndarray (N, p)
        Estimated-term columns (scale × regressor), then one bias column per record.
    z : ndarray (N,)
        Left side minus the fixed terms.
    lhs : ndarray (N,)
        Left side.
    names : tuple of str
        Column parameter names.
    n_terms : int
        Number of estimated-term columns.
    bounds : list of (start, stop)
        Record rows.
    """

    X: np.ndarray
    z: np.ndarray
    lhs: np.ndarray
    names: tuple
    n_terms: int
    bounds: list


def _lhs(eq, rec) -> np.ndarray:
    return rec.derivatives[eq.lhs] if eq.kind == "state" else rec.values[eq.lhs]


def design(eq, records, terms=None) -> Design:
    """Regression data of ``eq`` over ``records`` (``terms`` overrides its estimated terms)."""
    terms = eq.estimated_terms if terms is None else terms
    lens = [r.n for r in records]
    edges = np.concatenate([[0], np.cumsum(lens)])
    bounds = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    lhs = np.concatenate([_lhs(eq, r) for r in records])
    fixed = np.zeros_like(lhs)
    for t in eq.fixed_terms:
        fixed += t.value * t.scale * np.concatenate([r.values[t.regressor] for r in records])
    cols = [t.scale * np.concatenate([r.values[t.regressor] for r in records]) for t in terms]
    names = [t.name for t in terms]
    if eq.bias:
        for k, (a, b) in enumerate(bounds):
            ind = np.zeros(len(lhs))
            ind[a:b] = 1.0
            cols.append(ind)
            names.append(bias_name(eq, k))
    X = np.column_stack(cols) if cols else np.zeros((len(lhs), 0))
    return Design(X, lhs - fixed, lhs, tuple(names), len(terms), bounds)


@dataclass(frozen=True)
class EquationEstimate:
    """Equation-error result of one equation: its design and the OLS result."""

    equation: object
    design: Design
    result: OLSResult

    @property
    def fitted(self) -> np.ndarray:
        """Model left side (estimated + fixed terms)."""
        return self.result.fitted + (self.design.lhs - self.design.z)


def equation_error(records, model) -> list[EquationEstimate]:
    """OLS of every equation of ``model`` over ``records`` (raises IdentificationError naming
    the parameters when an equation is ill-posed)."""
    out = []
    for eq in model.equations:
        d = design(eq, records)
        if d.X.shape[1] == 0:
            continue
        res = ols(d.X, d.z, d.names, d.bounds, where=f"equation {eq.name}")
        out.append(EquationEstimate(eq, d, res))
    return out


def stepwise_structure(records, model, f_enter: float, f_remove: float) -> dict[str, StepwiseResult]:
    """Modified stepwise regression over each equation's candidate pool (biases forced in)."""
    from samara_cli.sysid.model import Term

    out = {}
    for eq in model.equations:
        if not eq.candidates:
            continue
        scale = {t.regressor: t.scale for t in eq.estimated_terms}
        terms = [Term(c, c, scale.get(c, 1.0)) for c in eq.candidates]
        d = design(eq, records, terms)
        out[eq.name] = stepwise(d.z, d.X[:, :d.n_terms], list(eq.candidates), d.X[:, d.n_terms:],
                                f_enter=f_enter, f_remove=f_remove)
    return out
