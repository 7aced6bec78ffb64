"""Frequency responses of trim tables: the records they give, the table and JSON the
``frequency`` stage writes, and the identified model's response beside the flight's.

Records (:func:`records_from_tables`): the rows where every column used (inputs, outputs,
references) is finite, split where the time step exceeds ``max_gap`` median steps (a cut in
the log; one or two dropped revolutions are bridged by the sample widths of the finite Fourier
transform) and where the trim table's ``reference`` column (the steady segment the ``d_*``
are taken from: one linearisation per record) changes. The revolution rate is 1/median of
the ``period`` column (else of ``t_end − t_start``, else, for a table of revolutions — a ``rev``
column — of the time step; other tables have none: the band is then a fraction of the sample
rate).

Reference channels: ``d_<input>_cmd`` when the table has it (an input channel named
``<input>_cmd`` in the input log, DESIGN.md §3.1d — the excitation the flight computer added,
logged beside the applied input), else none: the response is then G_uy / G_uu, which assumes
open loop (under feedback it is biased toward the inverse of the feedback).

The table (:func:`response_table`, stage ``frequency``): one row per frequency ``f`` (Hz), and
per output/input pair ``<output>/<input>.<quantity>`` columns: ``mag_db`` (dB of output units
per input unit), ``phase_deg`` (wrapped to (−180, 180]), ``coherence``, ``random_error``
(normalised, of |H|; also the phase s.d. in rad) and ``coherent`` (coherence ≥ the threshold).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError, InputError
from samara_cli.sysid.freqresp import FrequencyResponse, model_response
from samara_cli.sysid.prepare_runs import REFERENCE_COLUMN, find_runs
from samara_cli.sysid.spectra import SpectralRecord

if TYPE_CHECKING:
    from samara_cli.sysid.result import IdentificationResult
    from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: outputs and input of the default (Eq. 25) analysis of a trim table
DEFAULT_OUTPUTS = ("d_u", "d_w", "d_omega", "d_beta0", "d_beta1c")
DEFAULT_INPUTS = ("d_theta0",)
#: suffix of the column holding an input's excitation (reference), ``d_theta0`` -> ``d_theta0_cmd``
REFERENCE_SUFFIX = "_cmd"
QUANTITIES = ("mag_db", "phase_deg", "coherence", "random_error", "coherent")
STAGE = "frequency"


def pair_name(output: str, input_: str) -> str:
    """The column prefix of one pair: ``d_u/d_theta0``."""
    return f"{output}/{input_}"


def auto_references(tables: Sequence[Table], inputs: Sequence[str]) -> tuple[str, ...] | None:
    """``<input>_cmd`` for every input when every table has it, else None (open loop)."""
    refs = tuple(f"{u}{REFERENCE_SUFFIX}" for u in inputs)
    return refs if tables and all(all(r in t for r in refs) for t in tables) else None


def records_from_tables(tables: Sequence[Table], names: Sequence[str], inputs: Sequence[str],
                        outputs: Sequence[str], references: Sequence[str] | None = None,
                        max_gap: float = 2.5, min_samples: int = 16
                        ) -> tuple[list[SpectralRecord], float | None, list[str]]:
    """The records of the tables (module docstring), channels inputs, outputs, references.

    Parameters
    ----------
    tables : sequence of Table
        Trim tables (or any table with ``t`` and the columns named).
    names : sequence of str
        A name per table (the file name), for the records and the messages.
    inputs, outputs : sequence of str
        Columns.
    references : sequence of str, optional
        One excitation column per input.
    max_gap : float
        A time step above this many median steps starts a new record.
    min_samples : int
        Shorter records are left out (warning).

    Returns
    -------
    records : list of SpectralRecord
    f_rev_hz : float or None
        Mean revolution rate (1/median period), Hz; None without a ``period`` column.
    warnings : list of str

    Raises
    ------
    InputError
        A column missing from a table (the message names the table).
    IdentificationError
        No usable record.
    """
    cols = list(inputs) + list(outputs) + (list(references) if references is not None else [])
    recs: list[SpectralRecord] = []
    warnings: list[str] = []
    periods: list[FloatArray] = []
    for i, tab in enumerate(tables):
        name = names[i] if i < len(names) else f"table{i}"
        missing = [c for c in ["t", *cols] if c not in tab]
        if missing:
            raise InputError(f"{name}: no column {', '.join(repr(c) for c in missing)} "
                             f"(has: {', '.join(tab.names)})")
        t = np.asarray(tab["t"], dtype=np.float64)
        X = np.column_stack([np.asarray(tab[c], dtype=np.float64) for c in cols])
        valid = np.isfinite(t) & np.all(np.isfinite(X), axis=1)
        if np.count_nonzero(valid) < 2:
            warnings.append(f"{name}: fewer than 2 rows with every column finite: not used")
            continue
        tv = t[valid]
        if np.any(np.diff(tv) <= 0):
            raise InputError(f"{name}: column 't' is not strictly increasing")
        med = float(np.median(np.diff(tv)))
        rid = None
        if REFERENCE_COLUMN in tab:
            rid = np.unique(np.asarray(tab[REFERENCE_COLUMN]).astype(str), return_inverse=True)[1]
        p = _periods(tab)
        if p is not None:
            p = p[valid]
            periods.append(p[np.isfinite(p) & (p > 0)])
        # a row with a NaN is left out like a dropped revolution (bridged up to max_gap)
        vrows = np.flatnonzero(valid)
        runs = find_runs(tv, np.ones(tv.size, dtype=bool), max_gap * med, None if rid is None else rid[valid])
        several = len(runs) > 1
        for k, (a, b) in enumerate(runs):
            rows = vrows[a:b]
            rname = f"{name}#{k}" if several else name
            if rows.size < min_samples:
                warnings.append(f"{rname}: {rows.size} samples (< {min_samples}): record not used")
                continue
            recs.append(SpectralRecord(rname, t[rows], X[rows]))
    if not recs:
        raise IdentificationError("frequency response: no record of at least "
                                  f"{min_samples} consecutive rows with {', '.join(cols)} finite")
    allp = np.concatenate(periods) if periods else np.zeros(0)
    f_rev = float(1.0 / np.median(allp)) if allp.size else None
    return recs, f_rev, warnings


def _periods(tab: Table) -> FloatArray | None:
    """Each row's revolution length, s: ``period``, else ``t_end − t_start``, else (a table of
    revolutions: a ``rev`` column) the time step; None for other tables."""
    if "period" in tab:
        return np.asarray(tab["period"], dtype=np.float64)
    if "t_start" in tab and "t_end" in tab:
        return np.asarray(tab["t_end"], dtype=np.float64) - np.asarray(tab["t_start"], dtype=np.float64)
    if "rev" in tab and tab.n_rows >= 2:
        t = np.asarray(tab["t"], dtype=np.float64)
        return np.full(t.size, float(np.nanmedian(np.diff(t))))
    return None


def response_columns(resp: FrequencyResponse) -> tuple[dict[str, Any], dict[str, str]]:
    """The columns and units of :func:`response_table`."""
    cols: dict[str, Any] = {"f": resp.f_hz}
    units = {"f": "Hz"}
    mag, ph = resp.magnitude_db(), resp.phase_deg()
    coh, err, ok = resp.composite.coherence, resp.composite.random_error, resp.coherent()
    for lo, y in enumerate(resp.outputs):
        for j, u in enumerate(resp.inputs):
            key = pair_name(y, u)
            vals = (mag[:, lo, j], ph[:, lo, j], coh[:, lo, j], err[:, lo, j], ok[:, lo, j])
            for q, v, unit in zip(QUANTITIES, vals, ("dB", "deg", "", "", ""), strict=True):
                cols[f"{key}.{q}"] = v
                units[f"{key}.{q}"] = unit
    return cols, units


def pair_units(tables: Sequence[Table], output: str, input_: str) -> str:
    """Unit of |H| of one pair from the first table's column units: ``m/s per rad``."""
    if not tables:
        return ""
    uy, uu = tables[0].units.get(output, ""), tables[0].units.get(input_, "")
    return f"{uy or '1'} per {uu or '1'}" if uy or uu else ""


