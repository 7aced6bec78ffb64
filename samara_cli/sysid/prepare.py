"""Data preparation for system identification: records, uniform grid, smoothed derivatives.

The trim stage gives one sample per revolution, so the time step varies with the rotation
rate. Identification needs a uniform step (the discrete-time model of output error, and the
residual autocorrelation of the colored-residual correction, are defined per sample):

1. **Records.** Rows where any variable the model reads is NaN are not used; a record is a
   maximal run of usable rows, split where the time step exceeds ``max_gap`` times the table's
   median step (a dropped revolution or a cut in the log), and where the optional record
   column changes value. Records shorter than ``min_record_samples`` are dropped (warning).
2. **Uniform grid.** Each record is resampled by *linear interpolation* onto
   ``t0 + k·dt`` with ``dt`` the median sample interval over all records (or the user's
   ``dt_s``). A record already uniform at that ``dt`` (steps within 1e-6 relative) is kept
   sample for sample, so regular data (the Twin Otter) is used exactly as given.
   For averaged data (model ``sampling = "average"``: each row is the mean over one
   revolution) a row is an interval, not an instant: rows whose steps are within
   ``CELL_RTOL`` of a multiple of ``dt`` (``dt`` then the mean single step) are taken as
   consecutive intervals of exactly ``dt``, one grid sample each, with no interpolation; a
   missing interval (a dropped revolution, a step of about 2·dt) is inserted, its values
   interpolated, and marked unobserved. Taking the revolutions as equal intervals changes the
   time base by the relative change of the period, δΩ/Ω (about 1 % in a manoeuvre): each
   interval's true length is kept (``Record.durations``, from the model's ``interval``
   columns or the steps) and output error corrects for it to first order, whereas interpolating interval means onto shifted instants filters
   them with a time-varying filter (halfway between two revolutions a 3 Hz component at
   10 revolutions/s by cos(πf·dt) ≈ 0.6).
3. **Derivatives** (equation error left sides for state equations), two methods:

   - ``"savgol5"`` (default): SIDPAC's local smoothed derivative, which is the 5-point
     quadratic Savitzky–Golay derivative (-2, -1, 0, 1, 2)/(10 dt) in the interior; at the two
     ends of a record the quadratic fitted to the first/last 5 points is differentiated
     (what ``scipy.signal.savgol_filter(x, 5, 2, deriv=1, mode="interp")`` computes; written
     out here to avoid importing scipy.signal, ~1-2 s).
   - ``"fourier"``: global Fourier smoothing (Morelli): the line through the two end points is
     removed, the remainder is expanded in a sine series (DST-I), truncated at
     ``fourier_cutoff_hz`` (default a quarter of the sampling rate, half the Nyquist
     frequency), differentiated term by term (DCT-I) and the line's slope added back. Less
     accurate within a few samples of the record ends (the odd extension has a kink there).

4. **Matched regressors** (:func:`matched_values`). A smoothed derivative is not the
   derivative at the sample: the 5-point derivative is 0.2 × the central difference over ±1
   sample plus 0.8 × the one over ±2, and a central difference over ±h is *exactly* the mean
   of ẋ over that window. So ẋ = Ax + Bu holds exactly between the derivative and the same
   window means of x and u; those are formed by Simpson's rule, weights
   (1/15, 3/10, 4/15, 3/10, 1/15) (exact for cubics; at the ends the 5-point quadratic's
   value, matching its derivative there). For the Fourier method the matched regressor is
   the same truncated series. Regressing the smoothed derivative on raw regressors instead
   (SIDPAC's ``lesq`` on ``deriv`` output) mismatches them above a fraction of the sampling
   rate: at 3 Hz with 8 samples/s the 5-point derivative keeps −11 % of the slope while a raw
   regressor keeps all of it, which biases the estimates; the matched regressors also carry
   less noise (variance × 0.27).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification: Theory and Practice*,
AIAA, 2006, §11.2 (smoothing and numerical differentiation).
Morelli, E. A., SIDPAC ``deriv.m`` (local smoothed derivative) and ``smoo.m``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from samara_cli.errors import IdentificationError, InputError

UNIFORM_RTOL = 1e-6
#: averaged data: a row step within this fraction of k·dt is k consecutive intervals
CELL_RTOL = 0.05
DERIVATIVE_METHODS = ("savgol5", "fourier")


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
        Every model variable filtered to match its derivative (module docstring, point 4).
    durations : ndarray (N,) or None
        Averaged data taken as consecutive intervals: each interval's true length, s (the
        grid takes them as dt; output error corrects to first order in the difference).
    moments : ndarray (N, 2, m) or None
        Averaged data with the model's ``[moments]`` columns: every interval's first and
        second shifted-Legendre coefficients of each input (zero in an inserted interval);
        None where the data has no such columns (or NaN in them).
    observed : ndarray of bool (N,)
        Grid samples that interpolate between two consecutive usable rows at most 1.5 grid
        steps apart; False inside a gap (a dropped revolution): the sample is interpolated for
        the inputs and derivatives but output error does not count it as a measurement.
    """

    name: str
    source: int
    t: np.ndarray
    values: dict
    outputs: dict
    derivatives: dict
    resampled: bool
    n_raw: int
    observed: np.ndarray | None = None
    smoothed: dict | None = None
    durations: np.ndarray | None = None
    moments: np.ndarray | None = None

    def __post_init__(self):
        if self.observed is None:
            object.__setattr__(self, "observed", np.ones(len(self.t), dtype=bool))

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")


