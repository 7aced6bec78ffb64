"""Stage ``ingest``: a raw :class:`~samara_cli.formats.markerlog.MarkerLog` -> the markers table.

Pure functions on numpy arrays (the readers in :mod:`samara_cli.formats` do the I/O):

1. **Axes** (:func:`to_z_up`): z-up, right-handed, by a proper rotation. A y-up file
   (Motive, OpenSim TRC) is rotated +90° about x::

       (x, y, z)_zup = (X, -Z, Y)_file            (x stays x, the file's up Y becomes z)

   an x-up file by the cyclic permutation ``(x, y, z) = (Y, Z, X)``. ``up`` overrides the
   file's own statement.
2. **Time**: ``t`` in s from the first frame. ``frame`` kept as the file states it.
3. **Clock and breaks** (:mod:`samara_cli.clock`, DESIGN.md §3.1c): exact duplicate samples
   (the same data again: a loop that re-read the latest packet) are dropped; ``t`` is the
   tracker's sample time from the frame counter and the stated rate (``frames``), else from a
   clock fitted to the lower envelope of the stamps (``fitted``: host-logged stamps with a
   one-sided latency), else the stamps as they are (``stamps``); ``clock`` overrides. The int64
   ``segment`` column starts at 0 and increments at every break, so that no later stage
   differentiates or interpolates across one: a jump of the frame counter or of the recovered
   frame index (frames really lost), or, for stamps used as they are, a step above
   ``gap_factor`` median periods or a repeated time. Errors instead of breaks: time going
   backwards, a frame number repeated on different data or going backwards
   (``duplicated frame``). :func:`find_breaks` is the stamps rule with a frame counter.
4. **Markers**: a marker missing one coordinate is missing altogether (NaN x, y, z). Names
   lose a ``Subject:`` prefix where the stripped name is unambiguous in the file. With a
   vehicle, its markers are looked up by ``source_names`` (else their own name): exact, then
   case-insensitive, against the full then the stripped names; a missing one is an error
   listing what the file has. Without a vehicle every marker is kept. A kept marker with no
   data at all is an error.
5. **Inputs** (:mod:`samara_cli.ingest_inputs`): each named channel of the input log (θ0 in
   rad, a motor command in % or counts, any other in its own unit) held onto the frame times
   (zero-order hold, after shifting the log by ``input_delay_s``); a flight longer than the log
   is cropped to the overlap with a warning (``crop_to_inputs`` False: an error); implausible
   θ0 units warn.
6. **Provenance summary**: format and version, original units and axes, stated vs measured
   rate (warning above ``rate_tolerance``), frames, duration, per-marker missing fraction and
   longest gap, breaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from samara_cli.clock import Clock
from samara_cli.errors import FormatError, InputError
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.ingest_clock import _subset, has_frame_counter, log_clock, up_axis_source
from samara_cli.ingest_inputs import attach_inputs, hold_input  # noqa: F401  (hold_input: re-exported)
from samara_cli.table import Table, stage_table

#: the rotation applied to a y-up file, as stored in the summary
Y_UP_ROTATION = "(x, y, z)_zup = (X, -Z, Y)_file: +90 deg about x"
X_UP_ROTATION = "(x, y, z)_zup = (Y, Z, X)_file: cyclic permutation"
MAX_BREAKS_LISTED = 50


@dataclass(frozen=True)
class IngestParameters:
    """Parameters of the ingest stage.

    Attributes
    ----------
    format : str or None
        Forced input format (None: detected from the content).
    up : {"y", "z"} or None
        The source's up axis, overriding what the file states (None: the file's).
    input_delay_s : float
        Delay added to the input log's times before the hold, s (input at t_in acts at
        t_in + delay).
    input_channel : str or None
        Analog channel / column / topic carrying θ0.
    input_columns : tuple of str
        ``--inputs FILE:COL,...``: the input log's channels to carry (θ0 alone when empty).
    input_delay_estimate : bool
        ``--input-delay estimate``: estimate the delay (:mod:`samara_cli.input_delay`) and
        apply it in a second pass of the ingest step.
    crop_to_inputs : bool
        Crop a flight longer than the input log to the overlap (False, ``--no-crop``: an error).
    vehicle : str or None
        Vehicle name when markers were selected by a vehicle.
    gap_factor : float
        Stamps used as they are: consecutive frames further apart than this × the median
        interval make a break (``--max-gap-factor``).
    clock : {"auto", "frames", "fitted", "stamps"}
        Which clock gives ``t`` (see :mod:`samara_cli.clock`).
    rigid_body : str or None
        Rigid-body pose logs: the body to read when the file holds several.
    markers : tuple of str
        Select (and rename) markers without a vehicle file: ``"name"`` or ``"new=name_in_file"``.
    rate_tolerance : float
        Relative difference between the stated and measured rates that warrants a warning.
    """

    format: str | None = None
    up: str | None = None
    input_delay_s: float = 0.0
    input_channel: str | None = None
    input_columns: tuple[str, ...] = ()
    input_delay_estimate: bool = False
    crop_to_inputs: bool = True
    vehicle: str | None = None
    gap_factor: float = 1.5
    rate_tolerance: float = 1e-3
    clock: str = "auto"
    rigid_body: str | None = None
    markers: tuple[str, ...] = ()


def to_z_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate positions from a file whose ``up_axis`` is up into z-up (see module docstring).

    Parameters
    ----------
    xyz : ndarray, shape (..., 3)
    up_axis : {"x", "y", "z"}

    Returns
    -------
    ndarray, shape (..., 3)
        z-up coordinates (a new array; the input is not modified).
    """
    if up_axis == "z":
        return np.array(xyz, dtype=np.float64, copy=True)
    if up_axis == "y":
        return np.stack([xyz[..., 0], -xyz[..., 2], xyz[..., 1]], axis=-1)
    if up_axis == "x":
        return np.stack([xyz[..., 1], xyz[..., 2], xyz[..., 0]], axis=-1)
    raise ValueError(f"up axis must be x, y or z, not {up_axis!r}")


