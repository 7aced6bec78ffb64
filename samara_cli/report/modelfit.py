"""Fig. 9's measured and model time histories, from the sysid stage's own replay.

The series are :func:`samara_cli.sysid.replay.model_time_histories` of the typed result read
from model.json (:func:`samara_cli.report.model_view.result_of`): the same records, grid,
derivative, measurement model, input hold, shooting segments and estimated initial states as
the identification, every option taken from the result. There is no other way of drawing them:
a model.json that does not parse, or a replay that fails (the trim table does not give the
records the model was identified on), is an error with its reason, which the report shows as
the figure's note.

References
----------
.. [1] Klein, V. and Morelli, E. A., "Aircraft System Identification", AIAA, 2006, ch. 5-6, §11.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.report.model_view import ModelSource, result_of
from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FitSeries:
    """Measured vs model per state on the identification records (rows of every record, in order).

    ``x``/``x_model`` (output error) and ``xdot``/``xdot_model`` (equation error) are
    (n, n_states) (``x_model`` None when output error was skipped, NaN where a simulation
    overflows); ``record`` gives each row's record number (index into ``record_names``);
    ``grid_residuals`` holds each record's residuals, finite rows only (``"equation_error"``: ẋ,
    ``"output_error"``: x); ``units`` the states' units in the trim table.
    """

    states: tuple[str, ...]
    t: FloatArray
    record: npt.NDArray[np.int64]
    x: FloatArray
    x_model: FloatArray | None
    xdot: FloatArray
    xdot_model: FloatArray | None
    dt: float
    grid_residuals: dict[str, list[FloatArray]]
    units: tuple[str, ...] = ()
    record_names: tuple[str, ...] = ()


def model_fits(trim: Table, model: ModelSource) -> FitSeries:
    """Measured and model time histories of the identified model over ``trim``.

    Parameters
    ----------
    trim : Table
        The trim table the model was identified on.
    model : dict or IdentificationResult
        model.json (parsed JSON) or the typed result.

    Raises
    ------
    UnreadableModel
        model.json is not an identification result (the key that is wrong is named).
    IdentificationError
        The replay fails: the model has no states, or ``trim`` does not give the model's records.
    """
    from samara_cli.errors import IdentificationError
    from samara_cli.sysid.replay import model_time_histories

    result = result_of(model)
    if result is None:
        raise IdentificationError("no model")
    h = model_time_histories([trim], result)
    recs = h.records
    if not recs:
        raise IdentificationError("the replay gives no record")
    x = np.concatenate([r.x for r in recs])
    xdot = np.concatenate([r.xdot for r in recs])
    oe = [r.x_output_error for r in recs]
    x_oe = np.concatenate([v for v in oe if v is not None]) if all(v is not None for v in oe) else None
    xdot_ee = np.concatenate([r.xdot_equation_error for r in recs])
    resid: dict[str, list[FloatArray]] = {
        "equation_error": [r.xdot - r.xdot_equation_error for r in recs],
        "output_error": [r.x - v for r, v in zip(recs, oe, strict=True) if v is not None] if x_oe is not None else []}
    resid = {k: [v[np.isfinite(v).all(axis=1)] for v in vs] for k, vs in resid.items()}
    rec_id = np.concatenate([np.full(len(r.t), i, dtype=np.int64) for i, r in enumerate(recs)])
    units = tuple(trim.units.get(result.model.column(s), "") for s in h.states)
    return FitSeries(h.states, np.concatenate([r.t for r in recs]), rec_id, x, x_oe, xdot, xdot_ee, h.dt_s, resid,
                     units, tuple(r.name for r in recs))


def r_squared(measured: npt.ArrayLike, model: npt.ArrayLike) -> FloatArray:
    """Per column 1 - Σ(z - ẑ)² / Σ(z - z̄)² over finite rows (NaN for a constant column)."""
    measured = np.asarray(measured, dtype=np.float64)
    model = np.asarray(model, dtype=np.float64)
    ok = np.isfinite(measured) & np.isfinite(model)
    out = np.full(measured.shape[1], np.nan)
    for j in range(measured.shape[1]):
        z, zh = measured[ok[:, j], j], model[ok[:, j], j]
        ss = np.sum((z - z.mean()) ** 2) if len(z) else 0.0
        if ss > 0:
            out[j] = 1.0 - np.sum((z - zh) ** 2) / ss
    return out


def autocorrelation(series: list[FloatArray], max_lag: int) -> tuple[FloatArray, int]:
    """Normalised biased autocorrelation per column, pooled over records (FFT).

    r(k) = Σ_rec Σ_i e_i e_(i+k) / Σ_rec Σ_i e_i², each record's mean removed; lags 0..max_lag.
    Returns (r (max_lag+1, n_cols), total samples).
    """
    cols = series[0].shape[1]
    num = np.zeros((max_lag + 1, cols))
    total = 0
    for e in series:
        e = e - np.nanmean(e, axis=0)
        e = np.nan_to_num(e)
        n = len(e)
        total += n
        nfft = 1 << int(np.ceil(np.log2(max(2 * n, max_lag + 1))))  # records shorter than max_lag
        f = np.fft.rfft(e, nfft, axis=0)
        ac = np.fft.irfft(f * np.conj(f), nfft, axis=0)[: max_lag + 1]
        if n <= max_lag:
            ac[n:] = 0.0
        num += ac
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / num[0], total
