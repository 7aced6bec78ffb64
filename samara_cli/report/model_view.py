"""The identified model as the report shows it: Table 2 rows, matrices, eigenvalues, zeros, and
the model's outputs recomputed from A, B and the trim table's perturbation series (Fig. 9).

``model.json`` is written by ``samara sysid`` (:func:`samara_cli.sysid.identify.identify`); it is read
defensively (``.get``, a few accepted spellings) so that a partial or older file gives what it can.
What is used from it: ``model`` (states, inputs, column and time names), per method
``parameters``, ``A``/``B``, per-record biases, ``eigenvalues``, ``zeros``, ``fits``; ``data``
(records, grid step); the output-error ``solver.segments`` (multiple shooting: each segment's
initial state); ``skipped`` reasons.

The model outputs of Fig. 9 are recomputed in :mod:`samara_cli.report.modelfit`.

References
----------
.. [1] Klein, V. and Morelli, E. A., "Aircraft System Identification", AIAA, 2006, ch. 5-6, §11.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_STATES = ("u", "w", "omega", "beta0", "beta1c")
DEFAULT_INPUTS = ("theta0",)
ANGLES = frozenset({"beta0", "beta1c", "beta1s", "theta0", "gamma", "beta"})
METHODS = ("equation_error", "output_error")
_EST_KEYS = ("estimate", "value", "theta", "mean")
_SE_RAW_KEYS = ("se_raw", "se", "std_error", "se_conventional", "conventional_se", "s_raw", "stderr")
_SE_COR_KEYS = ("se_corrected", "corrected_se", "se_colored", "se_corr", "std_error_corrected", "s_corrected",
                "stderr_corrected")


@dataclass(frozen=True)
class Estimate:
    value: float
    se_raw: float | None = None
    se_corrected: float | None = None
    poorly_identified: bool = False


@dataclass(frozen=True)
class LinearModel:
    """ẋ = A x + B u + bias, states/inputs named as the trim table's ``d_<name>`` columns."""

    method: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    a: np.ndarray
    b: np.ndarray
    bias: np.ndarray


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _first(d: dict, keys: tuple[str, ...]) -> float | None:
    for k in keys:
        if k in d:
            v = _num(d[k])
            if v is not None:
                return v
    return None


def _model_section(model: dict | None) -> dict:
    m = (model or {}).get("model")
    return m if isinstance(m, dict) else {}


