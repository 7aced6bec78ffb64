"""Equation error: one least-squares regression per model equation, over all records.

For an equation with left side z (a smoothed state derivative or a measured response),
estimated terms θₖ sₖ xₖ, fixed terms vₗ sₗ xₗ and a bias per record:

    z − Σₗ vₗ sₗ xₗ = Σₖ θₖ (sₖ xₖ) + Σ_r b_r 1_r + v,

where 1_r is the indicator of record r. Records are stacked; the colored-residual double sum
runs within each record (:func:`samara_cli.sysid.regression.ols`). A term whose scale or value
is an expression over the model's constants takes each record's value
(:func:`samara_cli.sysid.prepare_constants.record_scale`); terms of one parameter on several regressors
add up to one column. Equations that share parameters are estimated together
(:mod:`samara_cli.sysid.ee_stacked`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.regression import OLSResult, ols
from samara_cli.sysid.stepwise import StepwiseResult, stepwise

if TYPE_CHECKING:
    from samara_cli.sysid.model_types import Equation, Model, Term
    from samara_cli.sysid.prepare import Record

FloatArray = npt.NDArray[np.float64]


def bias_name(eq: Equation, r: int) -> str:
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

    X: FloatArray
    z: FloatArray
    lhs: FloatArray
    names: tuple[str, ...]
    n_terms: int
    bounds: list[tuple[int, int]]


def _lhs(eq: Equation, rec: Record) -> FloatArray:
    out: FloatArray = rec.derivatives[eq.lhs] if eq.kind == "state" else rec.values[eq.lhs]
    return out


def regressor_values(rec: Record, v: str, matched: bool) -> FloatArray:
    """The values of variable ``v`` in record ``rec`` as equation error regresses on them: the
    matched (smoothed) values with ``matched``, else the samples."""
    out: FloatArray = rec.smoothed[v] if matched and rec.smoothed is not None and v in rec.smoothed else rec.values[v]
    return out


def design(eq: Equation, records: Sequence[Record], terms: Sequence[Term] | None = None,
           matched: bool = False) -> Design:
    """Regression data of ``eq`` over ``records`` (``terms`` overrides its estimated terms).
    With ``matched`` a state equation's regressors are the values matched to the smoothed
    derivative (:func:`samara_cli.sysid.derivative.matched_values`)."""
    terms = eq.estimated_terms if terms is None else terms
    matched = matched and eq.kind == "state"
    lens = [r.n for r in records]
    edges = np.concatenate([[0], np.cumsum(lens)])
    bounds = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    lhs = np.concatenate([_lhs(eq, r) for r in records])
    fixed = np.zeros_like(lhs)
    for t in eq.fixed_terms:
        fixed += term_column(t, records, matched, fixed=True)
    names = list(dict.fromkeys(t.name for t in terms))
    cols = []
    for name in names:
        group = [t for t in terms if t.name == name]
        col = term_column(group[0], records, matched)
        for t in group[1:]:
            col = col + term_column(t, records, matched)
        cols.append(col)
    if eq.bias:
        for k, (a, b) in enumerate(bounds):
            ind = np.zeros(len(lhs))
            ind[a:b] = 1.0
            cols.append(ind)
            names.append(bias_name(eq, k))
    X = np.column_stack(cols) if cols else np.zeros((len(lhs), 0))
    return Design(X, lhs - fixed, lhs, tuple(names), len(names) - (len(records) if eq.bias else 0), bounds)


def term_column(t: Term, records: Sequence[Record], matched: bool, fixed: bool = False) -> FloatArray:
    """scale × regressor over the records (with ``fixed``: value × scale × regressor), each
    record with its own scale and value when they are expressions of its constants."""
    from samara_cli.sysid.prepare_constants import record_scale

    parts = []
    for r in records:
        x = regressor_values(r, t.regressor, matched)
        scale, value = record_scale(t, r) if (t.scale_expr or t.value_expr) else (t.scale, t.value)
        if fixed:
            assert value is not None
            parts.append(value * scale * x)
        else:
            parts.append(scale * x)
    return np.concatenate(parts)


@dataclass(frozen=True)
class EquationEstimate:
    """Equation-error result of one equation: its design and the OLS result."""

    equation: Equation
    design: Design
    result: OLSResult

    @property
    def fitted(self) -> FloatArray:
        """Model left side (estimated + fixed terms)."""
        out: FloatArray = self.result.fitted + (self.design.lhs - self.design.z)
        return out


def equation_error(records: Sequence[Record], model: Model, matched: bool = False) -> list[EquationEstimate]:
    """OLS of every equation of ``model`` over ``records`` (raises IdentificationError naming
    the parameters when an equation is ill-posed); ``matched``: see :func:`design`."""
    out: list[EquationEstimate] = []
    for eq in model.equations:
        d = design(eq, records, matched=matched)
        if d.X.shape[1] == 0:
            continue
        res = ols(d.X, d.z, d.names, d.bounds, where=f"equation {eq.name}")
        out.append(EquationEstimate(eq, d, res))
    return out


def stepwise_structure(records: Sequence[Record], model: Model, f_enter: float, f_remove: float,
                       matched: bool = False) -> dict[str, StepwiseResult]:
    """Modified stepwise regression over each equation's candidate pool (biases forced in)."""
    from samara_cli.sysid.model_file import Term

    out: dict[str, StepwiseResult] = {}
    for eq in model.equations:
        if not eq.candidates:
            continue
        scale = {t.regressor: t.scale for t in eq.estimated_terms}
        terms = [Term(c, c, scale.get(c, 1.0)) for c in eq.candidates]
        d = design(eq, records, terms, matched)
        out[eq.name] = stepwise(d.z, d.X[:, :d.n_terms], list(eq.candidates), d.X[:, d.n_terms:],
                                f_enter=f_enter, f_remove=f_remove)
    return out


