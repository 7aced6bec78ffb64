"""Fuzzing the stages' inputs (issue 9): every artifact type (markers, pose, kinematics,
revolutions and trim tables, as Parquet and as MCAP) and the vehicle.toml / model.toml files,
mutated by hypothesis, then read by the stage that takes them, through the CLI in-process.

Mutations: of the bytes (truncate, flip bytes, delete / duplicate / zero a range, insert
garbage), of the table (drop, rename or retype a column, NaN / inf / huge values in a range,
rows dropped, repeated, shuffled or reversed, the provenance's stage or summary changed) and of
the TOML (lines deleted or duplicated, a value replaced by another type or an implausible
number, a key deleted, renamed or added).

Every outcome is exit 0 with a readable output file, or exit 1 with exactly one stderr line
``samara: error: ...`` and no output; never a traceback, never exit 3 ("internal error"), never a
Python warning, never a file left behind (output or temporary). And a bit flipped in the values
of an artifact is an error, never other numbers (page / chunk CRCs). Raw marker formats are fuzzed by
tests/test_formats_fuzz.py. Deterministic (derandomize) and bounded: SAMARA_FUZZ_EXAMPLES sets
the examples per property (default 80: the whole file takes ~30 s).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import shutil
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from samara_cli.artifacts import read_table, write_table
from samara_cli.cli import main
from samara_cli.sysid import DEFAULT_MODEL_PATH
from samara_cli.table import Table

VALID = Path(__file__).resolve().parent / "bad_inputs" / "corpus" / "valid"
N_EXAMPLES = int(os.environ.get("SAMARA_FUZZ_EXAMPLES", "80"))
FUZZ = settings(max_examples=N_EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: artifact -> (the stage command that reads it, its extra arguments, output extension)
READER = {
    "markers": ("pose", ["--vehicle", str(VALID / "vehicle.toml")], None),
    "pose": ("velocity", [], None),
    "kinematics": ("flap", [], None),
    "revolutions": ("trim", [], None),
    "trim": ("sysid", [], ".json"),
}
STAGES = ("markers", "ingest", "pose", "kinematics", "velocity", "revolutions", "flap", "trim", "sysid", "table")

TABLES = {name: read_table(VALID / f"{name}.parquet") for name in READER}


def _artifact_bytes(name: str, ext: str) -> bytes:
    if ext == ".parquet":
        return (VALID / f"{name}.parquet").read_bytes()
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, name + ext)
        write_table(TABLES[name], p)
        return Path(p).read_bytes()


BYTES = {(name, ext): _artifact_bytes(name, ext) for name in READER for ext in (".parquet", ".mcap")}
#: the default model as sysid ships it today (its options and [outputs] included)
TOML_TEXT = {"vehicle": (VALID / "vehicle.toml").read_text(encoding="utf-8"),
             "model": Path(DEFAULT_MODEL_PATH).read_text(encoding="utf-8")}


# -- running a stage ------------------------------------------------------------------------------

def run(argv: list[str], folder: str, output: str) -> str:
    """Run samara in-process in ``folder``; check the outcome contract; return "ok" or "error"."""
    before = set(os.listdir(folder))
    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    main(argv)
                    code = 0
                except SystemExit as e:
                    code = e.code if isinstance(e.code, int) else 1
    finally:
        os.chdir(cwd)
    text = err.getvalue()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    leaked = [f"{w.category.__name__}: {w.message} ({os.path.basename(w.filename)}:{w.lineno})" for w in caught]
    after = set(os.listdir(folder))
    assert "Traceback" not in text, text
    assert code in (0, 1), f"exit {code}: {text}"
    assert not leaked, f"Python warnings reached the user: {leaked}"
    if code == 1:
        assert len(lines) == 1 and lines[0].startswith("samara: error: "), text
        assert after == before, f"left behind: {sorted(after - before)}"
        return "error"
    assert all(ln.startswith("samara: ") for ln in lines), text
    assert after == before | {output}, f"files: {sorted(after - before)}"
    p = os.path.join(folder, output)
    if output.endswith(".json"):
        with open(p, encoding="utf-8") as f:
            json.load(f)
    else:
        read_table(p)
    os.unlink(p)
    return "ok"


@contextlib.contextmanager
def folder():
    d = tempfile.mkdtemp(prefix="samara-fuzz-")
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


# -- byte mutations -------------------------------------------------------------------------------

@st.composite
def mutated_bytes(draw, data: bytes) -> bytes:
    n = len(data)
    kind = draw(st.sampled_from(["truncate", "flip", "delete", "duplicate", "zero", "insert"]))
    # positions near the ends (headers, footers, Parquet/MCAP summaries) as often as in the middle
    pos = st.one_of(st.integers(0, n), st.integers(max(0, n - 256), n), st.integers(0, min(n, 256)))
    if kind == "truncate":
        return data[: draw(pos)]
    b = bytearray(data)
    if kind == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = min(draw(pos), n - 1)
            b[i] = draw(st.integers(0, 255)) if draw(st.booleans()) else b[i] ^ (1 << draw(st.integers(0, 7)))
        return bytes(b)
    a = draw(pos)
    length = draw(st.integers(1, 512))
    if kind == "delete":
        del b[a:a + length]
    elif kind == "duplicate":
        b[a:a] = b[a:a + length]
    elif kind == "zero":
        b[a:a + length] = bytes(len(b[a:a + length]))
    else:
        b[a:a] = draw(st.binary(min_size=1, max_size=64))
    return bytes(b)


# -- table mutations ------------------------------------------------------------------------------

_FLOATS = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 1e-300, 1e9, -1.0]
_INTS = [0, -1, 1, 2**62, -(2**62), 7]
_JSON = st.recursive(st.none() | st.booleans() | st.integers(-10, 10) | st.floats(allow_nan=False)
                     | st.text(max_size=6), lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c,
                                                                                                  max_size=3),
                     max_leaves=6)


@st.composite
def mutated_table(draw, table: Table) -> Table:
    cols = {k: np.array(v) for k, v in table.columns.items()}
    units = dict(table.units)
    meta = json.loads(json.dumps(table.meta))
    for _ in range(draw(st.integers(1, 3))):
        names = list(cols)
        n = len(next(iter(cols.values()))) if cols else 0
        kind = draw(st.sampled_from(["drop", "rename", "retype", "values", "values", "rows", "rows", "meta",
                                     "summary", "units"]))
        if not names:
            break
        name = draw(st.sampled_from(names))
        if kind == "drop":
            del cols[name]
        elif kind == "rename":
            new = draw(st.sampled_from(names + ["t", "x", "valid", "segment", "theta0", "d_theta0", "", "z.y"]))
            col = cols.pop(name)
            cols[new] = col
            units[new] = units.get(name, "")
        elif kind == "retype":
            c = cols[name]
            if c.dtype.kind == "f":
                cols[name] = np.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0).round().clip(-2**62, 2**62).astype(
                    np.int64)
            elif c.dtype.kind == "b":
                cols[name] = c.astype(draw(st.sampled_from([np.int64, np.float64])))
            else:
                cols[name] = c.astype(draw(st.sampled_from([np.float64, np.bool_])))
        elif kind == "values" and n:
            a = draw(st.integers(0, n - 1))
            b = draw(st.integers(a + 1, n))
            c = cols[name].copy()
            if c.dtype.kind == "f":
                c[a:b] = draw(st.sampled_from(_FLOATS))
            elif c.dtype.kind == "b":
                c[a:b] = draw(st.booleans())
            else:
                c[a:b] = draw(st.sampled_from(_INTS))
            cols[name] = c
        elif kind == "rows":
            how = draw(st.sampled_from(["head", "tail", "reverse", "shuffle", "repeat", "sample"]))
            k = draw(st.integers(0, n))
            if how == "head":
                idx = np.arange(k)
            elif how == "tail":
                idx = np.arange(n - k, n)
            elif how == "reverse":
                idx = np.arange(n)[::-1]
            elif how == "shuffle":
                idx = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).permutation(n)
            elif how == "repeat":
                idx = np.sort(np.concatenate([np.arange(n), np.arange(min(k, n))]))
            else:
                idx = np.sort(np.random.default_rng(draw(st.integers(0, 2**32 - 1))).choice(n, k, replace=False))
            cols = {c: v[idx] for c, v in cols.items()}
        elif kind == "meta":
            key = draw(st.sampled_from(["stage", "parameters", "summary", "inputs", "versions"]))
            if draw(st.booleans()):
                meta.pop(key, None)
            else:
                meta[key] = draw(st.sampled_from(STAGES) | _JSON) if key == "stage" else draw(_JSON)
        elif kind == "summary":
            summary = meta.setdefault("summary", {})
            if isinstance(summary, dict) and summary:
                key = draw(st.sampled_from(sorted(summary)))
                summary[key] = draw(_JSON)
        elif kind == "units":
            units[name] = draw(st.sampled_from(["", "mm", "deg", "s", "rad", "m/s", "furlong"]))
    return Table(cols, units, meta)


# -- TOML mutations -------------------------------------------------------------------------------

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dump_toml(doc: dict, prefix: str = "") -> str:
    """A minimal TOML writer (tables, scalars, arrays, inline tables) for the mutated documents."""
    scalars = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    out = ([f"[{prefix}]"] if prefix and (scalars or not any(isinstance(v, dict) for v in doc.values())) else [])
    out += scalars
    for k, v in doc.items():
        if isinstance(v, dict):
            out.append(dump_toml(v, f"{prefix}.{_key(k)}" if prefix else _key(k)))
    return "\n".join(out) + "\n"


def _paths(doc: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in doc.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out += _paths(v, prefix + (k,))
    return out


_TOML_VALUES = st.one_of(
    st.integers(-(2**63), 2**63 - 1), st.sampled_from(_FLOATS + [1000.0, 85.0, 1e-12, 0.5]),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.text(max_size=8),
    st.sampled_from(["u", "w", "omega", "theta0", "t", "d_u", "root", "auto", "cw", "ccw"]),
    st.lists(st.floats(-3, 3) | st.integers(-3000, 3000), max_size=4), st.lists(st.text(max_size=5), max_size=3),
    st.just({}), st.dictionaries(st.sampled_from(["x", "u", "regressor", "value", "scale"]),
                                 st.floats(-2, 2) | st.text(max_size=4), max_size=2))


@st.composite
def mutated_toml(draw, text: str) -> bytes:
    doc = tomllib.loads(text)
    kind = draw(st.sampled_from(["value", "value", "value", "delete", "rename", "add", "lines", "bytes"]))
    if kind == "bytes":
        return draw(mutated_bytes(text.encode()))
    if kind == "lines":
        lines = text.splitlines()
        i = draw(st.integers(0, len(lines) - 1))
        how = draw(st.sampled_from(["delete", "duplicate", "swap"]))
        if how == "delete":
            del lines[i]
        elif how == "duplicate":
            lines.insert(i, lines[i])
        else:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        return ("\n".join(lines) + "\n").encode()
    for _ in range(draw(st.integers(1, 2))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        last = path[-1]
        if kind == "value":
            parent[last] = draw(_TOML_VALUES)
        elif kind == "delete":
            del parent[last]
        elif kind == "rename":
            parent[draw(st.sampled_from(["x", "tip", "nose", "theta0", "u", "Omega", "bias", "terms"]))] = \
                parent.pop(last)
        else:
            target = parent[last] if isinstance(parent[last], dict) else parent
            target[draw(st.sampled_from(["extra", "name", "bias", "spin", "mass", "z", "candidates"]))] = \
                draw(_TOML_VALUES)
    return dump_toml(doc).encode()


def test_toml_writer_round_trips():
    for text in TOML_TEXT.values():
        doc = tomllib.loads(text)
        assert tomllib.loads(dump_toml(doc)) == doc


# -- the properties -------------------------------------------------------------------------------

def _stage_on(name: str, data: bytes, ext: str, out_ext: str) -> str:
    stage, extra, fixed = READER[name]
    output = "out" + (fixed or out_ext)
    with folder() as d:
        Path(d, "in" + ext).write_bytes(data)
        return run([stage, "in" + ext, *extra, "-o", output], d, output)


def _table_bytes(table: Table, ext: str) -> bytes:
    with tempfile.TemporaryDirectory() as d, np.errstate(all="ignore"):
        p = os.path.join(d, "t" + ext)
        write_table(table, p)
        return Path(p).read_bytes()


@pytest.mark.parametrize("name", list(READER))
@pytest.mark.parametrize("ext", [".parquet", ".mcap"])
def test_valid_bases_pass(name, ext):
    assert _stage_on(name, BYTES[(name, ext)], ext, ".parquet") == "ok"


@pytest.mark.parametrize("name", list(READER))
@pytest.mark.parametrize("ext", [".parquet", ".mcap"])
@FUZZ
@given(data=st.data())
def test_mutated_artifact_bytes(name, ext, data):
    blob = data.draw(mutated_bytes(BYTES[(name, ext)]), label="bytes")
    event(_stage_on(name, blob, ext, data.draw(st.sampled_from([".parquet", ".mcap"]), label="output")))


@pytest.mark.parametrize("name", list(READER))
@FUZZ
@given(data=st.data())
def test_mutated_artifact_table(name, data):
    table = data.draw(mutated_table(TABLES[name]), label="table")
    ext = data.draw(st.sampled_from([".parquet", ".mcap"]), label="input")
    event(_stage_on(name, _table_bytes(table, ext), ext, data.draw(st.sampled_from([".parquet", ".mcap"]),
                                                                   label="output")))


@FUZZ
@given(data=st.data())
def test_mutated_vehicle_toml(data):
    blob = data.draw(mutated_toml(TOML_TEXT["vehicle"]), label="vehicle.toml")
    out = data.draw(st.sampled_from(["out.parquet", "out.mcap"]), label="output")
    with folder() as d:
        Path(d, "vehicle.toml").write_bytes(blob)
        event(run(["pose", str(VALID / "markers.parquet"), "--vehicle", "vehicle.toml", "-o", out], d, out))


@FUZZ
@given(data=st.data())
def test_mutated_model_toml(data):
    blob = data.draw(mutated_toml(TOML_TEXT["model"]), label="model.toml")
    try:
        doc = tomllib.loads(blob.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        doc = None
    if isinstance(doc, dict) and doc.get("outputs") == {}:
        # a known sysid failure (exit 3), kept as the strict xfail corpus case sysid/model_empty_outputs
        event("skipped: empty [outputs]")
        return
    with folder() as d:
        Path(d, "model.toml").write_bytes(blob)
        event(run(["sysid", str(VALID / "trim.parquet"), "--model", "model.toml", "-o", "out.json"], d, "out.json"))


# -- damaged data is an error, never other numbers ------------------------------------------------

def _data_spans(data: bytes, ext: str) -> list[tuple[int, int]]:
    """Byte ranges holding the table's values: Parquet column chunks, MCAP chunks."""
    import pyarrow.parquet as pq

    if ext == ".parquet":
        md = pq.ParquetFile(io.BytesIO(data)).metadata
        return [(c.data_page_offset, c.data_page_offset + c.total_compressed_size)
                for c in (md.row_group(g).column(i) for g in range(md.num_row_groups) for i in range(md.num_columns))]
    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(data)).get_summary()
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes]


@pytest.mark.parametrize("name", list(READER))
@pytest.mark.parametrize("ext", [".parquet", ".mcap"])
def test_flipped_bit_in_the_data_is_an_error(name, ext, tmp_path):
    """Parquet page CRCs and MCAP chunk CRCs are checked on reading: a bit flipped anywhere in the
    values is a one-line error (or, in a page header field that does not matter, the same table)."""
    from samara_cli.errors import SamaraError

    data, ref = BYTES[(name, ext)], TABLES[name]
    positions = sorted({a + (b - a) * k // 7 for a, b in _data_spans(data, ext) for k in range(7)})
    p = tmp_path / ("x" + ext)
    errors = 0
    for pos in positions:
        b = bytearray(data)
        b[pos] ^= 0x10
        p.write_bytes(bytes(b))
        try:
            t = read_table(p)
        except SamaraError:
            errors += 1
            continue
        assert t.names == ref.names and all(np.array_equal(t[c], ref[c], equal_nan=True) for c in t.names), pos
    assert errors > 0.8 * len(positions)
