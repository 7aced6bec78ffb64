"""The control input θ0: from an inputs log (CSV, Parquet, MCAP, C3D) or a channel of the
marker file itself.

Header spellings accepted (case-insensitive; spaces around units ignored):

- time: ``t``, ``time``, ``timestamp``, with an optional unit ``_s``, `` (s)``, ``[s]``,
  ``(seconds)``, ``_ms``, ``(ms)``; no unit means seconds. Examples: ``t``, ``t_s``,
  ``time (s)``, ``Time [ms]``.
- θ0: ``theta0``, ``theta_0``, ``θ0``, ``θ_0``, ``θ₀`` or ``collective``, with a unit that
  must be stated: ``_deg``, `` (deg)``, ``[deg]``, ``(degrees)``, ``(°)``, or ``_rad``,
  `` (rad)``, ``[rad]``, ``(radians)``. Examples: ``theta0_deg`` (what ``samara simulate``
  writes), ``theta0 (rad)``, ``θ0 [°]``. In Parquet/MCAP tables the unit may instead be the
  column's ``unit`` metadata (``rad``/``deg``).

Several named channels (DESIGN.md §3.1d, ``--inputs FILE:COL,...``,
:func:`read_table_channels`): each column named is a channel, found by its header (exactly,
case-insensitively, or by its base name: ``motor`` finds ``motor_pct``) and named in the
tables by :func:`channel_name`; θ0 and angle columns (``_deg``/``_rad``) are stored in rad, a
``_pct``/``%`` column in ``%``, a ``_counts`` column in ``count``, another stated unit as
written, none as ``""``.

Time bases: a CSV/Parquet log (and a JSON MCAP topic with a ``t`` field) is in seconds
from the marker log's first frame (the markers table's ``t``). A channel of the marker file
itself (C3D analog, MCAP topic stamped by the recorder) is on that file's own clock.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from samara_cli.errors import FormatError, InputError
from samara_cli.formats.common import TextFile, check_file, csv_head, read_csv_block
from samara_cli.formats.markerlog import AnalogChannel, MarkerLog

THETA_NAMES = ("theta0", "theta_0", "θ0", "θ_0", "θ₀", "collective")
TIME_NAMES = ("t", "time", "timestamp")
ANGLE_UNITS = {"deg": np.pi / 180, "degree": np.pi / 180, "degrees": np.pi / 180, "°": np.pi / 180,
               "rad": 1.0, "radian": 1.0, "radians": 1.0}
#: units of non-angle channels, as stored (``motor_pct`` -> ``%``, ``motor_counts`` -> ``count``)
OTHER_UNITS = {"%": "%", "pct": "%", "percent": "%", "count": "count", "counts": "count", "cnt": "count",
               "us": "us", "µs": "us", "v": "V", "volt": "V", "volts": "V", "n": "N", "rpm": "rpm"}
#: names a channel may not take (columns the stages write themselves)
RESERVED_NAMES = frozenset({"t", "frame", "segment", "x", "y", "z", "qw", "qx", "qy", "qz", "rms", "valid", "vx",
                            "vy", "vz", "ax", "ay", "az", "psi_w", "beta", "omega", "rev", "u", "w", "v", "p", "q",
                            "r", "beta0", "beta1s", "beta1c", "period", "n", "gamma", "psi_cg", "psi_cg_dot",
                            "r_turn", "reference", "n_markers", "filled", "swapped", "two_marker", "coverage",
                            "fit_rms",
                            # the revolutions and trim tables' (a channel name is lower case: not V, X, Y, Z)
                            "t_start", "t_end", "tpp_pitch", "tpp_roll", "turn_cx", "turn_cy", "u_dot", "w_dot",
                            "theta0_l1", "theta0_l2", "d_u", "d_w", "d_omega", "d_beta0", "d_beta1s", "d_beta1c",
                            "d_theta0", "d_psi_cg_dot", "d_r_turn"})
TIME_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
              "ms": 1e-3, "msec": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3}
_ANNOT = re.compile(r"^(.*?)\s*[\(\[]\s*([^\)\]]*?)\s*[\)\]]\s*$")


@dataclass(frozen=True)
class ControlInput:
    """θ0 samples ready to be held onto frame times.

    Attributes
    ----------
    t_s : ndarray
        Sample times, s, non-decreasing.
    theta0_rad : ndarray
        θ0, rad.
    source : str
        File and column/channel, for provenance and errors.
    path : str
        The file the samples came from (errors name it).
    time_base : {"log", "file"}
        "log": seconds from the marker log's first frame; "file": the marker file's clock.
    """

    t_s: np.ndarray
    theta0_rad: np.ndarray
    source: str
    path: str
    time_base: str = "log"
    channels: tuple[InputChannel, ...] = ()

    def named_channels(self) -> tuple[InputChannel, ...]:
        """Every channel to attach: ``theta0`` (rad) when this log has θ0, then the others."""
        if self.channels:
            return self.channels
        return (InputChannel("theta0", np.asarray(self.theta0_rad, dtype=np.float64), "rad", self.source, self.source),)


@dataclass(frozen=True)
class InputChannel:
    """One named input channel of an input log (DESIGN.md §3.1d).

    Attributes
    ----------
    name : str
        Column name in the tables (``theta0`` for θ0; else the header's base, lower case).
    values : ndarray
        Samples at the log's ``t_s``: angles in rad, anything else as logged.
    unit : str
        ``rad``, ``%`` (percent), ``count`` (counts), the header's own unit, or ``""``.
    source : str
        File and column, for the summary.
    header : str
        The column header as written (with the unit it stated).
    """

    name: str
    values: np.ndarray
    unit: str
    source: str
    header: str


def split_header(text: str) -> tuple[str, str]:
    """Header text -> (base name, unit), lower case: ``"theta0 (rad)"`` -> ``("theta0", "rad")``."""
    h = " ".join(str(text).strip().lower().split())
    m = _ANNOT.match(h)
    if m:
        return m.group(1).strip().replace(" ", "_"), m.group(2).strip()
    for sep in ("_", " "):
        if sep in h:
            base, unit = h.rsplit(sep, 1)
            if unit in ANGLE_UNITS or (unit in TIME_UNITS and unit):
                return base.strip().replace(" ", "_"), unit
    return h.replace(" ", "_"), ""


def theta_scale(header: str, meta_unit: str = "") -> float | None:
    """rad per unit of a θ0 column, or None when ``header`` does not name θ0.

    Raises InputError when it names θ0 without a deg/rad unit.
    """
    base, unit = split_header(header)
    if base not in THETA_NAMES:
        return None
    unit = unit or (meta_unit or "").strip().lower()
    if unit not in ANGLE_UNITS:
        raise InputError(f"θ0 column {header!r} does not say deg or rad (name it theta0_deg or theta0_rad)")
    return ANGLE_UNITS[unit]


def time_scale(header: str, meta_unit: str = "") -> float | None:
    """s per unit of a time column, or None when ``header`` is not a time column."""
    base, unit = split_header(header)
    if base not in TIME_NAMES:
        return None
    unit = unit or (meta_unit or "").strip().lower()
    return TIME_UNITS.get(unit)


def find_columns(headers: list[str], units: list[str] | None = None, channel: str | None = None) -> tuple[int, float, int, float]:
    """(time index, s per unit, θ0 index, rad per unit) in a table's columns.

    ``channel`` names the θ0 column exactly (then case-insensitively) when given.
    """
    units = units or [""] * len(headers)
    ti = next((i for i, h in enumerate(headers) if time_scale(h, units[i]) is not None), None)
    if ti is None:
        bad = next((h for h in headers if split_header(h)[0] in TIME_NAMES), None)
        raise InputError(f"time column {bad!r} has an unknown unit (s or ms)" if bad else
                         f"no time column (t, time or 'time (s)'; has: {', '.join(map(str, headers))})")
    tscale = time_scale(headers[ti], units[ti])
    assert tscale is not None           # ti was chosen for it
    if channel is not None:
        cand = [i for i, h in enumerate(headers) if h == channel] or \
               [i for i, h in enumerate(headers) if str(h).lower() == channel.lower()]
        if not cand:
            raise InputError(f"no column {channel!r} (has: {', '.join(map(str, headers))})")
        i = cand[0]
        s = theta_scale(headers[i], units[i])
        if s is None:
            u = (units[i] or split_header(headers[i])[1]).lower()
            if u not in ANGLE_UNITS:
                raise InputError(f"column {channel!r} does not say deg or rad")
            s = ANGLE_UNITS[u]
        return ti, tscale, i, s
    scales = [(i, theta_scale(h, units[i])) for i, h in enumerate(headers)]
    found = [(i, s) for i, s in scales if s is not None]
    if not found:
        raise InputError(f"no θ0 column (theta0_deg, theta0_rad, 'theta0 (rad)'...; has: {', '.join(map(str, headers))})")
    if len(found) > 1:
        raise InputError(f"several θ0 columns ({', '.join(headers[i] for i, _ in found)}): choose with --input-channel")
    return ti, tscale, found[0][0], found[0][1]


def _check(t: np.ndarray, th: np.ndarray, path: str, source: str, first_line: int | None) -> None:
    def where(i: int) -> str:
        return f"line {first_line + i}" if first_line else f"sample {i}"

    if t.size == 0:
        raise FormatError("the inputs log has no samples", path)
    bad = ~np.isfinite(t)
    if bad.any():
        raise FormatError("time missing or not finite", path, where(int(np.flatnonzero(bad)[0])))
    bad = ~np.isfinite(th)
    if bad.any():
        raise FormatError(f"θ0 missing or not finite ({source})", path, where(int(np.flatnonzero(bad)[0])))
    back = np.diff(t) < 0
    if back.any():
        i = int(np.flatnonzero(back)[0]) + 1
        raise FormatError(f"time goes backwards ({t[i]:.6g} s after {t[i - 1]:.6g} s)", path, where(i))


def read_table_inputs(path: str, channel: str | None = None, parquet: bool = False) -> ControlInput:
    """θ0 from a CSV or (``parquet`` True) Parquet inputs log.

    :func:`samara_cli.formats.detect.read_inputs` chooses the format by content and calls
    this for the two table formats.

    Parameters
    ----------
    path : str
    channel : str, optional
        The column holding θ0 (found by its name when omitted).
    parquet : bool
        The file is Parquet (else delimited text).

    Returns
    -------
    ControlInput
    """
    return _read_parquet(path, channel) if parquet else _read_csv(path, channel)


def _read_csv(path: str, channel: str | None) -> ControlInput:
    tf = TextFile(path, check_file(path))
    try:
        headers, delim, start, n_fields = csv_head(tf)
        try:
            ti, ts, ci, cs = find_columns(headers, None, channel)
        except InputError as e:
            e.where = "line 1"
            raise
        cols = read_csv_block(tf, start, tf.data_end(start), 2, n_fields, {ti: headers[ti], ci: headers[ci]}, delim)
    finally:
        tf.close()
    t, th = cols[ti] * ts, cols[ci] * cs
    src = f"{os.path.basename(path)}:{headers[ci]}"
    _check(t, th, path, src, 2)
    return ControlInput(t, th, src, path, "log")


def _read_parquet(path: str, channel: str | None) -> ControlInput:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        at = pq.read_table(path)
    except Exception as e:  # corrupt Parquet: any pyarrow error
        raise FormatError(f"not a readable Parquet file ({' '.join(str(e).split())[:120]})", path) from None
    headers = at.schema.names
    units = [((f.metadata or {}).get(b"unit", b"") or b"").decode("utf-8", "replace") for f in at.schema]
    ti, ts, ci, cs = find_columns(headers, units, channel)
    vals = []
    for i in (ti, ci):
        f = at.schema.field(i)
        if not (pa.types.is_floating(f.type) or pa.types.is_integer(f.type)):
            raise FormatError(f"column {f.name!r} is {f.type}, not numeric", path)
        c = at.column(i).cast(pa.float64())
        vals.append((c.fill_null(np.nan) if c.null_count else c).to_numpy().astype(np.float64, copy=False))
    t, th = vals[0] * ts, vals[1] * cs
    src = f"{os.path.basename(path)}:{headers[ci]}"
    _check(t, th, path, src, None)
    return ControlInput(t, th, src, path, "log")


def split_channel_header(header: str) -> tuple[str, str]:
    """:func:`split_header`, also splitting a ``_pct``/``_counts``/... suffix
    (:data:`OTHER_UNITS`) off a header that is not θ0 (``theta0_volts`` stays a name)."""
    base, unit = split_header(header)
    if not unit and base not in THETA_NAMES and "_" in base:
        b, u = base.rsplit("_", 1)
        if u in OTHER_UNITS and b not in THETA_NAMES:
            return b, u
    return base, unit


def channel_name(header: str) -> str:
    """The table column name of an input header: ``theta0`` for any θ0 spelling, else the
    header's base name, lower case, non-alphanumerics as ``_`` (``"Motor cmd [%]"`` -> ``motor_cmd``)."""
    base = split_channel_header(header)[0]
    if base in THETA_NAMES:
        return "theta0"
    name = re.sub(r"[^0-9a-z_]+", "_", base).strip("_")
    if not name or not (name[0].isalpha() or name[0] == "_"):
        name = f"u_{name}"
    return name


def channel_scale(header: str, meta_unit: str = "") -> tuple[float, str]:
    """(multiplier to the stored value, stored unit) of an input column.

    θ0 and any column whose unit is an angle become rad; percent -> ``%``; counts ->
    ``count``; another stated unit is kept as written; no unit -> ``""``.

    Raises
    ------
    InputError
        A θ0 column without deg or rad.
    """
    s = theta_scale(header, meta_unit)
    if s is not None:
        return s, "rad"
    unit = split_channel_header(header)[1] or (meta_unit or "").strip().lower()
    if unit in ANGLE_UNITS:
        return ANGLE_UNITS[unit], "rad"
    if unit in OTHER_UNITS:
        return 1.0, OTHER_UNITS[unit]
    return 1.0, unit


def match_column(headers: list[str], want: str) -> int:
    """Index of the column ``want`` names: the header exactly, case-insensitively, or by its
    base name / table name (``motor`` finds ``motor_pct``)."""
    for test in (lambda h: h == want, lambda h: h.lower() == want.lower(),
                 lambda h: split_channel_header(h)[0] == split_channel_header(want)[0],
                 lambda h: channel_name(h) == channel_name(want)):
        hits = [i for i, h in enumerate(headers) if test(str(h))]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise InputError(f"input column {want!r} matches several columns ({', '.join(headers[i] for i in hits)})")
    raise InputError(f"no input column {want!r} (has: {', '.join(map(str, headers))})")


def split_inputs_spec(spec: str) -> tuple[str, tuple[str, ...]]:
    """``--inputs FILE[:COL,...]`` -> (file, columns). A spec naming an existing file is that
    file (a path may hold ``:``); else the text after the last ``:`` is the column list."""
    if os.path.exists(spec) or ":" not in spec:
        return spec, ()
    path, _, cols = spec.rpartition(":")
    if not path or len(path) == 1 and path.isalpha():      # "C:" is a Windows drive, not a file
        return spec, ()
    names = tuple(c.strip() for c in cols.split(",") if c.strip())
    if not names:
        raise InputError(f"--inputs {spec!r}: no column after ':' (FILE:COL,COL,...)")
    return path, names


def read_table_channels(path: str, columns: tuple[str, ...], parquet: bool = False) -> ControlInput:
    """Several named input channels from a CSV or Parquet input log (DESIGN.md §3.1d).

    Parameters
    ----------
    path : str
    columns : tuple of str
        The columns to carry (matched by :func:`match_column`); each becomes a channel named
        by :func:`channel_name`, in the unit :func:`channel_scale` gives.
    parquet : bool

    Returns
    -------
    ControlInput
        ``channels`` set; ``theta0_rad`` is θ0 when one of them is θ0, else NaN.
    """
    if parquet:
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            at = pq.read_table(path)
        except Exception as e:  # corrupt Parquet: any pyarrow error
            raise FormatError(f"not a readable Parquet file ({' '.join(str(e).split())[:120]})", path) from None
        headers = list(at.schema.names)
        units = [((f.metadata or {}).get(b"unit", b"") or b"").decode("utf-8", "replace") for f in at.schema]
        ti = _time_index(headers, units)
        idx = [match_column(headers, c) for c in columns]
        data: dict[int, np.ndarray] = {}
        for i in (ti, *idx):
            f = at.schema.field(i)
            if not (pa.types.is_floating(f.type) or pa.types.is_integer(f.type)):
                raise FormatError(f"column {f.name!r} is {f.type}, not numeric", path)
            c = at.column(i).cast(pa.float64())
            data[i] = (c.fill_null(np.nan) if c.null_count else c).to_numpy().astype(np.float64, copy=False)
        first = None
    else:
        tf = TextFile(path, check_file(path))
        try:
            headers, delim, start, n_fields = csv_head(tf)
            units = [""] * len(headers)
            try:
                ti = _time_index(headers, units)
                idx = [match_column(headers, c) for c in columns]
            except InputError as e:
                e.where = "line 1"
                raise
            want = {i: headers[i] for i in (ti, *idx)}
            block = read_csv_block(tf, start, tf.data_end(start), 2, n_fields, want, delim)
            data = {i: np.asarray(block[i], dtype=np.float64) for i in want}
        finally:
            tf.close()
        first = 2
    tsc = time_scale(headers[ti], units[ti])
    assert tsc is not None
    t = data[ti] * tsc
    chans = []
    for i in idx:
        scale, unit = channel_scale(headers[i], units[i])
        v = data[i] * scale
        src = f"{os.path.basename(path)}:{headers[i]}"
        _check(t, v, path, src, first)
        chans.append(InputChannel(channel_name(headers[i]), v, unit, src, str(headers[i])))
    names = [c.name for c in chans]
    dup = next((nm for nm in names if names.count(nm) > 1), None)
    if dup:
        raise InputError(f"two input columns give the channel name {dup!r}", path)
    bad = next((nm for nm in names if nm in RESERVED_NAMES), None)
    if bad:
        raise InputError(f"input column {bad!r} would overwrite a column the stages write; rename it", path)
    th = next((c.values for c in chans if c.name == "theta0"), np.full(t.shape, np.nan))
    src = f"{os.path.basename(path)}:{','.join(c.header for c in chans)}"
    return ControlInput(t, th, src, path, "log", tuple(chans))


def _time_index(headers: list[str], units: list[str]) -> int:
    ti = next((i for i, h in enumerate(headers) if time_scale(h, units[i]) is not None), None)
    if ti is None:
        bad = next((h for h in headers if split_header(h)[0] in TIME_NAMES), None)
        raise InputError(f"time column {bad!r} has an unknown unit (s or ms)" if bad else
                         f"no time column (t, time or 'time (s)'; has: {', '.join(map(str, headers))})")
    return ti


def from_analog(ch: AnalogChannel, path: str, time_base: str = "file") -> ControlInput:
    """θ0 from an analog channel whose unit (or label) says deg or rad."""
    unit = (ch.unit or "").strip().lower()
    scale = ANGLE_UNITS.get(unit)
    if scale is None:
        try:
            scale = theta_scale(ch.name)
        except InputError:
            scale = None
    if scale is None:
        raise InputError(f"channel {ch.name!r} has unit {ch.unit or '(none)'!r}: θ0 needs deg or rad", path)
    t = np.asarray(ch.t_s, dtype=np.float64)
    th = np.asarray(ch.values, dtype=np.float64) * scale
    src = f"{os.path.basename(path)}:{ch.name}"
    _check(t, th, path, src, None)
    return ControlInput(t, th, src, path, time_base)


def pick_channel(log: MarkerLog, name: str, path: str) -> ControlInput:
    """θ0 from the analog channel ``name`` of a marker log (exact, then case-insensitive)."""
    bare = _ANNOT.sub(r"\1", name.strip()) if _ANNOT.match(name.strip()) else name   # "theta0 (rad)" -> "theta0"
    by = ([c for c in log.analog if c.name == name] or [c for c in log.analog if c.name.lower() == name.lower()]
          or [c for c in log.analog if c.name.lower() == bare.lower()])
    if not by:
        has = ", ".join(c.name for c in log.analog) or "none"
        raise InputError(f"no analog channel {name!r} (channels: {has})", path)
    return from_analog(by[0], path, "file")
