"""Property tests: valid files of every format, mutated (truncated, cells deleted, columns
swapped, garbage inserted, rows shuffled, bytes flipped). Every outcome is a valid markers
table or a SamaraError — and through the CLI, exit 0 with an output file or exit 1 with one
line, no traceback, no output file. C3D mutations run in a child process (a crash of the
C3D library would otherwise take the test run with it)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from samara_cli.errors import SamaraError
from samara_cli.formats.detect import read_inputs, read_marker_log
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.ingest import ingest
from samara_cli.simulate import writers

from support.clihelp import run_cli

#: examples per property (SAMARA_FUZZ_EXAMPLES=5000 for a long run)
N_EXAMPLES = int(os.environ.get("SAMARA_FUZZ_EXAMPLES", "120"))
FUZZ = settings(max_examples=N_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def base_log(n=12) -> MarkerLog:
    rng = np.random.default_rng(11)
    xyz = rng.uniform(-1.5, 1.5, (n, 3, 3))
    xyz[2, 1] = np.nan
    return MarkerLog(np.arange(n) / 500.0, np.arange(n, dtype=np.int64), ("root", "tip_le", "tip_te"), xyz,
                     rate_hz=500.0)


def _bytes(fmt: str, **options) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "x" + writers.EXTENSIONS[fmt])
        writers.write_marker_log(base_log(), p, fmt, **options)
        return Path(p).read_bytes()


SOURCES = {
    "motive": _bytes("motive", rigid_body_markers=True),
    "vicon": _bytes("vicon"),
    "vicon;": _bytes("vicon", delimiter=";"),
    "trc": _bytes("trc"),
    "csv": _bytes("csv"),
}
SUFFIX = {"motive": ".csv", "vicon": ".csv", "vicon;": ".csv", "trc": ".trc", "csv": ".csv", "mcap": ".mcap",
          "ros2": ".mcap"}


def split_lines(data: bytes) -> tuple[list[bytes], bytes]:
    nl = b"\r\n" if b"\r\n" in data else b"\n"
    return data.split(nl), nl


@st.composite
def mutated(draw, data: bytes) -> bytes:
    kind = draw(st.sampled_from(["truncate", "delete_cells", "swap_columns", "garbage", "shuffle", "flip",
                                 "duplicate_row", "drop_row"]))
    lines, nl = split_lines(data)
    delim = b";" if data.count(b";") > data.count(b",") else (b"\t" if data.count(b"\t") > data.count(b",") else b",")
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data)))]
    if kind == "flip":
        b = bytearray(data)
        for _ in range(draw(st.integers(1, 6))):
            b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
        return bytes(b)
    if kind == "garbage":
        pos = draw(st.integers(0, len(data)))
        junk = draw(st.one_of(st.binary(min_size=1, max_size=12),
                              st.sampled_from([b"abc", b"nan", b"inf", b"-", b"1e999", b",,", b"\r\n", b"\n\n",
                                               b'"', b"\x00", b";", b"\t", b"1.2.3", b"Frame"])))
        return data[:pos] + junk + data[pos:]
    rows = [ln.split(delim) for ln in lines]
    if kind == "delete_cells":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(rows) - 1))
            if rows[i]:
                rows[i][draw(st.integers(0, len(rows[i]) - 1))] = b""
    elif kind == "swap_columns":
        width = max(len(r) for r in rows)
        a, b = draw(st.integers(0, width - 1)), draw(st.integers(0, width - 1))
        only_data = draw(st.booleans())
        for r in rows[len(rows) // 2:] if only_data else rows:
            if max(a, b) < len(r):
                r[a], r[b] = r[b], r[a]
    elif kind == "shuffle":
        i = draw(st.integers(0, len(rows) - 1))
        j = draw(st.integers(0, len(rows) - 1))
        rows[i], rows[j] = rows[j], rows[i]
        if draw(st.booleans()):
            rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
            k = len(rows) // 2
            tail = rows[k:]
            rows = rows[:k] + [tail[t] for t in rng.permutation(len(tail))]
    elif kind == "duplicate_row":
        i = draw(st.integers(0, len(rows) - 1))
        rows.insert(i, list(rows[i]))
    else:
        del rows[draw(st.integers(0, len(rows) - 1))]
    return nl.join(delim.join(r) for r in rows)


def check_table(table) -> None:
    assert table.stage == "markers"
    t = table["t"]
    assert t.dtype == np.float64 and np.isfinite(t).all() and t[0] == 0.0
    seg = table["segment"]
    assert (np.diff(seg) >= 0).all()
    same = seg[1:] == seg[:-1]
    assert (np.diff(t)[same] > 0).all()          # time strictly increasing inside a segment
    assert (np.diff(table["frame"]) > 0).all()
    for n in table.names:
        if n[-2:] in (".x", ".y", ".z"):
            assert table.units[n] == "m" and not np.isinf(table[n]).any()


def outcome(path: str) -> str:
    try:
        table = ingest(read_marker_log(path))
    except SamaraError as e:
        assert e.one_line() and "\n" not in e.one_line()
        return "error"
    check_table(table)
    return "table"


@pytest.mark.parametrize("name", list(SOURCES))
def test_valid_sources(name, tmp_path):
    p = tmp_path / ("x" + SUFFIX[name])
    p.write_bytes(SOURCES[name])
    assert outcome(str(p)) == "table"


@pytest.mark.parametrize(("data_rate", "camera_rate", "used"),
                         [("-500", "-500", None), ("0", "0", None), ("nan", "nan", None), ("-500", "500", 500.0)])
def test_a_header_rate_that_is_no_rate_is_ignored(data_rate, camera_rate, used, tmp_path):
    """A TRC header's DataRate and CameraRate of -500, 0 or NaN: each is said to be no rate and
    ignored, the next one that is a rate is used, and without one the clock comes from the time
    column (time increasing at 500 Hz) (found by the fuzzer: -500 made the frame clock run
    backwards)."""
    lines = SOURCES["trc"].decode().split("\n")
    head = lines[2].split("\t")
    head[0], head[1] = data_rate, camera_rate
    lines[2] = "\t".join(head)
    p = tmp_path / "x.trc"
    p.write_text("\n".join(lines))
    log = read_marker_log(str(p))
    assert log.rate_hz == used
    table = ingest(log)
    check_table(table)
    assert np.allclose(np.diff(table["t"]), 0.002)
    said = table.summary["warnings"]
    assert any(f"DataRate '{data_rate}' is not a frame rate: ignored" in w for w in said)
    assert any("CameraRate" in w for w in said) == (used is None)


def test_a_stated_rate_that_is_no_rate_is_not_used_by_the_clock():
    """A reader that hands ingest a rate of -500 (none of ours does any more): the clock ignores
    it and the summary says so."""
    import dataclasses

    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "x.trc")
        with open(p, "wb") as f:
            f.write(SOURCES["trc"])
        log = dataclasses.replace(read_marker_log(p), rate_hz=-500.0)
    assert log.stated_rate_hz is None
    table = ingest(log)
    check_table(table)
    assert any("states a rate of -500 Hz, which is not a rate: ignored" in w for w in table.summary["warnings"])


def test_a_c3d_rate_of_infinity_is_refused(tmp_path):
    """POINT:RATE = inf would make every frame's time 0: a one-line format error."""
    n = 20
    rng = np.random.default_rng(3)
    log = MarkerLog(t_s=np.arange(n) / 500.0, frame=np.arange(n), names=("root", "tip_le", "tip_te"),
                    xyz_m=rng.uniform(-1.5, 1.5, (n, 3, 3)), rate_hz=float("inf"))
    p = tmp_path / "inf.c3d"
    writers.write_c3d(log, p)
    with pytest.raises(SamaraError, match="POINT:RATE is not a positive number") as e:
        read_marker_log(str(p))
    assert "\n" not in e.value.one_line()


