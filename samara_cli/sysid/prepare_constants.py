"""The model's ``[constants]`` and term expressions per record (:mod:`samara_cli.sysid.prepare`,
point 4 of its docstring).

A constant is a number or an expression over the raw table columns (``mean(...)`` over a
record's rows, :mod:`samara_cli.sysid.model_expr`); a term's scale or value may be an
expression over the constants. Equation error uses each record's values
(:func:`record_scale`); output error simulates one state-space form, the sample-weighted mean
over the records (:func:`bind_model`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.errors import ConfigError
from samara_cli.sysid.model_expr import ExpressionError, columns, evaluate, parse
from samara_cli.sysid.model_types import Model, Term

if TYPE_CHECKING:
    from samara_cli.sysid.prepare import Record

FloatArray = npt.NDArray[np.float64]


def constant_columns(model: Model) -> list[str]:
    """The table columns the model's constants average."""
    out: list[str] = []
    for v in model.constants.values():
        if isinstance(v, str):
            out += sorted(columns(parse(v)) - set(out))
    return out


def record_constants(model: Model, data: dict[str, FloatArray], where: str = "") -> dict[str, float]:
    """The model's constants over one record's rows of the raw columns (in file order)."""
    env: dict[str, float] = {}
    for k, v in model.constants.items():
        if isinstance(v, str):
            try:
                env[k] = evaluate(v, env, data)
            except ExpressionError as e:
                raise ConfigError(f"constant {k} = {v!r}: {e}", model.path or None,
                                  f"record {where}" if where else None) from None
        else:
            env[k] = float(v)
    return env


def term_value(expr: str, constants: dict[str, float], what: str) -> float:
    """A term's scale or value expression over a record's constants."""
    try:
        return evaluate(expr, constants)
    except ExpressionError as e:
        raise ConfigError(f"{what} = {expr!r}: {e}") from None


def record_scale(t: Term, rec: Record) -> tuple[float, float | None]:
    """(scale, value) of term ``t`` in record ``rec`` (its expressions over the record's constants)."""
    scale = term_value(t.scale_expr, rec.constants, f"scale of {t.name}") if t.scale_expr else t.scale
    value = term_value(t.value_expr, rec.constants, f"value of {t.name}") if t.value_expr else t.value
    return scale, value


def bind_model(model: Model, records: Sequence[Record], warnings: list[str] | None = None) -> Model:
    """The model with every term's expressions evaluated: the sample-weighted mean over the
    records (the single state-space form of output error), with a warning when the records
    give values more than 1e-9 apart."""
    if not any(t.scale_expr or t.value_expr for e in model.equations for t in e.terms) and \
            not any(t.scale_expr or t.value_expr for o in model.outputs for t in o.terms):
        return model
    w = np.array([r.n for r in records], dtype=float)
    w = w / w.sum()
    spread: list[str] = []

    def bind(t: Term) -> Term:
        if not (t.scale_expr or t.value_expr):
            return t
        vals = [record_scale(t, r) for r in records]
        sc = np.array([v[0] for v in vals])
        scale = float(w @ sc)
        value = None if t.value is None else float(w @ np.array([float(v[1] or 0.0) for v in vals]))
        for arr in (sc, None if value is None else np.array([float(v[1] or 0.0) for v in vals])):
            if arr is not None and np.ptp(arr) > 1e-9 * max(np.max(np.abs(arr)), 1e-300):
                spread.append(t.name)
        return replace(t, scale=scale, value=value)

    eqs = tuple(replace(e, terms=tuple(bind(t) for t in e.terms)) for e in model.equations)
    outs = tuple(replace(o, terms=tuple(bind(t) for t in o.terms)) for o in model.outputs)
    if spread and warnings is not None:
        warnings.append(f"the constants differ between records ({', '.join(sorted(set(spread)))}): equation error "
                        "uses each record's, the simulation (output error) their mean over the records")
    return replace(model, equations=eqs, outputs=outs)
