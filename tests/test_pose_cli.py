"""`samara pose` and `samara velocity` on the command line: files, provenance, options, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from samara_cli.artifacts import read_table, write_table
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.table import Table, sha256_file
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

from support.clihelp import run_cli


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pose_cli")
    fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4), duration_s=1.0, seed=4), DEFAULT_VEHICLE)
    log = fl.log
    cols = {"t": log.t_s, "frame": log.frame, "segment": np.zeros(log.n_frames, np.int64)}
    for i, name in enumerate(log.names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = log.xyz_m[:, i, c]
    markers = d / "markers.parquet"
    write_table(Table(cols, {"t": "s"}, {"stage": "markers"}), markers)
    vehicle = d / "vehicle.toml"
    vehicle.write_text(vehicle_toml(DEFAULT_VEHICLE).replace('spin = "auto"', 'spin = "cw"'))
    return d, markers, vehicle


def test_pose_then_velocity(files):
    d, markers, vehicle = files
    pose = d / "pose.parquet"
    code, out, err = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(pose), "--json",
                              "--residual-threshold-mm", "3", "--max-gap-frames", "2"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["output"] == str(pose) and doc["summary"]["frames"] == 501
    t = read_table(pose)
    assert t.stage == "pose" and t["valid"].all()
    assert t.parameters["residual_threshold_mm"] == 3.0 and t.parameters["max_gap_frames"] == 2
    inputs = t.meta["inputs"]
    assert [i["name"] for i in inputs] == ["markers.parquet", "vehicle.toml"]
    assert inputs[1]["sha256"] == sha256_file(vehicle)

    kin = d / "kinematics.mcap"
    code, out, err = run_cli(["velocity", str(pose), "-o", str(kin), "--json"])
    assert code == 0, err
    s = json.loads(out)["summary"]
    assert s["spin"] == "ccw"
    # the vehicle file says cw: a warning on stderr, recorded in the summary
    assert "samara: warning:" in err and "cw" in err
    k = read_table(kin)
    assert k.stage == "kinematics" and "omega" in k and "psi_w" in k
    assert abs(np.nanmedian(k["omega"]) - 50) < 1

    code, out, err = run_cli(["velocity", str(pose), "-o", str(d / "k2.parquet"), "--method", "savgol",
                              "--savgol-window", "21", "--spin", "ccw"])
    assert code == 0 and "warning" not in err
    assert read_table(d / "k2.parquet").parameters["savgol_window"] == 21


def test_errors_are_one_line(files):
    d, markers, vehicle = files
    code, _, err = run_cli(["pose", str(markers), "--vehicle", str(d / "nope.toml"), "-o", str(d / "p.parquet")])
    assert code == 1 and err.startswith("samara: error:") and "nope.toml" in err and len(err.splitlines()) == 1
    other = d / "other.toml"
    other.write_text(vehicle_toml(DEFAULT_VEHICLE).replace("tip_te", "tip_x"))
    code, _, err = run_cli(["pose", str(markers), "--vehicle", str(other), "-o", str(d / "p.parquet")])
    assert code == 1 and "tip_x.x" in err and "markers.parquet" in err and len(err.splitlines()) == 1
    code, _, err = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(d / "p.csv")])
    assert code == 1 and "extension" in err
    code, _, err = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(d / "p.parquet"),
                            "--max-gap-frames", "-2"])
    assert code == 2
    code, _, err = run_cli(["velocity", str(markers), "-o", str(d / "k.parquet")])
    assert code == 1 and "pose table" in err and "markers.parquet" in err
    code, _, err = run_cli(["velocity", str(d / "pose.parquet"), "-o", str(d / "k.parquet"),
                            "--method", "savgol", "--savgol-window", "4"])
    assert code == 2
