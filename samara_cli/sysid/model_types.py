"""The validated form of a model file (:mod:`samara_cli.sysid.model_file`): terms, equations,
outputs and the model, as frozen dataclasses, and their plain-data round trip
(:meth:`Model.to_dict`, :func:`model_from_dict`, the ``model`` entry of model.json).

The TOML parser and validator that builds them is :func:`samara_cli.sysid.model_file.parse_model`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SAMPLINGS = ("sample", "average")
NOISES = ("white", "differenced")
#: ``white_share = "turn"``: the white share of a chord speed in a turn, sin of the table's turn
#: angle per revolution (:mod:`samara_cli.sysid.noise_model`)
TURN = "turn"
#: ``[model] perturbation``: variables as given, or minus their first sample / their mean per record
PERTURBATIONS = ("none", "first", "mean")
#: ``[model] initial_state``: output error estimates each segment's initial state, or fixes each
#: record's at zero, or at the first sample of the states
INITIAL_STATES = ("estimate", "zero", "first")
#: ``[model] discretization`` -> the input hold of the simulation (:mod:`.statespace`)
DISCRETIZATIONS = {"zoh": "zoh", "foh": "linear", "rk2": "rk2"}
#: the regressor of a constant (a named bias): the implicit input whose value is 1
CONSTANT = "1"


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
    scale_expr, value_expr : str
        The expressions of ``scale`` and ``value`` over the model's constants
        (:mod:`.model_expr`), evaluated per record (:func:`samara_cli.sysid.prepare.prepare_records`);
        empty when given as numbers. ``scale`` and ``value`` then hold the values the model's
        single state-space form uses (the sample-weighted mean over the records).
    """

    name: str
    regressor: str
    scale: float = 1.0
    value: float | None = None
    start: float | None = None
    scale_expr: str = ""
    value_expr: str = ""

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

    ``white_share`` (differenced noise only): the error is e(i+1) − e(i) + w(i) with w white of
    ``white_share`` times the standard deviation of e, a number, or in ``white_share_expr``
    an expression over the model's constants (per record) or :data:`TURN`. A speed measured
    as the length of each revolution's chord in a turn has one: the chord turns by the turn
    angle α per revolution, so the shared end point's error enters its two revolutions along
    directions α apart, and its cross-track part, sin α of it, does not cancel (lag-1
    correlation −cos α / 2 instead of −½); ``"turn"`` takes α from the trim table
    (:func:`samara_cli.sysid.prepare.table_turn_angle`) and that exact moving average
    (:func:`samara_cli.sysid.noise_model.turn_share`). Output error then whitens by a leaky
    running sum (:func:`samara_cli.sysid.noise_model.ma_root`).
    """

    name: str
    column: str
    terms: tuple[Term, ...]
    bias: bool
    noise: str = "white"
    white_share: float = 0.0
    white_share_expr: str = ""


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
    moments : dict
        Input -> (column of its first, column of its second shifted-Legendre coefficient over
        each interval) (averaged data, optional: the ``"legendre"`` input hold; the trim
        stage's ``theta0_l1``, ``theta0_l2``).
    constants : dict
        ``[constants]``: name -> number, or expression text over the earlier constants and
        ``mean(column)`` (:mod:`.model_expr`), in file order; evaluated per record.
    perturbation : {"none", "first", "mean"}
        Every variable and output the model reads is taken minus its first sample, or minus
        its mean, per record — except the ``absolute`` ones.
    absolute : tuple of str
        Variables (and output names) not perturbed (default: those whose column starts with
        ``d_``, already perturbations of a trim table).
    initial_state : {"estimate", "zero", "first"}
        Output error: each segment's initial state estimated, or each record's fixed at zero
        or at its first sample (whole records, no shooting segments).
    discretization : {"zoh", "foh", "rk2"} or None
        Simulation: exact zero- or first-order hold, or SIDPAC's second-order Runge–Kutta
        (:func:`samara_cli.sysid.statespace.discretize`); None: the ``input_hold`` option.
    """

    name: str
    description: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    time: str
    record: str | None
    columns: dict[str, str]
    equations: tuple[Equation, ...]
    outputs: tuple[Output, ...]
    path: str = ""
    source: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    sampling: str = "sample"
    interval: tuple[str, str] | None = None
    moments: dict[str, tuple[str, str]] = field(default_factory=dict)
    constants: dict[str, float | str] = field(default_factory=dict)
    perturbation: str = "none"
    absolute: tuple[str, ...] = ()
    initial_state: str = "estimate"
    discretization: str | None = None

    @property
    def is_state_space(self) -> bool:
        """True when every state has a derivative equation (output error is possible)."""
        return bool(self.states)

    def column(self, var: str) -> str:
        return self.columns.get(var, var)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the estimated structural parameters, in equation order (a parameter shared by
        several equations or outputs once, at its first use)."""
        return tuple(dict.fromkeys(tuple(t.name for e in self.equations for t in e.estimated_terms) + tuple(
            t.name for o in self.outputs for t in o.terms if t.estimated)))

    @property
    def shared(self) -> bool:
        """Whether a parameter appears in more than one equation or output."""
        seen: set[str] = set()
        for ts in [e.estimated_terms for e in self.equations] + [tuple(t for t in o.terms if t.estimated)
                                                                  for o in self.outputs]:
            mine = {t.name for t in ts}
            if mine & seen:
                return True
            seen |= mine
        return False

    def is_absolute(self, var: str) -> bool:
        """Whether ``var`` (a variable or an output name) is taken as given by the perturbation."""
        if var == CONSTANT:
            return True
        col = self.columns.get(var, var)
        for o in self.outputs:
            if o.name == var:
                col = o.column
        return var in self.absolute or (not self.absolute and col.startswith("d_"))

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
        eqs: list[Equation] = []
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
        from dataclasses import replace

        return replace(self, equations=tuple(eqs))

    def with_measurement(self, sampling: str | None = None, noise: str | dict[str, str] | None = None) -> Model:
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

    def to_dict(self) -> dict[str, Any]:
        """Canonical plain-data form (stored in model.json)."""
        def terms(ts: tuple[Term, ...]) -> list[dict[str, Any]]:
            return [{"name": t.name, "regressor": t.regressor, "scale": t.scale,
                     **({"value": t.value} if t.value is not None else {}),
                     **({"scale_expr": t.scale_expr} if t.scale_expr else {}),
                     **({"value_expr": t.value_expr} if t.value_expr else {})} for t in ts]

        extra: dict[str, Any] = {}
        if self.constants:
            extra["constants"] = dict(self.constants)
        if self.perturbation != "none":
            extra["perturbation"] = self.perturbation
        if self.absolute:
            extra["absolute"] = list(self.absolute)
        if self.initial_state != "estimate":
            extra["initial_state"] = self.initial_state
        if self.discretization is not None:
            extra["discretization"] = self.discretization

        return {
            "name": self.name, "description": self.description,
            "states": list(self.states), "inputs": list(self.inputs),
            "time": self.time, "record": self.record, "columns": dict(self.columns),
            "sampling": self.sampling, "interval": list(self.interval) if self.interval else None,
            "moments": {k: list(v) for k, v in self.moments.items()},
            "equations": [{"name": e.name, "lhs": e.lhs, "kind": e.kind, "bias": e.bias,
                           "terms": terms(e.terms), "candidates": list(e.candidates),
                           "fixed_zero": list(e.fixed_zero)} for e in self.equations],
            "outputs": [{"name": o.name, "column": o.column, "bias": o.bias, "noise": o.noise,
                         "terms": terms(o.terms),
                         **({"white_share": o.white_share} if o.white_share else {}),
                         **({"white_share_expr": o.white_share_expr} if o.white_share_expr else {})}
                        for o in self.outputs],
            **extra,
        }


def model_from_dict(d: dict[str, Any]) -> Model:
    """The :class:`Model` of :meth:`Model.to_dict` output (the ``model`` entry of model.json)."""
    def terms(ts: list[dict[str, Any]]) -> tuple[Term, ...]:
        return tuple(Term(t["name"], t["regressor"], float(t.get("scale", 1.0)),
                          None if t.get("value") is None else float(t["value"]), None,
                          str(t.get("scale_expr", "")), str(t.get("value_expr", ""))) for t in ts)

    eqs = tuple(Equation(e["name"], e["lhs"], e["kind"], terms(e["terms"]), bool(e["bias"]),
                         tuple(e.get("candidates", ())), tuple(e.get("fixed_zero", ()))) for e in d["equations"])
    outs = tuple(Output(o["name"], o["column"], terms(o["terms"]), bool(o["bias"]), o.get("noise", "white"),
                        float(o.get("white_share", 0.0)), str(o.get("white_share_expr", "")))
                 for o in d.get("outputs", ()))
    interval = d.get("interval")
    return Model(d.get("name", ""), d.get("description", ""), tuple(d["states"]), tuple(d["inputs"]),
                 d.get("time", "t"), d.get("record"), dict(d.get("columns", {})), eqs, outs, "", {},
                 d.get("sampling", "sample"), _pair(interval) if interval else None,
                 {str(k): _pair(v) for k, v in (d.get("moments") or {}).items()},
                 constants_in_order({str(k): (v if isinstance(v, str) else float(v))
                                     for k, v in (d.get("constants") or {}).items()}),
                 str(d.get("perturbation", "none")), tuple(d.get("absolute", ())),
                 str(d.get("initial_state", "estimate")), d.get("discretization"))


def constants_in_order(constants: dict[str, float | str]) -> dict[str, float | str]:
    """The ``[constants]`` table in an order that evaluates: each after the constants it names,
    ties in the order given. model.json is written with sorted keys, so the table comes back
    alphabetically (``Gam`` before ``Ixx``); a cycle is left as it is, for the evaluation to name."""
    from samara_cli.sysid.model_expr import names, parse

    deps = {k: (names(parse(v))[0] & set(constants)) - {k} if isinstance(v, str) else set()
            for k, v in constants.items()}
    order: list[str] = []
    while len(order) < len(deps):
        ready = [k for k in deps if k not in order and deps[k] <= set(order)]
        if not ready:
            order += [k for k in deps if k not in order]
            break
        order.append(ready[0])
    return {k: constants[k] for k in order}


def _pair(v: Any) -> tuple[str, str]:
    """Two column names (an ``interval`` or a ``moments`` entry)."""
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"expected two column names, got {v!r}")
    return (str(v[0]), str(v[1]))