def instrument_matrix(records: Sequence[Record], model: Model, lags: int) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Instruments for the state equations: every input at lags −p..p (the input is measured
    without the states' measurement noise, and the states respond to it, directly or through a
    feedback loop), then one indicator column per record. Returns (Z (N, ·), usable rows (N,)):
    rows within p samples of a record end are not used."""
    cols: list[FloatArray] = []
    use: list[npt.NDArray[np.bool_]] = []
    for r in records:
        U = np.column_stack([r.values[v] for v in model.inputs]) if model.inputs else np.zeros((r.n, 0))
        Z = np.zeros((r.n, (2 * lags + 1) * U.shape[1]))
        for j, k in enumerate(range(-lags, lags + 1)):
            sl_dst = slice(max(0, -k), r.n - max(0, k))
            sl_src = slice(max(0, k), r.n - max(0, -k))
            Z[sl_dst, j * U.shape[1]:(j + 1) * U.shape[1]] = U[sl_src]
        ok = np.zeros(r.n, dtype=bool)
        ok[lags:r.n - lags] = True
        cols.append(Z)
        use.append(ok)
    Z = np.concatenate(cols)
    ind = np.zeros((len(Z), len(records)))
    o = 0
    for i, r in enumerate(records):
        ind[o:o + r.n, i] = 1.0
        o += r.n
    return np.column_stack([Z, ind]), np.concatenate(use)


def instrumental_variables(records: Sequence[Record], model: Model, lags: int = 10, matched: bool = False) -> dict[str, float] | None:
    """Two-stage least-squares (instrumental-variable) estimates of the state equations,
    consistent when the regressors carry measurement noise (equation error is not: noisy
    regressors bias it toward zero). Used as a second starting point for output error, not
    reported as an estimate. Returns {parameter or bias name: estimate}, or None when the
    inputs do not excite the instruments (too few rows, rank deficiency).

    References
    ----------
    Söderström, T. and Stoica, P., *Instrumental Variable Methods for System
    Identification*, Springer, 1983.
    """
    if not model.inputs or not records or model.shared:
        return None            # (shared parameters: no stacked instrumental-variable estimate yet)
    lags = max(1, min(int(lags), (min(r.n for r in records) - 1) // 8))   # short records: fewer lags
    Z, use = instrument_matrix(records, model, lags)
    Z = Z[use]
    if len(Z) <= Z.shape[1] + 5:
        return None
    norms = np.linalg.norm(Z, axis=0)
    Zs = Z[:, norms > 0] / norms[norms > 0]
    U, s, _ = np.linalg.svd(Zs, full_matrices=False)
    if s[-1] < 1e-10 * s[0]:
        U = U[:, s > 1e-10 * s[0]]
    out: dict[str, float] = {}
    for eq in model.equations:
        if eq.kind != "state":
            continue
        d = design(eq, records, matched=matched)
        X, z = d.X[use], d.z[use]
        Xh = U @ (U.T @ X)                       # regressors projected on the instruments
        try:
            theta = np.linalg.solve(Xh.T @ X, Xh.T @ z)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(theta)):
            return None
        out.update(dict(zip(d.names, map(float, theta), strict=True)))
    return out