def _fuzz(name: str, data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "m" + SUFFIX[name])
        with open(p, "wb") as f:
            f.write(data)
        outcome(p)


@FUZZ
@given(st.data())
def test_mutated_motive(data):
    _fuzz("motive", data.draw(mutated(SOURCES["motive"])))


@FUZZ
@given(st.data())
def test_mutated_vicon(data):
    name = data.draw(st.sampled_from(["vicon", "vicon;"]))
    _fuzz(name, data.draw(mutated(SOURCES[name])))


@FUZZ
@given(st.data())
def test_mutated_trc(data):
    _fuzz("trc", data.draw(mutated(SOURCES["trc"])))


@FUZZ
@given(st.data())
def test_mutated_plain(data):
    _fuzz("csv", data.draw(mutated(SOURCES["csv"])))


INPUTS = b"t,theta0_deg\n0.000000,8.0\n0.010000,8.1\n0.020000,8.2\n0.030000,8.0\n"


@FUZZ
@given(st.data())
def test_mutated_inputs_log(data):
    blob = data.draw(mutated(INPUTS))
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "in.csv")
        with open(p, "wb") as f:
            f.write(blob)
        try:
            c = read_inputs(p)
        except SamaraError:
            return
        assert np.isfinite(c.t_s).all() and np.isfinite(c.theta0_rad).all() and (np.diff(c.t_s) >= 0).all()


