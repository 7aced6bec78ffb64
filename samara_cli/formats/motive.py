"""OptiTrack Motive CSV export (format 1.2x), markers only.

Layout (DESIGN.md §3.1; checked on a real Motive 1.23 export)::

    Format Version,1.23,Take Name,...,Export Frame Rate,30.000000,...,Length Units,Millimeters,...
    <blank>
    ,Type,Marker,Marker,Marker,Rigid Body,...
    ,Name,Wing:root,Wing:root,Wing:root,...
    ,ID,"8908D...",...
    [,Parent,...]                       (some versions)
    ,,Position,Position,Position,Rotation,...
    Frame,Time (Seconds),X,Y,Z,...       (an optional TimeCode column may follow Time)
    0,0.000000,107.554214,208.315002,-3.679659,...

Columns are found by their header text, never by position: the frame column is headed
``Frame``, time ``Time (Seconds)``; a marker is a Type ``Marker`` column group with
``Position`` X, Y, Z. ``Rigid Body`` and ``Rigid Body Marker`` columns (solved, not
measured), bones, rotations and quality columns are ignored. Blank cells are missing
markers. Units from ``Length Units`` (required); Motive's default axes are y-up.
"""

from __future__ import annotations

import re

from samara_cli.errors import FormatError
from samara_cli.formats.common import (
    TextFile,
    check_file,
    count_fields,
    frames_from,
    header_rate,
    length_scale,
    parse_number,
    positions_from,
    read_csv_block,
    split_cells,
    times_from,
)
from samara_cli.formats.markerlog import MarkerLog

_LABEL_ROWS = ("type", "name", "id", "parent")
_TIME_UNITS = {"seconds": 1.0, "second": 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "milliseconds": 1e-3}


def parse_key_values(cells: list[str]) -> dict[str, str]:
    """Motive's first line: alternating keys and values."""
    return {cells[i].strip(): cells[i + 1].strip() for i in range(0, len(cells) - 1, 2) if cells[i].strip()}


def group_marker_columns(names: list[str], axes: list[str], keep: list[bool]) -> list[tuple[str, dict[str, int]]]:
    """Marker name -> {"X": col, "Y": col, "Z": col}, in order of appearance.

    A second X under a name already complete opens a new marker (``name#2``).
    """
    groups: list[tuple[str, dict[str, int]]] = []
    open_by_name: dict[str, int] = {}
    seen: dict[str, int] = {}
    for j, (name, axis, k) in enumerate(zip(names, axes, keep, strict=True)):
        if not k:
            continue
        g = open_by_name.get(name)
        if g is None or axis in groups[g][1]:
            seen[name] = seen.get(name, 0) + 1
            label = name if seen[name] == 1 else f"{name}#{seen[name]}"
            groups.append((label, {}))
            g = open_by_name[name] = len(groups) - 1
        groups[g][1][axis] = j
    return groups


def read_motive(path: str) -> MarkerLog:
    """Read an OptiTrack Motive CSV (1.2x) export.

    Parameters
    ----------
    path : str

    Returns
    -------
    MarkerLog
        Metres, seconds as in the file's ``Time`` column, y-up (Motive's default, or the
        header's ``Up Axis``); ``rate_hz`` from ``Export Frame Rate`` (else ``Capture Frame
        Rate``); meta holds the format version, length unit and the whole first line.
    """
    tf = TextFile(path, check_file(path))
    try:
        return _read(tf, path)
    finally:
        tf.close()


