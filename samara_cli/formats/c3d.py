"""C3D marker files, read with ezc3d (integer and float storage; Intel, DEC and MIPS).

Before ezc3d sees a file, :func:`check_structure` walks the header and the parameter
section in Python (bounds of every group and parameter record, data types, dimensions):
ezc3d trusts those sizes and can crash the process on a corrupt file, where we want a
one-line error.

Conventions (C3D.org user guide): a point whose residual word is negative is invalid
(NaN here); residual 0 means interpolated. ``POINT:UNITS`` gives the length unit
(required); ``POINT:Y_SCREEN`` the up axis (``+Z`` when absent). The data are trusted
over the header counts: the number of frames and points is what ezc3d read, and a
mismatch with the header is a warning. Frame numbers are the file's (1-based), time is
``(frame - 1) / POINT:RATE``; analog channels share that time base.
"""

from __future__ import annotations

import math
import os
import struct

import numpy as np

from samara_cli.errors import FormatError
from samara_cli.formats.common import check_file, length_scale
from samara_cli.formats.markerlog import AnalogChannel, MarkerLog

PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_TYPES = {-1: 1, 1: 1, 2: 2, 4: 4}


def check_structure(path: str) -> dict:
    """Validate the header and parameter section of a C3D file.

    Returns
    -------
    dict
        ``processor`` ("Intel", "DEC" or "MIPS"), ``parameter_block``, ``n_parameter_blocks``.

    Raises
    ------
    FormatError
        When a record points outside the file or has an impossible type or size.
    """
    size = check_file(path)
    with open(path, "rb") as f:
        head = f.read(512)
        if len(head) < 512:
            raise FormatError(f"corrupt C3D: {len(head)} bytes, shorter than its 512-byte header", path)
        if head[1] != 0x50 or head[0] < 1:
            raise FormatError("corrupt C3D: the header does not start with a parameter pointer and 0x50", path)
        ps = (head[0] - 1) * 512
        f.seek(ps)
        phead = f.read(4)
        if len(phead) < 4:
            raise FormatError("corrupt C3D: the parameter section lies beyond the end of the file", path)
        proc = phead[3]
        if proc not in PROCESSORS:
            raise FormatError(f"corrupt C3D: unknown processor type {proc} (84 Intel, 85 DEC, 86 MIPS)", path)
        nblocks = phead[2]
        end = ps + max(nblocks, 1) * 512
        if end > size:
            raise FormatError(f"corrupt C3D: the parameter section ({nblocks} blocks) runs past the end of the file", path)
        f.seek(ps)
        sec = f.read(end - ps)
    endian = ">" if proc == 86 else "<"
    p, count = 4, 0
    lim = len(sec)
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], tuple[int, list[int], bytes]] = {}
    swaps: list[tuple[int, int, int]] = []   # (file offset, word bytes, count) of numbers in the section
    while p + 2 <= lim and count < 100000:
        count += 1
        nch = struct.unpack("b", sec[p:p + 1])[0]
        gid = struct.unpack("b", sec[p + 1:p + 2])[0]
        if nch == 0:
            break
        n = abs(nch)
        name = sec[p + 2:p + 2 + n]
        q = p + 2 + n
        if q + 2 > lim or gid == 0 or any(c < 0x20 or c > 0x7E for c in name):
            raise FormatError(f"corrupt C3D: bad parameter record at byte {ps + p}", path)
        offset = struct.unpack(endian + "h", sec[q:q + 2])[0]
        swaps.append((ps + q, 2, 1))
        r = q + 2
        if gid > 0:
            if r + 2 > lim:
                raise FormatError(f"corrupt C3D: parameter {name.decode()} truncated", path)
            typ = struct.unpack("b", sec[r:r + 1])[0]
            nd = sec[r + 1]
            # ezc3d crashes on a character parameter without dimensions: refuse it here
            if typ not in _TYPES or nd > 7 or r + 2 + nd > lim or (typ == -1 and nd == 0):
                raise FormatError(f"corrupt C3D: parameter {name.decode()} has type {typ} with {nd} dimensions", path)
            dims = list(sec[r + 2:r + 2 + nd])
            nbytes = _TYPES[typ] * int(np.prod(dims, dtype=np.int64))
            params[(gid, name.decode())] = (typ, dims, sec[r + 2 + nd:r + 2 + nd + nbytes])
            if typ in (2, 4) and nbytes:
                swaps.append((ps + r + 2 + nd, typ, nbytes // typ))
            r += 2 + nd + nbytes
        if r + 1 > lim or r + 1 + sec[r] > lim:
            raise FormatError(f"corrupt C3D: record {name.decode()} runs past the parameter section", path)
        if sec[r] > 127:  # ezc3d reads the description length as a signed byte
            raise FormatError(f"corrupt C3D: record {name.decode()} has a description of {sec[r]} bytes", path)
        rec_end = r + 1 + sec[r]
        if gid < 0:
            groups[-gid] = name.decode()
        if offset == 0:
            break
        nxt = q + offset
        if offset < 0 or nxt <= p:
            raise FormatError(f"corrupt C3D: record {name.decode()} points backwards", path)
        if nxt < rec_end:
            raise FormatError(f"corrupt C3D: record {name.decode()} overlaps the next one", path)
        p = nxt
    if not groups:
        raise FormatError("corrupt C3D: the parameter section has no groups", path)
    named: dict[tuple[str, str], tuple[int, list[int], bytes]] = {}
    for (gid, pname), rec in params.items():
        if gid not in groups:
            raise FormatError(f"corrupt C3D: parameter {pname} belongs to no group (id {gid})", path)
        named[(groups[gid], pname)] = rec
    _check_analog(named, endian, path)
    data_start = struct.unpack(endian + "H", head[16:18])[0]
    first, last = struct.unpack(endian + "HH", head[6:10])
    frames_rec = named.get(("POINT", "FRAMES"))
    pframes = (struct.unpack(endian + "H", frames_rec[2][:2])[0]
               if frames_rec and frames_rec[0] == 2 and len(frames_rec[2]) >= 2 else None)
    return {"processor": PROCESSORS[proc], "parameter_block": head[0], "n_parameter_blocks": nblocks,
            "data_start": data_start, "endian": endian, "parameter_start": ps, "swaps": swaps,
            "header_frames": last - first + 1, "param_frames": pframes,
            "integer": struct.unpack(endian + "f", head[12:16])[0] > 0 if proc != 85 else None}


#: header words (1-based, 16-bit) holding integers / the first word of floats
_HEADER_INTS = (2, 3, 4, 5, 6, 9, 10, 148, 149, 150, 151)
_HEADER_FLOATS = (7, 11) + tuple(range(153, 189, 2))


def mips_to_intel(path: str, info: dict, out: str) -> None:
    """Write a copy of a MIPS (big-endian) C3D file in Intel byte order, for ezc3d (which
    does not read MIPS): header numbers, parameter numbers and offsets, the data section."""
    with open(path, "rb") as f:
        b = bytearray(f.read())

    def swap(off: int, width: int, count: int) -> None:
        seg = np.frombuffer(bytes(b[off:off + width * count]), dtype=np.uint8).reshape(count, width)[:, ::-1]
        b[off:off + width * count] = seg.tobytes()

    for w in _HEADER_INTS:
        swap(2 * (w - 1), 2, 1)
    for w in _HEADER_FLOATS:
        swap(2 * (w - 1), 4, 1)
    for off, width, count in info["swaps"]:
        swap(off, width, count)
    b[info["parameter_start"] + 3] = 84
    data = (info["data_start"] - 1) * 512
    width = 2 if info["integer"] else 4
    count = max(0, (len(b) - data) // width)
    if count:
        swap(data, width, count)
    with open(out, "wb") as fo:
        fo.write(bytes(b))


def _decode_floats(raw: np.ndarray, processor: str) -> np.ndarray:
    """float32 words (as uint8 quadruples in file order) -> float64 values."""
    with np.errstate(invalid="ignore", over="ignore"):
        if processor == "DEC":   # VAX F-float: 16-bit words swapped, value = IEEE / 4
            return raw[:, [2, 3, 0, 1]].copy().view("<f4").ravel().astype(np.float64) / 4.0
        return raw.copy().view(">f4" if processor == "MIPS" else "<f4").ravel().astype(np.float64)


def residual_words(path: str, info: dict, n: int, m: int, analog_per_frame: int, integer: bool,
                   check_x: np.ndarray) -> np.ndarray | None:
    """The 4th word of every point record (camera mask, residual) as int, shape (n, m).

    Read from the data section directly (vectorised), because ezc3d decodes the residual
    from the camera byte. Returns None when the layout does not reproduce ezc3d's X
    coordinates (``check_x``, (n, m) in file units), i.e. when the data section is not
    where the header says.
    """
    word = 2 if integer else 4
    frame_words = 4 * m + analog_per_frame
    start = (info["data_start"] - 1) * 512
    need = n * frame_words * word
    if info["data_start"] < 2 or start + need > os.path.getsize(path):
        return None
    with open(path, "rb") as f:
        f.seek(start)
        buf = f.read(need)
    if integer:
        w = np.frombuffer(buf, dtype=info["endian"] + "i2").reshape(n, frame_words)[:, :4 * m].reshape(n, m, 4)
        x, w4 = w[..., 0].astype(np.float64), w[..., 3].astype(np.int64)
        return w4 if x.shape == check_x.shape else None
    raw = np.frombuffer(buf, dtype=np.uint8).reshape(n * frame_words, 4)
    vals = _decode_floats(raw, info["processor"]).reshape(n, frame_words)[:, :4 * m].reshape(n, m, 4)
    ok = np.isfinite(check_x) & (vals[..., 3] >= 0)
    if ok.any() and not np.allclose(vals[..., 0][ok], check_x[ok], rtol=1e-6, atol=1e-6):
        return None
    # ezc3d's writer stores residual/|scale| * 256 as a float, beyond the int16 range: keep 16 bits
    w4 = np.clip(np.nan_to_num(vals[..., 3], nan=-1.0, posinf=-1.0, neginf=-1.0), -1.0, 65535.0)
    return np.trunc(w4).astype(np.int64)


#: parameters ezc3d reads as numbers (it crashes on a character array there)
_NUMERIC = {("POINT", n) for n in ("USED", "FRAMES", "SCALE", "RATE", "DATA_START", "LONG_FRAMES")} | \
    {("ANALOG", n) for n in ("USED", "RATE", "SCALE", "OFFSET", "GEN_SCALE", "BITS")} | \
    {("ROTATION", n) for n in ("USED", "RATE", "DATA_START", "RATIO")} | \
    {("FORCE_PLATFORM", n) for n in ("USED", "TYPE", "ZERO", "CORNERS", "ORIGIN", "CHANNEL", "CAL_MATRIX")} | \
    {("TRIAL", n) for n in ("ACTUAL_START_FIELD", "ACTUAL_END_FIELD", "CAMERA_RATE")}


def _check_analog(named: dict, endian: str, path: str) -> None:
    """Numbers where ezc3d expects numbers; ANALOG:SCALE and ANALOG:OFFSET (indexed by
    channel in ezc3d) must cover ANALOG:USED."""
    for key, rec in named.items():
        if key in _NUMERIC and rec[0] == -1:
            raise FormatError(f"corrupt C3D: parameter {key[0]}:{key[1]} is text, expected numbers", path)
    rec = named.get(("ANALOG", "USED"))
    if rec is None or rec[0] != 2 or len(rec[2]) < 2:
        return
    n_used = struct.unpack(endian + "h", rec[2][:2])[0]
    if n_used < 0:
        raise FormatError(f"corrupt C3D: ANALOG:USED is {n_used}", path)
    for key in ("SCALE", "OFFSET"):
        r = named.get(("ANALOG", key))
        count = 0 if r is None else len(r[2]) // _TYPES[r[0]]
        if n_used and count < n_used:
            raise FormatError(f"corrupt C3D: ANALOG:{key} has {count} values for {n_used} channels", path)


def _param(params: dict, group: str, name: str, default=None):
    g = params.get(group)
    if not isinstance(g, dict) or name not in g:
        return default
    v = g[name].get("value") if isinstance(g[name], dict) else None
    return default if v is None else v


def _first(v, default=None):
    if v is None:
        return default
    if isinstance(v, (list, tuple, np.ndarray)):
        return v[0] if len(v) else default
    return v


def _labels(params: dict, group: str, n: int, prefix: str) -> list[str]:
    labels = list(_param(params, group, "LABELS", []) or [])
    for extra in ("LABELS2", "LABELS3", "LABELS4"):
        labels += list(_param(params, group, extra, []) or [])
    out: list[str] = []
    seen: dict[str, int] = {}
    for i in range(n):
        lab = str(labels[i]).strip() if i < len(labels) else ""
        lab = lab or f"{prefix}{i + 1}"
        seen[lab] = seen.get(lab, 0) + 1
        out.append(lab if seen[lab] == 1 else f"{lab}#{seen[lab]}")
    return out


def read_c3d(path: str) -> MarkerLog:
    """Read a C3D file's points, residuals and analog channels.

    Parameters
    ----------
    path : str

    Returns
    -------
    MarkerLog
        Metres (``POINT:UNITS``), ``residual_m`` from the residual word (NaN where invalid),
        ``rate_hz`` = ``POINT:RATE``, up axis from ``POINT:Y_SCREEN``, analog channels with
        their labels, units and own rate.
    """
    info = check_structure(path)
    if info["processor"] == "MIPS":
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            intel = os.path.join(tmp, "intel.c3d")
            mips_to_intel(path, info, intel)
            log = _read(intel, check_structure(intel), path)
        log.meta.update(processor="MIPS", format_version=log.meta["format_version"].replace("Intel", "MIPS"))
        return log
    return _read(path, info, path)


def _read(path: str, info: dict, source: str) -> MarkerLog:
    import ezc3d

    try:
        c = ezc3d.c3d(path, extract_forceplat_data=False)
        params = c["parameters"]
        header = c["header"]
        points = np.asarray(c["data"]["points"], dtype=np.float64)
        resid = np.asarray(c["data"]["meta_points"]["residuals"], dtype=np.float64)
        analogs = np.asarray(c["data"]["analogs"], dtype=np.float64)
    except FormatError:
        raise
    except Exception as e:  # ezc3d raises RuntimeError/OSError/ValueError/IndexError on bad files
        raise FormatError(f"corrupt C3D ({' '.join(str(e).split())[:120]})", source) from None
    if points.ndim != 3 or points.shape[0] < 3:
        raise FormatError("corrupt C3D: no point data", source)
    m, n = points.shape[1], points.shape[2]
    if m == 0:
        raise FormatError("C3D file has no 3-D points (POINT:USED = 0)", source)
    if n == 0:
        raise FormatError("no data frames (header only)", source)

    units = _first(_param(params, "POINT", "UNITS"))
    scale, unit = length_scale(str(units) if units is not None else None, source, "key POINT:UNITS", "POINT:UNITS")
    rate = float(_first(_param(params, "POINT", "RATE"), header["points"]["frame_rate"]) or 0.0)
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError("POINT:RATE is not a positive number", source, "key POINT:RATE")
    y_screen = str(_first(_param(params, "POINT", "Y_SCREEN"), "+Z") or "+Z").strip().upper()
    up = y_screen[-1:].lower() if y_screen[-1:] in ("X", "Y", "Z") else "z"
    pscale = float(_first(_param(params, "POINT", "SCALE"), -1.0))

    names = _labels(params, "POINT", m, "POINT")
    xyz_file = points[:3].transpose(2, 1, 0)          # (n, m, 3) view; columns stay contiguous
    integer = pscale > 0
    n_analog = analogs.shape[1] * (analogs.shape[2] // n) if analogs.ndim == 3 and n else 0
    check = xyz_file[..., 0] / (abs(pscale) if integer and pscale else 1.0)
    words = residual_words(path, info, n, m, n_analog, integer, check)
    if words is not None:
        # C3D.org: word 4 < 0 = invalid; high byte = camera mask, low byte = residual / |POINT:SCALE|.
        # ezc3d's writer puts the residual in the high byte (low byte 0): recognised and read there.
        valid_w = words >= 0
        lo, hi = words & 0xFF, (words >> 8) & 0xFF
        swapped = bool(valid_w.any() and not lo[valid_w].any() and hi[valid_w].any())
        r = np.where(valid_w, (hi if swapped else lo) * abs(pscale), -1.0)
        residual_source = "high byte (ezc3d writer convention)" if swapped else "low byte (C3D.org)"
    else:
        r = resid[0].T if resid.ndim == 3 and resid.shape[1:] == (m, n) else np.zeros((n, m))
        residual_source = "ezc3d"
    xyz = xyz_file * scale
    invalid = ~(r >= 0) | np.isnan(xyz).any(axis=2)
    xyz[invalid] = np.nan
    residual = np.where(invalid, np.nan, r * scale)

    first = int(header["points"]["first_frame"]) + 1
    frame = np.arange(first, first + n, dtype=np.int64)
    t = (frame - 1) / rate

    analog: tuple[AnalogChannel, ...] = ()
    if analogs.ndim == 3 and analogs.shape[1] > 0 and analogs.shape[2] > 0:
        k = analogs.shape[1]
        arate = float(_first(_param(params, "ANALOG", "RATE"), header["analogs"]["frame_rate"]) or 0.0)
        if arate > 0:
            alabels = _labels(params, "ANALOG", k, "ANALOG")
            aunits = list(_param(params, "ANALOG", "UNITS", []) or [])
            ta = t[0] + np.arange(analogs.shape[2]) / arate
            analog = tuple(AnalogChannel(alabels[i], ta, np.ascontiguousarray(analogs[0, i]),
                                         str(aunits[i]).strip() if i < len(aunits) else "") for i in range(k))

    warnings = []
    stated = [v for v in (info.get("header_frames"), info.get("param_frames")) if v is not None]
    if stated and n not in stated:
        warnings.append(f"header says {stated[0]} frames, the data holds {n}"
                        + (" (truncated file?)" if n < min(stated) else ""))
    used = _first(_param(params, "POINT", "USED"))
    if used is not None and int(used) != m:
        warnings.append(f"POINT:USED says {int(used)} points, the data holds {m}")
    meta = {"format": "c3d", "format_version": f"{info['processor']} {'float' if pscale < 0 else 'integer'}",
            "processor": info["processor"], "storage": "float" if pscale < 0 else "integer",
            "point_scale": pscale, "length_unit": unit, "axes": f"{up}-up (POINT:Y_SCREEN {y_screen})",
            "invalid_fraction": float(invalid.mean()), "residual_source": residual_source, "warnings": warnings,
            "up_stated": _param(params, "POINT", "Y_SCREEN") is not None}
    return MarkerLog(t_s=t, frame=frame, names=tuple(names), xyz_m=xyz, residual_m=residual, rate_hz=rate,
                     up_axis=up, analog=analog, meta=meta)
