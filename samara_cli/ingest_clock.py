"""The ingest stage's per-log decisions: which clock (:mod:`samara_cli.clock`) with the file's
line numbers in its errors, whether the frame column is a real counter, how the vertical axis
was known, and dropping the exact duplicates (DESIGN.md §3.1c)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from samara_cli.clock import Clock, ClockOptions, duplicate_rows, repair_clock
from samara_cli.errors import FormatError
from samara_cli.formats.markerlog import MarkerLog

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.ingest import IngestParameters


def _where(log: MarkerLog, i: int) -> str:
    first = log.meta.get("first_data_line")
    return f"line {first + i}" if first else f"frame {int(log.frame[i])}"


def up_axis_source(meta: dict[str, Any], forced: str | None) -> str:
    """How the vertical axis was known: "given (--up)", "stated by the file" or "assumed"."""
    if forced:
        return "given (--up)"
    if meta.get("up_stated"):
        return "stated by the file"
    return "assumed (the file does not say; --up overrides)"


def has_frame_counter(log: MarkerLog) -> bool:
    """Whether ``log.frame`` is the tracker's own counter (``meta["frame_counter"]`` where the
    reader says; a ROS 2 log numbered by message index has none)."""
    said = log.meta.get("frame_counter")
    if said is not None:
        return bool(said)
    if str(log.meta.get("format", "")).startswith("plain") and log.n_frames and \
            np.array_equal(log.frame, np.arange(log.n_frames)):
        # the plain reader numbers the rows when the file has no frame column; a real counter
        # that runs 0..n-1 without a gap gives the same times under the fitted clock
        return False
    return not str(log.meta.get("frame_source", "")).startswith("message index")


def _subset(log: MarkerLog, keep: np.ndarray) -> MarkerLog:
    """The log without the samples ``keep`` drops (exact duplicates)."""
    res = log.residual_m[keep] if log.residual_m is not None else None
    return dataclasses.replace(log, t_s=np.asarray(log.t_s)[keep], frame=np.asarray(log.frame)[keep],
                               xyz_m=log.xyz_m[keep], residual_m=res)


def log_clock(log: MarkerLog, params: IngestParameters, path: str | None = None) -> Clock:
    """The repaired clock of a raw log (:func:`samara_cli.clock.repair_clock`), with the file's
    line numbers in errors about its order.

    Raises
    ------
    FormatError
        Time going backwards, a frame number repeated on different data or going backwards.
    InputError
        ``clock="frames"`` on a log without a frame counter.
    """
    t_raw = np.asarray(log.t_s, dtype=np.float64)
    frame = np.asarray(log.frame, dtype=np.int64)
    n = t_raw.shape[0]
    counter = has_frame_counter(log)
    # a tracker export that repeats a frame is corrupt (an error below); a host recording
    # (ROS 2) that repeats one re-read the latest packet
    host = str(log.meta.get("format", "")).startswith("ros2") or log.meta.get("time_source") == "host clock"
    if counter and not host:
        dup = np.zeros(n, dtype=bool)      # no duplicate dropped: not compared (a copy of the data)
    else:
        dup = duplicate_rows(log.xyz_m.reshape(n, -1))
        if counter:
            dup &= np.concatenate([[False], np.diff(frame) == 0])
    keep = ~dup
    back = np.diff(t_raw[keep]) < 0
    if back.any():
        k = np.flatnonzero(keep)
        i = int(k[int(np.flatnonzero(back)[0]) + 1])
        raise FormatError(f"time goes backwards at frame {int(frame[i])} ({t_raw[i]:.6f} s after "
                          f"{t_raw[k[np.searchsorted(k, i) - 1]]:.6f} s)", path, _where(log, i))
    if counter:
        fk = frame[keep]
        df = np.diff(fk)
        if (df <= 0).any():
            k = np.flatnonzero(keep)
            j = int(np.flatnonzero(df <= 0)[0]) + 1
            what = "duplicated frame" if df[j - 1] == 0 else "frame number goes backwards:"
            raise FormatError(f"{what} {int(fk[j])} after {int(fk[j - 1])}", path, _where(log, int(k[j])))
    return repair_clock(t_raw, frame if counter else None, log.stated_rate_hz, dup,
                        ClockOptions(params.clock, params.gap_factor), path)
