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


def excited_span(t: npt.ArrayLike, inputs: npt.ArrayLike, share: float = SPAN_SHARE) -> tuple[float, float] | None:
    """The shortest central time interval holding ``share`` of the inputs' variation.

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
        The interval from the sample where the cumulative variation first exceeds
        (1 − share)/2 of its total to the one where it reaches (1 + share)/2 of it; the
        variation is Σ of the squared first differences of each input, each input weighted by
        its own total (an input's scale and constant offset do not matter). None when no input
        varies.

    Notes
    -----
    First differences make the span of a step manoeuvre (doublet, 3-2-1-1) its steps and that
    of a multisine its duration; an input held at any constant (trim) adds nothing.
    """
    tt = np.asarray(t, dtype=float)
    U = np.asarray(inputs, dtype=float).reshape(len(tt), -1)
    if len(tt) < 2:
        return None
    d2 = np.diff(U, axis=0) ** 2
    d2 = np.where(np.isfinite(d2), d2, 0.0)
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


def quiet_tail_warnings(records: Sequence[Record], model: Model) -> list[str]:
    """One warning for the records whose inputs vary over less than :data:`QUIET_SHARE` of
    their length with at least :data:`QUIET_MIN_S` of unexcited rest (the module docstring);
    empty when there is none or the model has no inputs."""
    if not model.inputs:
        return []
    found = []
    suggest: tuple[float, float] | None = None
    for r in records:  # over records
        if r.n < 2:
            continue
        span = excited_span(r.t, np.column_stack([r.values[u] for u in model.inputs]))
        if span is None:
            continue
        length = float(r.t[-1] - r.t[0]) + r.dt
        excited = span[1] - span[0]
        if excited < QUIET_SHARE * length and length - excited >= QUIET_MIN_S:
            found.append(f"{r.name} {excited:.0f} s of {length:.0f} s (t = {span[0]:.1f}–{span[1]:.1f} s)")
            if suggest is None:
                suggest = (max(float(r.t[0]), span[0] - SUGGEST_BEFORE_S), span[1] + SUGGEST_AFTER_S)
    if not found or suggest is None:
        return []
    return [f"the inputs vary over a small part of the record ({'; '.join(found)}, {SPAN_SHARE:.0%} of their "
            "variation): the unexcited rest adds no information, and on long records it biases the estimates "
            "when the measurement noise drifts slowly in a way the noise model does not describe (measured: RMS "
            "standardised error up to 7 on one-hour simulated flights, against about 1 for the same flights "
            "cut to ten minutes; README, 'How far to trust the identified model'); identify the excited part "
            f"with some trim on either side and the settling after it (--time-range START END, s; for the first: "
            f"--time-range {suggest[0]:.0f} {suggest[1]:.0f})"]


def in_time_range(tables: Sequence[Table], time_range: tuple[float, float],
                  names: Sequence[str] | None = None) -> list[Table]:
    """Every table cut to its rows with ``t`` in [start, end], s.

    Raises
    ------
    InputError
        A table without a ``t`` column, or with no row in the range (naming the table, and the
        times it covers).
    """
    lo, hi = time_range
    out = []
    for k, tab in enumerate(tables):  # over tables
        name = names[k] if names is not None and k < len(names) else None

        def bad(what: str, name: str | None = name, k: int = k) -> InputError:
            return InputError(what, name) if name is not None else InputError(f"table {k + 1}: {what}")

        if "t" not in tab:
            raise bad(f"no 't' column to cut to --time-range {lo:g} {hi:g}")
        t = np.asarray(tab["t"], dtype=float)
        keep = np.flatnonzero((t >= lo) & (t <= hi))
        if not len(keep):
            span = f"{np.nanmin(t):g}–{np.nanmax(t):g} s" if np.any(np.isfinite(t)) else "no finite time"
            raise bad(f"no row with t in --time-range {lo:g} {hi:g} s (the table has {span})")
        out.append(tab.take(keep))
    return out
