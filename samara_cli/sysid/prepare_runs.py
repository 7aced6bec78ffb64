"""The tables' usable rows as runs (:mod:`samara_cli.sysid.prepare`, point 1 of its docstring).

A run is a maximal stretch of rows with every column the model reads finite, split where the
time step exceeds ``max_gap`` times the table's median step, where the model's ``record``
column changes and where the trim table's :data:`REFERENCE_COLUMN` changes; averaged data
also carry the revolutions the trim summary lists as dropped (input known, no measurement:
:func:`~samara_cli.sysid.prepare_cells.input_only_rows`). What becomes of a run on the grid
is :mod:`samara_cli.sysid.prepare`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.errors import InputError
from samara_cli.sysid.model_types import CONSTANT, Model
from samara_cli.sysid.prepare_cells import Run, fill_unobserved, input_only_rows
from samara_cli.sysid.prepare_constants import constant_columns

if TYPE_CHECKING:
    from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: the trim table's column naming the steady segment each row's perturbations are taken from
REFERENCE_COLUMN = "reference"


def find_runs(t: FloatArray, valid: BoolArray, max_gap_s: float,
              record_id: npt.NDArray[np.generic] | None = None) -> list[tuple[int, int]]:
    """Index ranges ``[start, stop)`` of usable rows, split at invalid rows and time gaps.

    Parameters
    ----------
    t : ndarray (N,)
        Time, s, increasing.
    valid : ndarray of bool (N,)
        Usable rows.
    max_gap_s : float
        A step larger than this between consecutive usable rows starts a new run.
    record_id : ndarray (N,), optional
        A change of value starts a new run.
    """
    n = len(t)
    if n == 0:
        return []
    brk = np.zeros(n + 1, dtype=bool)
    brk[0] = brk[-1] = True
    brk[1:-1] |= valid[1:] != valid[:-1]
    dtv = np.diff(t)
    brk[1:-1] |= dtv > max_gap_s
    if record_id is not None:
        brk[1:-1] |= record_id[1:] != record_id[:-1]
    edges = np.flatnonzero(brk)
    starts, stops = edges[:-1], edges[1:]
    keep = valid[starts]
    return [(int(a), int(b)) for a, b in zip(starts[keep], stops[keep], strict=True)]


def table_name(names: Sequence[str] | None, i: int) -> str:
    """The name of table ``i``: ``names[i]``, else ``table<i>``."""
    return names[i] if names and i < len(names) else f"table{i}"


def _factorise(values: Sequence[npt.NDArray[np.generic]]) -> npt.NDArray[np.generic] | None:
    """Per row, what a record must not change: one integer per distinct combination of the
    model's ``record`` column and the trim table's :data:`REFERENCE_COLUMN` (the steady segment
    the row's perturbations are taken from), where present; None when neither is."""
    if not values:
        return None
    ids = [np.unique(np.asarray(v).astype(str), return_inverse=True)[1] for v in values]
    out: npt.NDArray[np.generic] = ids[0] if len(ids) == 1 else ids[0] * (int(ids[1].max()) + 1) + ids[1]
    return out


def table_runs(tables: Sequence[Table], model: Model, variables: list[str], max_gap: float, bridge: int,
          names: Sequence[str] | None, warnings: list[str]) -> tuple[list[Run], dict[str, bool]]:
    """The runs of usable rows of every table (:func:`find_runs`), and which variables are NaN
    in every row of every table. Averaged data are split only at gaps of more than ``bridge``
    missing intervals (and above ``max_gap``): shorter gaps are bridged on the grid
    (:func:`~samara_cli.sysid.prepare.prepare_records`)."""
    runs: list[Run] = []
    all_nan: dict[str, bool] = {}
    for ti, table in enumerate(tables):
        tname = table_name(names, ti)
        ccols = constant_columns(model)
        needed = ([model.time] + [model.column(v) for v in variables if v != CONSTANT]
                  + [o.column for o in model.outputs] + ccols)
        if model.record:
            needed.append(model.record)
        missing = [c for c in dict.fromkeys(needed) if c not in table]
        if missing:
            raise InputError(f"no column {', '.join(repr(c) for c in missing)} needed by model "
                             f"{model.name!r} (has: {', '.join(table.names)})", tname)
        t = np.asarray(table[model.time], dtype=float)
        mcols = [model.moments[u][k] for k in (0, 1) for u in model.inputs] \
            if model.inputs and all(u in model.moments for u in model.inputs) else []
        M = np.column_stack([np.asarray(table[c], dtype=float) for c in mcols]) \
            if mcols and all(c in table for c in mcols) else None
        V = np.column_stack([np.asarray(table[model.column(v)], dtype=float) if v != CONSTANT else np.ones(len(t))
                             for v in variables]) if variables else np.zeros((len(t), 0))
        Y = np.column_stack([np.asarray(table[o.column], dtype=float) for o in model.outputs]) \
            if model.outputs else np.zeros((len(t), 0))
        interval = model.interval
        if interval and all(c in table for c in interval):
            S0 = np.asarray(table[interval[0]], dtype=float)
            T = np.asarray(table[interval[1]], dtype=float) - S0
            T = np.where(np.isfinite(T) & (T > 0), T, np.nan)
        else:
            S0 = T = np.full(len(t), np.nan)
        rcols = [c for c in dict.fromkeys((model.record, REFERENCE_COLUMN)) if c and c in table]
        rvals = [np.asarray(table[c]) for c in rcols]
        n_rows = len(t)
        # the revolutions flap dropped, input and timing known (averaged data with moments)
        extra = None
        if model.sampling == "average" and M is not None and interval and all(c in table for c in interval) \
                and not ccols:
            vcols = [model.column(v) for v in variables if v != CONSTANT]
            need = [model.time, *interval, *(model.column(u) for u in model.inputs), *mcols, *rcols]
            extra = input_only_rows(table.summary, list(dict.fromkeys(need + vcols)), list(dict.fromkeys(need)))
        if extra is not None:
            assert interval is not None
            ne = len(extra[model.time])
            t = np.concatenate([t, extra[model.time]])
            V = np.concatenate([V, np.column_stack([extra[model.column(v)] if v != CONSTANT else np.ones(ne)
                                                    for v in variables]) if variables else np.zeros((ne, 0))])
            Y = np.concatenate([Y, np.full((ne, Y.shape[1]), np.nan)])
            M = np.concatenate([M, np.column_stack([extra[c] for c in mcols])])
            es0 = extra[interval[0]]
            S0 = np.concatenate([S0, es0])
            T = np.concatenate([T, extra[interval[1]] - es0])
            rvals = [np.concatenate([r, extra[c].astype(r.dtype) if np.issubdtype(r.dtype, np.integer) else extra[c]])
                     for r, c in zip(rvals, rcols, strict=True)]
            order = np.argsort(t, kind="stable")
            t, V, Y, M, S0, T = t[order], V[order], Y[order], M[order], S0[order], T[order]
            rvals = [r[order] for r in rvals]
            original = order < n_rows
        else:
            original = np.ones(n_rows, dtype=bool)
            order = np.arange(n_rows)
        valid = original & np.isfinite(t) & np.isfinite(V).all(axis=1) & np.isfinite(Y).all(axis=1)
        inputs_ok = np.isfinite(V[:, [variables.index(u) for u in model.inputs]]).all(axis=1) if model.inputs \
            else np.zeros(len(t), dtype=bool)
        input_only = ~original & np.isfinite(t) & inputs_ok & np.isfinite(S0) & np.isfinite(T) & \
            (np.isfinite(M).all(axis=1) if M is not None else False)
        for j, v in enumerate(variables):
            all_nan[v] = all_nan.get(v, True) and not np.isfinite(V[original, j]).any()
        tv = t[valid]
        if len(tv) > 1 and np.any(np.diff(tv) <= 0):
            k = int(np.flatnonzero(np.diff(tv) <= 0)[0])
            raise InputError(f"time column {model.time!r} is not increasing", tname,
                             f"row {int(order[np.flatnonzero(valid)[k + 1]])}")
        if len(tv) < 2:
            warnings.append(f"{tname}: fewer than 2 usable rows (all NaN?), not used")
            continue
        med = float(np.median(np.diff(tv)))
        rid = _factorise(rvals)
        gap = max(max_gap, bridge + 1.5) if model.sampling == "average" else max_gap
        cdata = {c: np.asarray(table[c], dtype=float) for c in ccols}
        for a, b in find_runs(t, valid | input_only, gap * med, rid):
            obs = valid[a:b]
            if not obs.any():
                continue
            a, b = a + int(np.argmax(obs)), a + len(obs) - int(np.argmax(obs[::-1]))   # observed at both ends
            obs = valid[a:b]
            src = order[a:b]
            runs.append(Run(ti, tname, t[a:b], fill_unobserved(t[a:b], V[a:b], obs),
                            fill_unobserved(t[a:b], Y[a:b], obs), T[a:b], None if M is None else M[a:b],
                            {c: v[src] for c, v in cdata.items()}, S0[a:b], None if obs.all() else obs))
    return runs, all_nan
