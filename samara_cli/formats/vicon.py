"""Vicon Nexus / Tracker CSV export: the ``Trajectories`` section.

Layout (DESIGN.md §3.1; checked on a real Nexus export)::

    [Devices section ... blank line]
    Trajectories
    100                                  rate, Hz
    ,,Subject:LASI,,,Subject:RASI,,,     names every third column
    Frame,Sub Frame,X,Y,Z,X,Y,Z          (X', X'' columns of derivatives are ignored)
    ,,mm,mm,mm,mm,mm,mm                  units row
    1,0,44.16,-276.86,675.69,...
    <blank line or EOF>                  [next section]

The delimiter may be ``,`` or ``;`` (with ``;``, a decimal comma is recognised). Columns
are found by header text: ``Frame``, ``Sub Frame``, and X/Y/Z under each name. Time is
computed from the frame numbers and the rate line (the file has no time column). Axes:
Vicon's default, z-up. Blank cells are missing markers.
"""

from __future__ import annotations

import re

from samara_cli.errors import FormatError
from samara_cli.formats.common import (
    VICON_SECTIONS,
    TextFile,
    check_file,
    count_fields,
    frames_from,
    length_scale,
    parse_number,
    positions_from,
    read_csv_block,
    split_cells,
)
from samara_cli.formats.markerlog import MarkerLog

_TITLE = re.compile(rb"(?m)^(?:\xef\xbb\xbf)?Trajectories[ \t,;]*\r?$")
_ANY_TITLE = re.compile(rb"(?m)^(?:\xef\xbb\xbf)?(" + b"|".join(s.encode() for s in VICON_SECTIONS) + rb")[ \t,;]*\r?$")
_BLANK = re.compile(rb"\n[ \t,;]*\r?(?:\n|$)")


def read_vicon(path: str) -> MarkerLog:
    """Read the ``Trajectories`` section of a Vicon Nexus/Tracker CSV export.

    Parameters
    ----------
    path : str

    Returns
    -------
    MarkerLog
        Metres (from the units row), ``t_s = frame / rate`` (the rate line), z-up.
    """
    tf = TextFile(path, check_file(path))
    try:
        return _read(tf, path)
    finally:
        tf.close()


def _read(tf: TextFile, path: str) -> MarkerLog:
    m = _TITLE.search(tf.view)
    if m is None:
        found = sorted({t.group(1).decode() for t in _ANY_TITLE.finditer(tf.view)})
        raise FormatError("no 'Trajectories' section" + (f" (sections: {', '.join(found)})" if found else ""), path)
    title_line = tf.line_number_at(m.start())
    title = bytes(tf.view[m.start():m.end()]).decode("utf-8", "replace")
    delim = ";" if ";" in title else ","
    after = m.end() + 1 if m.end() < tf.size else tf.size
    lines = tf.head_lines(6, after)
    if not lines:
        raise FormatError("the Trajectories section has no rate line", path, f"line {title_line + 1}")
    if delim == "," and len(lines) > 2 and lines[2][1].count(";") > lines[2][1].count(","):
        delim = ";"
    hdr = next((i for i, (_, ln) in enumerate(lines) if split_cells(ln, delim)[:1] == ["Frame"]), None)
    if hdr is None or hdr < 1:
        raise FormatError("no 'Frame,Sub Frame,X,Y,Z' header after 'Trajectories'", path, f"line {title_line}")
    rate = parse_number(split_cells(lines[0][1], delim)[0] if lines[0][1] else None)
    if rate is None or rate <= 0:
        raise FormatError(f"rate line {lines[0][1][:30]!r} is not a positive number", path, f"line {title_line + 1}")
    hdr_line = title_line + 1 + hdr
    header = split_cells(lines[hdr][1], delim)
    names_row = split_cells(lines[hdr - 1][1], delim)
    if hdr + 1 >= len(lines) or split_cells(lines[hdr + 1][1], delim)[:1] not in ([""], []):
        raise FormatError("units missing: no units row under the 'Frame,Sub Frame' header", path, f"line {hdr_line + 1}")
    units_row = split_cells(lines[hdr + 1][1], delim)
    data_i = hdr + 2

    frame_j = header.index("Frame")
    names, current = [], ""
    for j in range(len(header)):
        c = names_row[j] if j < len(names_row) else ""
        if c and j > frame_j:
            current = c
        names.append(current if j > frame_j else "")
    axes = [h.upper() for h in header]
    groups: list[tuple[str, dict[str, int]]] = []
    index: dict[str, int] = {}
    for j, (name, axis) in enumerate(zip(names, axes, strict=True)):
        if not name or axis not in ("X", "Y", "Z"):
            continue
        gi = index.get(name)
        if gi is None or axis in groups[gi][1]:
            label = name if gi is None else f"{name}#{sum(1 for n, _ in groups if n.split('#')[0] == name) + 1}"
            groups.append((label, {}))
            gi = index[name] = len(groups) - 1
        groups[gi][1][axis] = j
    if not groups:
        raise FormatError("no marker columns (names row with X, Y, Z under each name)", path, f"line {hdr_line}")
    scales, unit = [], None
    for name, g in groups:
        for a in "XYZ":
            if a not in g:
                raise FormatError(f"marker {name!r} has no {a} column", path, f"line {hdr_line}")
        us = {units_row[g[a]] if g[a] < len(units_row) else "" for a in "XYZ"}
        if len(us) != 1:
            raise FormatError(f"marker {name!r} has mixed units {sorted(us)}", path, f"line {hdr_line + 1}")
        s, unit = length_scale(us.pop(), path, f"line {hdr_line + 1}", f"unit for marker {name!r}")
        scales.append(s)

    first_line = hdr_line + 2
    if data_i < len(lines):
        start = lines[data_i][0]
        n_fields = max(len(header), count_fields(lines[data_i][1], delim))
        decimal = "," if delim == ";" and "," in lines[data_i][1] else "."
    else:
        start, n_fields, decimal = tf.size, len(header), "."
    b = _BLANK.search(tf.view, max(start - 1, 0))
    end = tf.data_end(start, b.start() + 1 if b else None)
    labels = {frame_j: "Frame"}
    for name, g in groups:
        for a, j in g.items():
            labels[j] = f"{name} {a}"
    cols = read_csv_block(tf, start, end, first_line, n_fields, labels, delim, decimal)
    frame = frames_from(cols[frame_j], path, first_line)
    n = frame.shape[0]
    xyz = positions_from(cols, [(g["X"], g["Y"], g["Z"]) for _, g in groups], n, scales, path, first_line,
                         [nm for nm, _ in groups])
    sections = sorted({t.group(1).decode() for t in _ANY_TITLE.finditer(tf.view)})
    meta = {"format": "vicon", "format_version": "Nexus/Tracker CSV", "length_unit": unit,
            "axes": "z-up", "first_data_line": first_line, "delimiter": delim, "decimal_point": decimal,
            "sections": sections, "time_from_frames": True, "warnings": []}
    return MarkerLog(t_s=frame / rate, frame=frame, names=tuple(nm for nm, _ in groups), xyz_m=xyz,
                     residual_m=None, rate_hz=rate, up_axis="z", analog=(), meta=meta)
