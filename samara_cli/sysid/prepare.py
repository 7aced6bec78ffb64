"""Data preparation for system identification: records, uniform grid, smoothed derivatives.

The trim stage gives one sample per revolution, so the time step varies with the rotation
rate. Identification needs a uniform step (the discrete-time model of output error, and the
residual autocorrelation of the colored-residual correction, are defined per sample):

1. **Records** (:mod:`samara_cli.sysid.prepare_runs`). Rows where any variable the model reads
   is NaN are not used; a record is a maximal run of usable rows, split where the time step
   exceeds ``max_gap`` times the table's median step (a dropped revolution or a cut in the
   log), where the optional record column changes value, and where the trim table's
   ``reference`` column (the steady segment each row's ``d_*`` are taken from) changes: one
   linearisation per record. For averaged data a gap of up to ``bridge`` missing intervals
   (default :data:`BRIDGE_INTERVALS`) does not split the record where the input can be bridged
   across it (:func:`~samara_cli.sysid.prepare_cells.loud_gaps`: its jump across the gap is
   what the slopes at the two ends predict; a step or pulse edge inside the missing
   revolutions, whose timing the table has lost, splits the record there): the missing
   intervals are inserted, unobserved (below). Records shorter than ``min_record_samples`` are
   dropped (warning).
2. **Uniform grid.** Each record is resampled by *linear interpolation* onto
   ``t0 + k·dt`` with ``dt`` the median sample interval over all records (or the user's
   ``dt_s``). A record already uniform at that ``dt`` (steps within 1e-6 relative) is kept
   sample for sample, so regular data (the Twin Otter) is used exactly as given.
   For averaged data (model ``sampling = "average"``: each row is the mean over one
   revolution) a row is an interval, not an instant: one grid sample per row, no
   interpolation, ``dt`` the mean single step. The number of intervals a row step spans is
   measured against the *local* period (with the interval columns: the pause between one
   revolution's end and the next one's start against the two neighbours' mean length;
   without: the median single step of the 7 nearest steps), so any spread of the period is
   allowed; a missing interval (a dropped revolution) is inserted, its length its share of
   the pause, its state values interpolated (equation error uses them: its records are not
   split there either), its input bridged (:func:`~samara_cli.sysid.prepare_cells.bridge_inputs`), and marked unobserved:
   output error propagates the state through it with the known (bridged) input and counts
   no residual there. Each interval's true length is kept (``Record.durations``, from the
   model's ``interval`` columns or the steps) and output error discretises every interval
   over its own length (exact whatever the spread), whereas interpolating interval means
   onto shifted instants filters them with a time-varying filter (halfway between two
   revolutions a 3 Hz component at 10 revolutions/s by cos(πf·dt) ≈ 0.6). Only when a step
   is not a whole number of local periods (within ``CELL_RTOL``) is an averaged record
   resampled linearly, with a warning (it then has no Legendre moments).

3. **Perturbations** (model ``perturbation``): every variable and output the model reads,
   minus its first sample or its mean over the record, except the model's ``absolute``
   variables (default: columns named ``d_*``, already perturbations of a trim table) and the
   constant regressor ``"1"``.
4. **Constants** (model ``[constants]``, :mod:`samara_cli.sysid.prepare_constants`): evaluated
   per record, ``mean(...)`` over the record's rows of the raw table columns
   (:mod:`samara_cli.sysid.model_expr`); every term whose scale or value is an expression gets
   its value per record (equation error uses them per record) and, in the model returned
   (:attr:`Prepared.model`), their mean over the records weighted by samples (the one
   state-space form output error simulates; a warning when the records differ).
5. **Derivatives** of the states (equation error left sides) and the regressors matched to
   them: :mod:`samara_cli.sysid.derivative`.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification: Theory and Practice*,
AIAA, 2006, §11.2 (smoothing and numerical differentiation).
Morelli, E. A., SIDPAC ``deriv.m`` (local smoothed derivative) and ``smoo.m``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.derivative import DERIVATIVE_METHODS, matched_values, smoothed_derivative
from samara_cli.sysid.model_types import TURN, Model
from samara_cli.sysid.prepare_cells import (
    BRIDGE_INTERVALS,
    CELL_RTOL,
    Run,
    bridge_inputs,
    intervals,
    loud_gaps,
    split_run,
)
from samara_cli.sysid.prepare_constants import bind_model, record_constants
from samara_cli.sysid.prepare_runs import table_name, table_runs
from samara_cli.sysid.result import DataInfo, RecordInfo

if TYPE_CHECKING:
    from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

UNIFORM_RTOL = 1e-6


@dataclass(frozen=True)
class Record:
    """One contiguous record on a uniform time grid.

    Attributes
    ----------
    name : str
        ``<table name>`` or ``<table name>#k`` when a table gives several records.
    source : int
        Index of the input table.
    t : ndarray, shape (N,)
        Uniform time grid, s.
    values : dict of str -> ndarray (N,)
        Every model variable on the grid.
    outputs : dict of str -> ndarray (N,)
        Every measured output on the grid.
    derivatives : dict of str -> ndarray (N,)
        Smoothed time derivative of each state, unit/s.
    resampled : bool
        Whether linear interpolation was needed.
    n_raw : int
        Usable rows before resampling.
    smoothed : dict of str -> ndarray (N,)
        Every model variable filtered to match its derivative (:func:`~samara_cli.sysid.derivative.matched_values`).
    durations : ndarray (N,) or None
        Averaged data taken as consecutive intervals: each interval's true length, s (output
        error discretises each over its own length).
    moments : ndarray (N, 2, m) or None
        Averaged data with the model's ``[moments]`` columns: every interval's first and
        second shifted-Legendre coefficients of each input (bridged in an inserted interval);
        None where the data has no such columns (or NaN in them).
    observed : ndarray of bool (N,)
        Grid samples that interpolate between two consecutive usable rows at most 1.5 grid
        steps apart; False inside a gap (a dropped revolution): the sample is interpolated for
        the inputs and derivatives but output error does not count it as a measurement.
    """

    name: str
    source: int
    t: FloatArray
    values: dict[str, FloatArray]
    outputs: dict[str, FloatArray]
    derivatives: dict[str, FloatArray]
    resampled: bool
    n_raw: int
    observed: BoolArray
    smoothed: dict[str, FloatArray] | None = None
    durations: FloatArray | None = None
    moments: FloatArray | None = None
    constants: dict[str, float] = field(default_factory=dict)
    #: the chord's mean heading change over one revolution in the record's table, rad
    #: (:func:`table_turn_angle`), or None without its columns
    turn_angle: float | None = None

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")


@dataclass(frozen=True)
class Prepared:
    """What :func:`prepare_records` returns."""

    records: list[Record]
    info: DataInfo
    warnings: tuple[str, ...]
    #: the model with every term's scale and value evaluated (mean over the records)
    model: Model | None = None


def table_turn_angle(table: Table) -> float | None:
    """The median turn angle of a revolution's chord, rad: |ψ̇_cg| T over the rows where it is
    finite, T the ``period`` column, else 2π/|Ω| from ``omega`` (trim table columns), or None
    when the table lacks ``psi_cg_dot`` and both of the others, or has no finite row
    (:mod:`samara_cli.sysid.noise_model`)."""
    if "psi_cg_dot" not in table or ("period" not in table and "omega" not in table):
        return None
    rate = np.abs(np.asarray(table["psi_cg_dot"], dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        T = (np.asarray(table["period"], dtype=float) if "period" in table
             else 2.0 * np.pi / np.abs(np.asarray(table["omega"], dtype=float)))
        a = rate * T
    a = a[np.isfinite(a)]
    return float(np.median(a)) if len(a) else None


def input_matrix(record: Record, model: Model, hold: str) -> FloatArray:
    """The inputs of a record as output error takes them: (N, m) values, or for the
    ``"legendre"`` hold (N, 3m): the interval means, then the first and the second
    shifted-Legendre coefficients (:attr:`Record.moments`)."""
    U = np.column_stack([record.values[v] for v in model.inputs]) if model.inputs else np.zeros((record.n, 0))
    if hold != "legendre":
        return U
    if record.moments is None:
        raise IdentificationError(f"{record.name}: the legendre input hold needs the columns "
                                  f"{[c for u in model.inputs for c in model.moments.get(u, ('?', '?'))]} "
                                  "([moments] of the model file) without NaN")
    return np.concatenate([U, record.moments[:, 0], record.moments[:, 1]], axis=1)


def resample_linear(t: npt.ArrayLike, values: npt.ArrayLike, t_grid: npt.ArrayLike) -> FloatArray:
    """Linear interpolation of the columns of ``values`` (N, k) at ``t_grid`` (M,)."""
    va = np.asarray(values, dtype=np.float64)
    ta, tg = np.asarray(t, dtype=np.float64), np.asarray(t_grid, dtype=np.float64)
    out = np.empty((len(tg), va.shape[1]))
    for j in range(va.shape[1]):  # over columns (a handful), not samples
        out[:, j] = np.interp(tg, ta, va[:, j])
    return out


def _check_excitation(runs: Sequence[Run], model: Model, variables: list[str]) -> None:
    """A state that never varies, or an input with no excitation, cannot be identified."""
    Vall = np.concatenate([r.V for r in runs])
    for j, v in enumerate(variables):
        col = Vall[:, j]
        if v in model.inputs and np.max(np.abs(col)) < 1e-9:
            params = [t.name for eq in model.equations for t in eq.terms if t.regressor == v and t.estimated]
            raise IdentificationError(f"input {v!r} (column {model.column(v)!r}) has no excitation (largest "
                                      f"value {np.max(np.abs(col)):.2g}): cannot estimate {', '.join(params) or 'it'}")
        if v in model.states and np.ptp(col) == 0.0:
            raise IdentificationError(f"state {v!r} (column {model.column(v)!r}) never varies: "
                                      "its equation cannot be identified")


def _grid_interval(runs: Sequence[Run], dt_s: float | None, cells: bool) -> float:
    """The grid interval: ``dt_s``, else the median step (averaged data: the mean length of
    single intervals, so that N intervals of the model span what N rows span)."""
    steps = [np.diff(r.t) for r in runs if len(r.t) > 1]
    dt = float(dt_s) if dt_s is not None else float(np.median(np.concatenate(steps))) if steps else float("nan")
    if cells and dt_s is None and steps:
        allsteps = np.concatenate(steps)
        single = allsteps[np.abs(allsteps - dt) <= CELL_RTOL * dt]
        dt = float(np.mean(single)) if len(single) else dt
    if not np.isfinite(dt) or dt <= 0:
        raise IdentificationError("cannot determine a sample interval (every record has one sample)")
    return dt


@dataclass(frozen=True)
class _Gridded:
    """A run on the uniform grid (:func:`_to_grid`)."""

    t: FloatArray
    V: FloatArray
    Y: FloatArray
    resampled: bool
    observed: BoolArray
    durations: FloatArray | None
    moments: FloatArray | None
    inserted: int


def _to_grid(run: Run, dt: float, cells: bool, input_idx: Sequence[int] = ()) -> _Gridded:
    """A run on the grid ``t0 + k dt`` (module docstring, point 2)."""
    spans = intervals(run, dt) if cells else None
    if spans is None and run.measured is not None:
        # rows that are not consecutive intervals: the input-only rows cannot be placed, drop them
        keep = run.measured
        run = Run(run.table, run.table_name, run.t[keep], run.V[keep], run.Y[keep], run.T[keep],
                  None if run.M is None else run.M[keep], {c: v[keep] for c, v in run.C.items()},
                  None if run.S0 is None else run.S0[keep])
        spans = intervals(run, dt) if cells else None
    t, V, Y, T, M = run.t, run.V, run.Y, run.T, run.M
    d = np.diff(t)
    if spans is not None:
        # consecutive intervals: one grid sample per row, missing intervals inserted
        k, missing = spans
        idx = np.concatenate([[0], np.cumsum(k)])
        grid = np.arange(idx[-1] + 1)
        tg = np.interp(grid, idx, t)
        # each interval's length: the table's (start, end), else the mean of the steps to
        # its neighbours; inserted intervals their share of the gap
        Tk = T.copy()
        if len(t) > 1 and not np.all(np.isfinite(Tk)):
            step = np.diff(t) / k
            est = np.concatenate([[step[0]], 0.5 * (step[:-1] + step[1:]), [step[-1]]])
            Tk = np.where(np.isfinite(Tk), Tk, est)
        dur = np.repeat(np.concatenate([missing, [dt]]), np.concatenate([k, [1]]))
        dur[idx] = Tk
        Vg = resample_linear(idx, V, grid)
        mom = None
        if M is not None and np.isfinite(M).all():
            flat = np.zeros((len(grid), M.shape[1]))
            flat[idx] = M
            mom = flat.reshape(len(grid), 2, -1)
            bridge_inputs(Vg, mom, idx, k, input_idx)
        observed = np.isin(grid, idx)
        if run.measured is not None:      # the revolutions flap dropped: input known, no measurement
            observed[idx[~run.measured]] = False
        return _Gridded(tg, Vg, resample_linear(idx, Y, grid), bool(np.any(k > 1)),
                        observed, dur, mom, int(np.sum(k - 1)))
    if len(d) and np.all(np.abs(d - dt) <= UNIFORM_RTOL * dt):
        return _Gridded(t, V, Y, False, np.ones(len(t), dtype=bool), None, None, 0)
    m = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    tg = t[0] + dt * np.arange(m)
    j = np.clip(np.searchsorted(t, tg, side="right"), 1, len(t) - 1)
    return _Gridded(tg, resample_linear(t, V, tg), resample_linear(t, Y, tg), True,
                    (t[j] - t[j - 1]) <= 1.5 * dt, None, None, 0)


def _check_lost_excitation(records: Sequence[Record], model: Model, lost: FloatArray, min_samples: int,
                           warnings: list[str]) -> None:
    """The manoeuvre lost with the short records (dropouts in it): say so, the input
    derivatives are then barely identified whatever their s.e. says."""
    kept = np.array([np.sum((np.column_stack([r.values[u] for u in model.inputs])
                             - np.mean(np.column_stack([r.values[u] for u in model.inputs]), axis=0)) ** 2, axis=0)
                     for r in records]).sum(axis=0)
    for j, u in enumerate(model.inputs):
        params = ", ".join(t.name for eq in model.equations for t in eq.terms if t.regressor == u and t.estimated)
        if lost[j] > 0 and kept[j] <= 1e-12 * lost[j]:
            raise IdentificationError(
                f"input {u!r} does not vary in the records long enough to use (the manoeuvre is in records "
                f"shorter than {min_samples} samples, cut by missing revolutions?): cannot "
                f"estimate {params or 'its derivatives'} (try --min-record or --max-gap 3)")
        if lost[j] > kept[j]:
            warnings.append(f"input {u!r}: the records too short to use held {lost[j] / (kept[j] + lost[j]):.0%}"
                            f" of its variation (the manoeuvre was cut by missing revolutions?); the estimates of "
                            f"{params} rest on what is left")


def prepare_records(tables: Sequence[Table], model: Model, dt_s: float | None = None, max_gap: float = 1.5,
                    min_record_samples: int = 10, derivative: str = "savgol5",
                    fourier_cutoff_hz: float | None = None,
                    names: Sequence[str] | None = None, bridge: int = BRIDGE_INTERVALS) -> Prepared:
    """Cut the tables into records on one uniform grid and differentiate the states.

    Parameters
    ----------
    tables : list of Table
        Data tables holding the model's columns (``model.columns``) and its time column.
    model : Model
    dt_s : float, optional
        Grid interval, s (default: the median sample interval of the usable rows).
    max_gap : float
        A time step above ``max_gap`` × the table's median step splits a record (averaged
        data: above the larger of ``max_gap`` and ``bridge`` + 1.5).
    min_record_samples : int
        Shorter records are dropped (with a warning).
    derivative, fourier_cutoff_hz
        See :func:`~samara_cli.sysid.derivative.smoothed_derivative`.
    names : list of str, optional
        Table names for record names and messages.
    bridge : int
        Averaged data: gaps of up to this many missing intervals (revolutions) do not split
        a record where the input can be bridged (:func:`~samara_cli.sysid.prepare_cells.loud_gaps`); the missing intervals
        are inserted, unobserved (output error propagates the state through them, with no
        residual there; their input is bridged by :func:`~samara_cli.sysid.prepare_cells.bridge_inputs`). 0: split at every
        missing interval.

    Returns
    -------
    Prepared
        The records, their description for model.json (:class:`~samara_cli.sysid.result.DataInfo`)
        and the warnings.

    Raises
    ------
    InputError
        A table lacks a column the model needs, or its time is not increasing.
    IdentificationError
        No usable record is left.
    """
    if derivative not in DERIVATIVE_METHODS:
        raise ValueError(f"derivative must be one of {DERIVATIVE_METHODS}")
    variables = list(model.variables())
    out_names = [o.name for o in model.outputs]
    warnings: list[str] = []
    runs, all_nan = table_runs(tables, model, variables, max_gap, bridge, names, warnings)
    if not runs:
        empty = [v for v, e in all_nan.items() if e]
        if empty and len(empty) < len(variables):
            raise IdentificationError(
                f"no usable rows: column {model.column(empty[0])!r} ({empty[0]}) is NaN in every row"
                + (" (no theta0 in this flight? give samara ingest --inputs)" if "theta0" in empty[0] else ""))
        raise IdentificationError("no usable rows: every row has a NaN in a column the model needs"
                                  " (are the perturbations d_* all NaN, i.e. no steady segment?)")
    _check_excitation(runs, model, variables)
    cells = model.sampling == "average"
    dt = _grid_interval(runs, dt_s, cells)
    state_idx = [variables.index(s) for s in model.states]
    input_idx = [variables.index(u) for u in model.inputs]
    min_samples = max(min_record_samples, 5)
    records: list[Record] = []
    counts: dict[int, int] = {}
    n_cells_inserted = 0
    lost_excitation = np.zeros(len(input_idx))
    if cells:   # gaps where the input cannot be bridged split the record after all
        pieces: list[Run] = []
        for run in runs:
            spans = intervals(run, dt)
            loud = loud_gaps(run, spans[0], input_idx) if spans is not None else np.zeros(0, dtype=int)
            pieces += split_run(run, loud) if len(loud) else [run]
        runs = pieces
    turns = [table_turn_angle(t) if any(o.white_share_expr == TURN for o in model.outputs) else None for t in tables]
    for run in runs:
        g = _to_grid(run, dt, cells, input_idx)
        n_cells_inserted += g.inserted
        k = counts.get(run.table, 0)
        counts[run.table] = k + 1
        rname = f"{run.table_name}#{k}"
        if len(g.t) < min_samples:
            warnings.append(f"{rname}: record of {len(g.t)} samples (t = {run.t[0]:.3f}..{run.t[-1]:.3f} s) is "
                            f"shorter than {min_samples} samples, not used")
            if input_idx:
                Vi = run.V[:, input_idx]
                lost_excitation += np.sum((Vi - np.mean(Vi, axis=0)) ** 2, axis=0)
            continue
        if cells and g.durations is None and g.resampled:
            warnings.append(f"{rname}: the rows are not consecutive intervals (a step is not a whole number of "
                            f"revolutions within {CELL_RTOL:.0%} of the local period): resampled linearly onto the "
                            "grid; the interval means are interpolated and carry no Legendre moments, so the "
                            "'auto' input hold is parabolic for this data")
        if model.perturbation != "none":
            g = _perturbed(g, model, variables, out_names)
        consts = record_constants(model, run.C, rname)
        xdot = smoothed_derivative(g.V[:, state_idx], dt, derivative, fourier_cutoff_hz) if state_idx else None
        Vm = matched_values(g.V, dt, derivative, fourier_cutoff_hz) if state_idx and g.V.shape[1] else None
        records.append(Record(
            name=rname, source=run.table, t=g.t,
            values={v: g.V[:, j] for j, v in enumerate(variables)},
            outputs={o: g.Y[:, j] for j, o in enumerate(out_names)},
            derivatives={s: xdot[:, j] for j, s in enumerate(model.states)} if xdot is not None else {},
            resampled=g.resampled, n_raw=len(run.t) if run.measured is None else int(np.count_nonzero(run.measured)),
            observed=g.observed, durations=g.durations,
            moments=g.moments, smoothed={v: Vm[:, j] for j, v in enumerate(variables)} if Vm is not None else None,
            constants=consts, turn_angle=turns[run.table]))
    if input_idx and records:
        _check_lost_excitation(records, model, lost_excitation, min_samples, warnings)
    # a table that gave a single record: name it without the #0 suffix
    single = {ti for ti, c in counts.items() if c == 1}
    records = [r if r.source not in single else replace(r, name=r.name.rsplit("#", 1)[0]) for r in records]
    if not records:
        raise IdentificationError("no record is long enough: " + "; ".join(warnings))
    bound = bind_model(model, records, warnings)
    return Prepared(records, _data_info(records, model, dt, cells, n_cells_inserted, derivative, fourier_cutoff_hz,
                                        max_gap, min_record_samples, len(tables), names), tuple(warnings), bound)


def _perturbed(g: _Gridded, model: Model, variables: list[str], outputs: list[str]) -> _Gridded:
    """The record's variables and outputs minus their first sample or mean (module docstring,
    point 3), the ``absolute`` ones as given."""
    def ref(X: FloatArray) -> FloatArray:
        out: FloatArray = X[0] if model.perturbation == "first" else np.mean(X, axis=0)
        return out

    V, Y = g.V.copy(), g.Y.copy()
    pv = np.array([not model.is_absolute(v) for v in variables], dtype=bool)
    py = np.array([not model.is_absolute(o) for o in outputs], dtype=bool)
    if V.shape[1]:
        V[:, pv] -= ref(V)[pv]
    if Y.shape[1]:
        Y[:, py] -= ref(Y)[py]
    return replace(g, V=V, Y=Y)



def fixed_initial_states(records: Sequence[Record], model: Model) -> tuple[tuple[float, ...], ...] | None:
    """Each record's fixed initial state (model ``initial_state``: ``"zero"``, or the states'
    first samples for ``"first"``); None when output error estimates it."""
    if model.initial_state == "estimate":
        return None
    if model.initial_state == "zero":
        return tuple(tuple(0.0 for _ in model.states) for _ in records)
    return tuple(tuple(float(r.values[s][0]) for s in model.states) for r in records)


def _data_info(records: Sequence[Record], model: Model, dt: float, cells: bool, n_cells_inserted: int,
               derivative: str, fourier_cutoff_hz: float | None, max_gap: float, min_record_samples: int,
               n_tables: int, names: Sequence[str] | None) -> DataInfo:
    """The description of the prepared data for model.json."""
    grid = (("one sample per row: the rows are consecutive intervals (revolutions), each discretised over its "
             f"own length by output error (a step within {CELL_RTOL:.0%} of a whole number of local periods); "
             f"missing intervals inserted ({n_cells_inserted}: states interpolated, input bridged), not counted as "
             "measurements by output error; other records resampled linearly") if cells else
            "uniform; linear interpolation where the samples are not already uniform at dt")
    method = (("5-point quadratic Savitzky-Golay derivative (SIDPAC local smoothed derivative), "
               "end points from the quadratic fitted to the first/last 5 points")
              if derivative == "savgol5" else
              (f"global Fourier smoothing: endpoint line removed, sine series truncated at "
               f"{fourier_cutoff_hz if fourier_cutoff_hz is not None else 0.25 / dt:g} Hz, differentiated term by term"))
    return DataInfo(
        dt_s=dt, sampling="average" if cells else "sample", grid=grid, derivative=derivative,
        derivative_method=method, max_gap=float(max_gap), min_record_samples=int(min_record_samples),
        records=tuple(RecordInfo(name=r.name, source=r.source, t_start_s=float(r.t[0]), t_end_s=float(r.t[-1]),
                                 n=r.n, n_raw=r.n_raw, resampled=r.resampled,
                                 unobserved=int(r.n - np.count_nonzero(r.observed))) for r in records),
        tables=tuple(table_name(names, i) for i in range(n_tables)))
