"""Compare a run folder with a simulator truth file (``samara run --check``, ``make smoke``).

Three groups of checks, each with a stated tolerance:

- **trim**: the first steady segment's trim values against the truth trim, within
  ``TRIM_SE_FACTOR`` standard errors of the segment mean plus a floor of ``TRIM_REL_FLOOR``
  (relative) for quantities whose scatter is numerically zero (θ0);
- **segment**: the first steady segment found lies inside the simulator's trim segment
  (± 1 revolution) and spans at least 10 revolutions of it;
- **revolutions**: RMS over all matched revolutions of β0, β1s, β1c, Ω and u against the
  per-revolution truth, within ``REV_TOLERANCES`` (about 4x what 0.2 mm marker noise gives);
- **model**: each output-error parameter the identification itself calls well identified
  (``identified`` in model.json: corrected standard error at most ``poor_rel_se`` -- 25 % --
  of the estimate) must lie within ``MODEL_SE_FACTOR`` corrected standard errors of the
  truth plus a floor of ``MODEL_REL_FLOOR`` (2 %) of its value (the pipeline's remaining
  systematic errors, measured by benchmarks/bench_e2e.py, are under one standard deviation
  of the estimates; the floor keeps a flight whose s.e. is tiny from failing on them).
  The ones it calls poorly
  identified are listed, not failed. ``enforce_model=False`` (``samara run --check
  --no-check-model``) reports the model rows without failing on them.

Pure functions; the only I/O is reading the run folder in :func:`check_run`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from samara_cli.errors import InputError
from samara_cli.sysid.result import ParameterEstimate

TRIM_SE_FACTOR = 4.0
TRIM_REL_FLOOR = 1e-4
TRIM_QUANTITIES = ("u", "w", "omega", "beta0", "beta1s", "beta1c", "r_turn", "psi_cg_dot", "theta0")
REV_TOLERANCES = {  # RMS per revolution, SI
    "beta0": math.radians(0.15), "beta1s": math.radians(0.2), "beta1c": math.radians(0.2),
    "omega": 0.05, "u": 0.01,
}
MODEL_SE_FACTOR = 3.0
MODEL_REL_FLOOR = 0.02


@dataclass(frozen=True)
class CheckRow:
    group: str
    quantity: str
    truth: float
    measured: float
    tolerance: float
    ok: bool
    note: str = ""


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def check_trim(trim_summary: dict, truth: dict) -> list[CheckRow]:
    rows: list[CheckRow] = []
    segs = trim_summary.get("segments") or []
    t_trim = truth.get("trim", {})
    if not segs:
        return [CheckRow("segment", "steady segment", 1, 0, 0, False, "no steady segment found")]
    seg = segs[0]
    tseg = t_trim.get("segment", {})
    first, last = tseg.get("rev_first"), tseg.get("rev_last")
    if first is not None and last is not None:
        a, b = int(seg.get("rev_start", -1)), int(seg.get("rev_end", -1))
        overlap = min(b, last) - max(a, first) + 1
        ok = a >= first - 1 and b <= last + 1 and overlap >= 10
        rows.append(CheckRow("segment", "steady revs", float(last - first + 1), float(b - a + 1), 10, ok,
                             f"found {a}–{b}, truth {first}–{last}"))
    values = seg.get("trim", {})
    for q in TRIM_QUANTITIES:
        tv = _num(t_trim.get("u_per_rev" if q == "u" and "u_per_rev" in t_trim else q))
        ent = values.get(q)
        if ent is None or not math.isfinite(tv):
            continue
        mv, se = _num(ent.get("value")), _num(ent.get("se"))
        tol = TRIM_SE_FACTOR * (se if math.isfinite(se) else 0.0) + TRIM_REL_FLOOR * max(abs(tv), 1e-3)
        rows.append(CheckRow("trim", q, tv, mv, tol, bool(abs(mv - tv) <= tol)))
    return rows


def check_revolutions(revs: dict[str, np.ndarray], truth: dict) -> list[CheckRow]:
    tr = truth.get("revolutions", {})
    if "t" not in tr or "t" not in revs or len(revs["t"]) == 0:
        return [CheckRow("revolutions", "matched", 1, 0, 0, False, "no revolutions to compare")]
    tt = np.asarray(tr["t"], dtype=float)
    mt = np.asarray(revs["t"], dtype=float)
    period = float(np.median(np.asarray(tr["period"], dtype=float)))
    j = np.clip(np.searchsorted(tt, mt), 1, len(tt) - 1)
    j = np.where(np.abs(tt[j - 1] - mt) < np.abs(tt[j] - mt), j - 1, j)
    matched = np.abs(tt[j] - mt) < 0.25 * period
    rows = [CheckRow("revolutions", "matched", float(len(tt)), float(matched.sum()), 0.5 * len(tt),
                     bool(matched.sum() >= 0.5 * len(tt)), "revolutions matched to truth by time")]
    for q, tol in REV_TOLERANCES.items():
        if q not in tr or q not in revs:
            continue
        err = np.asarray(revs[q], dtype=float)[matched] - np.asarray(tr[q], dtype=float)[j[matched]]
        err = err[np.isfinite(err)]
        rms = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")
        rows.append(CheckRow("revolutions", f"rms {q}", 0.0, rms, tol, bool(err.size and rms <= tol)))
    return rows


def check_model(parameters: Mapping[str, ParameterEstimate] | None, truth: dict,
                enforce: bool = True) -> list[CheckRow]:
    """Output-error estimates (``result.oe.parameters``; None: output error skipped) against the
    truth's model parameters."""
    tparams = (truth.get("model") or {}).get("parameters") or {}
    rows = []
    for name, ent in (parameters or {}).items():
        if name not in tparams:
            continue
        tv, est = _num(tparams[name]), ent.estimate
        se = ent.se_corrected if ent.se_corrected is not None else float("nan")
        if not (math.isfinite(est) and math.isfinite(se)):
            rows.append(CheckRow("model", name, tv, est, float("nan"), False, "no estimate"))
            continue
        z = f"{(est - tv) / se:+.1f} s.e." if se > 0 else ""
        if ent.poorly_identified:          # the identification's own verdict
            rel = 100 * se / max(abs(est), 1e-300)
            rows.append(CheckRow("model", name, tv, est, se, True, f"poorly identified (s.e. {rel:.0f} % of the estimate), {z}"))
            continue
        tol = MODEL_SE_FACTOR * se + MODEL_REL_FLOOR * abs(tv)
        within = bool(abs(est - tv) <= tol)
        note = z + ("" if within or enforce else "  beyond tolerance (reported, not enforced)")
        rows.append(CheckRow("model", name, tv, est, tol, within or not enforce, note))
    if not rows:
        rows.append(CheckRow("model", "parameters", 1, 0, 0, False, "no output-error parameters to compare"))
    return rows


