"""Vectorised decoding of ROS 2 ``mocap4r2_msgs/msg/Markers`` CDR payloads.

:func:`markers_layout` compiles the ``ros2msg`` schema text an MCAP file carries into a
flat list of read operations; :func:`decode_markers` applies them to *all* messages at
once with numpy. Payloads are slices of one ``uint8`` buffer (``start``, ``size`` per
message); every step (align, bounds check, gather) is one array operation over the
messages still being parsed. Strings make the layout variable-length, so the only Python
loops are over the schema's fields and over the marker index *within* a message (a
handful), never over messages.

CDR (XCDR1, as ROS 2 and ``mcap_ros2`` read it): a 4-byte encapsulation header
(``00 01`` little-endian, ``00 00`` big-endian); each primitive aligned to its size
relative to the end of that header; ``string`` = ``uint32`` length including the NUL,
then the bytes (lengths 0 and 1 both mean ""); ``T[]`` = ``uint32`` count, then the
elements; structs add no padding of their own.

Handled layouts: a top-level message made of primitives, strings, nested structs and
sequences of structs made of primitives, strings and nested structs, with
``header.stamp.{sec,nanosec}`` (integers of at most 32 bits), ``markers`` a sequence
whose elements carry ``translation.{x,y,z}`` (float32/float64) and optionally
``id_type``, ``marker_index`` (or the older ``index``) and ``marker_name``, and
optionally ``frame_number``. That covers mocap4r2's current definition, the older one
(``int64 index``) and the REP draft (a ``header`` in each marker). Anything else
(primitive arrays, fixed-size arrays, nested sequences, ``wstring``, other encapsulation
kinds) returns ``None`` / raises :class:`Unsupported`, and the caller decodes with
``mcap_ros2`` instead of guessing. Marker naming follows ``mcap_ros2``'s decoded objects
as :func:`samara_cli.formats.ros2_mcap._marker_name` uses them.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from samara_cli.errors import FormatError

# ROS 2 primitive -> (numpy type code, size in bytes)
PRIMITIVES = {"bool": ("u1", 1), "byte": ("u1", 1), "char": ("i1", 1), "int8": ("i1", 1), "uint8": ("u1", 1),
              "int16": ("i2", 2), "uint16": ("u2", 2), "int32": ("i4", 4), "uint32": ("u4", 4),
              "int64": ("i8", 8), "uint64": ("u8", 8), "float32": ("f4", 4), "float64": ("f8", 8)}
_INTS = ("char", "int8", "uint8", "byte", "int16", "uint16", "int32", "uint32", "int64", "uint64")
_TIME = [("uint32", None, "sec"), ("uint32", None, "nanosec")]     # mcap_ros2's default builtin Time
_PKG = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_MSG = re.compile(r"^[A-Z][A-Za-z0-9]*$")
_MAX_DEPTH = 16


class Unsupported(Exception):
    """The payloads are not in a form this decoder handles: decode them with ``mcap_ros2``."""


# -- schema -----------------------------------------------------------------------------------

def _parse_fields(pkg: str, text: str) -> list[tuple[str, str | None, str]] | None:
    """Fields ``(type, array suffix or None, name)`` of one ros2msg section; None if unusual."""
    fields: list[tuple[str, str | None, str]] = []
    for line in text.replace("\t", " ").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tstr, _, rest = line.partition(" ")
        rest = rest.lstrip()
        if not rest:
            return None
        if "=" in rest:                                    # a constant
            if tstr not in PRIMITIVES and not tstr.startswith("string"):
                return None
            continue
        name = rest.partition(" ")[0]
        arr = None
        if tstr.endswith("]"):
            if "[" not in tstr:
                return None
            i = tstr.rindex("[")
            tstr, arr = tstr[:i], tstr[i + 1:-1]
        if tstr.startswith("string<="):
            if not tstr[8:].isdigit() or int(tstr[8:]) <= 0:
                return None
            tstr = "string"
        if tstr not in PRIMITIVES and tstr != "string":
            parts = tstr.split("/")
            if len(parts) == 1:
                parts = [pkg, tstr]
            if len(parts) != 2 or not _PKG.match(parts[0]) or not _MSG.match(parts[1]):
                return None                                # also wstring, time, duration
            tstr = "/".join(parts)
        if not _PKG.match(name) or any(f[2] == name for f in fields):
            return None
        fields.append((tstr, arr, name))
    return fields or [("uint8", None, "structure_needs_at_least_one_member")]


def parse_schema(schema_name: str, text: str) -> dict[str, list | None]:
    """Message definitions of a concatenated ros2msg schema, as ``mcap_ros2`` splits it.

    Parameters
    ----------
    schema_name : str
        The schema's name (``mocap4r2_msgs/msg/Markers``): the name of the first section.
    text : str
        The schema text: sections separated by ``===`` lines, later ones headed ``MSG: pkg/Name``.

    Returns
    -------
    dict
        ``name -> [(type, array suffix or None, field name), ...]`` under both the full
        name and ``pkg/Name`` (None for a section this module does not parse); nested
        types are resolved to ``pkg/Name``. ``builtin_interfaces/Time`` and ``Duration``
        default to two ``uint32`` as in ``mcap_ros2``.
    """
    defs: dict[str, list | None] = {"builtin_interfaces/Time": _TIME, "builtin_interfaces/Duration": _TIME}
    text = "\n".join(s for s in text.splitlines() if s.strip())
    cur = schema_name
    for sec in re.split(r"^={3,}$", text, flags=re.MULTILINE):
        sec = sec.strip()
        m = re.match(r"^MSG:\s+(\S+)$", sec, flags=re.MULTILINE)
        if m:
            cur = m.group(1)
            sec = re.sub(r"^MSG:\s+(\S+)$", "", sec, flags=re.MULTILINE)
        pkg = cur.split("/")[0]
        defs[cur] = defs[pkg + "/" + cur.split("/")[-1]] = _parse_fields(pkg, sec)
    return defs


def _flatten(defs: dict, tname: str, prefix: tuple, depth: int, nested: bool) -> list | None:
    """Read operations of a struct: ("p", paths, types, code, size) / ("s", path) / ("q", path, ops, min)."""
    fields = defs.get(tname)
    if fields is None or depth > _MAX_DEPTH:
        return None
    ops: list = []
    for tstr, arr, name in fields:
        path = prefix + (name,)
        if tstr in PRIMITIVES and arr is None:
            code, size = PRIMITIVES[tstr]
            if ops and ops[-1][0] == "p" and ops[-1][4] == size:       # same size: one gather
                ops[-1] = ("p", ops[-1][1] + (path,), ops[-1][2] + (tstr,), ops[-1][3] + (code,), size)
            else:
                ops.append(("p", (path,), (tstr,), (code,), size))
        elif tstr == "string" and arr is None:
            ops.append(("s", path))
        elif tstr in PRIMITIVES or tstr == "string":
            return None                                    # primitive arrays: not needed here
        elif arr is None:
            sub = _flatten(defs, tstr, path, depth + 1, nested)
            if sub is None:
                return None
            ops += sub
        elif (arr == "" or arr.startswith("<=")) and not nested:
            sub = _flatten(defs, tstr, (), depth + 1, True)
            if sub is None:
                return None
            ops.append(("q", path, sub, _min_size(sub)))
        else:
            return None                                    # fixed arrays, nested sequences
    return ops


def _min_size(ops: list) -> int:
    return sum(len(op[1]) * op[4] if op[0] == "p" else 4 for op in ops)


def _types(ops: list) -> dict[tuple, str]:
    out = {op[1]: "string" if op[0] == "s" else "sequence" for op in ops if op[0] != "p"}
    for op in ops:
        out.update(zip(op[1], op[2], strict=True) if op[0] == "p" else ())
    return out


@dataclass(frozen=True)
class MarkersLayout:
    """A compiled Markers layout: read operations and where the fields used are."""

    ops: tuple
    frame_number: str | None       # type of each, None if absent
    id_type: str | None
    index: tuple | None            # path of marker_index (or index)
    name: bool                     # marker_name present (a string)


def markers_layout(schema_name: str, text: str) -> MarkersLayout | None:
    """Compile a ``mocap4r2_msgs/msg/Markers``-like schema; None if not one handled here.

    Parameters
    ----------
    schema_name, text : str
        The MCAP schema record's name and ``ros2msg`` text.

    Returns
    -------
    MarkersLayout or None
        None where the layout is not recognised (the caller then uses ``mcap_ros2``).
    """
    try:
        defs = parse_schema(schema_name, text)
    except (re.error, ValueError):
        return None
    ops = _flatten(defs, schema_name, (), 0, False)
    if ops is None:
        return None
    top = _types(ops)
    small_int = ("char", "int8", "uint8", "byte", "int16", "uint16", "int32", "uint32")
    if top.get(("header", "stamp", "sec")) not in small_int or top.get(("header", "stamp", "nanosec")) not in small_int:
        return None
    fn = top.get(("frame_number",))
    if fn is not None and fn not in small_int + ("int64",):
        return None
    seq = [op for op in ops if op[0] == "q" and op[1] == ("markers",)]
    if not seq:
        return None
    el = _types(seq[0][2])
    xyz = tuple(el.get(("translation", a)) for a in "xyz")
    if any(t not in ("float32", "float64") for t in xyz):
        return None
    id_type = el.get(("id_type",))
    if id_type is not None and id_type not in _INTS + ("bool",):
        return None
    index = ("marker_index",) if ("marker_index",) in el else ("index",) if ("index",) in el else None
    if index is not None and el[index] not in _INTS:
        return None
    name = el.get(("marker_name",))
    if name not in (None, "string"):
        return None
    return MarkersLayout(tuple(ops), fn, id_type, index, name is not None)


# -- payloads ---------------------------------------------------------------------------------

def view(buf: np.ndarray, dtype) -> np.ndarray:
    """Read-only view of ``buf`` with one (unaligned) ``dtype`` item at every byte offset.

    ``view(buf, dt)[p]`` gathers the items starting at the byte offsets ``p`` in one step.
    """
    dtype = np.dtype(dtype)
    n = max(buf.size - dtype.itemsize + 1, 0)
    return np.ndarray((n,), dtype=dtype, buffer=buf if n else np.zeros(dtype.itemsize, np.uint8), strides=(1,))


def _struct(codes: tuple, order: str) -> np.dtype:
    return np.dtype([(f"f{i}", order + c) for i, c in enumerate(codes)])


class _Cursor:
    """The messages still being parsed: CDR origin (absolute), bound and position (relative)."""

    def __init__(self, ctx, org, end, be, msg, rel):
        self.ctx, self.org, self.end, self.be, self.msg, self.rel = ctx, org, end, be, msg, rel
        self.any_be = bool(be.any())

    def take(self, sel: np.ndarray) -> _Cursor:
        return _Cursor(self.ctx, self.org[sel], self.end[sel], self.be[sel], self.msg[sel], self.rel[sel])

    def fail(self, bad: np.ndarray, what: str | Callable[..., str]) -> None:
        if bad.any():
            j = int(np.argmax(bad))
            self.ctx.fail(int(self.msg[j]), what(j) if callable(what) else f"{what} (payload {int(self.end[j]) + 4} bytes)")

    def read(self, size: int, codes: tuple, what: str) -> list[np.ndarray]:
        """Values of ``len(codes)`` consecutive primitives of ``size`` bytes each (aligned first)."""
        n = len(codes) * size
        rel = self.rel + (-self.rel & (size - 1)) if size > 1 else self.rel
        self.fail(rel + n > self.end, f"field {what} runs past the end")
        at = self.org + rel
        self.rel = rel + n
        le = _struct(codes, "<")
        if size > 1 and self.any_be:
            vals = np.empty(at.size, dtype=le)
            vals[~self.be] = view(self.ctx.buf, le)[at[~self.be]]
            vals[self.be] = view(self.ctx.buf, _struct(codes, ">"))[at[self.be]]
        else:
            vals = view(self.ctx.buf, le)[at]
        return [vals[f] for f in le.names or ()]

    def string(self, what: str) -> tuple[np.ndarray, np.ndarray]:
        """(absolute start, length without the NUL) of a string field."""
        length = self.read(4, ("u4",), what)[0].astype(np.int64)
        self.fail(self.rel + length > self.end, lambda j: f"string {what} of length {int(length[j])} runs past the"
                  f" end of the payload ({int(self.end[j]) + 4} bytes)")
        start = self.org + self.rel
        self.rel = self.rel + length
        return start, np.where(length > 1, length - 1, 0)


class _Context:
    def __init__(self, buf, path, topic, first):
        self.buf, self.path, self.topic, self.first = buf, path, topic, first

    def fail(self, msg_index: int, what: str):
        raise FormatError(f"corrupt ROS 2 message on topic {self.topic}: {what}", self.path,
                          where=f"message {self.first + msg_index}")


def _walk(ops, cur: _Cursor, out: dict) -> None:
    """Apply read operations to all messages of ``cur``; values into ``out`` by field path."""
    for op in ops:
        kind = op[0]
        if kind == "p":
            _, paths, _types_, codes, size = op
            out.update(zip(paths, cur.read(size, codes, ".".join(paths[0])), strict=True))
        elif kind == "s":
            what = ".".join(op[1])
            start, length = cur.string(what)
            out[op[1]] = (start, length, cur.msg)
            if op[1] != ("marker_name",):          # decoded only to fail where mcap_ros2 would
                unique_strings(cur.ctx, start, length, cur.msg, what)
        else:
            _, path, sub, minsize = op
            what = ".".join(path)
            count = cur.read(4, ("u4",), what + " count")[0].astype(np.int64)
            cur.fail(cur.rel + count * minsize > cur.end, lambda j, w=what, c=count, e=cur.end:
                     f"sequence {w} count {int(c[j])} too large for the payload ({int(e[j]) + 4} bytes)")
            slots = []
            active = np.flatnonzero(count > 0)
            c = cur.take(active)
            while active.size:
                slot: dict = {"msg": c.msg}
                _walk(sub, c, slot)
                cur.rel[active] = c.rel
                slots.append(slot)
                keep = np.flatnonzero(count[active] > len(slots))
                active, c = active[keep], c.take(keep)
            out[path] = slots


def unique_strings(ctx, start: np.ndarray, length: np.ndarray, msg: np.ndarray, what: str = "string"):
    """Decode strings given by (start, length) in ``ctx.buf``: each distinct one once.

    Returns
    -------
    codes : ndarray of int64, shape (m,)
        Index of each string in ``values``.
    values : list of str
        The distinct strings (UTF-8, strict, as ``mcap_ros2`` decodes them).
    """
    m = start.size
    codes = np.zeros(m, dtype=np.int64)
    values: list[str] = []
    if m == 0:
        return codes, values
    if (length == length[0]).all():
        groups = [np.arange(m)]
    else:
        order = np.argsort(length, kind="stable")
        groups = np.split(order, np.flatnonzero(np.diff(length[order])) + 1)
    for sel in groups:
        ell = int(length[sel[0]])
        keys = view(ctx.buf, f"V{ell}")[start[sel]] if ell else np.zeros(sel.size, "V1")
        if ell == 0 or (keys == keys[0]).all():
            first, inv = np.zeros(1, np.int64), np.zeros(sel.size, np.int64)
        else:
            _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        for f in first:
            try:
                values.append(keys[f].tobytes().decode("utf-8") if ell else "")
            except UnicodeDecodeError:
                ctx.fail(int(msg[sel[f]]), f"string {what} is not valid UTF-8")
        codes[sel] = len(values) - first.size + inv.ravel()
    return codes, values


# -- Markers ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class DecodedMarkers:
    """What :func:`decode_markers` reads from N messages (in the order given).

    Attributes
    ----------
    stamp_ns : ndarray of int64, shape (N,)
        ``header.stamp`` as ``sec * 10**9 + nanosec``, ns.
    frame : ndarray of int64, shape (N,), or None
        ``frame_number`` (None if the layout has none).
    names : tuple of str, length m
        Marker names in order of first appearance (message, then position in it).
    xyz_m : ndarray, shape (N, m, 3)
        ``translation`` of each marker, NaN where a message lacks it; the first of
        several markers of the same name in one message wins.
    """

    stamp_ns: np.ndarray
    frame: np.ndarray | None
    names: tuple[str, ...]
    xyz_m: np.ndarray


def decode_markers(buf: np.ndarray, start: np.ndarray, size: np.ndarray, layout: MarkersLayout, *,
                   path: str | None = None, topic: str = "", first: int = 0) -> DecodedMarkers:
    """Decode N CDR ``Markers`` payloads at once.

    Parameters
    ----------
    buf : ndarray of uint8
        The payloads (and anything else between them).
    start, size : ndarray of int64, shape (N,)
        Offset in ``buf`` and length of each payload, bytes.
    layout : MarkersLayout
        From :func:`markers_layout` on the file's schema.
    path, topic : str
        Named in errors.
    first : int
        Number of the first message (errors say ``message first + i``).

    Returns
    -------
    DecodedMarkers

    Raises
    ------
    FormatError
        A corrupt payload (too short, a string or sequence running past its end, a
        count too large, invalid UTF-8): one line naming the file and ``message i``
        (0-based, in the order given, from ``first``).
    Unsupported
        An encapsulation other than plain CDR (``00 00`` / ``00 01``).
    """
    ctx = _Context(buf, path, topic, first)
    start = np.asarray(start, dtype=np.int64)
    size = np.asarray(size, dtype=np.int64)
    n = start.size
    if n and (start.min() < 0 or (start + size).max() > buf.size):
        raise ValueError("payloads outside the buffer")
    msg = np.arange(n, dtype=np.int64)
    short = size < 4
    if short.any():
        j = int(np.argmax(short))
        ctx.fail(j, f"payload of {int(size[j])} bytes has no CDR header")
    kind = view(buf, ">u2")[start]
    odd = kind > 1
    if odd.any():
        j = int(np.argmax(odd))
        raise Unsupported(f"message {first + j}: encapsulation 0x{int(kind[j]):04x} is not plain CDR")
    cur = _Cursor(ctx, start + 4, size - 4, kind == 0, msg, np.zeros(n, dtype=np.int64))
    out: dict = {}
    _walk(layout.ops, cur, out)
    stamp = out[("header", "stamp", "sec")].astype(np.int64) * 1_000_000_000 + \
        out[("header", "stamp", "nanosec")].astype(np.int64)
    frame = out[("frame_number",)].astype(np.int64) if layout.frame_number else None
    names, xyz = _assemble(ctx, layout, out[("markers",)], n)
    return DecodedMarkers(stamp, frame, names, xyz)


def _labels(ctx, layout: MarkersLayout, slot: dict, label_of: dict) -> np.ndarray:
    """Label (index into ``label_of``) of each marker of one position in the messages."""
    m = slot["msg"].size
    use_index = np.ones(m, dtype=bool)
    lab = np.empty(m, dtype=np.int64)
    if layout.name:
        st, ln, mg = slot[("marker_name",)]
        codes, vals = unique_strings(ctx, st, ln, mg, "marker_name")   # all decoded, as mcap_ros2 does
        use_index = ln == 0
    if layout.id_type is not None:
        v = slot[("id_type",)]
        use_index = use_index | ((v != 0) if layout.id_type == "bool" else (v == 1))
    if layout.name and not use_index.all():
        used, inv = np.unique(codes[~use_index], return_inverse=True)
        ids = np.array([label_of.setdefault(vals[c], len(label_of)) for c in used], dtype=np.int64)
        lab[~use_index] = ids[inv.ravel()]
    if use_index.any():
        if layout.index is not None:
            u, inv = np.unique(slot[layout.index][use_index], return_inverse=True)
            texts = [f"marker_{int(x)}" for x in u]
        else:
            texts, inv = ["marker"], np.zeros(int(use_index.sum()), dtype=np.int64)
        ids = np.array([label_of.setdefault(t, len(label_of)) for t in texts], dtype=np.int64)
        lab[use_index] = ids[inv.ravel()]
    return lab


def _assemble(ctx, layout: MarkersLayout, slots: list, n: int) -> tuple[tuple[str, ...], np.ndarray]:
    label_of: dict[str, int] = {}
    labs = [_labels(ctx, layout, slot, label_of) for slot in slots]
    g, s_count = len(label_of), max(len(slots), 1)
    first = np.full(g, np.iinfo(np.int64).max, dtype=np.int64)
    for s, (slot, lab) in enumerate(zip(slots, labs, strict=True)):
        runs = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])      # first occurrences are run starts
        u, fi = np.unique(lab[runs], return_index=True)
        first[u] = np.minimum(first[u], slot["msg"][runs[fi]] * s_count + s)
    order = np.argsort(first, kind="stable")
    col = np.empty(g, dtype=np.int64)
    col[order] = np.arange(g)
    names = [""] * g
    for text, i in label_of.items():
        names[col[i]] = text
    xyz = np.full((n, g, 3), np.nan)
    for slot, lab in zip(slots[::-1], labs[::-1], strict=True):     # earlier positions written last: win
        xyz[slot["msg"], col[lab]] = np.stack([slot[("translation", a)] for a in "xyz"], axis=1)
    return tuple(names), xyz


def merge(parts: list[DecodedMarkers]) -> DecodedMarkers:
    """Concatenate consecutive batches (names: in order of first appearance over all)."""
    if len(parts) == 1:
        return parts[0]
    col: dict[str, int] = {}
    for p in parts:
        for name in p.names:
            col.setdefault(name, len(col))
    n = sum(p.stamp_ns.size for p in parts)
    xyz = np.full((n, len(col), 3), np.nan)
    row = 0
    for p in parts:
        xyz[row:row + p.stamp_ns.size, [col[name] for name in p.names]] = p.xyz_m
        row += p.stamp_ns.size
    frame = None if parts[0].frame is None else np.concatenate([p.frame for p in parts])
    return DecodedMarkers(np.concatenate([p.stamp_ns for p in parts]), frame, tuple(col), xyz)
