"""OpenSim TRC (track row column) marker files, tab- or comma-delimited.

Layout (checked on a file from the OpenSim models)::

    PathFileType  4  (X/Y/Z)  name.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    120       120         121        3           mm     120           1                   121
    Frame#  Time  r_acromion        r_humerus_epicondyle ...
                  X1  Y1  Z1        X2  Y2  Z2 ...
    <optional blank line>
    1  0  -13.05  839.50  169.50 ...

The header counts (NumFrames, NumMarkers) may lie: markers come from the name row, frames
from the data (a mismatch is a warning). Rows may end with a trailing delimiter. Columns
are found by header text (``Frame#``, ``Time``, a name over each X/Y/Z triple). Axes:
OpenSim's convention, y-up. Units from ``Units`` (required).
"""

from __future__ import annotations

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


def read_trc(path: str) -> MarkerLog:
    """Read an OpenSim TRC file.

    Parameters
    ----------
    path : str

    Returns
    -------
    MarkerLog
        Metres, seconds from the ``Time`` column, y-up (OpenSim); ``rate_hz`` = DataRate.
    """
    tf = TextFile(path, check_file(path))
    try:
        return _read(tf, path)
    finally:
        tf.close()


def _read(tf: TextFile, path: str) -> MarkerLog:
    lines = tf.head_lines(12)
    first = lines[0][1].lstrip("\ufeff") if lines else ""
    if not first.startswith("PathFileType"):
        raise FormatError("not a TRC file: the first line is not 'PathFileType ...'", path, "line 1")
    rest = first[len("PathFileType"):]
    delim = "\t" if "\t" in rest or "\t" in (lines[1][1] if len(lines) > 1 else "") else ","
    if len(lines) < 5:
        raise FormatError("header incomplete (needs 5 lines: PathFileType, keys, values, names, X/Y/Z)", path,
                          f"line {len(lines) + 1}")
    keys = split_cells(lines[1][1], delim)
    vals = split_cells(lines[2][1], delim)
    kv = {k: (vals[i] if i < len(vals) else "") for i, k in enumerate(keys) if k}
    names_row = split_cells(lines[3][1], delim)
    xyz_row = split_cells(lines[4][1], delim)
    lower = [c.lower() for c in names_row]
    frame_j = next((j for j, c in enumerate(lower) if c.startswith("frame")), None)
    time_j = next((j for j, c in enumerate(lower) if c == "time"), None)
    if frame_j is None or time_j is None:
        raise FormatError("no 'Frame#' and 'Time' columns in the name row", path, "line 4")
    groups: list[tuple[str, dict[str, int]]] = []
    n_cols = max(len(names_row), len(xyz_row))
    current = None
    for j in range(n_cols):
        if j in (frame_j, time_j):
            continue
        name = names_row[j] if j < len(names_row) else ""
        if name:
            label = name
            k = sum(1 for n, _ in groups if n.split("#")[0] == name)
            if k:
                label = f"{name}#{k + 1}"
            groups.append((label, {}))
            current = groups[-1][1]
        if current is None:
            continue
        sub = xyz_row[j].upper()[:1] if j < len(xyz_row) else ""
        if sub in ("X", "Y", "Z") and sub not in current:
            current[sub] = j
        elif not sub and len(current) < 3 and j < len(xyz_row) + 3:
            current["XYZ"[len(current)]] = j  # writers that omit the X1/Y1/Z1 row
    groups = [(n, g) for n, g in groups if g]
    if not groups:
        raise FormatError("no markers in the name row", path, "line 4")
    for name, g in groups:
        for a in "XYZ":
            if a not in g:
                raise FormatError(f"marker {name!r} has no {a} column", path, "line 5")

    scale, unit = length_scale(kv.get("Units"), path, "line 3", "'Units'")
    rate, rate_said = header_rate([("DataRate", kv.get("DataRate")), ("CameraRate", kv.get("CameraRate"))])

    data_i = 5
    while data_i < len(lines) and not lines[data_i][1].strip(" \t,"):
        data_i += 1
    first_line = data_i + 1
    if data_i < len(lines):
        start = lines[data_i][0]
        n_fields = max(n_cols, count_fields(lines[data_i][1], delim))
    else:
        start, n_fields = tf.size, n_cols
    end = tf.data_end(start)
    labels = {frame_j: "Frame#", time_j: "Time"}
    for name, g in groups:
        for a, j in g.items():
            labels[j] = f"{name} {a}"
    cols = read_csv_block(tf, start, end, first_line, n_fields, labels, delim)
    frame = frames_from(cols[frame_j], path, first_line)
    t = times_from(cols[time_j], path, first_line)
    n = frame.shape[0]
    mnames = [nm for nm, _ in groups]
    xyz = positions_from(cols, [(g["X"], g["Y"], g["Z"]) for _, g in groups], n, [scale] * len(groups),
                         path, first_line, mnames)
    warnings = list(rate_said)
    nf, nm = parse_number(kv.get("NumFrames")), parse_number(kv.get("NumMarkers"))
    if nf is not None and int(nf) != n:
        warnings.append(f"header says NumFrames {int(nf)}, the file has {n}")
    if nm is not None and int(nm) != len(groups):
        warnings.append(f"header says NumMarkers {int(nm)}, the name row has {len(groups)}")
    meta = {"format": "trc", "format_version": (split_cells(first, delim) + ["", ""])[1], "length_unit": unit,
            "axes": "y-up", "first_data_line": first_line, "delimiter": "tab" if delim == "\t" else delim,
            "header": kv, "warnings": warnings}
    return MarkerLog(t_s=t, frame=frame, names=tuple(mnames), xyz_m=xyz, residual_m=None, rate_hz=rate,
                     up_axis="y", analog=(), meta=meta)