def input_matrix(record: Record, model, hold: str) -> np.ndarray:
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


def find_runs(t: np.ndarray, valid: np.ndarray, max_gap_s: float,
              record_id: np.ndarray | None = None) -> list[tuple[int, int]]:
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


def resample_linear(t: np.ndarray, values: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of the columns of ``values`` (N, k) at ``t_grid`` (M,)."""
    values = np.asarray(values, dtype=float)
    out = np.empty((len(t_grid), values.shape[1]))
    for j in range(values.shape[1]):  # over columns (a handful), not samples
        out[:, j] = np.interp(t_grid, t, values[:, j])
    return out


def smoothed_derivative(x: np.ndarray, dt: float, method: str = "savgol5",
                        cutoff_hz: float | None = None) -> np.ndarray:
    """Smoothed numerical time derivative of the columns of ``x``.

    Parameters
    ----------
    x : ndarray (N,) or (N, k)
        Uniformly sampled signals, N >= 5.
    dt : float
        Sample interval, s.
    method : {"savgol5", "fourier"}
        See the module docstring.
    cutoff_hz : float, optional
        Fourier method only: highest frequency kept, Hz (default ``0.25/dt``).

    Returns
    -------
    ndarray, same shape as ``x``: derivative, unit/s.
    """
    x = np.asarray(x, dtype=float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    n = X.shape[0]
    if n < 5:
        raise IdentificationError(f"a record of {n} samples is too short to differentiate (needs 5)")
    if method == "savgol5":
        d = _savgol5_derivative(X, dt)
    elif method == "fourier":
        d = _fourier_derivative(X, dt, cutoff_hz if cutoff_hz is not None else 0.25 / dt)
    else:
        raise ValueError(f"unknown derivative method {method!r}")
    return d[:, 0] if one else d


# 5-point quadratic least squares on x = -2..2: slope b = sum(x y)/10, curvature
# c = sum((x^2 - 2) y)/14; p'(x) = b + 2 c x
_WB = np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) / 10.0
_WC = np.array([2.0, -1.0, -2.0, -1.0, 2.0]) / 14.0


def _savgol5_derivative(X: np.ndarray, dt: float) -> np.ndarray:
    """Quadratic 5-point Savitzky–Golay derivative; the end points use the quadratic fitted
    to the first (last) 5 points (as ``scipy.signal.savgol_filter(mode="interp")``)."""
    d = np.empty_like(X)
    d[2:-2] = (-2.0 * X[:-4] - X[1:-3] + X[3:-1] + 2.0 * X[4:]) / (10.0 * dt)
    head, tail = X[:5], X[-5:]
    for i, x in ((0, -2.0), (1, -1.0)):
        d[i] = (_WB + 2.0 * x * _WC) @ head / dt
    for i, x in ((-2, 1.0), (-1, 2.0)):
        d[i] = (_WB + 2.0 * x * _WC) @ tail / dt
    return d


#: 5-point matched (Simpson) window-mean weights, interior (see the module docstring)
_WM = np.array([1.0 / 15.0, 0.3, 4.0 / 15.0, 0.3, 1.0 / 15.0])


def matched_values(x: np.ndarray, dt: float, method: str = "savgol5", cutoff_hz: float | None = None) -> np.ndarray:
    """Values of the columns of ``x`` filtered to match :func:`smoothed_derivative` (module
    docstring, point 4): same shape as ``x``."""
    x = np.asarray(x, dtype=float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    if len(X) < 5:
        raise IdentificationError(f"a record of {len(X)} samples is too short to differentiate (needs 5)")
    if method == "savgol5":
        out = np.empty_like(X)
        out[2:-2] = _WM[0] * (X[:-4] + X[4:]) + _WM[1] * (X[1:-3] + X[3:-1]) + _WM[2] * X[2:-2]
        xs = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
        for i, p in ((0, -2.0), (1, -1.0)):
            out[i] = (0.2 + p * _WB + (p * p - 2.0) * _WC) @ X[:5]
        for i, p in ((-2, 1.0), (-1, 2.0)):
            out[i] = (0.2 + p * _WB + (p * p - 2.0) * _WC) @ X[-5:]
        del xs
    elif method == "fourier":
        out = _fourier_smooth(X, dt, cutoff_hz if cutoff_hz is not None else 0.25 / dt)
    else:
        raise ValueError(f"unknown derivative method {method!r}")
    return out[:, 0] if one else out


def _fourier_smooth(X: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    from scipy.fft import dst

    n = X.shape[0]
    T = (n - 1) * dt
    i = np.arange(n)[:, None]
    line = X[0] + (X[-1] - X[0]) * i / (n - 1)
    b = dst((X - line)[1:-1], type=1, axis=0) / (n - 1)
    k = np.arange(1, n - 1)[:, None]
    b = np.where(k / (2.0 * T) <= cutoff_hz, b, 0.0)
    out = line.copy()
    out[1:-1] += dst(b, type=1, axis=0) / 2.0
    return out


def _fourier_derivative(X: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    from scipy.fft import dct, dst

    n = X.shape[0]
    T = (n - 1) * dt
    i = np.arange(n)[:, None]
    slope = (X[-1] - X[0]) / T
    D = X - (X[0] + (X[-1] - X[0]) * i / (n - 1))
    # D[0] = D[-1] = 0: sine series D_i = sum_k b_k sin(pi k i / (n-1)), k = 1..n-2
    b = dst(D[1:-1], type=1, axis=0) / (n - 1)
    k = np.arange(1, n - 1)[:, None]
    freq = k / (2.0 * T)                      # Hz of each sine term
    b = np.where(freq <= cutoff_hz, b, 0.0)
    c = np.zeros_like(X)
    c[1:-1] = b * (np.pi * k / T)
    # sum_k c_k cos(pi k i/(n-1)) = DCT-I(c)/2 with c_0 = c_{n-1} = 0
    return dct(c, type=1, axis=0) / 2.0 + slope


def _table_name(names: list[str] | None, i: int) -> str:
    return names[i] if names and i < len(names) else f"table{i}"


def prepare_records(tables: list, model, dt_s: float | None = None, max_gap: float = 1.5,
                    min_record_samples: int = 10, derivative: str = "savgol5",
                    fourier_cutoff_hz: float | None = None,
                    names: list[str] | None = None) -> tuple[list[Record], dict]:
    """Cut the tables into records on one uniform grid and differentiate the states.

    Parameters
    ----------
    tables : list of Table
        Data tables holding the model's columns (``model.columns``) and its time column.
    model : Model
    dt_s : float, optional
        Grid interval, s (default: the median sample interval of the usable rows).
    max_gap : float
        A time step above ``max_gap`` × the table's median step splits a record.
    min_record_samples : int
        Shorter records are dropped (with a warning).
    derivative, fourier_cutoff_hz
        See :func:`smoothed_derivative`.
    names : list of str, optional
        Table names for record names and messages.

    Returns
    -------
    records : list of Record
    info : dict
        ``{"dt_s", "method", "warnings": [...], "records": [...]}`` for model.json.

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
    runs: list[tuple] = []
    steps: list[np.ndarray] = []
    all_nan: dict[str, bool] = {}
    for ti, table in enumerate(tables):
        tname = _table_name(names, ti)
        needed = [model.time] + [model.column(v) for v in variables] + [o.column for o in model.outputs]
        if model.record:
            needed.append(model.record)
        missing = [c for c in dict.fromkeys(needed) if c not in table]
        if missing:
            raise InputError(f"no column {', '.join(repr(c) for c in missing)} needed by model "
                             f"{model.name!r} (has: {', '.join(table.names)})", tname)
        t = np.asarray(table[model.time], dtype=float)
        mcols = [model.moments[u][k] for k in (0, 1) for u in model.inputs] \
            if model.inputs and all(u in getattr(model, "moments", {}) for u in model.inputs) else []
        M = np.column_stack([np.asarray(table[c], dtype=float) for c in mcols]) \
            if mcols and all(c in table for c in mcols) else None
        V = np.column_stack([np.asarray(table[model.column(v)], dtype=float) for v in variables]) \
            if variables else np.zeros((len(t), 0))
        Y = np.column_stack([np.asarray(table[o.column], dtype=float) for o in model.outputs]) \
            if model.outputs else np.zeros((len(t), 0))
        valid = np.isfinite(t) & np.isfinite(V).all(axis=1) & np.isfinite(Y).all(axis=1)
        for j, v in enumerate(variables):
            all_nan[v] = all_nan.get(v, True) and not np.isfinite(V[:, j]).any()
        interval = getattr(model, "interval", None)
        if interval and all(c in table for c in interval):
            T = np.asarray(table[interval[1]], dtype=float) - np.asarray(table[interval[0]], dtype=float)
            T = np.where(np.isfinite(T) & (T > 0), T, np.nan)
        else:
            T = np.full(len(t), np.nan)
        tv = t[valid]
        if len(tv) > 1 and np.any(np.diff(tv) <= 0):
            k = int(np.flatnonzero(np.diff(tv) <= 0)[0])
            raise InputError(f"time column {model.time!r} is not increasing", tname,
                             f"row {int(np.flatnonzero(valid)[k + 1])}")
        if len(tv) < 2:
            warnings.append(f"{tname}: fewer than 2 usable rows (all NaN?), not used")
            continue
        med = float(np.median(np.diff(tv)))
        rid = np.asarray(table[model.record]) if model.record else None
        for a, b in find_runs(t, valid, max_gap * med, rid):
            runs.append((ti, tname, t[a:b], V[a:b], Y[a:b], T[a:b], None if M is None else M[a:b]))
            if b - a > 1:
                steps.append(np.diff(t[a:b]))
    if not runs:
        empty = [v for v, e in all_nan.items() if e]
        if empty and len(empty) < len(variables):
            raise IdentificationError(
                f"no usable rows: column {model.column(empty[0])!r} ({empty[0]}) is NaN in every row"
                + (" (no theta0 in this flight? give samara ingest --inputs)" if "theta0" in empty[0] else ""))
        raise IdentificationError("no usable rows: every row has a NaN in a column the model needs"
                                  " (are the perturbations d_* all NaN, i.e. no steady segment?)")
    # a state that never varies, or an input with no excitation, cannot be identified
    Vall = np.concatenate([r[3] for r in runs])
    for j, v in enumerate(variables):
        col = Vall[:, j]
        if v in model.inputs and np.max(np.abs(col)) < 1e-9:
            params = [t.name for eq in model.equations for t in eq.terms if t.regressor == v and t.estimated]
            raise IdentificationError(f"input {v!r} (column {model.column(v)!r}) has no excitation (largest "
                                      f"value {np.max(np.abs(col)):.2g}): cannot estimate {', '.join(params) or 'it'}")
        if v in model.states and np.ptp(col) == 0.0:
            raise IdentificationError(f"state {v!r} (column {model.column(v)!r}) never varies: "
                                      "its equation cannot be identified")
    cells = getattr(model, "sampling", "sample") == "average"
    dt = float(dt_s) if dt_s is not None else float(np.median(np.concatenate(steps))) if steps else float("nan")
    if cells and dt_s is None and steps:
        # the mean length of single intervals: N intervals of the model span what N rows span
        allsteps = np.concatenate(steps)
        single = allsteps[np.abs(allsteps - dt) <= CELL_RTOL * dt]
        dt = float(np.mean(single)) if len(single) else dt
    if not np.isfinite(dt) or dt <= 0:
        raise IdentificationError("cannot determine a sample interval (every record has one sample)")
    state_idx = [variables.index(s) for s in model.states]
    input_idx = [variables.index(u) for u in model.inputs]
    records: list[Record] = []
    counts: dict[int, int] = {}
    n_cells_inserted = 0
    lost_excitation = np.zeros(len(input_idx))
    for ti, tname, t, V, Y, T, M in runs:
        d = np.diff(t)
        k = np.rint(d / dt).astype(int) if len(d) else np.zeros(0, dtype=int)
        if cells and np.all(k >= 1) and np.all(np.abs(d - k * dt) <= CELL_RTOL * dt * np.maximum(k, 1)):
            # consecutive intervals: one grid sample per row, missing intervals inserted
            idx = np.concatenate([[0], np.cumsum(k)])
            grid = np.arange(idx[-1] + 1)
            tg = np.interp(grid, idx, t)
            Vg, Yg = resample_linear(idx, V, grid), resample_linear(idx, Y, grid)
            obs = np.isin(grid, idx)
            res = bool(np.any(k > 1))
            n_cells_inserted += int(np.sum(k - 1))
            # each interval's length: the table's (start, end), else the mean of the steps to
            # its neighbours; inserted intervals dt
            Tk = T.copy()
            if len(t) > 1 and not np.all(np.isfinite(Tk)):
                step = np.diff(t) / k
                est = np.concatenate([[step[0]], 0.5 * (step[:-1] + step[1:]), [step[-1]]])
                Tk = np.where(np.isfinite(Tk), Tk, est)
            dur = np.full(len(grid), dt)
            dur[idx] = Tk
            mom = None
            if M is not None and np.isfinite(M).all():
                mom = np.zeros((len(grid), M.shape[1]))
                mom[idx] = M
                mom = mom.reshape(len(grid), 2, -1)
        elif len(d) and np.all(np.abs(d - dt) <= UNIFORM_RTOL * dt):
            mom = None
            tg, Vg, Yg, res = t, V, Y, False
            obs = np.ones(len(t), dtype=bool)
            dur = None
        else:
            mom = None
            m = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
            tg = t[0] + dt * np.arange(m)
            Vg, Yg, res = resample_linear(t, V, tg), resample_linear(t, Y, tg), True
            j = np.clip(np.searchsorted(t, tg, side="right"), 1, len(t) - 1)
            obs = (t[j] - t[j - 1]) <= 1.5 * dt
            dur = None
        k = counts.get(ti, 0)
        counts[ti] = k + 1
        rname = f"{tname}#{k}"
        if len(tg) < max(min_record_samples, 5):
            warnings.append(f"{rname}: record of {len(tg)} samples (t = {t[0]:.3f}..{t[-1]:.3f} s) is shorter "
                            f"than {max(min_record_samples, 5)} samples, not used")
            if input_idx:
                lost_excitation += np.sum((V[:, input_idx] - np.mean(V[:, input_idx], axis=0)) ** 2, axis=0)
            continue
        xdot = smoothed_derivative(Vg[:, state_idx], dt, derivative, fourier_cutoff_hz) if state_idx else None
        Vm = matched_values(Vg, dt, derivative, fourier_cutoff_hz) if state_idx and Vg.shape[1] else None
        records.append(Record(
            name=rname, source=ti, t=tg,
            values={v: Vg[:, j] for j, v in enumerate(variables)},
            outputs={o: Yg[:, j] for j, o in enumerate(out_names)},
            derivatives={s: xdot[:, j] for j, s in enumerate(model.states)} if xdot is not None else {},
            resampled=res, n_raw=len(t), observed=obs, durations=dur, moments=mom,
            smoothed={v: Vm[:, j] for j, v in enumerate(variables)} if Vm is not None else None))
    # the manoeuvre lost with the short records (dropouts in it): say so, the input derivatives
    # are then barely identified whatever their s.e. says
    if input_idx and records:
        kept = np.array([np.sum((np.column_stack([r.values[u] for u in model.inputs])
                                 - np.mean(np.column_stack([r.values[u] for u in model.inputs]), axis=0)) ** 2, axis=0)
                         for r in records]).sum(axis=0)
        for j, u in enumerate(model.inputs):
            params = ", ".join(t.name for eq in model.equations for t in eq.terms if t.regressor == u and t.estimated)
            if lost_excitation[j] > 0 and kept[j] <= 1e-12 * lost_excitation[j]:
                raise IdentificationError(
                    f"input {u!r} does not vary in the records long enough to use (the manoeuvre is in records "
                    f"shorter than {max(min_record_samples, 5)} samples, cut by missing revolutions?): cannot "
                    f"estimate {params or 'its derivatives'} (try --min-record or --max-gap 3)")
            if lost_excitation[j] > kept[j]:
                warnings.append(f"input {u!r}: the records too short to use held {lost_excitation[j] / (kept[j] + lost_excitation[j]):.0%}"
                                f" of its variation (the manoeuvre was cut by missing revolutions?); the estimates of "
                                f"{params} rest on what is left")
    # a table that gave a single record: name it without the #0 suffix
    single = {ti for ti, c in counts.items() if c == 1}
    records = [r if r.source not in single else replace(r, name=r.name.rsplit("#", 1)[0]) for r in records]
    if not records:
        raise IdentificationError("no record is long enough: " + "; ".join(warnings))
    info = {
        "dt_s": dt,
        "sampling": "average" if cells else "sample",
        "grid": ("one sample per row: the rows are consecutive intervals (revolutions) of about dt, used as "
                 f"intervals of exactly dt (within {CELL_RTOL:.0%}); missing intervals inserted by interpolation "
                 f"({n_cells_inserted}), not counted as measurements by output error; other records resampled "
                 "linearly") if cells else
                "uniform; linear interpolation where the samples are not already uniform at dt",
        "derivative": derivative,
        "derivative_method": ("5-point quadratic Savitzky-Golay derivative (SIDPAC local smoothed derivative), "
                              "end points from the quadratic fitted to the first/last 5 points")
        if derivative == "savgol5" else
        (f"global Fourier smoothing: endpoint line removed, sine series truncated at "
         f"{fourier_cutoff_hz if fourier_cutoff_hz is not None else 0.25 / dt:g} Hz, differentiated term by term"),
        "max_gap": max_gap,
        "min_record_samples": min_record_samples,
        "records": [{"name": r.name, "source": r.source, "t_start_s": float(r.t[0]), "t_end_s": float(r.t[-1]),
                     "n": r.n, "n_raw": r.n_raw, "resampled": r.resampled,
                     "unobserved": int(r.n - np.count_nonzero(r.observed))} for r in records],
        "warnings": warnings,
    }
    return records, info