def marker_columns(xyz: np.ndarray, k: int, up_axis: str, copy: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marker ``k`` of an (n, m, 3) file-axes array as three contiguous z-up columns (the
    rotation of :func:`to_z_up`, at most one pass per column).

    With ``copy=False`` a column that needs no arithmetic is returned as a view of ``xyz``
    when that view is contiguous (readers store marker-major memory); do not write to it.
    """
    def keep(c: np.ndarray) -> np.ndarray:
        return c.copy() if copy or not c.flags.c_contiguous else c

    X, Y, Z = xyz[:, k, 0], xyz[:, k, 1], xyz[:, k, 2]
    if up_axis == "z":
        return keep(X), keep(Y), keep(Z)
    if up_axis == "y":
        return keep(X), np.negative(Z), keep(Y)
    if up_axis == "x":
        return keep(Y), keep(Z), keep(X)
    raise ValueError(f"up axis must be x, y or z, not {up_axis!r}")


def strip_subjects(names: tuple[str, ...] | list[str]) -> list[str]:
    """Drop a ``Subject:`` prefix wherever the stripped name stays unique in the file."""
    short = [n.rsplit(":", 1)[-1] if ":" in n else n for n in names]
    counts: dict[str, int] = {}
    for s in short:
        counts[s] = counts.get(s, 0) + 1
    return [s if counts[s] == 1 and s else n for n, s in zip(names, short, strict=True)]


def select_markers(full: list[str], short: list[str], wanted: list[tuple[str, str]], path: str | None = None) -> list[int]:
    """Indices of the vehicle's markers in the file.

    Parameters
    ----------
    full, short : list of str
        The file's marker names as written, and without their ``Subject:`` prefix.
    wanted : list of (vehicle name, source name)
    path : str, optional
        For the error message.

    Raises
    ------
    InputError
        A marker is absent (the message lists the file's markers) or matches several.
    """
    out = []
    for vname, src in wanted:
        idx = None
        for names, fold in ((full, False), (short, False), (full, True), (short, True)):
            key = src.casefold() if fold else src
            hits = [i for i, n in enumerate(names) if (n.casefold() if fold else n) == key]
            if len(hits) == 1:
                idx = hits[0]
                break
            if len(hits) > 1:
                raise InputError(f"vehicle marker {vname!r} matches several markers in the file "
                                 f"({', '.join(full[i] for i in hits)}): name one in [source_names]", path)
        if idx is None:
            alias = f" (source name {src!r})" if src != vname else ""
            raise InputError(f"vehicle marker {vname!r}{alias} is not in the file; it has: {', '.join(short)}", path)
        out.append(idx)
    return out


def _where(log: MarkerLog, i: int) -> str:
    first = log.meta.get("first_data_line")
    return f"line {first + i}" if first else f"frame {int(log.frame[i])}"


def find_breaks(t: np.ndarray, frame: np.ndarray, gap_factor: float = 1.5, log: MarkerLog | None = None,
                path: str | None = None) -> tuple[np.ndarray, list[dict]]:
    """The segment id of each frame and the list of breaks (see module docstring).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Frame times, s.
    frame : ndarray of int64, shape (n,)
    gap_factor : float
        A time step above ``gap_factor`` × the median step is a gap.
    log : MarkerLog, optional
        For line numbers in errors.

    Returns
    -------
    segment : ndarray of int64, shape (n,)
    breaks : list of dict
        ``kind`` ("frame jump", "time gap", "duplicated time"), ``index``, ``frame``,
        ``after_frame``, ``gap_s``.

    Raises
    ------
    FormatError
        Time going backwards, a duplicated or decreasing frame number.
    """
    n = t.shape[0]
    if n < 2:
        return np.zeros(n, dtype=np.int64), []
    dt = np.diff(t)
    df = np.diff(frame)

    def where(i: int) -> str:
        return _where(log, i) if log is not None else f"frame {int(frame[i])}"

    back = dt < 0
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        raise FormatError(f"time goes backwards at frame {int(frame[i])} ({t[i]:.6f} s after {t[i - 1]:.6f} s)",
                          path, where(i))
    dup = df <= 0
    if dup.any():
        i = int(np.flatnonzero(dup)[0]) + 1
        what = "duplicated frame" if df[i - 1] == 0 else "frame number goes backwards:"
        raise FormatError(f"{what} {int(frame[i])} after {int(frame[i - 1])}", path, where(i))
    nominal = nominal_step(dt, df)
    jump = df > 1
    same_t = dt == 0
    gap = (df == 1) & (dt > gap_factor * nominal) if nominal > 0 else np.zeros_like(jump)
    is_break = jump | same_t | gap
    if not is_break.any():
        return np.zeros(n, dtype=np.int64), []
    segment = np.concatenate([[0], np.cumsum(is_break)]).astype(np.int64)
    breaks = []
    for i in np.flatnonzero(is_break)[:MAX_BREAKS_LISTED].tolist():
        kind = "frame jump" if jump[i] else ("duplicated time" if same_t[i] else "time gap")
        breaks.append({"kind": kind, "index": i + 1, "frame": int(frame[i + 1]), "after_frame": int(frame[i]),
                       "gap_s": float(dt[i])})
    return segment, breaks


def nominal_step(dt: np.ndarray, df: np.ndarray) -> float:
    """Median time per frame over the positive steps, s (at most 2^17 evenly spread steps
    are used on long logs: the median of a regular subsample)."""
    stride = max(1, dt.size >> 17)
    d, f = dt[::stride], df[::stride]
    ok = d > 0
    if not ok.any():
        ok = dt > 0
        d, f = dt, df
        if not ok.any():
            return 0.0
    return float(np.median(d[ok] / f[ok]))


def longest_run(mask: np.ndarray) -> int:
    """Longest run of consecutive True in a 1-D boolean array (cost ~ its True count)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return 0
    cut = np.flatnonzero(np.diff(idx) != 1)            # a run ends after each of these
    bounds = np.concatenate([[-1], cut, [idx.size - 1]])
    return int(np.diff(bounds).max())


def longest_runs(missing: np.ndarray) -> np.ndarray:
    """Longest run of consecutive True per column of an (n, m) boolean array."""
    return np.array([longest_run(missing[:, j]) for j in range(missing.shape[1])], dtype=np.int64)


def measured_rate(t: np.ndarray, frame: np.ndarray) -> float | None:
    """Frames per second from the time column: frame-number span over time span."""
    if t.shape[0] < 2 or t[-1] <= t[0]:
        return None
    return float((frame[-1] - frame[0]) / (t[-1] - t[0]))


#: a pose needs this many markers with data
MIN_SEEN_MARKERS = 3


def parse_marker_spec(spec: str) -> tuple[str, str]:
    """``"new=old"`` -> ("new", "old"); ``"name"`` -> ("name", "name")."""
    new, sep, old = spec.partition("=")
    new, old = new.strip(), old.strip()
    if not new or (sep and not old):
        raise InputError(f"--markers: {spec!r} is not NAME or NEW=NAME_IN_FILE")
    return (new, old) if sep else (new, new)


def ingest(log: MarkerLog, params: IngestParameters = IngestParameters(), vehicle=None, control=None,
           path: str | None = None) -> Table:
    """Build the markers table from a raw log.

    Parameters
    ----------
    log : MarkerLog
        As returned by a reader (metres, file axes).
    params : IngestParameters
    vehicle : samara_cli.vehicle.Vehicle, optional
        Selects and renames markers (``source_names``, then the marker's own name).
    control : samara_cli.formats.inputs.ControlInput, optional
        θ0 samples; held onto the frames (``time_base`` "log": seconds from the first frame,
        "file": the raw log's own clock).
    path : str, optional
        The source file, for error messages.

    Returns
    -------
    Table
        Stage ``markers``: ``t`` (s), ``frame``, ``segment``, ``<name>.x/.y/.z`` (m, z-up, NaN
        missing), ``<name>.residual`` (m, where the source has one), ``theta0`` (rad, where
        an input was given); summary as in the module docstring.
    """
    n = log.n_frames
    if n == 0:
        raise FormatError("no data frames", path)
    clock = log_clock(log, params, path)
    keep = clock.keep
    dropped = not keep.all()
    if dropped:
        log = _subset(log, keep)
        n = log.n_frames
    t_raw = clock.t_s
    frame = (np.asarray(log.frame, dtype=np.int64) if has_frame_counter(log)
             else clock.index + int(log.frame[0]))
    segment = clock.segment
    breaks = [{**b, "frame": int(frame[b["index"]]), "after_frame": int(frame[b["index"] - 1])}
              for b in clock.breaks]
    t = t_raw - t_raw[0]

    up = params.up or log.up_axis
    full = list(log.names)
    short = strip_subjects(full)
    explicit = True
    if params.markers:
        wanted = [parse_marker_spec(spec) for spec in params.markers]
        idx = select_markers(full, short, wanted, path)
        out_names = [w for w, _ in wanted]
    elif vehicle is not None:
        wanted = [(v, str(vehicle.source_names.get(v, v))) for v in vehicle.marker_names]
        idx = select_markers(full, short, wanted, path)
        out_names = list(vehicle.marker_names)
    else:
        idx = list(range(len(full)))
        out_names = short
        explicit = False
    seen = [bool(np.isfinite(log.xyz_m[:, k, :]).all(axis=1).any()) for k in idx]
    never = [full[k] for k, ok in zip(idx, seen, strict=True) if not ok]
    if never and sum(seen) < MIN_SEEN_MARKERS:
        raise FormatError(f"marker {never[0]!r} has no data (every cell is blank or invalid)"
                          + (f"; {len(never) - 1} more without data" if len(never) > 1 else "")
                          + f": fewer than {MIN_SEEN_MARKERS} markers with data are left", path)
    never_warning = None
    if never and not explicit:          # never-seen markers are dropped (issue 13: empty C3D slots)
        keep_j = [j for j, ok in enumerate(seen) if ok]
        idx = [idx[j] for j in keep_j]
        out_names = [out_names[j] for j in keep_j]
        never_warning = (f"{len(never)} marker(s) never seen in the file, dropped: {', '.join(never)}")
    elif never:
        never_warning = (f"{len(never)} selected marker(s) never seen in the file (all missing): "
                         f"{', '.join(never)}")
    cols: dict[str, np.ndarray] = {"t": t, "frame": frame, "segment": segment}
    units = {"t": "s", "frame": "", "segment": ""}
    missing = np.empty((len(idx), n), dtype=bool).T       # (n, m), each marker's column contiguous
    for j, (name, k) in enumerate(zip(out_names, idx, strict=True)):
        xyz_j = list(marker_columns(log.xyz_m, k, up, copy=False))
        nans = [np.isnan(c) for c in xyz_j]
        miss = missing[:, j]
        np.logical_or(nans[0], nans[1], out=miss)
        miss |= nans[2]
        for axis, c, nan_c in zip("xyz", xyz_j, nans, strict=True):
            if (nan_c != miss).any():  # a marker missing one coordinate is missing altogether
                c = np.where(miss, np.nan, c)
            cols[f"{name}.{axis}"] = c
            units[f"{name}.{axis}"] = "m"
    if log.residual_m is not None:
        for j, (name, k) in enumerate(zip(out_names, idx, strict=True)):
            r = np.array(log.residual_m[:, k], dtype=np.float64)
            r[missing[:, j]] = np.nan
            cols[f"{name}.residual"] = r
            units[f"{name}.residual"] = "m"

    summary = _summary(log, t, frame, segment, breaks, out_names, [full[i] for i in idx], missing, up, params,
                       clock)
    if never_warning:
        summary["warnings"].append(never_warning)
        summary["markers_never_seen"] = never
    if control is not None:
        attach_inputs(cols, units, summary, control, params.input_delay_s, params.crop_to_inputs,
                      float(t_raw[0]), path)
    origin = log.meta.get("time_origin_ns")
    if isinstance(origin, int | np.integer) and n:     # absolute time of t = 0 (samara export's time base)
        summary["start_time"] = {"unix_ns": int(origin) + int(round(float(t_raw[0]) * 1e9)),
                                 "source": f"{log.meta.get('format')} {log.meta.get('time_source', 'clock')}"}
    return stage_table("markers", cols, units, parameters=params, summary=summary)


def _summary(log: MarkerLog, t, frame, segment, breaks, names, sources, missing, up, params, clock: Clock) -> dict:
    n = t.shape[0]
    warnings = list(log.meta.get("warnings", []))
    stated = log.stated_rate_hz
    if log.rate_hz is not None and stated is None:
        warnings.append(f"the file states a rate of {log.rate_hz:g} Hz, which is not a rate: ignored "
                        "(the rate is taken from the time column)")
    if log.meta.get("time_from_frames"):
        measured = stated
    elif clock.method == "frames" and n > 1:
        measured = measured_rate(np.asarray(log.t_s, dtype=np.float64), frame)
    elif clock.method == "fitted":
        measured = 1.0 / clock.period_s
    else:
        measured = measured_rate(t, frame)
    if stated and measured and abs(measured / stated - 1.0) > params.rate_tolerance:
        warnings.append(f"the file states {stated:.6g} Hz but its time column gives {measured:.6g} Hz "
                        f"({(measured / stated - 1.0) * 100:+.3g} %)")
    rate = stated or measured
    dt = 1.0 / rate if rate else 0.0
    runs = longest_runs(missing)
    frac = np.array([np.count_nonzero(missing[:, j]) / n for j in range(missing.shape[1])]) if n else np.zeros(len(names))
    markers = {name: {"source": src, "missing": float(frac[j]), "longest_gap_frames": int(runs[j]),
                      "longest_gap_s": float(runs[j] * dt)} for j, (name, src) in enumerate(zip(names, sources, strict=True))}
    n_breaks = int(segment[-1]) if n else 0
    if n_breaks:
        kinds: dict[str, int] = {}
        for b in breaks:
            kinds[b["kind"]] = kinds.get(b["kind"], 0) + 1
        warnings.append(f"{n_breaks} break(s) in the log ({', '.join(f'{v} {k}' for k, v in kinds.items())}"
                        f"{', first listed' if n_breaks > len(breaks) else ''}); segments {n_breaks + 1}")
    dropped = [s for s in log.names if s not in sources]
    if dropped and (params.markers or params.vehicle):
        warnings.append(f"{len(dropped)} marker(s) of the file not selected, dropped: "
                        f"{', '.join(dropped[:10])}{' ...' if len(dropped) > 10 else ''}")
    rotation = {"z": "none", "y": Y_UP_ROTATION, "x": X_UP_ROTATION}[up]
    summary = {
        "format": log.meta.get("format"), "format_version": log.meta.get("format_version"),
        "source_units": log.meta.get("length_unit"), "source_axes": log.meta.get("axes", f"{log.up_axis}-up"),
        "up_axis": up, "up_axis_source": up_axis_source(log.meta, params.up), "rotation": rotation,
        "frames": n, "duration_s": float(t[-1]) if n else 0.0,
        "rate_hz": rate, "rate_stated_hz": stated, "rate_measured_hz": measured,
        "first_frame": int(frame[0]), "last_frame": int(frame[-1]),
        "n_markers": len(names), "markers": markers,
        "segments": n_breaks + 1, "breaks": breaks,
        "clock": clock.summary,
    }
    if clock.summary.get("warning"):
        warnings.append(str(clock.summary["warning"]))
    if clock.summary.get("duplicates_dropped"):
        warnings.append(f"{clock.summary['duplicates_dropped']} exact duplicate sample(s) dropped "
                        "(the same data again: a logger that re-read the latest packet)")
    if dropped:
        summary["markers_not_selected"] = dropped
    if log.residual_m is not None:
        summary["residual"] = "from the source (m)"
    summary["warnings"] = warnings
    return summary
