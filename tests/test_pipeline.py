"""End to end: `samara run` equals the chain of stage commands byte for byte, the pipeline
is deterministic, and a sample flight passes its truth check (issues 8 and 9)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from clihelp import run_cli

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs"
LOG = SAMPLE / "doublet_left_ccw.csv"
ARTIFACTS = ("markers.parquet", "pose.parquet", "kinematics.parquet", "revolutions.parquet", "trim.parquet",
             "model.json")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    if not LOG.exists():
        pytest.skip("sample logs not generated")
    d = tmp_path_factory.mktemp("flight")
    # the raw files in a folder of their own, so names in the provenance are the same
    for p in (LOG, LOG.with_name(LOG.stem + ".inputs.csv"), SAMPLE / "vehicle.toml"):
        shutil.copy(p, d / p.name)
    return d


@pytest.fixture(scope="module")
def run_dir(flight):
    out = flight / "run"
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                          "--vehicle", str(flight / "vehicle.toml"), "-o", str(out), "--quiet",
                          "--check", str(SAMPLE / (LOG.stem + ".truth.json"))])
    assert code == 0, err
    return out


def test_run_equals_the_stage_chain(flight, run_dir):
    chain = flight / "chain"
    chain.mkdir()
    v = str(flight / "vehicle.toml")
    steps = [
        ("ingest", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")), "--vehicle", v,
         "-o", str(chain / "markers.parquet")),
        ("pose", str(chain / "markers.parquet"), "--vehicle", v, "-o", str(chain / "pose.parquet")),
        ("velocity", str(chain / "pose.parquet"), "-o", str(chain / "kinematics.parquet")),
        ("flap", str(chain / "kinematics.parquet"), "-o", str(chain / "revolutions.parquet")),
        ("trim", str(chain / "revolutions.parquet"), "-o", str(chain / "trim.parquet")),
        ("sysid", str(chain / "trim.parquet"), "-o", str(chain / "model.json")),
    ]
    for step in steps:
        code, _, err = run_cli(step)
        assert code == 0, (step[0], err)
    for name in ARTIFACTS:
        assert (chain / name).read_bytes() == (run_dir / name).read_bytes(), name


def test_pipeline_twice_gives_identical_bytes(flight, run_dir):
    again = flight / "again"
    code, _, err = run_cli(["run", str(flight / LOG.name), "--inputs", str(flight / (LOG.stem + ".inputs.csv")),
                          "--vehicle", str(flight / "vehicle.toml"), "-o", str(again), "--quiet"])
    assert code == 0, err
    for name in ARTIFACTS:
        assert (again / name).read_bytes() == (run_dir / name).read_bytes(), name


def test_check_fails_on_a_wrong_truth(flight, run_dir, tmp_path):
    import json

    truth = json.loads((SAMPLE / (LOG.stem + ".truth.json")).read_text())
    truth["trim"]["beta0"] += 0.01  # 0.57°: far beyond the trim tolerance
    bad = tmp_path / "bad.truth.json"
    bad.write_text(json.dumps(truth))
    from samara_cli.check import check_run

    rows, ok = check_run(str(run_dir), str(bad))
    assert not ok
    assert [r.quantity for r in rows if not r.ok] == ["beta0"]
