"""A stage killed with SIGKILL while it writes leaves the previous file (or none), never a
truncated one (issue 9)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from samara_cli.artifacts import read_table, write_table
from samara_cli.table import stage_table


def _big_pose(n: int):
    t = np.arange(n) / 500.0
    ang = 50.0 * t
    half = ang / 2
    cols = {"t": t, "frame": np.arange(n), "segment": np.zeros(n, np.int64),
            "x": np.cos(0.8 * t), "y": np.sin(0.8 * t), "z": 1.5 + 0 * t,
            "qw": np.cos(half), "qx": 0 * t, "qy": 0 * t, "qz": np.sin(half),
            "rms": np.full(n, 1e-4), "n_markers": np.full(n, 3), "valid": np.ones(n, bool)}
    return stage_table("pose", cols, {"t": "s", "x": "m", "y": "m", "z": "m", "rms": "m"},
                       summary={"frames": n})


@pytest.mark.parametrize("previous", [True, False])
def test_sigkill_during_write_leaves_old_file_or_none(tmp_path, previous):
    src = tmp_path / "pose.parquet"
    write_table(_big_pose(600_000), src)
    out = tmp_path / "kinematics.parquet"
    old = b""
    if previous:
        write_table(_big_pose(10), out)
        old = out.read_bytes()
    proc = subprocess.Popen([sys.executable, "-m", "samara_cli", "velocity", str(src), "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    killed_while_writing = False
    while proc.poll() is None and time.monotonic() < deadline:
        if any(p.name.startswith(".kinematics.parquet.") for p in tmp_path.iterdir()):
            time.sleep(0.01)  # well inside the write of a ~100 MB file
            os.kill(proc.pid, signal.SIGKILL)
            killed_while_writing = True
            break
        time.sleep(0.002)
    proc.wait()
    assert killed_while_writing, "the stage finished before a temporary file was seen"
    if out.exists():
        data = out.read_bytes()
        if data != old:  # the rename happened just before the kill: then the new file is whole
            assert read_table(out).n_rows == 600_000
    else:
        assert not previous
    # the killed writer's temporary file is an orphan; the next write of the target removes it
    orphans = [p for p in tmp_path.iterdir() if p.name.startswith(".kinematics.parquet.")]
    assert all(f".{proc.pid}." in p.name for p in orphans)
    write_table(_big_pose(10), out)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert read_table(out).n_rows == 10


def test_stale_temporaries_of_live_writers_and_other_targets_are_kept(tmp_path):
    from samara_cli.atomic import remove_stale_temporaries

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    keep = [f".model.json.{os.getppid()}.abc.tmp", ".model.json.old-style.tmp", f".other.json.{dead}.abc.tmp",
            f".model.json.{dead}.abc"]
    gone = f".model.json.{dead}.x1y2.tmp"
    for name in keep + [gone]:
        (tmp_path / name).write_text("x")
    removed = remove_stale_temporaries(tmp_path / "model.json")
    assert [os.path.basename(p) for p in removed] == [gone]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep)
