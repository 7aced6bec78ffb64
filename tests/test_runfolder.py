"""The run-folder layout is defined once (samara_cli.runfolder): the Makefile's rules, `samara run`,
the report, the export and the check all use its names; load_run notes what is absent or broken."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from samara_cli import runfolder as rf
from samara_cli.errors import InputError

from support.synthetic_run import make_run

REPO = Path(__file__).resolve().parents[1]


def test_layout():
    assert [rf.file_name(s) for s in rf.PIPELINE_STAGES] == [
        "markers.parquet", "pose.parquet", "kinematics.parquet", "revolutions.parquet", "trim.parquet", "model.json"]
    assert rf.TABLE_NAMES == ("markers", "pose", "kinematics", "revolutions", "trim")
    assert rf.file_name("velocity", ".mcap") == "kinematics.mcap"
    assert rf.file_name("report") == "report.html" and rf.file_name("simulate") == "truth.json"
    with pytest.raises(ValueError):
        rf.file_name("sysid", ".parquet")
    with pytest.raises(KeyError, match="stages:"):
        rf.artifact("kinematics")            # artifact names are not stage names


def test_find_artifact_prefers_parquet_then_mcap(tmp_path):
    assert rf.find_artifact(tmp_path, "pose") is None
    assert rf.input_path(tmp_path, "pose") == str(tmp_path / "pose.parquet")
    (tmp_path / "pose.mcap").write_bytes(b"")
    assert rf.find_artifact(tmp_path, "pose") == str(tmp_path / "pose.mcap")
    (tmp_path / "pose.parquet").write_bytes(b"")
    assert rf.find_artifact(tmp_path, "pose") == str(tmp_path / "pose.parquet")
    (tmp_path / "model.json").mkdir()        # a folder is not the artifact
    assert rf.find_artifact(tmp_path, "sysid") is None


def _makefile_rules() -> list[tuple[str, str, list[str]]]:
    """(stage, target file, prerequisite files in the build folder) of every rule whose recipe
    runs one samara stage."""
    lines = (REPO / "Makefile").read_text(encoding="utf-8").splitlines()
    rules = []
    for i, line in enumerate(lines):
        m = re.match(r"^\$\(BUILD\)/.*?/([\w.]+):(?!=)(.*)$", line)
        if not m:
            continue
        recipe = next(ln for ln in lines[i + 1:] if re.search(r"\$\(SAMARA\) \w+", ln))
        stage = re.search(r"\$\(SAMARA\) (\w+)", recipe).group(1)
        prereqs = re.findall(r"\$\(BUILD\)/[^/\s]+/([\w.]+)", m.group(2))
        rules.append((stage, m.group(1), prereqs))
    return rules


def test_makefile_names_are_the_run_folder_layout():
    """Each `make all` rule writes the file runfolder names for its stage, from the file of the
    stage before it; the list of models uses the sysid name."""
    rules = _makefile_rules()
    assert [s for s, _, _ in rules] == list(rf.PIPELINE_STAGES)
    for i, (stage, target, prereqs) in enumerate(rules):
        assert target == rf.file_name(stage), stage
        if i:
            assert prereqs == [rf.file_name(rf.PIPELINE_STAGES[i - 1])], stage
    text = (REPO / "Makefile").read_text(encoding="utf-8")
    models = re.search(r"^MODELS :=.*\$\(BUILD\)/\$\(f\)/([\w.]+)\)$", text, re.M)
    assert models and models.group(1) == rf.file_name("sysid")


def test_load_run_notes_missing_and_broken_artifacts(tmp_path):
    make_run(tmp_path, seconds=4.0, noise=0.0)
    (tmp_path / "kinematics.parquet").unlink()
    (tmp_path / "trim.parquet").write_bytes(b"PAR1 not really")
    run = rf.load_run(tmp_path)
    assert run.stages == rf.TABLE_NAMES
    assert set(run.tables) == {"markers", "pose", "revolutions"}
    assert run.problems["kinematics"] == "missing"
    assert str(tmp_path / "trim.parquet") in run.problems["trim"]
    assert run.why_missing("pose", "kinematics") == "kinematics: missing"
    assert run.files["pose"] == "pose.parquet" and run.model is not None and run.files["model"] == "model.json"


def test_load_run_reads_mcap_artifacts(tmp_path):
    make_run(tmp_path, seconds=3.0, noise=0.0, fmt=".mcap", model=False)   # too short to identify
    run = rf.load_run(tmp_path)
    assert {run.files[n] for n in rf.TABLE_NAMES if n in run.files} <= {n + ".mcap" for n in rf.TABLE_NAMES}
    assert "pose" in run.tables


@pytest.mark.parametrize("make", ["absent", "file", "empty"])
def test_load_run_refuses_what_is_not_a_run(tmp_path, make):
    p = tmp_path / "x"
    if make == "file":
        p.write_text("x")
    elif make == "empty":
        p.mkdir()
    with pytest.raises(InputError) as e:
        rf.load_run(p)
    assert e.value.path == str(p)


def test_flight_result_run_is_what_load_run_reads(tmp_path):
    """FlightResult.run() (no re-reading) holds the tables load_run reads back from the folder."""
    from samara_cli.pipeline import FlightOptions, run_flight

    sample = REPO / "sample_logs"
    log = sample / "doublet_left_ccw.csv"
    for p in (log, log.with_name(log.stem + ".inputs.csv"), sample / "vehicle.toml"):
        shutil.copy(p, tmp_path / p.name)
    res = run_flight(tmp_path / log.name, tmp_path / "vehicle.toml", tmp_path / (log.stem + ".inputs.csv"),
                     tmp_path / "run", FlightOptions(sysid=None))
    mem, disk = res.run(), rf.load_run(tmp_path / "run")
    assert mem.stages == disk.stages and mem.files == disk.files
    for name in rf.TABLE_NAMES:
        assert mem.tables[name].equals(disk.tables[name]) and mem.tables[name].meta == disk.tables[name].meta
    assert mem.problems == disk.problems == {"model": "missing"}
