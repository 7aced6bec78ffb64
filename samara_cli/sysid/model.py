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
computed from the two ends of the interval: lag-1 correlation −½). ``[model] sampling``
says what a row holds: ``"sample"`` (the value at its time, default) or ``"average"`` (the
mean over the interval it covers, e.g. one revolution; optional ``interval = [start, end]``
columns give each interval's exact length). ``[columns]`` maps a variable to its data column
(default: the variable's own name). The shipped default (``default_model.toml`` beside this
module) is the note's Eq. 25 with Table 2's structure, read as per-revolution means with
differenced noise on u, w and Ω.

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

Input files are data: parsed with :mod:`tomllib`, never executed.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from samara_cli.errors import ConfigError
from samara_cli.tomlfile import Section, load_toml

DEFAULT_MODEL_PATH = Path(__file__).with_name("default_model.toml")

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")
_MODEL_KEYS = {"name", "description", "states", "inputs", "time", "record", "sampling", "interval"}
SAMPLINGS = ("sample", "average")
NOISES = ("white", "differenced")
_EQ_KEYS = {"derivative", "response", "bias", "terms", "candidates", "fixed_zero"}
_OUT_KEYS = {"column", "state", "terms", "bias", "noise"}
_TERM_KEYS = {"regressor", "scale", "value", "start"}
_TOP_KEYS = {"model", "columns", "equations", "outputs"}


@dataclass(frozen=True)
class Term:
    """One term of an equation: ``coefficient × scale × regressor``.

    Attributes
    ----------
    name : str
        Parameter name (the estimated coefficient, or a label for a fixed one).
    regressor : str
        Variable name (a state, an input or a column).
    scale : float
        Known constant multiplying the coefficient (1 by default).
    value : float or None
        Known coefficient; None means the coefficient is estimated.
    start : float or None
        Starting value for output error where equation error gives none (output terms).
    """

    name: str
    regressor: str
    scale: float = 1.0
    value: float | None = None
    start: float | None = None

    @property
    def estimated(self) -> bool:
        return self.value is None


@dataclass(frozen=True)
class Equation:
    """One regression / state equation.

    Attributes
    ----------
    name : str
        The key under ``[equations]``.
    lhs : str
        The state whose derivative is the left side, or the measured response variable.
    kind : {"state", "response"}
    terms : tuple of Term
    bias : bool
        Whether the equation carries a bias (one per record).
    candidates : tuple of str
        Stepwise regression pool.
    fixed_zero : tuple of str
        Regressors structurally zero in this equation.
    """

    name: str
    lhs: str
    kind: str
    terms: tuple[Term, ...]
    bias: bool
    candidates: tuple[str, ...]
    fixed_zero: tuple[str, ...]

    @property
    def regressors(self) -> tuple[str, ...]:
        return tuple(t.regressor for t in self.terms)

    @property
    def estimated_terms(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if t.estimated)

    @property
    def fixed_terms(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if not t.estimated)


@dataclass(frozen=True)
class Output:
    """One measured output y = Σ terms over states and inputs (+ optional per-record bias).

    ``noise``: ``"white"`` (independent per sample) or ``"differenced"``: the measurement error
    is the difference of independent errors at the two ends of the sample's interval, e.g. a
    mean over a revolution computed as (value at the end − value at the start)/period, such
    as the mean velocity from two positions or Ω = 2π/period from two crossing times
    (lag-1 correlation −½). Output error whitens it exactly by summing the residuals
    (:mod:`samara_cli.sysid.oe_problem`).
    """

    name: str
    column: str
    terms: tuple[Term, ...]
    bias: bool
    noise: str = "white"


@dataclass(frozen=True)
class Model:
    """A validated model file.

    Attributes
    ----------
    name, description : str
    states, inputs : tuple of str
        Ordered state and input names (x and u of ẋ = Ax + Bu).
    time : str
        Time column, s.
    record : str or None
        Optional column whose value changes start a new record.
    columns : dict
        Variable -> data column (every variable the model uses is listed).
    equations : tuple of Equation
    outputs : tuple of Output
        Empty for a model without states.
    path : str
    sampling : {"sample", "average"}
        What a row holds: the value at its time (``"sample"``), or the mean over the interval
        it covers, [t − dt/2, t + dt/2] on the uniform grid (``"average"``: per-revolution
        means). Output error then models each output as the mean of the simulated output over
        the interval, and the inputs as cell means.
    interval : tuple of (str, str) or None
        Columns holding each row's interval start and end, s (averaged data: the exact length
        of every interval; optional).
    """

    name: str
    description: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    time: str
    record: str | None
    columns: dict
    equations: tuple[Equation, ...]
    outputs: tuple[Output, ...]
    path: str = ""
    source: dict = field(default_factory=dict, compare=False, repr=False)
    sampling: str = "sample"
    interval: tuple | None = None

    @property
    def is_state_space(self) -> bool:
        """True when every state has a derivative equation (output error is possible)."""
        return bool(self.states)

    def column(self, var: str) -> str:
        return self.columns.get(var, var)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the estimated structural parameters, in equation order."""
        return tuple(t.name for e in self.equations for t in e.estimated_terms) + tuple(
            t.name for o in self.outputs for t in o.terms if t.estimated)

    def equation(self, name: str) -> Equation:
        for e in self.equations:
            if e.name == name:
                return e
        raise KeyError(name)

    def variables(self) -> tuple[str, ...]:
        """Every variable whose column the identification reads (states first)."""
        out: list[str] = list(self.states) + list(self.inputs)
        for e in self.equations:
            for v in (e.lhs,) + e.regressors + e.candidates:
                if v not in out and not (e.kind == "state" and v == e.lhs):
                    out.append(v)
        return tuple(out)

    def with_structure(self, regressors: dict[str, list[str]]) -> Model:
        """The model with each named equation's estimated terms replaced by ``regressors``.

        Existing terms keep their names; new ones are named ``<lhs>_<regressor>``. Fixed terms
        are kept. Used to estimate the structure chosen by stepwise regression.
        """
        eqs = []
        for e in self.equations:
            if e.name not in regressors:
                eqs.append(e)
                continue
            by_reg = {t.regressor: t for t in e.estimated_terms}
            terms = list(e.fixed_terms)
            taken = {t.name for q in self.equations for t in q.terms} | {t.name for o in self.outputs for t in o.terms}
            for r in regressors[e.name]:
                if r in by_reg:
                    terms.append(by_reg[r])
                    continue
                name = f"{e.lhs}_{r}"
                while name in taken:
                    name += "_sw"
                taken.add(name)
                terms.append(Term(name, r))
            eqs.append(Equation(e.name, e.lhs, e.kind, tuple(terms), e.bias, e.candidates, e.fixed_zero))
        return Model(self.name, self.description, self.states, self.inputs, self.time, self.record,
                     self.columns, tuple(eqs), self.outputs, self.path, self.source, self.sampling,
                     self.interval)

    def with_measurement(self, sampling: str | None = None, noise: str | dict | None = None) -> Model:
        """The model with another measurement description: ``sampling`` (``"sample"`` or
        ``"average"``) and the output ``noise`` (one kind for all outputs, or a dict
        output -> kind)."""
        from dataclasses import replace

        if sampling is not None and sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {SAMPLINGS}")
        kinds = {o.name: (noise.get(o.name, o.noise) if isinstance(noise, dict) else (noise or o.noise))
                 for o in self.outputs}
        if any(k not in NOISES for k in kinds.values()):
            raise ValueError(f"noise must be one of {NOISES}")
        outs = tuple(replace(o, noise=kinds[o.name]) for o in self.outputs)
        return replace(self, outputs=outs, sampling=sampling or self.sampling)

    def to_dict(self) -> dict:
        """Canonical plain-data form (stored in model.json)."""
        def terms(ts):
            return [{"name": t.name, "regressor": t.regressor, "scale": t.scale,
                     **({"value": t.value} if t.value is not None else {})} for t in ts]

        return {
            "name": self.name, "description": self.description,
            "states": list(self.states), "inputs": list(self.inputs),
            "time": self.time, "record": self.record, "columns": dict(self.columns),
            "sampling": self.sampling, "interval": list(self.interval) if self.interval else None,
            "equations": [{"name": e.name, "lhs": e.lhs, "kind": e.kind, "bias": e.bias,
                           "terms": terms(e.terms), "candidates": list(e.candidates),
                           "fixed_zero": list(e.fixed_zero)} for e in self.equations],
            "outputs": [{"name": o.name, "column": o.column, "bias": o.bias, "noise": o.noise,
                         "terms": terms(o.terms)} for o in self.outputs],
        }


def model_from_dict(d: dict) -> Model:
    """The :class:`Model` of :meth:`Model.to_dict` output (the ``model`` entry of model.json)."""
    def terms(ts):
        return tuple(Term(t["name"], t["regressor"], float(t.get("scale", 1.0)),
                          None if t.get("value") is None else float(t["value"])) for t in ts)

    eqs = tuple(Equation(e["name"], e["lhs"], e["kind"], terms(e["terms"]), bool(e["bias"]),
                         tuple(e.get("candidates", ())), tuple(e.get("fixed_zero", ()))) for e in d["equations"])
    outs = tuple(Output(o["name"], o["column"], terms(o["terms"]), bool(o["bias"]), o.get("noise", "white"))
                 for o in d.get("outputs", ()))
    interval = d.get("interval")
    return Model(d.get("name", ""), d.get("description", ""), tuple(d["states"]), tuple(d["inputs"]),
                 d.get("time", "t"), d.get("record"), dict(d.get("columns", {})), eqs, outs, "", {},
                 d.get("sampling", "sample"), tuple(interval) if interval else None)


# -- parsing ------------------------------------------------------------------------

def _names(sec: Section, key: str, default=...) -> tuple[str, ...]:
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


def _unknown(sec: Section, allowed: set[str]) -> None:
    extra = sorted(set(sec.data) - allowed)
    if extra:
        raise sec.fail(extra[0], f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _terms(sec: Section | None, allowed_regressors: set[str] | None, what: str) -> tuple[Term, ...]:
    if sec is None:
        return ()
    out: list[Term] = []
    seen: dict[str, str] = {}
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
            scale = ts.number("scale", 1.0)
            if scale == 0.0:
                raise ts.fail("scale", "must not be zero")
            value = ts.number("value") if ts.has("value") else None
            start = ts.number("start") if ts.has("start") else None
            if value is not None and start is not None:
                raise ts.fail("start", "a fixed term (value) has no start")
        else:
            raise sec.fail(name, f"must be a regressor name or a table {{regressor, scale, value}}, got {spec!r}")
        if not _NAME.match(reg):
            raise sec.fail(name, f"regressor {reg!r} is not a valid name")
        if allowed_regressors is not None and reg not in allowed_regressors:
            raise sec.fail(name, f"regressor {reg!r} is neither a state nor an input of the model ({what})")
        if reg in seen:
            raise sec.fail(name, f"regressor {reg!r} already appears in term {seen[reg]}")
        seen[reg] = name
        out.append(Term(name, reg, scale, value, start))
    return tuple(out)


def parse_model(data: dict, path: str = "model.toml") -> Model:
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
    m = top.section("model", {})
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
    interval = None
    if m.has("interval"):
        interval = _names(m, "interval")
        if len(interval) != 2:
            raise m.fail("interval", f"must name two columns (start, end), got {list(interval)!r}")
    sv = set(states) | set(inputs)

    cols = top.section("columns", {})
    columns: dict[str, str] = {}
    for k in cols.data:
        columns[k] = cols.string(k)

    eqs_sec = top.section("equations")
    if not eqs_sec.data:
        raise ConfigError("must define at least one equation", path, "key equations")
    equations: list[Equation] = []
    pnames: dict[str, str] = {}
    derived: dict[str, str] = {}
    for ename in eqs_sec.data:
        es = eqs_sec.section(ename)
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
            allowed = sv
        terms = _terms(es.section("terms", {}), allowed, f"equation {ename}")
        for t in terms:
            if t.estimated:
                if t.name in pnames:
                    raise es.fail(f"terms.{t.name}", f"parameter name already used in {pnames[t.name]}")
                pnames[t.name] = f"equation {ename}"
        bias = es.raw("bias", False)
        if not isinstance(bias, bool):
            raise es.fail("bias", f"must be true or false, got {bias!r}")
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
        cand = tuple(cand) + tuple(t.regressor for t in terms if t.estimated and t.regressor not in cand)
        equations.append(Equation(ename, lhs, kind, terms, bias, cand, fixed_zero))

    missing = [s for s in states if s not in derived]
    if missing:
        raise ConfigError(f"state {missing[0]!r} has no equation (every state needs derivative = \"{missing[0]}\")",
                          path, "key equations")

    outputs: list[Output] = []
    if top.has("outputs"):
        if not states:
            raise top.fail("outputs", "outputs need states")
        osec = top.section("outputs")
        if not osec.data:
            raise top.fail("outputs", "[outputs] is empty: list the measured outputs, or leave the table out "
                                      "(every state measured)")
        for oname in osec.data:
            os_ = osec.section(oname)
            _unknown(os_, _OUT_KEYS)
            column = os_.string("column", columns.get(oname, oname))
            if os_.has("state") and os_.has("terms"):
                raise os_.fail("state", "give either state or terms, not both")
            if os_.has("state"):
                st = os_.string("state")
                if st not in states:
                    raise os_.fail("state", f"{st!r} is not a state")
                terms = (Term(f"C_{oname}_{st}", st, 1.0, 1.0),)
            else:
                terms = _terms(os_.section("terms"), sv, f"output {oname}")
                if not any(t.regressor in states for t in terms):
                    raise os_.fail("terms", "an output must depend on at least one state")
            for t in terms:
                if t.estimated:
                    if t.name in pnames:
                        raise os_.fail(f"terms.{t.name}", f"parameter name already used in {pnames[t.name]}")
                    pnames[t.name] = f"output {oname}"
            bias = os_.raw("bias", False)
            if not isinstance(bias, bool):
                raise os_.fail("bias", f"must be true or false, got {bias!r}")
            noise = os_.string("noise", "white")
            if noise not in NOISES:
                raise os_.fail("noise", f"must be one of {', '.join(NOISES)}, got {noise!r}")
            outputs.append(Output(oname, column, terms, bias, noise))
    elif states:
        outputs = [Output(s, columns.get(s, s), (Term(f"C_{s}", s, 1.0, 1.0),), False) for s in states]

    model = Model(name, description, states, inputs, time, record, {}, tuple(equations), tuple(outputs),
                  path, data, sampling, interval)
    full_cols = {v: columns.get(v, v) for v in model.variables()}
    return Model(name, description, states, inputs, time, record, full_cols, tuple(equations),
                 tuple(outputs), path, data, sampling, interval)


def load_model(path: str | os.PathLike | None = None) -> Model:
    """Load and validate a ``model.toml`` (the shipped Eq. 25 default when ``path`` is None)."""
    p = os.fspath(path) if path is not None else str(DEFAULT_MODEL_PATH)
    return parse_model(load_toml(p), p)


def default_model() -> Model:
    """The note's Eq. 25 with Table 2's structure (``default_model.toml``)."""
    return load_model(None)
