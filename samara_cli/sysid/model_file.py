"""The model file (``model.toml``) of ``samara sysid``: states, inputs, outputs and equations.

A model is a set of linear equations whose left side is either a state derivative
(``derivative = "u"`` -> du/dt) or a measured column (``response = "az"``), and whose right
side is a sum of *terms* plus an optional per-record bias. A term is

- ``NAME = "regressor"``: an estimated coefficient NAME times the regressor;
- ``NAME = { regressor = "alpha", scale = 12.5 }``: an estimated coefficient times a known
  constant times the regressor (dimensional equations built from nondimensional derivatives,
  q̄S/mV, b/2V, ...);
- ``NAME = { regressor = "q", value = 1.0 }``: a known fixed coefficient (kinematic -1, g/V),
  not estimated; with ``scale`` as well, the contribution is value × scale × regressor.

Regressors of a state equation are states or inputs (so the equations form ẋ = Ax + Bu); a
response equation may use any column. ``fixed_zero`` lists regressors that are structurally
zero (stepwise regression never considers them); ``candidates`` is the stepwise pool (default:
every state and input not fixed to zero, plus the term regressors). Outputs y = Cx + Du are
written the same way (default: every state measured, y_i = x_i), each with its measurement
``noise``: ``"white"`` (default) or ``"differenced"`` (the error of a mean over an interval
computed from the two ends of the interval: lag-1 correlation −½), the latter with an
optional ``white_share`` (a number, an expression over ``[constants]``, or ``"turn"``: a white
part of the error of this many times the end values' standard deviation, see
:class:`~samara_cli.sysid.model_types.Output`). ``[model] sampling``
says what a row holds: ``"sample"`` (the value at its time, default) or ``"average"`` (the
mean over the interval it covers, e.g. one revolution; optional ``interval = [start, end]``
columns give each interval's exact length; ``[moments]`` names, per input, the columns of its
first and second shifted-Legendre coefficients over each interval, for the ``"legendre"``
input hold). ``[columns]`` maps a variable to its data column
(default: the variable's own name). The shipped default (``default_model.toml`` beside this
module) is the note's Eq. 25 with Table 2's structure, read as per-revolution means with
differenced noise on u, w and Ω, u's with the white share of a chord speed in a turn.

Example (the Twin Otter regressions of Klein & Morelli, Example 6.3)::

    [model]
    name = "twin-otter-lon"
    time = "t"
    [equations.az]
    response = "az"
    bias = true
    [equations.az.terms]
    Z_alpha = "alpha_Vg"
    Z_de = "de_Vg"

Input files are data: parsed with :mod:`tomllib`, never executed. The dataclasses of the
validated model (:class:`Model`, :class:`Equation`, :class:`Term`, :class:`Output`) live in
:mod:`samara_cli.sysid.model_types` and are re-exported here.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

from samara_cli.errors import ConfigError
from samara_cli.sysid.model_expr import ExpressionError, affine, names, parse, unparse
from samara_cli.sysid.model_types import (
    CONSTANT,
    DISCRETIZATIONS,
    INITIAL_STATES,
    NOISES,
    PERTURBATIONS,
    SAMPLINGS,
    TURN,
    Equation,
    Model,
    Output,
    Term,
    model_from_dict,
)
from samara_cli.tomlfile import Section, load_toml

__all__ = ["DEFAULT_MODEL_PATH", "NOISES", "SAMPLINGS", "Equation", "Model", "Output", "Term", "default_model",
           "load_model", "model_from_dict", "parse_model"]

DEFAULT_MODEL_PATH = Path(__file__).with_name("default_model.toml")

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")
_MODEL_KEYS = {"name", "description", "states", "inputs", "time", "record", "sampling", "interval", "perturbation",
               "absolute", "initial_state", "discretization"}
_EQ_KEYS = {"derivative", "response", "bias", "terms", "entries", "candidates", "fixed_zero"}
_OUT_KEYS = {"column", "state", "terms", "entries", "bias", "noise", "white_share"}
_TERM_KEYS = {"regressor", "scale", "value", "start"}
_TOP_KEYS = {"model", "columns", "moments", "constants", "equations", "outputs"}


# -- parsing ------------------------------------------------------------------------

def _register(terms: Iterable[Term], pnames: dict[str, str], sec: Section, owner: str) -> None:
    """Record the estimated parameters of ``terms`` (first owner kept): a parameter may appear
    in several equations and outputs (shared), a fixed term's label may not be a parameter."""
    for t in terms:
        if t.estimated:
            pnames.setdefault(t.name, owner)


