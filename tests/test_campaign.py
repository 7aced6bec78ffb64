"""`samara campaign`: the flights `make all` would find, each run folder the bytes of `samara run`,
one pool of workers, incremental (issue 17)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from samara_cli.campaign import find_flights
from samara_cli.errors import InputError

from support.clihelp import one_error_line, run_cli

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs"
ARTIFACTS = ("markers.parquet", "pose.parquet", "kinematics.parquet", "revolutions.parquet", "trim.parquet",
             "model.json")


def test_find_flights_follows_the_makefile_conventions(tmp_path):
    for name in ("a.csv", "a.inputs.csv", "b.trc", "c.mcap", "vehicle.toml", "notes.txt", "a.truth.json"):
        (tmp_path / name).write_text("x")
    (tmp_path / "b.args").write_text("--input-delay 0.02  # servo\n--up z\n")
    (tmp_path / "d.c3d").mkdir()                     # a folder is not a log
    flights = find_flights(tmp_path)
    assert [f.name for f in flights] == ["a", "b", "c"]
    a, b, c = flights
    assert a.inputs == str(tmp_path / "a.inputs.csv") and b.inputs is None and c.inputs is None
    assert b.args == ("--input-delay", "0.02", "--up", "z") and a.args == ()
    assert {f.vehicle for f in flights} == {str(tmp_path / "vehicle.toml")}


@pytest.mark.parametrize("case", ["absent", "no vehicle", "no logs", "two logs one name"])
def test_find_flights_refuses(tmp_path, case):
    if case != "absent":
        tmp_path.joinpath("vehicle.toml").write_text("x") if case != "no vehicle" else None
        if case == "no vehicle":
            (tmp_path / "a.csv").write_text("x")
        if case == "two logs one name":
            (tmp_path / "a.csv").write_text("x")
            (tmp_path / "a.trc").write_text("x")
    folder = tmp_path / "nope" if case == "absent" else tmp_path
    with pytest.raises(InputError) as e:
        find_flights(folder)
    assert e.value.path == str(folder)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    logs = tmp_path_factory.mktemp("logs")
    for stem in ("doublet_left_ccw", "step_right_cw"):     # step_right_cw has an .args file
        for p in SAMPLE.glob(stem + ".*"):
            shutil.copy(p, logs / p.name)
    shutil.copy(SAMPLE / "vehicle.toml", logs / "vehicle.toml")
    assert (logs / "step_right_cw.args").exists()
    build = tmp_path_factory.mktemp("build")
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build), "-j", "2", "--check"])
    assert code == 0, err
    assert "campaign: 2 flights: 2 built" in out and out.count("check: 29 ok, 0 moved") == 2
    return logs, build


def test_each_run_folder_is_what_samara_run_writes(campaign, tmp_path):
    logs, build = campaign
    for stem in ("doublet_left_ccw", "step_right_cw"):
        args = (logs / (stem + ".args")).read_text().split() if (logs / (stem + ".args")).exists() else []
        code, _, err = run_cli(["run", str(logs / (stem + ".csv")), "--inputs", str(logs / (stem + ".inputs.csv")),
                                "--vehicle", str(logs / "vehicle.toml"), "-o", str(tmp_path / stem), "--quiet", *args])
        assert code == 0, err
        for name in ARTIFACTS:
            assert (tmp_path / stem / name).read_bytes() == (build / stem / name).read_bytes(), (stem, name)


def test_incremental(campaign, monkeypatch):
    logs, build = campaign
    # the package's sources are part of the stamp; other work on the tree must not rebuild here
    monkeypatch.setattr("samara_cli.campaign.source_fingerprint", lambda: "fixed")
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build)])
    assert code == 0, err
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build)])
    assert code == 0, err
    assert "0 built, 2 up to date" in out
    monkeypatch.setattr("samara_cli.campaign.source_fingerprint", lambda: "changed")
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build), "--json"])
    assert code == 0, err
    assert '"status": "done"' in out and '"status": "skipped"' not in out       # a code change rebuilds
    doc = json.loads(out)                                                      # where the time went
    prof, flights = doc["profile"], doc["flights"]
    assert prof["flights_built"] == 2 and all(f["cpu_seconds"] > 0 for f in flights)
    assert set(prof["stage_wall_s"]) >= {"ingest", "pose", "velocity", "flap", "trim", "sysid"}
    assert prof["stage_wall_s"]["sysid"] == pytest.approx(sum(f["stage_seconds"]["sysid"] for f in flights), abs=2e-3)
    assert sum(prof["stage_wall_s"].values()) <= prof["flight_wall_s"] + 1e-3
    monkeypatch.setattr("samara_cli.campaign.source_fingerprint", lambda: "fixed")
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build)])
    assert code == 0, err
    model = build / "doublet_left_ccw" / "model.json"
    before = model.stat().st_mtime_ns
    (logs / "step_right_cw.args").write_text("--input-delay 0.019\n")   # only that flight's options change
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build), "-j", "1"])
    assert code == 0, err
    assert "1 built, 1 up to date" in out and "step_right_cw" in err
    assert model.stat().st_mtime_ns == before
    (build / "doublet_left_ccw" / "trim.parquet").unlink()                # an artifact gone: rebuilt
    code, out, err = run_cli(["campaign", str(logs), "-o", str(build), "-j", "1"])
    assert code == 0 and "1 built, 1 up to date" in out and (build / "doublet_left_ccw" / "trim.parquet").exists()


def test_a_bad_flight_fails_alone_and_bad_args_are_one_line(campaign, tmp_path):
    logs, _ = campaign
    bad = tmp_path / "logs"
    shutil.copytree(logs, bad)
    (bad / "doublet_left_ccw.csv").write_text("not a marker log\n")
    code, out, err = run_cli(["campaign", str(bad), "-o", str(tmp_path / "build"), "-j", "1"])
    assert code == 1
    assert "doublet_left_ccw: failed:" in err and "1 built" in out
    assert (tmp_path / "build" / "step_right_cw" / "model.json").exists()
    (bad / "step_right_cw.args").write_text("--no-such-option\n")
    code, _, err = run_cli(["campaign", str(bad), "-o", str(tmp_path / "build")])
    assert code == 1
    one_error_line(err, bad / "step_right_cw.args")
    # options that parse but do not go together (checked by samara run's own rules) name the file too
    (bad / "step_right_cw.args").write_text("--trim-from 2.0  # no --trim-to\n")
    code, _, err = run_cli(["campaign", str(bad), "-o", str(tmp_path / "build")])
    assert code == 1
    assert "give both --trim-from and --trim-to" in one_error_line(err, bad / "step_right_cw.args")
    (bad / "step_right_cw.args").write_text("--n-sigma nan\n")
    code, _, err = run_cli(["campaign", str(bad), "-o", str(tmp_path / "build")])
    assert code == 1
    assert "--n-sigma must be a finite number above 0" in one_error_line(err, bad / "step_right_cw.args")