def structure(model: dict | None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(states, inputs) named in the model file, else Eq. 25's."""
    m = _model_section(model)
    s = (model or {}).get("structure")
    s = s if isinstance(s, dict) else {}
    states = m.get("states") or s.get("states") or (model or {}).get("states") or DEFAULT_STATES
    inputs = m.get("inputs") or s.get("inputs") or (model or {}).get("inputs") or DEFAULT_INPUTS
    return tuple(str(x) for x in states), tuple(str(x) for x in inputs)


def column_names(model: dict | None) -> tuple[dict[str, str], str]:
    """(variable -> data column, time column): the model file's ``columns``, else ``d_<name>`` and ``t``."""
    m = _model_section(model)
    states, inputs = structure(model)
    cols = m.get("columns") if isinstance(m.get("columns"), dict) else {}
    return {v: str(cols.get(v, f"d_{v}")) for v in states + inputs}, str(m.get("time") or "t")


def unavailable(model: dict | None, method: str) -> str | None:
    """Why a method has no result (``skipped`` in the file), or None."""
    blk = method_block(model, method)
    return str(blk["skipped"]) if "skipped" in blk else None


def method_block(model: dict | None, method: str) -> dict:
    m = (model or {}).get(method)
    if isinstance(m, dict):
        return m
    est = (model or {}).get("estimates")
    if isinstance(est, dict) and isinstance(est.get(method), dict):
        return est[method]
    return {}


def parameters(model: dict | None, method: str) -> dict[str, tuple[Estimate, dict]]:
    """Parameter name -> (estimate, raw entry) for one method; accepts a list of dicts or a dict."""
    raw = method_block(model, method).get("parameters")
    out: dict[str, tuple[Estimate, dict]] = {}
    items: list[tuple[str, Any]] = []
    if isinstance(raw, dict):
        items = [(str(k), v) for k, v in raw.items()]
    elif isinstance(raw, list):
        items = [(str(p.get("name", f"p{i}")), p) for i, p in enumerate(raw) if isinstance(p, dict)]
    for name, v in items:
        if isinstance(v, dict):
            val = _first(v, _EST_KEYS)
            if val is None:
                continue
            out[name] = (Estimate(val, _first(v, _SE_RAW_KEYS), _first(v, _SE_COR_KEYS),
                                  v.get("identified") == "poorly"), v)
        elif _num(v) is not None:
            out[name] = (Estimate(float(v)), {})
    return out


def table2(model: dict | None) -> list[tuple[str, Estimate | None, Estimate | None]]:
    """Rows (name, equation error, output error) in the model file's order."""
    ee, oe = parameters(model, "equation_error"), parameters(model, "output_error")
    names = list(ee) + [n for n in oe if n not in ee]
    return [(n, ee[n][0] if n in ee else None, oe[n][0] if n in oe else None) for n in names]


def _matrix(v: Any, shape: tuple[int, int]) -> np.ndarray | None:
    try:
        m = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if m.ndim == 1 and shape[1] == 1 and m.shape[0] == shape[0]:
        m = m[:, None]
    return m if m.shape == shape and np.isfinite(m).all() else None


def linear_model(model: dict | None, method: str) -> LinearModel | None:
    """A, B (and bias) of one method, from its matrices or else from its parameter entries
    (``equation``/``regressor`` fields, or ``A[i,j]``-style names)."""
    if not model or unavailable(model, method):
        return None
    states, inputs = structure(model)
    ns, ni = len(states), len(inputs)
    blk = method_block(model, method)
    mats = blk.get("matrices") if isinstance(blk.get("matrices"), dict) else blk
    a = _matrix(mats.get("A"), (ns, ns))
    b = _matrix(mats.get("B"), (ns, ni))
    bias = np.zeros(ns)
    if a is None or b is None:
        a, b = np.zeros((ns, ns)), np.zeros((ns, ni))
        found = False
        for name, (est, entry) in parameters(model, method).items():
            eq, reg = entry.get("equation") or entry.get("state"), entry.get("regressor")
            if eq is None and name.startswith(("A[", "B[")) and name.endswith("]"):
                try:
                    i, j = (int(x) for x in name[2:-1].split(","))
                except ValueError:
                    continue
                (a if name[0] == "A" else b)[i, j] = est.value
                found = True
                continue
            eq = str(eq).removeprefix("d_").removesuffix("_dot") if eq is not None else None
            if eq not in states:
                continue
            i = states.index(eq)
            reg = str(reg).removeprefix("d_") if reg is not None else None
            value = est.value * (_num(entry.get("scale")) or 1.0)
            if reg in states:
                a[i, states.index(reg)] = value
            elif reg in inputs:
                b[i, inputs.index(reg)] = value
            elif reg in ("bias", "1", "const", "constant"):
                bias[i] = value
            else:
                continue
            found = True
        if not found:
            return None
    bias = biases(model, method).get("", bias)
    return LinearModel(method, states, inputs, a, b, bias)


def _complex(v: Any) -> complex | None:
    if isinstance(v, dict):
        re = _num(v.get("re", v.get("real")))
        im = _num(v.get("im", v.get("imag", 0.0)))
        return complex(re, im or 0.0) if re is not None else None
    if isinstance(v, (list, tuple)) and len(v) == 2:
        re, im = _num(v[0]), _num(v[1])
        return complex(re, im) if re is not None and im is not None else None
    if isinstance(v, str):
        try:
            return complex(v.replace(" ", "").replace("i", "j"))
        except ValueError:
            return None
    re = _num(v)
    return complex(re, 0.0) if re is not None else None


def eigenvalues(model: dict | None, method: str) -> np.ndarray | None:
    """Eigenvalues listed for the method (or the file), else those of its A."""
    blk = method_block(model, method)
    for src in (blk, (model or {}).get("analysis", {}).get(method, {}) if isinstance((model or {}).get("analysis"),
                                                                                     dict) else {}):
        ev = src.get("eigenvalues") if isinstance(src, dict) else None
        if isinstance(ev, list) and ev:
            vals = [_complex(e.get("value", e) if isinstance(e, dict) and "value" in e else e) for e in ev]
            if all(v is not None for v in vals):
                return np.array(vals, dtype=complex)
    lm = linear_model(model, method)
    return np.linalg.eigvals(lm.a) if lm is not None else None


def transmission_zeros(model: dict | None, method: str) -> dict[str, list[tuple[complex, bool]]]:
    """Output -> [(zero, right-half-plane)] listed in the file, else computed from A, B with each
    state as the output (SISO numerator roots of C (sI - A)⁻¹ B for the first input)."""
    blk = method_block(model, method)
    for src in (blk, model or {}):
        z = src.get("zeros", src.get("transmission_zeros")) if isinstance(src, dict) else None
        if isinstance(z, dict) and z:
            out: dict[str, list[tuple[complex, bool]]] = {}
            for name, lst in z.items():
                if isinstance(lst, dict):        # {output: {input: {"zeros": [...] | None, ...}}}
                    first = next(iter(lst.values()), None) if "zeros" not in lst else lst
                    lst = (first or {}).get("zeros") if isinstance(first, dict) else None
                    lst = lst or []
                zs = []
                for e in lst if isinstance(lst, list) else []:
                    c = _complex(e.get("value", e) if isinstance(e, dict) and "value" in e else e)
                    if c is not None:
                        rhp = bool(e.get("rhp", c.real > 0)) if isinstance(e, dict) else c.real > 0
                        zs.append((c, rhp))
                out[str(name)] = zs
            return out
    lm = linear_model(model, method)
    if lm is None:
        return {}
    from scipy.signal import ss2tf

    out = {}
    for i, s in enumerate(lm.states):
        c = np.zeros((1, len(lm.states)))
        c[0, i] = 1.0
        num, _ = ss2tf(lm.a, lm.b[:, :1], c, np.zeros((1, 1)))
        coeffs = np.trim_zeros(np.where(np.abs(num[0]) > 1e-12 * max(1.0, np.abs(num[0]).max()), num[0], 0.0), "f")
        roots = np.roots(coeffs) if len(coeffs) > 1 else np.array([], complex)
        out[s] = [(complex(r), bool(r.real > 0)) for r in roots]
    return out


def fits(model: dict | None, method: str, kind: str | None = None) -> dict[str, float]:
    """State -> R² listed in the file for ``kind`` ``"xdot"`` or ``"x"`` (default: the method's own,
    ẋ for equation error, x for output error). Accepts ``fits: {kind: {state: {"r2"}}}``,
    ``{state: number | {"r2"}}`` or a list of ``{"state", "r2"}``."""
    kind = kind or ("xdot" if method == "equation_error" else "x")
    f = method_block(model, method).get("fits")
    if isinstance(f, dict) and any(k in f for k in ("x", "xdot", "response")):
        f = f.get(kind)
    elif kind != ("xdot" if method == "equation_error" else "x"):
        return {}
    out: dict[str, float] = {}
    if isinstance(f, dict):
        for k, v in f.items():
            val = _first(v, ("r2", "R2", "fit")) if isinstance(v, dict) else _num(v)
            if val is not None:
                out[str(k)] = val
    elif isinstance(f, list):
        for e in f:
            if isinstance(e, dict) and ("state" in e or "name" in e):
                val = _first(e, ("r2", "R2", "fit"))
                if val is not None:
                    out[str(e.get("state", e.get("name")))] = val
    return out


def biases(model: dict | None, method: str, outputs: bool = False) -> dict[str, np.ndarray]:
    """Record name -> bias per state equation (``""``: a bias for every record); with ``outputs``,
    the output biases instead (sysid's ``bias_y_<output>``; outputs are taken to be the states)."""
    states, _ = structure(model)
    cols, _ = column_names(model)
    by_col = {c: v for v, c in cols.items()}
    blk = method_block(model, method)
    out: dict[str, np.ndarray] = {}

    def put(record: Any, var: Any, value: Any) -> None:
        var = str(var).split("@", 1)[0]
        is_out = var.startswith("bias_y_")
        if is_out != outputs:
            return
        var = var[7:] if is_out else var
        var = by_col.get(var, var)
        if var not in states and var.startswith("bias_"):        # sysid names a state bias "bias_<state>"
            var = by_col.get(var[5:], var[5:])
        val = _num(value)
        if var in states and val is not None:
            out.setdefault(str(record if record is not None else ""), np.zeros(len(states)))[states.index(var)] = val

    eqs = blk.get("equations") if not outputs else None
    if isinstance(eqs, dict):
        for name, e in eqs.items():
            if isinstance(e, dict):
                for b in e.get("biases") or []:
                    if isinstance(b, dict):
                        put(b.get("record"), e.get("lhs", name), b.get("estimate"))
    lst = blk.get("biases")
    if isinstance(lst, list):
        for b in lst:
            if isinstance(b, dict):
                put(b.get("record"), b.get("variable", b.get("equation")), b.get("estimate"))
    raw = blk.get("bias") if not outputs else None
    if isinstance(raw, dict):
        for v, x in raw.items():
            put("", v, x)
    elif isinstance(raw, list) and len(raw) == len(states):
        for v, x in zip(states, raw, strict=True):
            put("", v, x)
    return out


def input_hold(model: dict | None) -> str:
    """How the input varies between samples in the model's simulation: ``"linear"`` (first-order hold)
    or ``"zoh"``: sysid's ``parameters.input_hold``, else read from the output-error method text."""
    p = (model or {}).get("parameters")
    if isinstance(p, dict) and p.get("input_hold") in ("linear", "zoh"):
        return str(p["input_hold"])
    text = str(method_block(model, "output_error").get("method", "")).lower()
    if "first-order hold" in text or "linear between samples" in text:
        return "linear"
    return "zoh"


def data_records(model: dict | None) -> tuple[list[tuple[str, float, float]], float | None]:
    """([(record name, t_start, t_end)] of the first table, grid step) from ``data``."""
    d = (model or {}).get("data")
    if not isinstance(d, dict):
        return [], None
    recs = []
    for r in d.get("records") or []:
        if isinstance(r, dict) and r.get("source", 0) in (0, None):
            a, b = _num(r.get("t_start_s")), _num(r.get("t_end_s"))
            if a is not None and b is not None:
                recs.append((str(r.get("name", f"record {len(recs)}")), a, b))
    dt = _num(d.get("dt_s"))
    return recs, dt if dt is not None and dt > 0 else None


def shooting_segments(model: dict | None) -> list[tuple[str, float, float, np.ndarray]]:
    """Output-error segments (record, t_start, t_end, x0) from ``output_error.solver.segments``."""
    states, _ = structure(model)
    solver = method_block(model, "output_error").get("solver")
    segs = solver.get("segments") if isinstance(solver, dict) else None
    out = []
    for sgm in segs or []:
        if not isinstance(sgm, dict):
            continue
        a, b, x0 = _num(sgm.get("t_start_s")), _num(sgm.get("t_end_s")), sgm.get("x0")
        if a is None or b is None or not isinstance(x0, dict):
            continue
        vals = [_num(x0.get(s)) for s in states]
        if all(v is not None for v in vals):
            out.append((str(sgm.get("record", "")), a, b, np.array(vals, dtype=np.float64)))
    return out


def to_display(name: str, values: np.ndarray) -> np.ndarray:
    """Angles in degrees for figures (DESIGN §4); other quantities unchanged."""
    base = name.removeprefix("d_").removesuffix("_dot")
    return np.degrees(values) if base in ANGLES else values
