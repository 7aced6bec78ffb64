"""The machinery the raw-log readers share: file checks, length units, header lines and
typed CSV data blocks.

Text data blocks are parsed by :func:`read_csv_block` with :mod:`pyarrow.csv`
(typed float64, only the columns wanted; a large block in parts of whole lines, one per CPU,
on as many threads); the column layout comes from
the header lines, parsed in Python by each reader (a handful of lines, never the data).
When pyarrow rejects a block, the block is parsed again single-threaded, which makes
pyarrow name the row, and the error becomes a :class:`~samara_cli.errors.FormatError`
naming the file line.

Every reader imports this module; the dispatcher (:mod:`samara_cli.formats.detect`)
imports the readers. Nothing here imports a reader.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from samara_cli.errors import FormatError, InputError

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

#: UTF-8 byte-order mark (skipped at the start of text files)
BOM = b"\xef\xbb\xbf"
#: Vicon section titles (a title alone on its line starts a section)
VICON_SECTIONS = ("Trajectories", "Devices", "Joints", "Segments", "Model Outputs", "Objects", "Events")


def check_file(path: str) -> int:
    """Raise the one-line error for a missing, unreadable or empty file; return its size."""
    if not os.path.exists(path):
        raise InputError("file not found", path)
    if os.path.isdir(path):
        raise InputError("is a directory, expected a marker log", path)
    try:
        size = os.path.getsize(path)
        with open(path, "rb"):
            pass
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror})", path) from None
    if size == 0:
        raise FormatError("empty file", path)
    return size


# -- length units ----------------------------------------------------------------

_LENGTH_UNITS = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "mm": 1e-3, "millimeter": 1e-3, "millimeters": 1e-3, "millimetre": 1e-3, "millimetres": 1e-3,
    "cm": 1e-2, "centimeter": 1e-2, "centimeters": 1e-2, "centimetre": 1e-2, "centimetres": 1e-2,
    "in": 0.0254, "inch": 0.0254, "inches": 0.0254,
    "ft": 0.3048, "foot": 0.3048, "feet": 0.3048,
}


def length_scale(unit: str | None, path: str, where: str | None = None, what: str = "length unit") -> tuple[float, str]:
    """Metres per ``unit`` and the unit's short name (``"mm"``...).

    Raises FormatError naming the file and place when the unit is missing or unknown.
    """
    u = (unit or "").strip().strip('"').strip()
    if not u:
        raise FormatError(f"units missing: no {what} stated", path, where)
    scale = _LENGTH_UNITS.get(u.lower())
    if scale is None:
        raise FormatError(f"unknown {what} {u!r} (expected mm, cm, m, in or ft)", path, where)
    short = {1.0: "m", 1e-3: "mm", 1e-2: "cm", 0.0254: "in", 0.3048: "ft"}[scale]
    return scale, short


def parse_number(text: str | None) -> float | None:
    """A float from header text, None when absent or not a number."""
    try:
        v = float(str(text).strip().strip('"'))
    except (TypeError, ValueError):
        return None
    return v if v == v and abs(v) != float("inf") else None


def usable_rate(value: float | None) -> float | None:
    """``value`` as a frame rate, Hz, when it is one (finite and positive), else None: a stated
    rate of 0, -500 or NaN is no rate (the clock then comes from the time column or the frame
    counter)."""
    if value is None:
        return None
    v = float(value)
    return v if v == v and abs(v) != float("inf") and v > 0 else None


def header_rate(stated: Sequence[tuple[str, str | None]]) -> tuple[float | None, list[str]]:
    """The first of a header's stated frame rates, as (key, text) pairs in order of preference,
    that is a rate (a finite positive number), Hz, or None; and a warning for every one stated
    that is not (a DataRate of -500 or 0 is no rate: the clock then comes from the time column)."""
    rate: float | None = None
    said: list[str] = []
    for key, text in stated:
        if text is None or not str(text).strip().strip('"'):
            continue
        v = usable_rate(parse_number(text))
        if v is None:
            said.append(f"the header's {key} {str(text).strip()!r} is not a frame rate: ignored")
        elif rate is None:
            rate = v
    return rate, said


# -- text files: header lines and typed data blocks -----------------------------

@dataclass
class TextFile:
    """A memory-mapped text file: header lines decoded in Python, data blocks via pyarrow.

    ``lines(k)`` are the first ``k`` lines; ``line_start[i]`` is the byte offset where
    line ``i`` (0-based) starts. Line numbers in errors are 1-based.
    """

    path: str
    size: int

    def __post_init__(self) -> None:
        import pyarrow as pa

        self._file = pa.memory_map(self.path, "r")
        self.buffer = self._file.read_buffer()
        self.view = memoryview(self.buffer).cast("B")
        self.bom = 3 if bytes(self.view[:3]) == BOM else 0

    def head_lines(self, max_lines: int, start: int = 0, max_bytes: int = 1 << 24) -> list[tuple[int, str]]:
        """Up to ``max_lines`` lines from byte ``start``: (byte offset of the line, text)."""
        out: list[tuple[int, str]] = []
        pos = max(start, self.bom)
        chunk = bytes(self.view[pos:min(self.size, pos + max_bytes)])
        i = 0
        while len(out) < max_lines and i < len(chunk):
            j = chunk.find(b"\n", i)
            end = len(chunk) if j < 0 else j
            out.append((pos + i, chunk[i:end].rstrip(b"\r").decode("utf-8", errors="replace")))
            if j < 0:
                break
            i = j + 1
        return out

    def line_number_at(self, offset: int) -> int:
        """1-based number of the line that holds byte ``offset``."""
        return bytes(self.view[:offset]).count(b"\n") + 1

    def data_end(self, start: int, end: int | None = None) -> int:
        """``end`` (default EOF) with trailing blank lines and whitespace removed."""
        e = self.size if end is None else end
        while True:
            while e > start and self.view[e - 1] in b"\r\n":
                e -= 1
            # a last line of only spaces/tabs is blank too (but a trailing tab after data is a cell)
            tail = bytes(self.view[max(start, e - 256):e])
            nl = tail.rfind(b"\n")
            last = tail[nl + 1:]
            if e > start and last and not last.strip(b" \t") and (nl >= 0 or e - len(last) == start):
                e -= len(last)
                continue
            return e

    def close(self) -> None:
        """Release the map (arrays already returned are copies and stay valid)."""
        try:
            self.view.release()
        except (BufferError, ValueError):  # pragma: no cover - an exported slice still alive
            pass
        self._file.close()


def csv_head(tf: TextFile) -> tuple[list[str], str, int, int]:
    """The header of a one-header-line delimited text file: its cells (BOM removed), the
    delimiter (the most frequent of ``,`` ``;`` tab in it), the byte offset where the data
    starts and the number of fields of the first data row (at least the header's)."""
    lines = tf.head_lines(2)
    header_line = lines[0][1].lstrip("\ufeff") if lines else ""
    delim = max((",", ";", "\t"), key=header_line.count)
    headers = split_cells(header_line, delim)
    if len(lines) > 1:
        return headers, delim, lines[1][0], max(len(headers), count_fields(lines[1][1], delim))
    return headers, delim, tf.size, len(headers)


def split_cells(line: str, delimiter: str) -> list[str]:
    """Cells of one header line (quotes honoured), whitespace stripped."""
    if not line:
        return []
    try:
        cells = next(csv.reader([line], delimiter=delimiter))
    except (csv.Error, StopIteration):     # stray CR/NUL or a broken quote: split plainly
        cells = line.split(delimiter)
    return [c.strip() for c in cells]


def count_fields(line: str, delimiter: str) -> int:
    return len(split_cells(line, delimiter)) if '"' in line else line.count(delimiter) + 1


#: data blocks of at least twice this many bytes are parsed in parts of at least this size on
#: several threads (:func:`_parse_parts`): one part per CPU (:func:`samara_cli.parallel.part_workers`), or ``PARTS``
#: parts when set
SPLIT_BYTES = 8 << 20
PARTS: int | None = None

_ROW = re.compile(r"Row #(\d+)")
_COL = re.compile(r"In CSV column #(\d+)")
_COUNT = re.compile(r"Expected (\d+) columns, got (\d+)")
_VALUE = re.compile(r"invalid value '([^']*)'")


def read_csv_block(tf: TextFile, start: int, end: int, first_line: int, n_fields: int,
                   columns: dict[int, str], delimiter: str = ",", decimal_point: str = ".",
                   last_line_hint: bool = True) -> ArrowColumns:
    """Parse the data rows in bytes ``[start, end)`` of ``tf`` as float64 columns.

    Parameters
    ----------
    tf : TextFile
    start, end : int
        Byte range of the data rows (``end`` excluding trailing blank lines).
    first_line : int
        1-based file line number of the row at ``start`` (for error messages).
    n_fields : int
        Cells per row.
    columns : dict
        Field index -> label used in errors (``"tip.X"``); only these are converted.
    delimiter, decimal_point : str

    Returns
    -------
    ArrowColumns
        Field index -> float64 values, NaN where the cell is blank (converted on first access).
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    if end <= start:
        raise FormatError("no data rows (header only)", tf.path, f"line {first_line}")
    names = [f"c{i}" for i in range(n_fields)]
    wanted = sorted(i for i in columns if i < n_fields)
    include = [names[i] for i in wanted]
    types = {n: pa.float64() for n in include}

    def parse_part(a: int, b: int, threads: bool = False) -> Any:
        return pacsv.read_csv(
            pa.BufferReader(tf.buffer.slice(a, b - a)),
            read_options=pacsv.ReadOptions(column_names=names, use_threads=threads, block_size=1 << 22),
            parse_options=pacsv.ParseOptions(delimiter=delimiter, ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(column_types=types, include_columns=include,
                                                 decimal_point=decimal_point, quoted_strings_can_be_null=True),
        )

    def parse(threads: bool) -> Any:
        return parse_part(start, end, threads)

    try:
        table = _parse_parts(tf, start, end, parse_part) if end - start >= 2 * SPLIT_BYTES else None
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        table = None                      # the whole block again: it fails, or reads, as before
    try:
        if table is None:
            table = parse(True)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        try:
            parse(False)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
            raise _csv_error(e, tf, first_line, start, end, columns) from None
        raise FormatError("the CSV data cannot be parsed", tf.path) from None  # pragma: no cover
    return ArrowColumns(table, dict(zip(wanted, include, strict=True)))


def split_points(view: memoryview, start: int, end: int, parts: int) -> list[int]:
    """Byte offsets that cut ``[start, end)`` into up to ``parts`` runs of whole lines: each
    inner cut is just after the first ``\n`` at or past an equal share (a cut that would leave
    a part empty is dropped). Returns ``[start, ..., end]``."""
    cuts = [start]
    for i in range(1, parts):
        at = start + (end - start) * i // parts
        if at <= cuts[-1]:
            continue
        nl = bytes(view[at:min(end, at + (1 << 20))]).find(b"\n")   # a row is far shorter than 1 MiB
        if nl < 0 or at + nl + 1 >= end:
            break
        cuts.append(at + nl + 1)
    cuts.append(end)
    return cuts


def _parse_parts(tf: TextFile, start: int, end: int, parse_part: Callable[..., Any]) -> Any:
    """The data block parsed in parts of whole lines (:func:`split_points`), one per usable CPU,
    each single-threaded on its own thread (pyarrow releases the GIL), and the parts' tables
    concatenated (their chunks in file order): the same columns, cell for cell, as one parse
    of the block. Raises pyarrow's error of any part (the caller then parses the whole block
    again: the error names the file's line).

    One pyarrow parse runs on Arrow's CPU pool, whose size follows ``OMP_NUM_THREADS`` -- 1 in
    every ``samara`` process (:func:`samara_cli.parallel.part_workers`) -- and its threads share a serial block
    splitter (~1.4x the CPU of one thread where it has two). Measured on 2 cores (load 1.9-2.7),
    ``read_marker_log`` with ``OMP_NUM_THREADS=1``: a 20-minute 500 Hz Motive CSV (73 MB,
    ``benchmarks/bench_ingest.py``) 0.22 s against 0.33 s in one parse; the one-hour CSV
    (230 MB) 0.43 s best, 0.86 s median of 8, against 0.76 and 1.08 s, at the same CPU time.
    """
    import pyarrow as pa

    # (the CPUs by :func:`samara_cli.parallel.part_workers`, not ``pyarrow.cpu_count()``: that
    # follows ``OMP_NUM_THREADS``, which ``samara`` sets to 1 for BLAS, :func:`samara_cli.cli.main`)
    from samara_cli.parallel import part_workers

    cuts = split_points(tf.view, start, end, min(PARTS or part_workers(), max(1, (end - start) // SPLIT_BYTES)))
    if len(cuts) == 2:                    # one CPU, or no line break to cut at
        return parse_part(start, end, True)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=len(cuts) - 2, thread_name_prefix="samara-csv") as ex:
        rest = [ex.submit(parse_part, a, b) for a, b in zip(cuts[1:-1], cuts[2:], strict=True)]
        tables = [parse_part(cuts[0], cuts[1])] + [f.result() for f in rest]
    return pa.concat_tables(tables)


def float_values(chunk: Any, copy: bool = True) -> np.ndarray:
    """A float64 pyarrow array as a numpy array, nulls as NaN, read from its buffers.

    The same values as ``chunk.to_numpy(zero_copy_only=False)``, without pyarrow's pandas
    shim (its first use imports pandas: 0.2-0.7 s of a ``samara ingest``). ``copy=False``
    returns a read-only view of the Arrow buffer when there are no nulls.
    """
    import numpy as np

    n, off = len(chunk), chunk.offset
    bufs = chunk.buffers()
    if n == 0 or bufs[1] is None:
        return np.full(n, np.nan) if n else np.zeros(0)
    vals = np.frombuffer(bufs[1], dtype=np.float64, count=n, offset=8 * off)
    if chunk.null_count == 0:
        return vals.copy() if copy else vals
    vals = vals.copy()
    valid = np.unpackbits(np.frombuffer(bufs[0], dtype=np.uint8), bitorder="little")[off:off + n]
    vals[valid == 0] = np.nan
    return vals


class ArrowColumns(dict[int, "np.ndarray"]):
    """Field index -> float64 ndarray (NaN where blank), converted from the parsed pyarrow
    table on first access; :func:`positions_from` reads the chunks directly instead."""

    def __init__(self, table: Any, names: dict[int, str]) -> None:
        super().__init__()
        self._table, self._names = table, names
        self.n_rows = table.num_rows

    def __contains__(self, i: object) -> bool:
        return i in self._names

    def __missing__(self, i: int) -> np.ndarray:
        import numpy as np

        if i not in self._names:
            raise KeyError(i)
        parts = [float_values(c) for c in self._table.column(self._names[i]).chunks]   # null -> NaN
        arr = np.concatenate(parts) if parts else np.zeros(0)
        self[i] = arr
        return arr

    def get(self, i: int, default: Any = None) -> Any:
        return self[i] if i in self._names else default

    def chunks(self, i: int) -> list[Any]:
        """The column's pyarrow chunks (not converted)."""
        return self._table.column(self._names[i]).chunks


def _csv_error(e: Exception, tf: TextFile, first_line: int, start: int, end: int, columns: dict[int, str]) -> FormatError:
    msg = " ".join(str(e).split())
    m = _ROW.search(msg)
    line = first_line + int(m.group(1)) - 1 if m else None
    where = f"line {line}" if line else None
    c = _COUNT.search(msg)
    if c:
        want, got = int(c.group(1)), int(c.group(2))
        last = first_line + bytes(tf.view[start:end]).count(b"\n")
        if got < want and line is not None and line == last:
            return FormatError(f"truncated last row ({got} of {want} cells)", tf.path, where)
        if got == 1 and msg.endswith("got 1:"):
            return FormatError(f"blank line inside the data (expected {want} cells)", tf.path, where)
        return FormatError(f"row has {got} cells, expected {want}", tf.path, where)
    col = _COL.search(msg)
    v = _VALUE.search(msg)
    if col and v:
        idx = int(col.group(1))
        label = columns.get(idx, f"column {idx + 1}")
        return FormatError(f"non-numeric cell {v.group(1)[:40]!r} in column {label}", tf.path, where)
    return FormatError(f"cannot parse the data ({msg[:160]})", tf.path, where)


def first_bad(mask: np.ndarray) -> int:
    """Index of the first True in ``mask`` (caller knows there is one)."""
    import numpy as np

    return int(np.flatnonzero(mask)[0])


def frames_from(values: np.ndarray, path: str, first_line: int, label: str = "Frame") -> np.ndarray:
    """Frame-number column as int64: every cell present and integral, else FormatError with the line."""
    import numpy as np

    bad = ~np.isfinite(values)
    if bad.any():
        i = first_bad(bad)
        raise FormatError(f"{label} number missing", path, f"line {first_line + i}")
    frac = values != np.round(values)
    if frac.any():
        i = first_bad(frac)
        raise FormatError(f"{label} number {values[i]!r} is not an integer", path, f"line {first_line + i}")
    if np.abs(values).max() > 2**53:
        i = first_bad(np.abs(values) > 2**53)
        raise FormatError(f"{label} number {values[i]!r} is out of range", path, f"line {first_line + i}")
    return values.astype(np.int64)


def times_from(values: np.ndarray, path: str, first_line: int, label: str = "Time") -> np.ndarray:
    """Time column: every cell present and finite, else FormatError with the line."""
    import numpy as np

    bad = ~np.isfinite(values)
    if bad.any():
        i = first_bad(bad)
        raise FormatError(f"{label} missing or not finite", path, f"line {first_line + i}")
    return values


def positions_from(cols: dict[int, np.ndarray], index: Iterable[tuple[int, int, int]], n: int,
                   scales: Iterable[float], path: str, first_line: int, names: list[str]) -> np.ndarray:
    """Stack marker columns into an (n, m, 3) array in metres; infinite cells are an error.

    The array is a view of (m, 3, n) memory, so that ``xyz[:, j, k]`` is contiguous."""
    import numpy as np

    index = list(index)
    scales = list(scales)
    # stored marker-major, (m, 3, n): each coordinate column is contiguous for the stages after
    xyz = np.empty((len(index), 3, n), dtype=np.float64).transpose(2, 0, 1)
    for j, (cols_j, s) in enumerate(zip(index, scales, strict=True)):
        for k, ci in enumerate(cols_j):
            if ci not in cols:
                raise FormatError(f"marker {names[j]!r} has no data column", path)
            if isinstance(cols, ArrowColumns) and not dict.__contains__(cols, ci):
                parts = [float_values(c, copy=False) for c in cols.chunks(ci)]   # zero-copy without nulls
            else:
                parts = [cols[ci]]
            off = 0
            for col in parts:
                # fmax/fmin skip NaN: two reductions find an infinite cell without a temporary array
                if col.size and (np.fmax.reduce(col) == np.inf or np.fmin.reduce(col) == -np.inf):
                    r = off + int(np.flatnonzero(np.isinf(col))[0])
                    raise FormatError(f"infinite coordinate (marker {names[j]!r})", path, f"line {first_line + r}")
                np.multiply(col, s, out=xyz[off:off + col.size, j, k])
                off += col.size
    return xyz
