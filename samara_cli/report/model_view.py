"""The identified model as the report shows it: Table 2 rows, the structure check, eigenvalues,
zeros and fits, read from ``model.json`` through the typed result only.

``model.json`` is written by ``samara sysid`` (:func:`samara_cli.sysid.identify.identify`,
:meth:`~samara_cli.sysid.result.IdentificationResult.to_json`) and read here with
:meth:`~samara_cli.sysid.result.IdentificationResult.from_dict`: no key is guessed, nothing is
read with a fallback. A file that does not parse (hand-written, another schema version) is
:class:`UnreadableModel`, a :class:`~samara_cli.errors.FormatError` naming the key that is wrong,
which is also a :class:`~samara_cli.report.figures.Missing`: every figure built on the model is
replaced by the report's "not drawn" note with that reason, never by a figure made another way.

Every function takes ``model``: the parsed JSON (``Run.model``), an
:class:`~samara_cli.sysid.result.IdentificationResult`, or None (no model: empty answers). A
JSON document is parsed once (the last few are cached).

Orders follow the model file (the note's order): Table 2 rows are
``result.parameter_order``, the structure table the model's equations, zeros and fits the
model's outputs/states.

The model outputs of Fig. 9 are the sysid stage's own replay (:mod:`samara_cli.report.modelfit`).

References
----------
.. [1] Klein, V. and Morelli, E. A., "Aircraft System Identification", AIAA, 2006, ch. 5-6, §11.2.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from samara_cli.errors import FormatError
from samara_cli.report.figures import Missing
from samara_cli.sysid.result import (
    Channel,
    IdentificationResult,
    MethodResult,
    Mode,
    ParameterEstimate,
    RecordInfo,
    StructureEquation,
)

#: what the functions accept as the model: parsed model.json, the typed result, or no model
ModelSource = IdentificationResult | Mapping[str, Any] | None

ANGLES = frozenset({"beta0", "beta1c", "beta1s", "theta0", "gamma", "beta"})
METHODS = ("equation_error", "output_error")


class UnreadableModel(FormatError, Missing):
    """model.json is not a samara identification result (the message names the wrong key).

    A :class:`~samara_cli.errors.FormatError` for library callers and a
    :class:`~samara_cli.report.figures.Missing` for the report (the figure's note)."""


_CACHE: list[tuple[Mapping[str, Any], IdentificationResult | UnreadableModel]] = []
_CACHE_SIZE = 4


def result_of(model: ModelSource) -> IdentificationResult | None:
    """The typed result of ``model`` (None: no model).

    Raises
    ------
    UnreadableModel
        The document does not parse as an :class:`IdentificationResult`.
    """
    if model is None or isinstance(model, IdentificationResult):
        return model
    cached = [got for doc, got in _CACHE if doc is model]
    if cached:
        got = cached[0]
    else:
        try:
            got = IdentificationResult.from_dict(dict(model))
        except FormatError as e:
            got = UnreadableModel(f"model.json: {e.message.removeprefix('model file: ')}")
        _CACHE.append((model, got))            # holds a reference: the identity stays unique
        del _CACHE[:-_CACHE_SIZE]
    if isinstance(got, UnreadableModel):
        raise got
    return got


def problem(model: ModelSource) -> str | None:
    """Why ``model`` cannot be read (None: it can, or there is no model)."""
    try:
        result_of(model)
    except UnreadableModel as e:
        return e.message
    return None


def _method(model: ModelSource, method: str) -> MethodResult | None:
    res = result_of(model)
    return res.method(method) if res is not None else None


# -- structure ----------------------------------------------------------------------------------

def structure(model: ModelSource) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(states, inputs) of the identified model (empty without a model)."""
    res = result_of(model)
    if res is None:
        return (), ()
    return tuple(res.model.states), tuple(res.model.inputs)


def column_names(model: ModelSource) -> tuple[dict[str, str], str]:
    """(variable -> data column, time column) of the model file (``{}``, ``"t"`` without a model)."""
    res = result_of(model)
    if res is None:
        return {}, "t"
    m = res.model
    return {v: m.column(v) for v in m.states + m.inputs}, m.time


def unavailable(model: ModelSource, method: str) -> str | None:
    """Why a method has no result (its ``skipped`` reason), or None."""
    res = result_of(model)
    return res.skipped(method) if res is not None else None


def warnings(model: ModelSource) -> tuple[str, ...]:
    """The sysid stage's warnings (``result.warnings``)."""
    res = result_of(model)
    return res.warnings if res is not None else ()


def records_used(model: ModelSource) -> tuple[RecordInfo, ...]:
    """The records the identification used (``result.data.records``)."""
    res = result_of(model)
    return res.data.records if res is not None else ()


# -- Table 2 ------------------------------------------------------------------------------------

class Table2Row(NamedTuple):
    """One row of Table 2: a structural parameter and its estimate by each method (None: the
    method did not estimate it, or was skipped)."""

    name: str
    equation_error: ParameterEstimate | None
    output_error: ParameterEstimate | None


def table2(model: ModelSource) -> list[Table2Row]:
    """Table 2's rows in the model file's order (``result.parameter_order``), then any parameter
    of a method that the order does not list (a structure chosen by stepwise regression)."""
    res = result_of(model)
    if res is None:
        return []
    ee, oe = res.ee.parameters, res.oe.parameters if res.oe is not None else {}
    names = list(res.parameter_order)
    names += [n for n in list(ee) + list(oe) if n not in names]
    return [Table2Row(n, ee.get(n), oe.get(n)) for n in names if n in ee or n in oe]


def ee_uncalibrated(model: ModelSource) -> str | None:
    """Why the equation-error standard errors are not calibrated (model.json's
    ``equation_error.calibration`` when ``calibrated`` is false), else None."""
    res = result_of(model)
    if res is None or res.ee.calibrated is not False:
        return None
    return res.ee.calibration or "not calibrated"


def poor_rel_se(model: ModelSource) -> float | None:
    """The relative standard error above which a parameter is called poorly identified."""
    res = result_of(model)
    return float(res.options.poor_rel_se) if res is not None else None


def poorly_identified(model: ModelSource, method: str) -> tuple[str, ...] | None:
    """The method's poorly identified parameters (None: no result)."""
    blk = _method(model, method)
    return blk.poorly_identified if blk is not None else None


class StructureRow(NamedTuple):
    """Stepwise regression beside the model file on one equation."""

    equation: str
    check: StructureEquation


class StructureView(NamedTuple):
    f_enter: float
    f_remove: float
    rows: list[StructureRow]


def structure_check(model: ModelSource) -> StructureView | None:
    """The structure check (stepwise regression beside the model file), its equations in the
    model's order (None: stepwise regression was not run)."""
    res = result_of(model)
    if res is None or res.structure is None:
        return None
    eqs = res.structure.equations
    order = [e.name for e in res.model.equations if e.name in eqs]
    order += [n for n in eqs if n not in order]
    return StructureView(res.structure.f_enter, res.structure.f_remove, [StructureRow(n, eqs[n]) for n in order])


# -- fits, modes, zeros -------------------------------------------------------------------------

def fits(model: ModelSource, method: str, kind: str | None = None) -> dict[str, float]:
    """State/output -> R² the stage computed, for ``kind`` ``"xdot"`` or ``"x"`` (default: the
    method's own, ẋ for equation error, x for output error); entries without an R² are left out."""
    blk = _method(model, method)
    if blk is None:
        return {}
    kind = kind or ("xdot" if method == "equation_error" else "x")
    table = {"x": blk.fits.x, "xdot": blk.fits.xdot, "response": blk.fits.response}[kind]
    return {k: f.r2 for k, f in (table or {}).items() if f.r2 is not None}


def modes(model: ModelSource, method: str) -> tuple[Mode, ...] | None:
    """The method's eigenvalues with damping and stability (None: no state model or no result)."""
    blk = _method(model, method)
    return blk.eigenvalues if blk is not None else None


def eigenvalues(model: ModelSource, method: str) -> npt.NDArray[np.complex128] | None:
    """The method's eigenvalues as complex numbers (None: no state model or no result)."""
    ms = modes(model, method)
    return np.array([m.value for m in ms], dtype=np.complex128) if ms is not None else None


class ZeroRow(NamedTuple):
    """The transmission zeros of one input -> output channel."""

    output: str
    input: str
    channel: Channel


def zeros(model: ModelSource, method: str) -> list[ZeroRow]:
    """Every channel's zeros, outputs and inputs in the model's order (empty: no result)."""
    res = result_of(model)
    blk = _method(model, method)
    if res is None or blk is None or blk.zeros is None:
        return []
    outs = [o.name for o in res.model.outputs if o.name in blk.zeros]
    outs += [o for o in blk.zeros if o not in outs]
    rows: list[ZeroRow] = []
    for o in outs:
        ins = [i for i in res.model.inputs if i in blk.zeros[o]] + [i for i in blk.zeros[o] if i not in res.model.inputs]
        rows.extend(ZeroRow(o, i, blk.zeros[o][i]) for i in ins)
    return rows


def transmission_zeros(model: ModelSource, method: str) -> dict[str, list[tuple[complex, bool]]]:
    """Output -> [(zero, non-minimum phase)] of the first input's channels, in the model's
    order; the flag is :attr:`~samara_cli.sysid.result.Zero.non_minimum_phase` (positive real part
    and no pole cancels it). A channel with no transmission has no zeros."""
    res = result_of(model)
    if res is None or not res.model.inputs:
        return {}
    first = res.model.inputs[0]
    return {r.output: [(z.value, z.non_minimum_phase) for z in (r.channel.zeros or ())]
            for r in zeros(model, method) if r.input == first}


def to_display(name: str, values: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angles in degrees for figures (DESIGN §4); other quantities unchanged."""
    base = name.removeprefix("d_").removesuffix("_dot")
    v = np.asarray(values, dtype=np.float64)
    return np.degrees(v) if base in ANGLES else v