def _read(tf: TextFile, path: str) -> MarkerLog:
    lines = tf.head_lines(64)
    if not lines:
        raise FormatError("empty file", path)
    kv = parse_key_values(split_cells(lines[0][1], ","))
    if "Format Version" not in kv:
        raise FormatError("not a Motive CSV: the first line has no 'Format Version'", path, "line 1")
    hdr = None
    for i in range(1, len(lines)):
        cells = split_cells(lines[i][1], ",")
        if cells and cells[0].lower() == "frame":
            hdr = i
            break
    if hdr is None:
        raise FormatError("no column header row starting with 'Frame' in the first lines", path)
    header = split_cells(lines[hdr][1], ",")
    rows: dict[str, list[str]] = {}
    kind: list[str] | None = None
    for i in range(1, hdr):
        cells = split_cells(lines[i][1], ",")
        k = next((j for j, c in enumerate(cells) if c), None)   # the row label: first non-empty leading cell
        if k is not None and 0 < k < 3 and cells[k].lower() in _LABEL_ROWS:
            rows[cells[k].lower()] = cells
        elif i == hdr - 1 and k is not None and k >= 2:
            kind = cells
    if "name" not in rows:
        raise FormatError("no 'Name' row above the column header", path, f"line {hdr + 1}")
    n_hdr = len(header)

    def cell(row: list[str] | None, j: int) -> str:
        return row[j] if row is not None and j < len(row) else ""

    lower = [h.lower() for h in header]
    frame_j = lower.index("frame")
    time_j = next((j for j, h in enumerate(lower) if h.startswith("time") and not h.startswith("timecode")), None)
    if time_j is None:
        raise FormatError("no 'Time (Seconds)' column", path, f"line {hdr + 1}")
    tu = re.search(r"\(([^)]*)\)", header[time_j])
    tscale = _TIME_UNITS.get(tu.group(1).strip().lower()) if tu else 1.0
    if tscale is None:
        raise FormatError(f"unknown time unit in {header[time_j]!r}", path, f"line {hdr + 1}")

    types = rows.get("type")
    names = [cell(rows["name"], j) for j in range(n_hdr)]
    axes = [h.upper() for h in header]
    keep = []
    ignored: dict[str, int] = {}
    for j in range(n_hdr):
        typ = cell(types, j).lower() if types is not None else "marker"
        k = (j not in (frame_j, time_j) and bool(names[j]) and typ == "marker" and axes[j] in ("X", "Y", "Z")
             and (kind is None or cell(kind, j).lower() == "position"))
        if not k and j not in (frame_j, time_j) and typ:
            ignored[typ] = ignored.get(typ, 0) + 1
        keep.append(k)
    groups = group_marker_columns(names, axes, keep)
    if not groups:
        raise FormatError("no marker columns (Type 'Marker', Position X/Y/Z)", path, f"line {hdr + 1}")
    for name, g in groups:
        for a in "XYZ":
            if a not in g:
                raise FormatError(f"marker {name!r} has no {a} column", path, f"line {hdr + 1}")

    units_text = kv.get("Length Units")
    scale, unit = length_scale(units_text, path, "line 1", "'Length Units'")
    rate, rate_said = header_rate([("Export Frame Rate", kv.get("Export Frame Rate")),
                                   ("Capture Frame Rate", kv.get("Capture Frame Rate"))])
    up = (kv.get("Up Axis") or "y").strip().lower()[:1]
    if up not in ("x", "y", "z"):
        up = "y"

    data_i = hdr + 1
    first_line = data_i + 1
    if data_i < len(lines):
        start = lines[data_i][0]
        n_fields = max(n_hdr, count_fields(lines[data_i][1], ","))
    else:
        start, n_fields = tf.size, n_hdr
    end = tf.data_end(start)
    labels = {frame_j: "Frame", time_j: header[time_j]}
    for name, g in groups:
        for a, j in g.items():
            labels[j] = f"{name} {a}"
    cols = read_csv_block(tf, start, end, first_line, n_fields, labels, ",")
    frame = frames_from(cols[frame_j], path, first_line)
    t = times_from(cols[time_j], path, first_line) * tscale
    n = frame.shape[0]
    mnames = [name for name, _ in groups]
    xyz = positions_from(cols, [(g["X"], g["Y"], g["Z"]) for _, g in groups], n, [scale] * len(groups),
                         path, first_line, mnames)
    warnings = list(rate_said)
    stated = parse_number(kv.get("Total Exported Frames"))
    if stated is not None and int(stated) != n:
        warnings.append(f"header says {int(stated)} exported frames, the file has {n}")
    meta = {"format": "motive", "format_version": kv.get("Format Version", ""), "length_unit": unit,
            "length_unit_text": units_text, "axes": f"{up}-up", "first_data_line": first_line,
            "header": kv, "ignored_columns": ignored, "warnings": warnings, "up_stated": bool(kv.get("Up Axis"))}
    return MarkerLog(t_s=t, frame=frame, names=tuple(mnames), xyz_m=xyz, residual_m=None, rate_hz=rate,
                     up_axis=up, analog=(), meta=meta)