def _constants(sec: Section) -> dict[str, float | str]:
    """``[constants]``: numbers, or expressions over earlier constants and ``mean(column)``."""
    out: dict[str, float | str] = {}
    for k, v in sec.data.items():
        if not _NAME.match(k) or "." in k:
            raise sec.fail(k, "is not a valid constant name (letters, digits and _)")
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise sec.fail(k, f"must be a number or an expression string, got {v!r}")
        if isinstance(v, str):
            try:
                outer, _ = names(parse(v))
            except ExpressionError as e:
                raise sec.fail(k, str(e)) from None
            unknown = sorted(n for n in outer if n not in out and n != "pi")
            if unknown:
                raise sec.fail(k, f"{unknown[0]!r} is not a constant defined before {k!r} (columns go inside mean())")
            out[k] = v
        else:
            out[k] = float(v)
    return out


def _expr_or_number(ts: Section, key: str, constants: dict[str, float | str], default: float | None
                    ) -> tuple[float | None, str]:
    """A term's ``scale`` or ``value``: (number, "") or (placeholder, expression text)."""
    if not ts.has(key):
        return default, ""
    v = ts.raw(key)
    if isinstance(v, str):
        try:
            outer, cols = names(parse(v))
        except ExpressionError as e:
            raise ts.fail(key, str(e)) from None
        unknown = sorted(n for n in outer if n not in constants and n != "pi")
        if unknown:
            raise ts.fail(key, f"{unknown[0]!r} is not a constant of [constants]")
        if cols:
            raise ts.fail(key, "mean() belongs in [constants]: name the constant here")
        return 1.0, v
    return ts.number(key), ""


def _entries(sec: Section | None, allowed: set[str], constants: dict[str, float | str], owner: str,
             taken: set[str]) -> tuple[Term, ...]:
    """``entries``: regressor -> number or expression affine in the parameters (any name that
    is not a constant), compiled to terms: one per parameter (its coefficient as the scale)
    and a fixed term for the constant part (labelled ``<owner>.<regressor>``)."""
    if sec is None:
        return ()
    out: list[Term] = []
    for reg, spec in sec.data.items():
        if reg not in allowed:
            raise sec.fail(reg, f"{reg!r} is neither a state nor an input of the model (nor \"1\", the constant)")
        if isinstance(spec, bool) or not isinstance(spec, (int, float, str)):
            raise sec.fail(reg, f"must be a number or an expression string, got {spec!r}")
        if not isinstance(spec, str):
            if spec != 0:
                out.append(Term(f"{owner}.{reg}", reg, 1.0, float(spec)))
            continue
        try:
            form = affine(spec, lambda n: n not in constants and n != "pi")
        except ExpressionError as e:
            raise sec.fail(reg, str(e)) from None
        for p, coef in form.items():
            if p is None:
                continue
            if not _NAME.match(p) or "." in p:
                raise sec.fail(reg, f"{p!r} is not a valid parameter name")
            if p in taken:
                raise sec.fail(reg, f"parameter {p!r} is also a column or variable name: rename it")
            text = unparse(coef)
            if coef.kind == "num":
                out.append(Term(p, reg, coef.value))
            else:
                out.append(Term(p, reg, 1.0, None, None, text))
        if None in form:
            c = form[None]
            if c.kind == "num":
                out.append(Term(f"{owner}.{reg}", reg, 1.0, c.value))
            else:
                out.append(Term(f"{owner}.{reg}", reg, 1.0, 1.0, None, "", unparse(c)))
    return tuple(out)


def _flag(sec: Section, key: str) -> bool:
    value = sec.raw(key, False)
    if not isinstance(value, bool):
        raise sec.fail(key, f"must be true or false, got {value!r}")
    return value