def check_run(run_dir: str, truth_path: str, enforce_model: bool = True) -> tuple[list[CheckRow], bool]:
    """Read the run folder's trim, revolutions and model and compare with ``truth_path``."""
    from samara_cli.artifacts import read_table

    try:
        with open(truth_path, encoding="utf-8") as f:
            truth = json.load(f)
    except FileNotFoundError:
        raise InputError("truth file not found", truth_path) from None
    except ValueError as e:
        raise InputError(f"truth file is not valid JSON ({e})", truth_path) from None
    if truth.get("format") != "samara-truth":
        raise InputError("not a samara truth file (no \"format\": \"samara-truth\")", truth_path)
    from samara_cli.runfolder import input_path, read_identification

    trim = read_table(input_path(run_dir, "trim"))
    revs = read_table(input_path(run_dir, "flap"))
    model_path = input_path(run_dir, "sysid")
    model = read_identification(model_path)
    rev_cols = dict(revs.columns)
    # per-revolution u from the trim table (same rows as the revolutions it kept)
    if "u" in trim and "t" in trim:
        rev_cols = {**{k: v for k, v in rev_cols.items()}, "u": np.interp(revs["t"], trim["t"], trim["u"])}
    rows = check_trim(trim.summary, truth) + check_revolutions(rev_cols, truth) + check_model(model.oe.parameters if model.oe else None, truth, enforce_model)
    return rows, all(r.ok for r in rows)


def format_check(rows: list[CheckRow]) -> str:
    """A plain-text table (stable, for CI logs)."""
    lines = [f"{'group':<12} {'quantity':<16} {'truth':>13} {'measured':>13} {'tolerance':>11}  ok   note"]
    for r in rows:
        lines.append(f"{r.group:<12} {r.quantity:<16} {r.truth:>13.6g} {r.measured:>13.6g} {r.tolerance:>11.3g}  "
                     f"{'ok ' if r.ok else 'MOVED'}  {r.note}")
    bad = sum(not r.ok for r in rows)
    lines.append(f"check: {len(rows) - bad} ok, {bad} moved")
    return "\n".join(lines)
