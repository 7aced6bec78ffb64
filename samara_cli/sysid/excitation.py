"""Where a record's inputs vary: the excited span, the warning for a long record that is
mostly unexcited trim, and the cut of the tables to a time range (``samara sysid
--time-range``).

Output error on a record whose manoeuvre is a small part of it (a one-hour log with a 6 s
manoeuvre) is biased when the noise of the differenced outputs has even a small
low-frequency share, which the noise model (differenced) does not carry: the unexcited rest
adds no information, but each of its shooting segments, with its own initial state, follows
the noise's slow drift and pulls the dynamics the same way. Measured
(``benchmarks/long_quiet_tail.py``, one-hour flights with exact truth, three seeds): RMS
standardised error of the 13 estimates 0.41–1.14 with the noise as modelled, 1.2–1.7 with a
low-frequency share that the lag-1 autocorrelation does not show, 5.1–7.3 with a larger one;
one- and ten-minute records of the same flights 0.5–1.6 (notes/long_log_honesty.md). The
frequency-domain estimates were no better. Until the estimator carries such noise, the user
is told (:func:`quiet_tail_warnings`) and can identify the excited part.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.errors import InputError

if TYPE_CHECKING:
    from samara_cli.sysid.model_types import Model
    from samara_cli.sysid.prepare import Record
    from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]

#: share of the inputs' variation that the excited span holds
SPAN_SHARE = 0.99
#: a record is "mostly unexcited" when its inputs' excited span is below this share of its
#: length and the rest is at least QUIET_MIN_S long (ten-minute records with a 6 s manoeuvre,
#: 1 % excited, already showed a bias of up to 1.6 standard errors; flight-test records of
#: 30-120 s with manoeuvres of 5-20 s are 10 % or more excited and never this long)
QUIET_SHARE = 0.05
QUIET_MIN_S = 300.0
#: the time range the warning suggests: the excited span from this long before it to this long
#: after it (the one-minute flights of the measurement, 3 s of trim, 6 s of manoeuvre and 51 s of
#: settling, were unbiased)
SUGGEST_BEFORE_S = 5.0
SUGGEST_AFTER_S = 30.0
#: an input's squared first differences count as excitation only above this many times their
#: median (the input's own noise or jitter: with 1e-5 rad of jitter on θ0 over a quiet hour, 99 %
#: of the raw squared differences spread over 2 650 s; a Gaussian difference passes 50 times
#: its median square with probability ~2e-6) and above :data:`STILL`²
NOISE_FACTOR = 50.0
#: an input change below this is none (the threshold of an input "without excitation" in
#: :mod:`samara_cli.sysid.prepare`)
STILL = 1e-9


def excited_span(t: npt.ArrayLike, inputs: npt.ArrayLike, share: float = SPAN_SHARE) -> tuple[float, float] | None:
    """The central time interval holding ``share`` of the inputs' variation.

    Parameters
    ----------
    t : array_like (N,)
        Sample times, s, increasing.
    inputs : array_like (N,) or (N, m)
        Input samples.
    share : float
        Fraction of the variation, in (0, 1].

    Returns
    -------
    (t_start, t_end) : tuple of float, s, or None
        From the sample where the cumulative variation first exceeds (1 − share)/2 of its
        total to the one where it reaches (1 + share)/2 of it. The variation is the sum over
        the inputs of their squared first differences, each input's counted only above its
        noise (:data:`NOISE_FACTOR` times its median, and :data:`STILL`²) and weighted by its
        own total (an input's scale and constant offset do not matter). None when no input
        varies beyond its noise.

    Notes
    -----
    First differences make the span of a step manoeuvre (doublet, 3-2-1-1) its steps and that
    of a multisine its duration; an input held at any constant (trim), or jittering about it,
    adds nothing. An input that varies throughout (a loop feeding noisy measurements back, a
    multisine over the whole record) gives the whole record.
    """
    tt = np.asarray(t, dtype=float)
    U = np.asarray(inputs, dtype=float).reshape(len(tt), -1)
    if len(tt) < 2:
        return None
    d2 = np.diff(U, axis=0) ** 2
    d2 = np.where(np.isfinite(d2), d2, 0.0)
    floor = np.maximum(NOISE_FACTOR * np.median(d2, axis=0), STILL ** 2)
    d2 = np.where(d2 > floor, d2, 0.0)
    tot = d2.sum(axis=0)
    live = tot > 0
    if not np.any(live):
        return None
    w = (d2[:, live] / tot[live]).sum(axis=1)
    c = np.cumsum(w) / w.sum()
    lo = int(np.searchsorted(c, 0.5 * (1.0 - share), side="right"))
    hi = int(np.searchsorted(c, 0.5 * (1.0 + share) - 1e-12, side="left"))
    hi = min(max(hi, lo), len(c) - 1)
    # difference k is between samples k and k+1
    return float(tt[lo]), float(tt[hi + 1])


def quiet_tail_warnings(records: Sequence[Record], model: Model, names: Sequence[str] | None = None) -> list[str]:
    """One warning for the tables whose records' inputs vary over less than
    :data:`QUIET_SHARE` of their length, with at least :data:`QUIET_MIN_S` of unexcited rest
    (the module docstring; the records of one table, split at its gaps, counted together);
    empty when there is none or the model has no inputs. The warning suggests the
    ``--time-range`` to give: one range with one table, else one per table (the unflagged ones
    whole)."""
    if not model.inputs:
        return []
    tables: dict[int, list[tuple[float, tuple[float, float] | None, str]]] = {}
    for r in records:  # over records
        if r.n < 2:
            continue
        span = excited_span(r.t, np.column_stack([r.values[u] for u in model.inputs]))
        tables.setdefault(r.source, []).append((float(r.t[-1] - r.t[0]) + r.dt, span, r.name))
    found: list[str] = []
    spans: list[tuple[int, int]] = []
    flagged: list[int] = []
    apart: list[bool] = []
    for source, recs in tables.items():  # over tables
        got = [sp for _, sp, _ in recs if sp is not None]
        if not got:
            continue
        length = sum(n for n, _, _ in recs)
        excited = sum(b - a for a, b in got)
        if excited < QUIET_SHARE * length and length - excited >= QUIET_MIN_S:
            name = names[source] if names is not None and source < len(names) else recs[0][2]
            a, b = min(a for a, _ in got), max(b for _, b in got)
            found.append(f"{name}: {excited:.0f} s of {length:.0f} s (t = {a:.1f}–{b:.1f} s)")
            t0 = min(float(r.t[0]) for r in records if r.source == source)
            lo, hi = math.floor(max(t0, a - SUGGEST_BEFORE_S)), math.ceil(b + SUGGEST_AFTER_S)
            spans.append((lo, hi))
            # one range round all the table's manoeuvres still leaves a long quiet stretch between them
            apart.append(hi - lo - excited >= QUIET_MIN_S and excited < QUIET_SHARE * (hi - lo))
            flagged.append(source)
    if not found:
        return []
    n_tables = len(names) if names is not None else max(r.source for r in records) + 1
    if any(apart):
        how = ("cut each table to its manoeuvre: --time-range START END once per table, in their order, s; a table "
               "whose manoeuvres lie minutes apart can be given once per manoeuvre, each with its own range")
    elif len(tables) == 1 and n_tables == 1:
        lo, hi = spans[0]
        how = f"--time-range START END, s: here --time-range {lo} {hi}"
    elif set(tables) == set(range(n_tables)):
        # one range per table, in their order: the flagged ones cut to their manoeuvre, the others whole
        cut = dict(zip(flagged, spans, strict=True))
        ranges = []
        for src in range(n_tables):  # over tables
            if src in cut:
                ranges.append(cut[src])
            else:
                ts = [r.t for r in records if r.source == src]
                ranges.append((math.floor(min(float(t[0]) for t in ts)), math.ceil(max(float(t[-1]) for t in ts))))
        how = ("--time-range START END once per table, in their order, s: here "
               + " ".join(f"--time-range {lo} {hi}" for lo, hi in ranges))
    else:
        how = "cut each table to its manoeuvre: --time-range START END once per table, in their order, s"
    return [f"the inputs vary over a small part of the records ({'; '.join(found)}, {SPAN_SHARE:.0%} of their "
            "variation): the unexcited rest adds no information, and on long records it biases the estimates "
            "when the measurement noise drifts slowly in a way the noise model does not describe (measured: RMS "
            "standardised error up to 7 on one-hour simulated flights, against about 1 for the same flights "
            "cut to ten minutes; README, 'How far to trust the identified model'); identify the excited part "
            f"with some trim on either side and the settling after it ({how})"]


def in_time_range(tables: Sequence[Table], time_ranges: Sequence[tuple[float, float]], column: str = "t",
                  names: Sequence[str] | None = None) -> list[Table]:
    """Every table cut to its rows from the first to the last with ``column`` (the model's time
    column) in [start, end], s (a row of missing time inside stays: the records are split at it
    as without the range).

    Parameters
    ----------
    tables : sequence of Table
    time_ranges : sequence of (start, end)
        One range for every table, or one per table in their order, s
        (:attr:`~samara_cli.sysid.options.SysidParameters.time_ranges`).
    column : str
    names : sequence of str, optional
        The tables' names for the errors.

    Raises
    ------
    InputError
        A number of ranges that is neither one nor one per table; a table without the column, or
        with no row in its range (naming the table, and the times it covers).
    """
    if len(time_ranges) not in (1, len(tables)):
        k, n = len(time_ranges), len(tables)
        raise InputError(f"{k} time range{'s' if k != 1 else ''} for {n} table{'s' if n != 1 else ''}: give one "
                         "--time-range for every table, or one per table in their order")
    out = []
    for k, tab in enumerate(tables):  # over tables
        name = names[k] if names is not None and k < len(names) else None
        lo, hi = time_ranges[k if len(time_ranges) > 1 else 0]

        def bad(what: str, name: str | None = name, k: int = k) -> InputError:
            return InputError(what, name) if name is not None else InputError(f"table {k + 1}: {what}")

        if column not in tab:
            raise bad(f"no {column!r} column to cut to --time-range {lo:g} {hi:g}")
        t = np.asarray(tab[column], dtype=float)
        inside = np.flatnonzero((t >= lo) & (t <= hi))
        if not len(inside):
            span = f"{np.nanmin(t):g}–{np.nanmax(t):g} s" if np.any(np.isfinite(t)) else "no finite time"
            raise bad(f"no row with {column} in --time-range {lo:g} {hi:g} s (the table has {span})")
        out.append(tab.take(np.arange(inside[0], inside[-1] + 1)))
    return out