def summary(resp: FrequencyResponse, units: dict[str, str] | None = None) -> dict[str, Any]:
    """The stage summary (JSON-able): the band and why, the windows, and per pair where the
    coherence is at or above the threshold, with the median random error there."""
    opt = resp.options
    pairs: dict[str, Any] = {}
    coh, err, ok = resp.composite.coherence, resp.composite.random_error, resp.coherent()
    for lo, y in enumerate(resp.outputs):
        for j, u in enumerate(resp.inputs):
            sel = ok[:, lo, j]
            pairs[pair_name(y, u)] = {
                "unit": (units or {}).get(pair_name(y, u), ""),
                "coherent_bands_hz": [[a, b] for a, b in resp.bands(lo, j)],
                "coherent_points": int(np.count_nonzero(sel)),
                "max_coherence": float(np.nanmax(coh[:, lo, j])) if np.isfinite(coh[:, lo, j]).any() else None,
                "median_random_error_coherent": float(np.median(err[sel, lo, j])) if sel.any() else None,
            }
    return {
        "band_hz": [resp.f_min_hz, resp.f_max_hz],
        "band_rule": resp.band_rule,
        "f_rev_hz": resp.f_rev_hz,
        "inputs": list(resp.inputs), "outputs": list(resp.outputs),
        "references": list(resp.references) if resp.references is not None else None,
        "method": ("reference (joint input-output): H = G_ry/G_ru with r = " + ", ".join(resp.references)
                   if resp.references is not None else
                   "open loop: H = G_uy/G_uu (no reference channel; biased under feedback)"),
        "coherence_min": opt.coherence_min,
        "windows": [{"window_s": w.window_s, "segments": w.n_segments, "independent_averages": w.n_effective,
                     "f_min_hz": w.f_min_hz} for w in resp.windows],
        "overlap": opt.overlap, "taper": "hann", "detrend": opt.detrend,
        "records": [{"name": n, "t_start_s": a, "t_end_s": b, "n": k} for n, a, b, k in resp.records],
        "pairs": pairs,
        "warnings": list(resp.warnings),
    }


