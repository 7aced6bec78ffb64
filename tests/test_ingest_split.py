"""A large CSV data block parsed in parts on several threads (samara_cli.formats.common): the
same columns, bit for bit, as one parse of the whole block and as the numbers written; the
same error (with the file's line) when a part cannot be parsed; cuts only at line starts."""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.errors import FormatError
from samara_cli.formats import common
from samara_cli.formats.detect import read_marker_log

REALWORLD = Path(__file__).resolve().parents[2] / "shared" / "realworld"


def _motive(path: Path, n: int, seed: int = 3, crlf: bool = True, bad_row: int | None = None) -> np.ndarray:
    """A Motive 1.23 CSV written with Python's csv module (repr of each float, blank cells
    where a marker drops out, in bursts); returns the (n, 9) mm values as written (NaN blank)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 240.0
    vals = np.stack([1000 * np.cos(7 * t + k) + rng.normal(0, 0.3, n) for k in range(9)], 1)
    for _ in range(max(1, n // 300)):                      # dropouts: bursts of 1-20 frames
        a = int(rng.integers(0, n))
        vals[a:a + int(rng.integers(1, 20)), 3 * int(rng.integers(0, 3)):][:, :3] = np.nan
    eol = "\r\n" if crlf else "\n"
    head = ["Format Version", "1.23", "Take Name", "split", "Export Frame Rate", "240.000000",
            "Total Exported Frames", str(n), "Length Units", "Millimeters"]
    names = [f"W:{m}" for m in ("root", "tip_le", "tip_te") for _ in range(3)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=eol)
    w.writerow(head)
    w.writerow([])
    w.writerow(["", "Type"] + ["Marker"] * 9)
    w.writerow(["", "Name"] + names)
    w.writerow(["", "ID"] + [f"{i // 3:08X}" for i in range(9)])
    w.writerow(["", ""] + ["Position"] * 9)
    w.writerow(["Frame", "Time (Seconds)"] + list("XYZ" * 3))
    for i in range(n):
        cells = ["" if math.isnan(v) else repr(float(v)) for v in vals[i]]
        if bad_row is not None and i == bad_row:
            cells[4] = "1.5e"
        w.writerow([str(i), f"{t[i]:.6f}"] + cells)
    path.write_text(buf.getvalue(), newline="")
    return vals


def _read(path: Path, monkeypatch: pytest.MonkeyPatch, split: int | None):
    """read_marker_log in ``split`` parts (None: one parse of the whole block)."""
    monkeypatch.setattr(common, "SPLIT_BYTES", 1 << 40 if split is None else 1024)
    monkeypatch.setattr(common, "PARTS", split)
    return read_marker_log(str(path), None)


@pytest.mark.parametrize("crlf", [True, False])
def test_parts_equal_the_whole_block_and_the_numbers_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                             crlf: bool) -> None:
    p = tmp_path / "take.csv"
    vals = _motive(p, 4000, crlf=crlf)
    whole = _read(p, monkeypatch, None)
    want = vals.reshape(-1, 3, 3) * 1e-3                  # mm -> m, as the reader scales
    np.testing.assert_array_equal(whole.xyz_m, want)
    assert np.isnan(whole.xyz_m).any()
    for parts in (2, 3, 8):
        got = _read(p, monkeypatch, parts)
        for name in ("xyz_m", "t_s", "frame"):
            a, b = getattr(whole, name), getattr(got, name)
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_a_bad_cell_in_a_later_part_is_the_same_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "bad.csv"
    _motive(p, 3000, bad_row=2500)
    with pytest.raises(FormatError) as whole:
        _read(p, monkeypatch, None)
    with pytest.raises(FormatError) as parts:
        _read(p, monkeypatch, 4)
    assert str(parts.value) == str(whole.value)
    assert "line 2508" in str(whole.value)                # 7 header lines, rows from line 8


@pytest.mark.skipif(not REALWORLD.is_dir(), reason="../shared is absent")
@pytest.mark.parametrize("name", ["motive-1.23-markers-11-mm-30hz.csv", "vicon-nexus-trajectories-51-mm-100hz.csv"])
def test_real_exports_in_parts(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Real Motive and Vicon Nexus exports (written by those programs): the same arrays in parts."""
    path = REALWORLD / name
    whole = _read(path, monkeypatch, None)
    for parts in (2, 5):
        got = _read(path, monkeypatch, parts)
        assert got.xyz_m.tobytes() == whole.xyz_m.tobytes() and got.t_s.tobytes() == whole.t_s.tobytes()
        assert got.names == whole.names


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.text(alphabet="0123456789.,-", max_size=40), min_size=1, max_size=60),
       parts=st.integers(1, 9), crlf=st.booleans(), lead=st.integers(0, 5))
def test_split_points_cut_at_line_starts(rows: list[str], parts: int, crlf: bool, lead: int) -> None:
    eol = "\r\n" if crlf else "\n"
    data = ("x" * lead + eol + eol.join(rows)).encode()
    start, end = lead + len(eol), len(data)
    cuts = common.split_points(memoryview(data), start, end, parts)
    assert cuts[0] == start and cuts[-1] == end
    assert all(a < b for a, b in zip(cuts, cuts[1:], strict=False)) or end == start
    assert len(cuts) <= parts + 1
    for c in cuts[1:-1]:
        assert data[c - 1:c] == b"\n"                       # just after a line break
    # the parts' lines are the block's lines
    joined = b"".join(data[a:b] for a, b in zip(cuts, cuts[1:], strict=False))
    assert joined == data[start:end]


def test_small_blocks_are_one_parse(tmp_path: Path) -> None:
    assert common.SPLIT_BYTES >= 1 << 20 and common.PARTS is None
    p = tmp_path / "small.csv"
    _motive(p, 200)
    assert os.path.getsize(p) < 2 * common.SPLIT_BYTES
    log = read_marker_log(str(p), None)
    assert log.xyz_m.shape == (200, 3, 3)


@pytest.mark.parametrize("env, cpus, parts", [("1", 4, 1), ("3", 2, 3), (None, 4, 4), (None, 1, 1)])
def test_parts_follow_samara_threads_else_every_usable_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           env: str | None, cpus: int, parts: int) -> None:
    """One knob for every piece that runs at once (README, Performance): SAMARA_THREADS sets the
    CSV's parts too; unset, one part per CPU the process may use (not capped at two: the parse
    runs before any writer thread)."""
    import samara_cli.parallel as P

    p = tmp_path / "take.csv"
    vals = _motive(p, 3000)
    monkeypatch.setattr(common, "SPLIT_BYTES", 1024)
    monkeypatch.setattr(P, "usable_cpus", lambda: cpus)
    if env is None:
        monkeypatch.delenv("SAMARA_THREADS", raising=False)
    else:
        monkeypatch.setenv("SAMARA_THREADS", env)
    asked = []
    plain = common.split_points

    def split_points(view, start, end, n):
        asked.append(n)
        return plain(view, start, end, n)

    monkeypatch.setattr(common, "split_points", split_points)
    log = read_marker_log(str(p), None)
    assert asked == [parts]
    np.testing.assert_array_equal(log.xyz_m, vals.reshape(-1, 3, 3) * 1e-3)
