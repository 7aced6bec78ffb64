"""Plain marker tables: CSV or Parquet with a time column and ``NAME.x/.y/.z`` columns.

Columns, found by header text (case-insensitive):

- time: ``t`` or ``time`` (seconds; ``t (ms)`` / ``time [ms]`` in milliseconds);
- ``frame`` (optional; row numbers otherwise);
- ``NAME.x``, ``NAME.y``, ``NAME.z`` per marker, in metres unless the header says otherwise
  (``root.x (mm)``, ``root.x [mm]``) or, in Parquet, the field's ``unit`` metadata does;
- ``NAME.residual`` (optional, same unit as the marker);
- any other numeric column (``theta0``, ``theta0_deg``...) is kept as an analog channel, so
  ``--input-channel`` can pick θ0 from it. ``segment`` is ignored (ingest recomputes it).

Axes: z-up (the project's convention; ``--up y`` to override). Samara markers tables
(Parquet or MCAP, channel ``/samara/markers``) are read the same way.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from samara_cli.errors import FormatError
from samara_cli.formats.common import (
    TextFile,
    check_file,
    csv_head,
    frames_from,
    length_scale,
    positions_from,
    read_csv_block,
    times_from,
)
from samara_cli.formats.markerlog import AnalogChannel, MarkerLog

_UNIT = re.compile(r"^(.*?)\s*[\(\[]([^\)\]]*)[\)\]]\s*$")
_TIME_SCALE = {"": 1.0, "s": 1.0, "sec": 1.0, "seconds": 1.0, "second": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_SKIP = ("segment",)


def split_unit(header: str) -> tuple[str, str]:
    """``"root.x (mm)"`` -> ``("root.x", "mm")``; no annotation -> unit ``""``."""
    m = _UNIT.match(header.strip())
    return (m.group(1).strip(), m.group(2).strip()) if m else (header.strip(), "")


def layout(headers: Sequence[str], units: Sequence[str] | None = None) -> dict:
    """Where the time, frame, marker, residual and analog columns are.

    Parameters
    ----------
    headers : sequence of str
        Column names (units may be annotated in them).
    units : sequence of str, optional
        Per-column unit metadata (Parquet), used where the header has none.

    Returns
    -------
    dict
        ``time`` (index, seconds per unit), ``frame`` (index or None), ``markers``
        (list of (name, {"x","y","z": index}, residual index or None)), ``analog``
        (list of (index, name, unit)), ``unit`` per column.
    """
    bases, col_units = [], []
    for i, h in enumerate(headers):
        b, u = split_unit(str(h))
        if not u and units is not None and i < len(units):
            u = units[i] or ""
        bases.append(b)
        col_units.append(u)
    lower = [b.lower() for b in bases]
    time_i = next((i for i, b in enumerate(lower) if b in ("t", "time", "t_s", "time_s")), None)
    frame_i = next((i for i, b in enumerate(lower) if b == "frame"), None)
    markers: dict[str, dict] = {}
    order: list[str] = []
    used = {time_i, frame_i}
    for i, b in enumerate(bases):
        if "." not in b:
            continue
        name, comp = b.rsplit(".", 1)
        comp = comp.lower()
        if comp in ("x", "y", "z", "residual") and name:
            if name not in markers:
                markers[name] = {}
                order.append(name)
            markers[name][comp] = i
            used.add(i)
    analog = [(i, bases[i], col_units[i]) for i in range(len(bases))
              if i not in used and bases[i] and lower[i] not in _SKIP]
    out_markers = []
    for name in order:
        g = markers[name]
        if not all(a in g for a in ("x", "y", "z")):
            if set(g) == {"residual"}:
                continue
            missing = [a for a in ("x", "y", "z") if a not in g][0]
            raise FormatError(f"marker {name!r} has no {name}.{missing} column")
        out_markers.append((name, {a: g[a] for a in "xyz"}, g.get("residual")))
    return {"time": time_i, "frame": frame_i, "markers": out_markers, "analog": analog, "unit": col_units}


def _scales(lay: dict, path: str) -> tuple[list[float], str]:
    scales, unit = [], "m"
    for name, g, _ in lay["markers"]:
        us = {lay["unit"][g[a]] for a in "xyz"}
        if len(us) != 1:
            raise FormatError(f"marker {name!r} has mixed units {sorted(us)}", path)
        u = us.pop()
        s, unit = length_scale(u or "m", path, None, f"unit of marker {name!r}")
        scales.append(s)
    return scales, unit


def _time_scale(lay: dict, path: str) -> float:
    u = lay["unit"][lay["time"]].lower()
    s = _TIME_SCALE.get(u)
    if s is None:
        raise FormatError(f"unknown time unit {u!r} (s or ms)", path)
    return s


def build_log(cols: dict[int, np.ndarray], lay: dict, n: int, path: str, fmt: str, first_line: int | None,
              rate: float | None = None, extra_meta: dict | None = None) -> MarkerLog:
    """A MarkerLog from parsed columns (field index -> float64 values)."""
    if lay["time"] is None:
        raise FormatError("no time column ('t' or 'time')", path, "line 1" if first_line else None)
    if not lay["markers"]:
        raise FormatError("no marker columns (NAME.x, NAME.y, NAME.z)", path, "line 1" if first_line else None)
    fl = first_line or 1
    t = times_from(cols[lay["time"]], path, fl, "time") * _time_scale(lay, path)
    frame = frames_from(cols[lay["frame"]], path, fl, "frame") if lay["frame"] is not None else np.arange(n, dtype=np.int64)
    scales, unit = _scales(lay, path)
    names = [nm for nm, _, _ in lay["markers"]]
    xyz = positions_from(cols, [(g["x"], g["y"], g["z"]) for _, g, _ in lay["markers"]], n, scales, path, fl, names)
    residual = None
    if any(r is not None for _, _, r in lay["markers"]):
        residual = np.full((n, len(names)), np.nan)
        for j, (_, _, r) in enumerate(lay["markers"]):
            if r is not None:
                residual[:, j] = cols[r] * scales[j]
    analog = tuple(AnalogChannel(name, t, np.asarray(cols[i], dtype=np.float64), u)
                   for i, name, u in lay["analog"] if i in cols)
    meta: dict[str, Any] = {"format": fmt, "format_version": "", "length_unit": unit, "axes": "z-up", "warnings": [],
                            "frame_counter": lay["frame"] is not None}
    if first_line:
        meta["first_data_line"] = first_line
    meta.update(extra_meta or {})
    return MarkerLog(t_s=t, frame=frame, names=tuple(names), xyz_m=xyz, residual_m=residual, rate_hz=rate,
                     up_axis="z", analog=analog, meta=meta)


def read_plain(path: str) -> MarkerLog:
    """Read a plain CSV or Parquet marker table (see the module docstring).

    Returns
    -------
    MarkerLog
        Metres, seconds, z-up, no stated rate (None) unless a samara table states one.
    """
    check_file(path)
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic == b"PAR1":
        return _read_parquet(path)
    return _read_csv(path)


def _read_csv(path: str) -> MarkerLog:
    tf = TextFile(path, check_file(path))
    try:
        headers, delim, start, n_fields = csv_head(tf)
        try:
            lay = layout(headers)
        except FormatError as e:
            e.where = "line 1"
            raise
        end = tf.data_end(start)
        labels = {i: h for i, h in enumerate(headers)}
        cols = read_csv_block(tf, start, end, 2, n_fields, labels, delim)
        n = cols.n_rows
        return build_log(cols, lay, n, path, "plain-csv", 2, extra_meta={"delimiter": delim})
    finally:
        tf.close()


def _read_parquet(path: str) -> MarkerLog:
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        at = pq.read_table(path)
    except Exception as e:  # pyarrow raises ArrowInvalid/OSError/... on corrupt files
        raise FormatError(f"not a readable Parquet file ({' '.join(str(e).split())[:120]})", path) from None
    names = at.schema.names
    units = [((f.metadata or {}).get(b"unit", b"") or b"").decode("utf-8", "replace") for f in at.schema]
    lay = layout(names, units)
    cols: dict[int, np.ndarray] = {}
    wanted = {lay["time"], lay["frame"]} | {i for _, g, r in lay["markers"] for i in (*g.values(), r)}
    for i, f in enumerate(at.schema):
        if i not in wanted and i not in {a for a, _, _ in lay["analog"]}:
            continue
        if not (pa.types.is_floating(f.type) or pa.types.is_integer(f.type) or pa.types.is_boolean(f.type)):
            if i in wanted:
                raise FormatError(f"column {f.name!r} is {f.type}, not numeric", path)
            continue
        c = at.column(i).cast(pa.float64())
        cols[i] = (c.fill_null(np.nan) if c.null_count else c).to_numpy().astype(np.float64, copy=False)
    lay["analog"] = [a for a in lay["analog"] if a[0] in cols]
    meta_raw = (at.schema.metadata or {}).get(b"samara")
    rate, extra = None, {}
    if meta_raw:
        try:
            prov = json.loads(meta_raw)
            rate = (prov.get("summary") or {}).get("rate_stated_hz")
            extra = {"samara_stage": prov.get("stage")}
        except (ValueError, AttributeError):
            pass
    if at.num_rows == 0:
        raise FormatError("no data rows", path)
    return build_log(cols, lay, at.num_rows, path, "plain-parquet", None, rate, extra)


def table_to_log(table, path: str, fmt: str) -> MarkerLog:
    """A samara markers :class:`~samara_cli.table.Table` (from MCAP/Parquet) as a MarkerLog."""
    names = table.names
    units = [table.units.get(n, "") for n in names]
    lay = layout(names, units)
    cols = {i: np.asarray(table.columns[n], dtype=np.float64) for i, n in enumerate(names)}
    if table.n_rows == 0:
        raise FormatError("no data rows", path)
    rate = table.summary.get("rate_stated_hz")
    return build_log(cols, lay, table.n_rows, path, fmt, None, rate, {"samara_stage": table.stage})