MCAPS = {"mcap": _bytes("mcap"), "ros2": _bytes("ros2")}


@settings(max_examples=max(N_EXAMPLES // 2, 10), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_mcap(data):
    name = data.draw(st.sampled_from(["mcap", "ros2"]))
    src = MCAPS[name]
    kind = data.draw(st.sampled_from(["truncate", "flip"]))
    if kind == "truncate":
        blob = src[: data.draw(st.integers(0, len(src)))]
    else:
        b = bytearray(src)
        for _ in range(data.draw(st.integers(1, 8))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
        blob = bytes(b)
    _fuzz(name, blob)


# -- through the command line ----------------------------------------------------------

@settings(max_examples=max(N_EXAMPLES // 2, 10), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_cli_on_mutated_files(data):
    name = data.draw(st.sampled_from(list(SOURCES) + ["mcap", "ros2"]))
    src = SOURCES.get(name) or MCAPS[name]
    blob = data.draw(mutated(src)) if name in SOURCES else src[: data.draw(st.integers(0, len(src)))]
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "m" + SUFFIX[name])
        with open(p, "wb") as f:
            f.write(blob)
        out = os.path.join(d, "out.parquet")
        code, stdout, err = run_cli(["ingest", p, "-o", out, "--json"])
        assert code in (0, 1), err
        assert "Traceback" not in err and "internal error" not in err
        if code == 1:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith(f"samara: error: {p}"), err
            assert not os.path.exists(out) and stdout == ""
            assert not [f for f in os.listdir(d) if f not in ("m" + SUFFIX[name],)]   # no temporary left behind
        else:
            from samara_cli.artifacts import read_table

            check_table(read_table(out))


C3D_FUZZ = r"""
import random, sys
from samara_cli.formats.detect import read_marker_log
from samara_cli.ingest import ingest
from samara_cli.errors import SamaraError
data = open(sys.argv[1], 'rb').read()
counts = {'table': 0, 'error': 0}
for seed in range(int(sys.argv[2])):
    r = random.Random(seed)
    b = bytearray(data)
    mode = r.random()
    if mode < 0.45:       # bytes of the header and the parameter section
        for _ in range(r.randint(1, 6)):
            b[r.randrange(0, min(len(b), 3 * 512))] = r.randrange(256)
    elif mode < 0.7:      # bytes anywhere
        for _ in range(r.randint(1, 12)):
            b[r.randrange(len(b))] = r.randrange(256)
    else:                 # truncation
        b = b[:r.randrange(len(b))]
    p = sys.argv[1] + '.m.c3d'
    open(p, 'wb').write(bytes(b))
    try:
        ingest(read_marker_log(p, 'c3d'))
        counts['table'] += 1
    except SamaraError as e:
        assert '\n' not in e.one_line()
        counts['error'] += 1
print(counts)
"""


def test_mutated_c3d_in_a_child_process(tmp_path, repo_dir):
    src = tmp_path / "x.c3d"
    log = base_log(40)
    writers.write_c3d(log, src, theta0=(log.t_s, np.full(log.n_frames, 0.1)), analog_per_frame=2)
    # `python -c` puts its working directory first on the import path: the child imports this checkout's package
    r = subprocess.run([sys.executable, "-c", C3D_FUZZ, str(src), "250"], cwd=repo_dir, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    counts = ast.literal_eval(r.stdout.strip().splitlines()[-1])
    assert counts["error"] > 0 and counts["table"] + counts["error"] == 250
