"""`samara flap` and `samara trim` on the command line: files, provenance, --json, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import samara_cli.artifacts as artifacts
from samara_cli.table import stage_table

from support.helix import Helix, helix_kinematics

SAMARA = [sys.executable, "-m", "samara_cli"]


def run(*args, cwd=None):
    return subprocess.run(SAMARA + list(args), capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def kin_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("flapcli")
    kin, _ = helix_kinematics(Helix(duration_s=3.0, spin=-1, turn=-1))
    units = {k: "" for k in kin}
    path = d / "kinematics.parquet"
    artifacts.write_table(stage_table("velocity", kin, units), str(path))
    return d, path


def test_flap_then_trim(kin_file):
    d, kin = kin_file
    rev = d / "revolutions.parquet"
    p = run("flap", str(kin), "-o", str(rev), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["summary"]["spin"] == "cw" and doc["summary"]["revolutions"] > 20
    t = artifacts.read_table(str(rev))
    assert t.stage == "revolutions" and t.units["beta0"] == "rad" and t.summary["dropped"]["crossing"] == 0
    assert t.meta["inputs"][0]["name"] == "kinematics.parquet"
    trim = d / "trim.mcap"
    p = run("trim", str(rev), "-o", str(trim), "--min-revs", "8")
    assert p.returncode == 0, p.stderr
    assert "segment 0" in p.stdout
    tt = artifacts.read_table(str(trim))
    assert tt.stage == "trim" and tt.parameters["min_revs"] == 8
    assert np.all(tt["segment"] == 0) and "d_beta1c" in tt
    # same inputs and parameters give the same bytes
    rev2 = d / "revolutions2.parquet"
    assert run("flap", str(kin), "-o", str(rev2)).returncode == 0
    assert rev.read_bytes() == rev2.read_bytes()


def test_errors_are_one_line(kin_file):
    d, kin = kin_file
    p = run("trim", str(kin), "-o", str(d / "x.parquet"))
    assert p.returncode == 1 and p.stderr.count("\n") == 1 and "revolutions table" in p.stderr
    p = run("flap", str(d / "missing.parquet"), "-o", str(d / "y.parquet"))
    assert p.returncode == 1 and "samara: error:" in p.stderr
    p = run("flap", str(kin), "-o", str(d / "y.csv"))
    assert p.returncode == 1 and "extension" in p.stderr
    p = run("trim", str(kin), "-o", str(d / "z.parquet"), "--trim-from", "1")
    assert p.returncode == 2
    p = run("flap", str(kin), "-o", str(d / "y.parquet"), "--min-samples", "2")
    assert p.returncode == 2


def test_help_is_fast_and_light():
    code = ("import sys, time; t = time.perf_counter(); import samara_cli.commands.flap, samara_cli.commands.trim; "
            "print(time.perf_counter() - t, 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.split()
    assert out[1] == "False" and float(out[0]) < 0.3