def _names(sec: Section, key: str, default: Any = ...) -> tuple[str, ...]:
    v = sec.raw(key, default)
    if not isinstance(v, list) or any(not isinstance(x, str) for x in v):
        raise sec.fail(key, f"must be a list of names, got {v!r}")
    for x in v:
        if not _NAME.match(x):
            raise sec.fail(key, f"{x!r} is not a valid name (letters, digits, _ and .)")
    dup = sorted({x for x in v if v.count(x) > 1})
    if dup:
        raise sec.fail(key, f"repeats {', '.join(dup)}")
    return tuple(v)


def _table(sec: Section, key: str, default: Any = ...) -> Section:
    """The sub-table ``key`` of ``sec`` (``default``: the value when it is missing)."""
    out = sec.section(key, default)
    if out is None:
        raise sec.fail(key, "must be a table")
    return out


def _unknown(sec: Section, allowed: set[str]) -> None:
    extra = sorted(set(sec.data) - allowed)
    if extra:
        raise sec.fail(extra[0], f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _terms(sec: Section | None, allowed_regressors: set[str] | None, what: str,
           constants: dict[str, float | str] | None = None) -> tuple[Term, ...]:
    if sec is None:
        return ()
    out: list[Term] = []
    consts = constants or {}
    for name, spec in sec.data.items():
        if not _NAME.match(name):
            raise sec.fail(name, "is not a valid parameter name (letters, digits, _ and .)")
        start = None
        if isinstance(spec, str):
            reg, scale, value = spec, 1.0, None
        elif isinstance(spec, dict):
            ts = Section(spec, sec.path, sec.key(name))
            _unknown(ts, _TERM_KEYS)
            reg = ts.string("regressor")
            sc, scale_expr = _expr_or_number(ts, "scale", consts, 1.0)
            scale = 1.0 if sc is None else sc
            if scale == 0.0:
                raise ts.fail("scale", "must not be zero")
            value, value_expr = _expr_or_number(ts, "value", consts, None)
            start = ts.number("start") if ts.has("start") else None
            if value is not None and start is not None:
                raise ts.fail("start", "a fixed term (value) has no start")
        else:
            raise sec.fail(name, f"must be a regressor name or a table {{regressor, scale, value}}, got {spec!r}")
        if not _NAME.match(reg) and not (reg == CONSTANT and allowed_regressors is not None):
            raise sec.fail(name, f"regressor {reg!r} is not a valid name")
        if allowed_regressors is not None and reg not in allowed_regressors:
            raise sec.fail(name, f"regressor {reg!r} is neither a state nor an input of the model ({what})")
        if isinstance(spec, str):
            out.append(Term(name, reg, scale, value, start))
        else:
            out.append(Term(name, reg, scale, value, start, scale_expr, value_expr))
    return tuple(out)


def parse_model(data: dict[str, Any], path: str = "model.toml") -> Model:
    """Validate a parsed model TOML document.

    Parameters
    ----------
    data : dict
        The document as parsed by :func:`tomllib.load`.
    path : str
        File name for error messages.

    Returns
    -------
    Model

    Raises
    ------
    ConfigError
        Naming the key, for a missing key, a wrong type, an unknown name or an inconsistent
        structure (state without equation, regressor outside the states and inputs, a
        parameter name used twice, ...).
    """
    top = Section(data, path, "")
    _unknown(top, _TOP_KEYS)
    m = _table(top, "model", {})
    _unknown(m, _MODEL_KEYS)
    name = m.string("name", Path(path).stem)
    description = m.string("description", "")
    states = _names(m, "states", [])
    inputs = _names(m, "inputs", [])
    both = sorted(set(states) & set(inputs))
    if both:
        raise m.fail("inputs", f"{', '.join(both)} is also a state")
    time = m.string("time", "t")
    record = m.string("record") if m.has("record") else None
    sampling = m.string("sampling", "sample")
    if sampling not in SAMPLINGS:
        raise m.fail("sampling", f"must be one of {', '.join(SAMPLINGS)}, got {sampling!r}")
    interval: tuple[str, str] | None = None
    if m.has("interval"):
        ends = _names(m, "interval")
        if len(ends) != 2:
            raise m.fail("interval", f"must name two columns (start, end), got {list(ends)!r}")
        interval = (ends[0], ends[1])
    perturbation = m.string("perturbation", "none")
    if perturbation not in PERTURBATIONS:
        raise m.fail("perturbation", f"must be one of {', '.join(PERTURBATIONS)}, got {perturbation!r}")
    absolute = _names(m, "absolute", [])
    initial_state = m.string("initial_state", "estimate")
    if initial_state not in INITIAL_STATES:
        raise m.fail("initial_state", f"must be one of {', '.join(INITIAL_STATES)}, got {initial_state!r}")
    discretization = m.string("discretization") if m.has("discretization") else None
    if discretization is not None and discretization not in DISCRETIZATIONS:
        raise m.fail("discretization", f"must be one of {', '.join(DISCRETIZATIONS)}, got {discretization!r}")
    if discretization in ("foh", "rk2") and sampling == "average":
        raise m.fail("discretization", f"{discretization} applies to point samples (sampling = \"sample\")")
    if initial_state != "estimate" and not states:
        raise m.fail("initial_state", "needs states")
    sv = set(states) | set(inputs)
    svc = sv | {CONSTANT}
    constants = _constants(_table(top, "constants", {}))
    clash = sorted(set(constants) & (sv | {time}))
    if clash:
        raise top.fail("constants", f"{clash[0]!r} is both a constant and a variable of the model")

    cols = _table(top, "columns", {})
    columns: dict[str, str] = {}
    for k in cols.data:
        columns[k] = cols.string(k)
    mom = _table(top, "moments", {})
    moments: dict[str, tuple[str, str]] = {}
    for k in mom.data:
        if k not in inputs:
            raise mom.fail(k, f"{k!r} is not an input of the model (inputs: {', '.join(inputs) or 'none'})")
        pair = _names(mom, k)
        if len(pair) != 2:
            raise mom.fail(k, f"must name two columns (first and second Legendre coefficient), got {list(pair)!r}")
        moments[k] = (pair[0], pair[1])

    eqs_sec = _table(top, "equations")
    if not eqs_sec.data:
        raise ConfigError("must define at least one equation", path, "key equations")
    equations: list[Equation] = []
    pnames: dict[str, str] = {}
    derived: dict[str, str] = {}
    for ename in eqs_sec.data:
        es = _table(eqs_sec, ename)
        _unknown(es, _EQ_KEYS)
        if es.has("response") and es.has("derivative"):
            raise es.fail("response", "give either derivative or response, not both")
        if es.has("response"):
            kind, lhs = "response", es.string("response")
            allowed = None
        else:
            kind = "state"
            lhs = es.string("derivative", ename)
            if lhs not in states:
                raise es.fail("derivative", f"{lhs!r} is not a state of the model "
                              f"(states: {', '.join(states) or 'none'}; use response = \"{lhs}\" for a measured left side)")
            if lhs in derived:
                raise es.fail("derivative", f"state {lhs!r} already has equation {derived[lhs]}")
            derived[lhs] = ename
            allowed = svc
        terms = _terms(es.section("terms", {}), allowed, f"equation {ename}", constants)
        if es.has("entries"):
            if kind != "state":
                raise es.fail("entries", "entries are the A and B entries of a state equation (use terms)")
            terms = terms + _entries(_table(es, "entries"), svc, constants, ename, sv | set(columns.values()))
        _register(terms, pnames, es, f"equation {ename}")
        bias = _flag(es, "bias")
        fixed_zero = _names(es, "fixed_zero", [])
        regs = {t.regressor for t in terms}
        clash = sorted(regs & set(fixed_zero))
        if clash:
            raise es.fail("fixed_zero", f"{', '.join(clash)} is also a term of the equation")
        if kind == "state":
            bad = sorted(set(fixed_zero) - sv)
            if bad:
                raise es.fail("fixed_zero", f"{', '.join(bad)} is neither a state nor an input")
        if es.has("candidates"):
            cand = _names(es, "candidates")
            if kind == "state":
                bad = sorted(set(cand) - sv)
                if bad:
                    raise es.fail("candidates", f"{', '.join(bad)} is neither a state nor an input")
            bad = sorted(set(cand) & set(fixed_zero))
            if bad:
                raise es.fail("candidates", f"{', '.join(bad)} is fixed to zero")
        else:
            pool = list(states) + list(inputs) if kind == "state" else []
            cand = tuple(v for v in pool if v not in fixed_zero)
        cand = tuple(dict.fromkeys(tuple(cand) + tuple(t.regressor for t in terms if t.estimated
                                                        and t.regressor != CONSTANT)))
        equations.append(Equation(ename, lhs, kind, terms, bias, cand, fixed_zero))

    missing = [s for s in states if s not in derived]
    if missing:
        raise ConfigError(f"state {missing[0]!r} has no equation (every state needs derivative = \"{missing[0]}\")",
                          path, "key equations")

    outputs: list[Output] = []
    if top.has("outputs"):
        if not states:
            raise top.fail("outputs", "outputs need states")
        osec = _table(top, "outputs")
        if not osec.data:
            raise top.fail("outputs", "[outputs] is empty: list the measured outputs, or leave the table out "
                                      "(every state measured)")
        for oname in osec.data:
            os_ = _table(osec, oname)
            _unknown(os_, _OUT_KEYS)
            column = os_.string("column", columns.get(oname, oname))
            if os_.has("state") and (os_.has("terms") or os_.has("entries")):
                raise os_.fail("state", "give either state or terms/entries, not both")
            if os_.has("state"):
                st = os_.string("state")
                if st not in states:
                    raise os_.fail("state", f"{st!r} is not a state")
                terms = (Term(f"C_{oname}_{st}", st, 1.0, 1.0),)
            else:
                if not os_.has("terms") and not os_.has("entries"):
                    raise os_.fail("terms", "missing (give state, terms or entries)")
                terms = _terms(os_.section("terms", {}), svc, f"output {oname}", constants)
                if os_.has("entries"):
                    terms = terms + _entries(_table(os_, "entries"), svc, constants, f"output.{oname}",
                                             sv | set(columns.values()))
                if not any(t.regressor in states for t in terms):
                    raise os_.fail("terms", "an output must depend on at least one state")
            _register(terms, pnames, os_, f"output {oname}")
            bias = _flag(os_, "bias")
            noise = os_.string("noise", "white")
            if noise not in NOISES:
                raise os_.fail("noise", f"must be one of {', '.join(NOISES)}, got {noise!r}")
            share: float | None
            if os_.has("white_share") and os_.raw("white_share") == TURN:
                share, share_expr = 0.0, TURN
            else:
                share, share_expr = _expr_or_number(os_, "white_share", constants, 0.0)
            if os_.has("white_share") and noise != "differenced":
                raise os_.fail("white_share", 'only for noise = "differenced" (a white share of a differenced error)')
            if share is None or not math.isfinite(share) or share < 0:
                raise os_.fail("white_share", f"must be a number >= 0 or an expression over [constants], got {share}")
            outputs.append(Output(oname, column, terms, bias, noise, 0.0 if share_expr else float(share), share_expr))
    elif states:
        outputs = [Output(s, columns.get(s, s), (Term(f"C_{s}", s, 1.0, 1.0),), False) for s in states]

    all_terms = [t for e in equations for t in e.terms] + [t for o in outputs for t in o.terms]
    labels = {t.name for t in all_terms if not t.estimated}
    both = sorted(labels & set(pnames))
    if both:
        raise ConfigError(f"{both[0]!r} names both an estimated parameter and a fixed term", path, "key equations")
    if any(t.regressor == CONSTANT for t in all_terms):
        inputs = inputs + (CONSTANT,)
    model = Model(name, description, states, inputs, time, record, {}, tuple(equations), tuple(outputs),
                  path, data, sampling, interval, moments, constants, perturbation, absolute, initial_state,
                  discretization)
    full_cols = {v: columns.get(v, v) for v in model.variables() if v != CONSTANT}
    return replace(model, columns=full_cols)


def load_model(path: str | os.PathLike[str] | None = None) -> Model:
    """Load and validate a ``model.toml`` (the shipped Eq. 25 default when ``path`` is None)."""
    p = os.fspath(path) if path is not None else str(DEFAULT_MODEL_PATH)
    return parse_model(load_toml(p), p)


def default_model() -> Model:
    """The note's Eq. 25 with Table 2's structure (``default_model.toml``)."""
    return load_model(None)
