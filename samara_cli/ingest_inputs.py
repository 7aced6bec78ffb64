"""The ingest stage's input channels (DESIGN.md §3.1d): each named channel of an input log held
onto the frame times, the flight cropped to the log's coverage, and the plausibility of θ0.

* **Hold** (:func:`hold_input`): zero-order hold — the sample at ``t_in[k] + delay`` holds
  until the next one (``np.searchsorted``).
* **Coverage** (:func:`coverage_mask`): the log covers ``[t_in[0] + delay, t_in[-1] + delay +
  one median input interval]``. A flight that starts before or ends after that is cropped to
  the overlap with a warning; with ``crop_to_inputs`` False (``--no-crop``) it is an error, as is
  an empty overlap.
* **Plausibility** (:func:`unit_warnings`): the absolute (trim) value of θ0 is a collective
  pitch of a few degrees. A median |θ0| over 45° is a degree column read as radians; a column
  stated in degrees whose whole range lies within ±0.6 "deg" (< 0.0105 rad) while varying looks
  like radians read as degrees. Both warn: small manoeuvres are legitimate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from samara_cli.errors import InputError

#: |θ0| above this (median over the flight) is implausible for a collective pitch, rad
THETA0_MAX_RAD = math.radians(45.0)
#: a "deg" θ0 column whose largest |value| stays below this many degrees looks like radians
THETA0_DEG_AS_RAD_MAX = 0.6


def hold_input(t_frames: np.ndarray, t_in: np.ndarray, values: np.ndarray, delay_s: float = 0.0,
               path: str | None = None, tolerance_s: float = 1e-6) -> np.ndarray:
    """Zero-order hold of an input log onto frame times.

    The sample at ``t_in[k] + delay_s`` holds until the next one. The log must cover the
    flight: a sample at or before the first frame, and its last sample no more than one
    input interval (the median) before the last frame. Both with ``tolerance_s`` slack
    for decimal rounding (a sample up to ``tolerance_s`` after a frame time counts for it).

    Parameters
    ----------
    t_frames : ndarray, shape (n,)
        Frame times, s (same time base as ``t_in``).
    t_in, values : ndarray, shape (k,)
        Input sample times (non-decreasing), s, and values.
    delay_s : float
        Added to ``t_in``, s.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    InputError
        The input log does not cover the flight.
    """
    ts = np.asarray(t_in, dtype=np.float64) + float(delay_s)
    tf = np.asarray(t_frames, dtype=np.float64)
    if ts.size == 0:
        raise InputError("the inputs log has no samples", path)
    step = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
    tol = tolerance_s
    if ts[0] > tf[0] + tol:
        raise InputError(f"the inputs log starts at {ts[0]:.6g} s (after delay), after the flight's first frame at "
                         f"{tf[0]:.6g} s: θ0 is not known there (does the log's clock need --input-delay?)", path)
    if ts[-1] + step < tf[-1] - tol:
        raise InputError(f"the inputs log ends at {ts[-1]:.6g} s (after delay), before the flight's last frame at "
                         f"{tf[-1]:.6g} s: θ0 is not known there (does the log's clock need --input-delay?)", path)
    k = np.searchsorted(ts, tf + tol, side="right") - 1
    return np.asarray(values, dtype=np.float64)[np.clip(k, 0, ts.size - 1)]


def coverage_mask(t_frames: np.ndarray, t_in: np.ndarray, delay_s: float = 0.0,
                  tolerance_s: float = 1e-6) -> tuple[np.ndarray, float, float]:
    """Frames the input log covers (see the module docstring) and the covered interval, s."""
    ts = np.asarray(t_in, dtype=np.float64) + float(delay_s)
    step = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
    lo, hi = float(ts[0]), float(ts[-1]) + step
    tf = np.asarray(t_frames, dtype=np.float64)
    return (tf >= lo - tolerance_s) & (tf <= hi + tolerance_s), lo, hi


def unit_warnings(ch_name: str, header: str, values: np.ndarray) -> list[str]:
    """Warnings on implausible units of a θ0 channel (module docstring); none for other channels."""
    if ch_name != "theta0" or values.size == 0 or not np.isfinite(values).any():
        return []
    med = float(np.nanmedian(np.abs(values)))
    out = []
    if med > THETA0_MAX_RAD:
        out.append(f"θ0 ({header}) is {math.degrees(med):.4g}° in median: over 45° is implausible for a "
                   "collective pitch (a degree column read as radians? name it theta0_deg)")
    stated_deg = any(u in header.lower() for u in ("deg", "°"))
    big = float(np.nanmax(np.abs(values)))
    if stated_deg and 0 < big < math.radians(THETA0_DEG_AS_RAD_MAX) and np.nanmax(values) > np.nanmin(values):
        out.append(f"θ0 ({header}) stays within ±{math.degrees(big):.3g}° although the column says degrees: "
                   "radians read as degrees? (name it theta0_rad)")
    return out


def attach_inputs(cols: dict[str, np.ndarray], units: dict[str, str], summary: dict[str, Any], control: Any,
                  delay_s: float, crop: bool = True, file_t0_s: float = 0.0, path: str | None = None) -> None:
    """Hold every channel of ``control`` onto the frames of ``cols`` (in place), cropping the
    flight to the input log's coverage (module docstring).

    Parameters
    ----------
    cols, units : dict
        The markers table's columns (all of one length; ``t`` s from the first frame) and units.
    summary : dict
        The ingest summary: gets ``inputs`` (name -> unit, source, min, max), ``theta0`` (θ0's
        source, delay, range, as before), ``input_time_offset_s``, crop details and warnings.
    control : samara_cli.formats.inputs.ControlInput
    delay_s : float
        Added to the input log's times, s.
    crop : bool
        Crop to the overlap (else a flight longer than the log is an error).
    file_t0_s : float
        The raw clock's time of the first frame: a log on the marker file's own clock
        (``time_base`` "file") is shifted by it.

    Raises
    ------
    InputError
        No overlap, or (``crop`` False) a flight the log does not cover.
    """
    offset = float(file_t0_s) if control.time_base == "file" else 0.0
    t_in = np.asarray(control.t_s, dtype=np.float64) - offset
    t = np.asarray(cols["t"], dtype=np.float64)
    keep, lo, hi = coverage_mask(t, t_in, delay_s)
    warnings: list[str] = summary.setdefault("warnings", [])
    if not keep.all():
        if not crop or not keep.any():
            hold_input(t, t_in, np.zeros(t_in.size), delay_s, control.path)     # raises, naming the side
            raise InputError(f"the inputs log covers {lo:.6g} … {hi:.6g} s (after delay), not one frame of the "
                             f"flight ({t[0]:.6g} … {t[-1]:.6g} s)", control.path)
        n0, t_first, t_last = t.size, float(t[0]), float(t[-1])
        for k in list(cols):
            cols[k] = np.asarray(cols[k])[keep]
        if "segment" in cols and cols["segment"].size:
            cols["segment"] = cols["segment"] - cols["segment"][0]
        t = cols["t"]
        summary["cropped_to_inputs"] = {"frames_dropped": int(n0 - t.size), "t_start_s": float(t[0]),
                                        "t_end_s": float(t[-1]), "inputs_cover_s": [lo, hi]}
        summary["frames"] = int(t.size)
        if "frame" in cols and t.size:
            summary["first_frame"], summary["last_frame"] = int(cols["frame"][0]), int(cols["frame"][-1])
        if "segments" in summary and "segment" in cols:
            summary["segments"] = int(cols["segment"][-1]) + 1
        summary["duration_s"] = float(t[-1] - t[0])
        warnings.append(f"the inputs log covers {lo:.4g} … {hi:.4g} s, the flight {t_first:.4g} … {t_last:.4g} s: "
                        f"the flight is cropped to the overlap ({n0 - t.size} frames dropped; --no-crop makes "
                        "this an error)")
    info: dict[str, Any] = {}
    for ch in control.named_channels():
        v = hold_input(t, t_in, ch.values, delay_s, control.path)
        cols[ch.name] = v
        units[ch.name] = ch.unit
        info[ch.name] = {"unit": ch.unit, "source": ch.source, "min": float(np.min(v)), "max": float(np.max(v)),
                         "varies": bool(np.max(v) > np.min(v))}
        warnings.extend(unit_warnings(ch.name, ch.header, v))
        if ch.name == "theta0":
            summary["theta0"] = {"source": ch.source, "delay_s": float(delay_s), "time_base": control.time_base,
                                 "min_rad": float(np.min(v)), "max_rad": float(np.max(v))}
    summary["inputs"] = info
    summary["input_delay_s"] = float(delay_s)
    summary["input_time_offset_s"] = offset


def input_names(table: Any) -> list[str]:
    """The input channels a stage table carries: those its summary's ``inputs`` lists (the
    ingest stage's, passed on by pose, velocity, flap), present as columns, and ``theta0``
    when present (a user's table without samara metadata)."""
    listed = (table.summary or {}).get("inputs") or {}
    names = [str(k) for k in listed if str(k) in table]
    if "theta0" in table and "theta0" not in names:
        names.insert(0, "theta0")
    return names


def copy_inputs(src: Any, columns: dict[str, Any], units: dict[str, str], summary: dict[str, Any]) -> None:
    """Copy the input columns of the table ``src`` (:func:`input_names`) into a stage's output
    ``columns``/``units`` and pass the summary's ``inputs`` entry on."""
    names = input_names(src)
    listed = (src.summary or {}).get("inputs") or {}
    for name in names:
        columns[name] = np.asarray(src[name], dtype=np.float64)
        units[name] = src.units.get(name, "rad" if name == "theta0" else "") or ("rad" if name == "theta0" else "")
    if names:
        summary["inputs"] = {k: listed.get(k, {"unit": units[k]}) for k in names}