def response_table(resp: FrequencyResponse, units: dict[str, str] | None = None,
                   parameters: Any = None) -> Table:
    """The ``frequency`` stage table (module docstring) with its summary."""
    from samara_cli.table import stage_table

    cols, col_units = response_columns(resp)
    return stage_table(STAGE, cols, col_units, parameters if parameters is not None else resp.options,
                       summary(resp, units))


def model_matrices(result: IdentificationResult, method: str
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """(A, B, C, D) of one method of an identification result, or None (skipped, no matrices)."""
    m = result.method(method)
    if m is None or m.A is None or m.B is None or m.C is None or m.D is None:
        return None
    return (np.asarray(m.A, dtype=np.float64), np.asarray(m.B, dtype=np.float64),
            np.asarray(m.C, dtype=np.float64), np.asarray(m.D, dtype=np.float64))


def model_columns(result: IdentificationResult) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(output columns, input columns) of the identified model: what it predicts, from what."""
    model = result.model
    return (tuple(o.column for o in model.outputs), tuple(model.column(u) for u in model.inputs))


def model_overlay(result: IdentificationResult, resp: FrequencyResponse,
                  methods: Sequence[str] = ("equation_error", "output_error")) -> dict[str, ComplexArray]:
    """The model's response at the flight's frequencies, per method, on the flight's pairs.

    Returns
    -------
    dict of method -> ndarray complex (n_f, p, m)
        NaN for a pair the model does not have (an output or input it does not use).

    Raises
    ------
    IdentificationError
        The model shares no output or no input with the response.
    """
    outs, ins = model_columns(result)
    oi = [outs.index(y) if y in outs else -1 for y in resp.outputs]
    ii = [ins.index(u) if u in ins else -1 for u in resp.inputs]
    if all(k < 0 for k in oi) or all(k < 0 for k in ii):
        raise IdentificationError(f"the model predicts {', '.join(outs)} from {', '.join(ins)}: none of the "
                                  f"pairs {', '.join(resp.outputs)} / {', '.join(resp.inputs)}")
    out: dict[str, ComplexArray] = {}
    for method in methods:
        mats = model_matrices(result, method)
        if mats is None:
            continue
        Hm = model_response(*mats, resp.f_hz)
        H = np.full((resp.f_hz.size, len(resp.outputs), len(resp.inputs)), np.nan + 0j)
        for lo, a in enumerate(oi):
            for j, b in enumerate(ii):
                if a >= 0 and b >= 0:
                    H[:, lo, j] = Hm[:, a, b]
        out[method] = H
    return out


def to_dict(resp: FrequencyResponse, units: dict[str, str] | None = None,
            models: dict[str, ComplexArray] | None = None) -> dict[str, Any]:
    """``frequency.json``: the summary and, per pair, the composite response (and the model's)."""
    doc = summary(resp, units)
    mag, ph = resp.magnitude_db(), resp.phase_deg()
    responses: dict[str, Any] = {}
    for lo, y in enumerate(resp.outputs):
        for j, u in enumerate(resp.inputs):
            entry: dict[str, Any] = {
                "mag_db": mag[:, lo, j], "phase_deg": ph[:, lo, j],
                "coherence": resp.composite.coherence[:, lo, j],
                "random_error": resp.composite.random_error[:, lo, j],
            }
            for method, H in (models or {}).items():
                with np.errstate(divide="ignore", invalid="ignore"):
                    entry[f"{method}_mag_db"] = 20.0 * np.log10(np.abs(H[:, lo, j]))
                entry[f"{method}_phase_deg"] = np.degrees(np.angle(H[:, lo, j]))
            responses[pair_name(y, u)] = entry
    doc["f_hz"] = resp.f_hz
    doc["responses"] = responses
    return doc
