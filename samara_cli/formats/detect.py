"""Which format a raw log is in (by content), and the reader dispatch: marker logs
(:func:`read_marker_log`) and θ0 input logs (:func:`read_inputs`).

Detection looks at the first bytes only (:data:`HEAD_BYTES`), never at the extension
alone: C3D by its header word (parameter block number, ``0x50``), MCAP and Parquet by
their magic, Motive by ``Format Version`` on the first line, TRC by ``PathFileType``,
Vicon by a section title (``Trajectories``, ``Devices``...) alone on the first line,
plain CSV by a ``t``/``time`` column next to ``NAME.x`` columns. ``--format`` forces one.

This module is the dispatcher only: it imports the readers (inside the functions, so
that one format's dependencies load only when that format is read); the helpers every
reader shares are in :mod:`samara_cli.formats.common`, which imports no reader.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from typing import TYPE_CHECKING

from samara_cli.errors import FormatError, InputError, SamaraError
from samara_cli.formats.common import BOM, VICON_SECTIONS, check_file

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.formats.inputs import ControlInput
    from samara_cli.formats.markerlog import MarkerLog

#: the formats ``--format`` accepts
FORMATS = ("motive", "vicon", "c3d", "trc", "mcap", "plain")
#: bytes read to detect a format
HEAD_BYTES = 8192


# -- detection -------------------------------------------------------------------

def _first_line(head: bytes) -> str:
    if head.startswith(BOM):
        head = head[3:]
    line = head.split(b"\n", 1)[0].rstrip(b"\r")
    return line.decode("utf-8", errors="replace")


def sniff(head: bytes) -> str | None:
    """The format of a file whose first bytes are ``head``, or None if none matches."""
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head.startswith(b"PAR1"):
        return "plain"
    # C3D: word 1 = (first parameter block, 0x50); the block number is a small binary byte
    if len(head) >= 2 and head[1] == 0x50 and 0 < head[0] < 0x20:
        return "c3d"
    first = _first_line(head)
    stripped = first.strip()
    if stripped.startswith("Format Version"):
        return "motive"
    if stripped.startswith("PathFileType"):
        return "trc"
    title = re.split(r"[,;\t]", stripped, maxsplit=1)
    if title and title[0].strip() in VICON_SECTIONS and not re.sub(r"[,;\t\s]", "", stripped[len(title[0]):]):
        return "vicon"
    cells = [re.sub(r"\s*[\(\[].*$", "", c.strip().strip('"').lower()) for c in re.split(r"[,;\t]", first)]
    if any(c.endswith(".x") for c in cells) and any(c in ("t", "time", "t_s", "time_s") for c in cells):
        return "plain"
    return None


def detect_format(path: str) -> str:
    """The format of ``path`` from its content. Raises FormatError when unknown."""
    check_file(path)
    with open(path, "rb") as f:
        head = f.read(HEAD_BYTES)
    fmt = sniff(head)
    if fmt is None:
        if not head.strip():
            raise FormatError("empty file (only blank lines)", path)
        raise FormatError("unknown format: not Motive CSV, Vicon CSV, C3D, TRC, MCAP or plain "
                          "CSV/Parquet (t, NAME.x/.y/.z); use --format to force one", path)
    return fmt


def read_marker_log(path: str | os.PathLike[str], fmt: str | None = None) -> MarkerLog:
    """Read any supported raw marker log into a :class:`MarkerLog`.

    Parameters
    ----------
    path : str or path-like
    fmt : {"motive", "vicon", "c3d", "trc", "mcap", "plain"}, optional
        Force the format; detected from the content when omitted.

    Returns
    -------
    MarkerLog
        Metres, seconds (the file's time base), the file's axes (``up_axis`` says which
        is up), NaN where a marker is missing.
    """
    p = os.fspath(path)
    if fmt is None:
        fmt = detect_format(p)
    else:
        check_file(p)
        if fmt not in FORMATS:
            raise InputError(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})", p)
    reader: Callable[[str], MarkerLog]
    try:
        if fmt == "motive":
            from samara_cli.formats.motive import read_motive as reader
        elif fmt == "vicon":
            from samara_cli.formats.vicon import read_vicon as reader
        elif fmt == "c3d":
            from samara_cli.formats.c3d import read_c3d as reader
        elif fmt == "trc":
            from samara_cli.formats.trc import read_trc as reader
        elif fmt == "mcap":
            from samara_cli.formats.ros2_mcap import read_mcap_markers as reader
        else:
            from samara_cli.formats.plain import read_plain as reader
        return reader(p)
    except InputError as e:
        raise e.with_path(p) from None
    except UnicodeDecodeError:
        raise FormatError(f"not a {fmt} file: not text", p) from None
    except MemoryError:
        raise FormatError(f"not a {fmt} file: sizes in its header are implausible", p) from None


def read_inputs(path: str | os.PathLike[str], channel: str | None = None,
                columns: tuple[str, ...] = ()) -> ControlInput:
    """Read θ0, or the named input channels, from an inputs log (CSV, Parquet, MCAP or C3D;
    format by content).

    Parameters
    ----------
    path : str or path-like
    channel : str, optional
        Column (CSV/Parquet), topic or field (MCAP), analog label (C3D) holding θ0.
    columns : tuple of str
        ``--inputs FILE:COL,...``: the channels to carry (any units; CSV/Parquet, or one
        C3D analog label / MCAP topic); θ0 alone when empty.

    Returns
    -------
    samara_cli.formats.inputs.ControlInput
    """
    p = os.fspath(path)
    check_file(p)
    with open(p, "rb") as f:
        head = f.read(8)
    try:
        is_c3d = len(head) >= 2 and head[1] == 0x50 and 0 < head[0] < 0x20
        if columns and not (head.startswith(b"\x89MCAP") or is_c3d):
            from samara_cli.formats.inputs import read_table_channels

            return read_table_channels(p, columns, parquet=head.startswith(b"PAR1"))
        if len(columns) > 1:
            raise InputError("several input channels (FILE:COL,COL): a CSV or Parquet input log only")
        if columns:
            channel = columns[0]
        if head.startswith(b"\x89MCAP"):
            from samara_cli.formats.ros2_mcap import read_mcap_inputs

            return read_mcap_inputs(p, channel)
        if len(head) >= 2 and head[1] == 0x50 and 0 < head[0] < 0x20:
            from samara_cli.formats.c3d import read_c3d
            from samara_cli.formats.inputs import pick_channel

            log = read_c3d(p)
            if channel is None:
                raise InputError("a C3D inputs log needs --input-channel (the analog label holding θ0)")
            return pick_channel(log, channel, p)
        from samara_cli.formats.inputs import read_table_inputs

        return read_table_inputs(p, channel, parquet=head.startswith(b"PAR1"))
    except SamaraError as e:
        raise e.with_path(p) from None
