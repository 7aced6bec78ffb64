"""Command-line friction (issue 15): ``--debug`` after the stage name works like before it, and a
stage's ``-o`` creates a missing output folder as ``samara run -o`` does (nothing when it fails)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from samara_cli.cli import debug_first

REPO = Path(__file__).resolve().parents[1]


def samara(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "samara_cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=120)


def test_debug_first() -> None:
    assert debug_first(["velocity", "p.parquet", "--debug"]) == ["--debug", "velocity", "p.parquet"]
    assert debug_first(["--debug", "info", "x"]) == ["--debug", "info", "x"]
    assert debug_first(["info", "--", "--debug"]) == ["info", "--", "--debug"]


def test_stage_debug_after_the_command_shows_the_traceback(tmp_path: Path) -> None:
    plain = samara("velocity", "missing.parquet", "-o", "k.parquet", cwd=tmp_path)
    assert plain.returncode == 1 and plain.stderr.startswith("samara: error:") and "Traceback" not in plain.stderr
    dbg = samara("velocity", "missing.parquet", "-o", "k.parquet", "--debug", cwd=tmp_path)
    assert "No such option" not in dbg.stderr
    assert dbg.returncode != 0 and "Traceback" in dbg.stderr


def test_stage_output_creates_a_missing_folder(tmp_path: Path) -> None:
    from support.synthetic_run import make_run

    make_run(tmp_path / "run", seconds=4.0)
    out = tmp_path / "new" / "deeper" / "kinematics.parquet"
    got = samara("velocity", str(tmp_path / "run" / "pose.parquet"), "-o", str(out), cwd=tmp_path)
    assert got.returncode == 0, got.stderr
    assert out.is_file()
    # a failing stage leaves no folder behind
    bad = samara("velocity", str(tmp_path / "nope.parquet"), "-o", str(tmp_path / "other" / "k.parquet"),
                 cwd=tmp_path)
    assert bad.returncode == 1 and not (tmp_path / "other").exists()
    # a file where the folder should be is one clear error
    (tmp_path / "afile").write_text("x")
    blocked = samara("velocity", str(tmp_path / "run" / "pose.parquet"), "-o", str(tmp_path / "afile" / "k.parquet"),
                     cwd=tmp_path)
    assert blocked.returncode == 1 and "is a file" in blocked.stderr
