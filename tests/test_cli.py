"""The CLI contract: one-line errors with exit 1, usage errors exit 2, fast --help."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from samara_cli.artifacts import write_table
from samara_cli.cli import COMMANDS
from samara_cli.table import stage_table

from support.clihelp import one_error_line, run_cli


def _table():
    return stage_table("pose", {"t": np.arange(10) * 0.002, "x": np.arange(10.0)}, {"t": "s", "x": "m"},
                       summary={"frames": 10})


def test_missing_file(tmp_path):
    p = tmp_path / "nope.parquet"
    code, out, err = run_cli(["info", str(p)])
    assert code == 1
    one_error_line(err, p)


def test_corrupt_parquet(tmp_path):
    p = tmp_path / "bad.parquet"
    p.write_bytes(b"PAR1 this is not parquet at all PAR1")
    code, _, err = run_cli(["info", str(p)])
    assert code == 1
    one_error_line(err, p)


def test_truncated_mcap(tmp_path):
    p = tmp_path / "a.mcap"
    write_table(_table(), p)
    p.write_bytes(p.read_bytes()[:-40])
    code, _, err = run_cli(["info", str(p)])
    assert code == 1
    one_error_line(err, p)


def test_info_json(tmp_path):
    import json

    p = tmp_path / "a.parquet"
    write_table(_table(), p)
    code, out, err = run_cli(["info", str(p), "--json"])
    assert code == 0, err
    d = json.loads(out)
    assert d["rows"] == 10 and d["stage"] == "pose"
    assert {c["name"]: c["unit"] for c in d["columns"]} == {"t": "s", "x": "m"}
    assert abs(d["rate_hz"] - 500) < 1e-6


def test_usage_error_exit_2():
    code, _, err = run_cli(["info"])
    assert code == 2
    code, _, err = run_cli(["no-such-command"])
    assert code == 2


@pytest.mark.parametrize("text,key", [
    ("[vehicle]\nmass = 0.038\n[markers]\na=[0,0,0]\nb=[0.08,0.01,0]\nc=[0.08,-0.02,0]\n", "cg"),
    ("[vehicle]\nmass = 'heavy'\n[markers]\na=[0,0,0]\nb=[0.08,0.01,0]\nc=[0.08,-0.02,0]\n[cg]\nposition=[0,0,0]\n", "vehicle.mass"),
    ("[vehicle]\nmass = 0.038\n[markers]\na=[0,0,0]\nb=[85,12,0]\nc=[80,-20,0]\n[cg]\nposition=[0,0,0]\n", "markers.b"),
    ("[vehicle]\nmass = 0.038\n[markers]\na=[0,0,0]\nb=[0.08,0,0]\nc=[0.16,0,0]\n[cg]\nposition=[0,0,0]\n", "markers"),
    ("not toml ][", None),
])
def test_bad_vehicle_file(tmp_path, text, key):
    from samara_cli.errors import ConfigError
    from samara_cli.vehicle import load_vehicle

    p = tmp_path / "vehicle.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_vehicle(p)
    line = e.value.one_line()
    assert str(p) in line
    if key:
        assert f"key {key}" in line


def test_bad_vehicle_via_cli_leaves_no_output(tmp_path):
    """A stage given a bad vehicle file fails in one line and writes nothing."""
    m = tmp_path / "markers.parquet"
    write_table(stage_table("markers", {"t": np.arange(3) * 0.002, "frame": np.arange(3)}, {"t": "s"}), m)
    v = tmp_path / "vehicle.toml"
    v.write_text("[vehicle]\nmass = -1\n")
    out = tmp_path / "pose.parquet"
    code, _, err = run_cli(["pose", str(m), "--vehicle", str(v), "-o", str(out)])
    assert code == 1
    one_error_line(err, v)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["markers.parquet", "vehicle.toml"]


def test_real_subprocess_help_is_fast_and_error_is_one_line(tmp_path):
    exe = [sys.executable, "-m", "samara_cli"]
    best = min(_timed(exe + ["--help"]) for _ in range(3))
    assert best < 0.3 + 0.2, f"samara --help took {best:.3f} s"  # the 0.3 s budget, with CI slack
    for name in COMMANDS:
        r = subprocess.run(exe + [name, "--help"], capture_output=True, text=True)
        assert r.returncode == 0, (name, r.stderr)
    r = subprocess.run(exe + ["info", str(tmp_path / "x.parquet")], capture_output=True, text=True)
    assert r.returncode == 1
    one_error_line(r.stderr, tmp_path / "x.parquet")


def _timed(cmd) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, capture_output=True, check=True)
    return time.perf_counter() - t0


def test_command_line_process_never_imports_pandas(tmp_path):
    """pyarrow imports pandas on its first array when installed (~0.25 s a stage); the
    executable blocks it, and reading and writing artifacts still works."""
    import pandas  # noqa: F401  (a dev dependency: the block must hold where pandas is installed)

    src = tmp_path / "a.parquet"
    write_table(stage_table("pose", {"t": np.arange(5.0), "valid": np.ones(5, bool)}, {"t": "s"}), src)
    code = ("import sys; from samara_cli.cli import entry\n"
            f"sys.argv = ['samara', 'info', {str(src)!r}, '--json']\n"
            "try:\n    entry()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print('PANDAS', 'pandas' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert '"rows": 5,' in out.stdout
    assert "PANDAS False" in out.stdout
