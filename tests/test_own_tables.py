"""A user's own tables (DESIGN.md §3.1d): every stage accepts a CSV/Parquet table with the right
columns and no samara metadata, warns that the provenance is unknown, and proceeds.

The tables are written by pandas (``DataFrame.to_parquet`` / ``to_csv``: pandas' own schema
metadata, no ``samara`` key), as a user's script would, from a simulated flight's artifacts.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd  # noqa: E402  (a dev dependency)
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]
WARNING = "the provenance is unknown"


def samara(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "samara_cli", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=300)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("own")
    p = samara("simulate", "-o", "flight.csv", "--format", "csv", "--rate", "250", "--input-rate", "50",
               "--trim", "3", "--manoeuvre", "3", "--seed", "4", cwd=d)
    assert p.returncode == 0, p.stderr
    p = samara("run", "flight.csv", "--inputs", "flight.inputs.csv", "-o", "build", "--quiet",
               "--vehicle", str(ROOT / "sample_logs" / "vehicle.toml"), cwd=d)
    assert p.returncode == 0, p.stderr
    return d


def test_pandas_pose_table_runs_through_velocity_to_sysid(flight: Path) -> None:
    pose = pq.read_table(flight / "build" / "pose.parquet").to_pandas()
    keep = ["t", "frame", "x", "y", "z", "qw", "qx", "qy", "qz", "valid", "theta0"]
    own = pose[keep].copy()
    own["note"] = "my lab's flight"                    # a text column a user may add: ignored
    own.to_parquet(flight / "own_pose.parquet", index=False)
    assert b"samara" not in (pq.read_schema(flight / "own_pose.parquet").metadata or {})
    chain = [("velocity", "own_pose.parquet", "k.parquet"), ("flap", "k.parquet", "r.parquet"),
             ("trim", "r.parquet", "t.parquet"), ("sysid", "t.parquet", "m.json")]
    for stage, src, out in chain:
        p = samara(stage, src, "-o", out, cwd=flight)
        assert p.returncode == 0, f"{stage}: {p.stderr}"
        assert (WARNING in p.stderr) == (stage == "velocity"), (stage, p.stderr)
        assert (flight / out).exists()
    # the same numbers as from samara's own pose table (the columns are the same)
    mine = pq.read_table(flight / "k.parquet").to_pydict()
    ref = pq.read_table(flight / "build" / "kinematics.parquet").to_pydict()
    for c in ("vx", "vy", "vz", "psi_w", "beta", "omega"):
        np.testing.assert_array_equal(np.asarray(mine[c]), np.asarray(ref[c]))


@pytest.mark.parametrize("stage,artifact,ext", [("trim", "revolutions", ".parquet"), ("sysid", "trim", ".parquet"),
                                                ("flap", "kinematics", ".csv"), ("trim", "revolutions", ".csv")])
def test_every_stage_takes_a_users_table(flight: Path, stage: str, artifact: str, ext: str) -> None:
    df = pq.read_table(flight / "build" / f"{artifact}.parquet").to_pandas()
    src = flight / f"own_{artifact}{ext}"
    if ext == ".csv":
        df.to_csv(src, index=False)
    else:
        df.to_parquet(src, index=False)
    out = "own_out.json" if stage == "sysid" else "own_out.parquet"
    p = samara(stage, src.name, "-o", out, cwd=flight)
    assert p.returncode == 0, p.stderr
    assert WARNING in p.stderr and src.name in p.stderr


def test_a_users_table_without_the_columns_is_a_one_line_error(flight: Path) -> None:
    pd.DataFrame({"time": [0.0, 0.1], "height": [1.0, 1.1]}).to_parquet(flight / "junk.parquet", index=False)
    p = samara("velocity", "junk.parquet", "-o", "junk_k.parquet", cwd=flight)
    assert p.returncode == 1
    assert p.stderr.startswith("samara: error: junk.parquet:") and "Traceback" not in p.stderr
    assert not (flight / "junk_k.parquet").exists()
