"""Issue 13: incomplete marker sets, the vertical axis, and the simulator's real-world variants
(host-clock stamps, rigid-body logs with a vehicle file) through the command line.

Truth: the simulator's truth file and per-frame truth; counts written by the test itself.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from samara_cli.errors import StageError
from samara_cli.formats.markerlog import MarkerLog
from samara_cli.ingest import IngestParameters, ingest
from samara_cli.simulate import writers

from support.clihelp import run_cli


@pytest.fixture(scope="module")
def flight():
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.truth import FlightSpec, simulate_flight

    return simulate_flight(FlightSpec(rate_hz=250.0, input_rate_hz=50.0, trim_s=2.5, manoeuvre_s=0.5, seed=8,
                                      measurement=Measurement.none()))


def four_marker_log(empty: int | None = 3) -> MarkerLog:
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(50, 4, 3))
    if empty is not None:
        xyz[:, empty] = np.nan
    return MarkerLog(np.arange(50) / 100.0, np.arange(50), ("a", "b", "c", "Marker_52"), xyz, rate_hz=100.0,
                     meta={"format": "test", "length_unit": "m"})


def test_a_marker_never_seen_is_dropped_with_a_warning():
    t = ingest(four_marker_log())
    assert "Marker_52.x" not in t and "c.x" in t
    assert any("never seen" in w and "Marker_52" in w for w in t.summary["warnings"])
    assert t.summary["markers_never_seen"] == ["Marker_52"]


def test_too_few_markers_with_data_is_still_an_error():
    log = four_marker_log()
    xyz = log.xyz_m.copy()
    xyz[:, 2] = np.nan
    from samara_cli.errors import FormatError

    with pytest.raises(FormatError, match="has no data"):
        ingest(MarkerLog(log.t_s, log.frame, log.names, xyz, rate_hz=100.0, meta=log.meta))


def test_markers_option_selects_and_renames():
    t = ingest(four_marker_log(None), IngestParameters(markers=("root=a", "tip=c", "b")))
    assert [c for c in t.names if c.endswith(".x")] == ["root.x", "tip.x", "b.x"]
    assert any("not selected" in w and "Marker_52" in w for w in t.summary["warnings"])


def test_c3d_with_empty_slots_ingests_with_a_warning(flight, tmp_path):
    log = flight.log
    xyz = np.concatenate([log.xyz_m, np.full((log.n_frames, 2, 3), np.nan)], axis=1)
    c3d = MarkerLog(log.t_s, log.frame, log.names + ("Marker_52", "Marker_53"), xyz, rate_hz=log.rate_hz)
    path = tmp_path / "slots.c3d"
    writers.write_c3d(c3d, path)
    code, out, err = run_cli(["ingest", path, "-o", tmp_path / "m.parquet", "--json"])
    assert code == 0, err
    assert "never seen" in err and "Marker_52" in err
    assert json.loads(out)["summary"]["up_axis_source"] == "stated by the file"


def test_vertical_axis_assumed_when_the_file_does_not_say(flight, tmp_path):
    path = tmp_path / "f.trc"
    writers.write_trc(flight.log, path)
    code, out, err = run_cli(["ingest", path, "-o", tmp_path / "m.parquet", "--json"])
    assert code == 0, err
    assert json.loads(out)["summary"]["up_axis_source"].startswith("assumed")


def test_y_up_flight_ingested_as_z_up_fails_at_pose_naming_the_fix(flight, tmp_path):
    from samara_cli.formats.detect import read_marker_log
    from samara_cli.pose import pose_stage
    from samara_cli.vehicle import DEFAULT_VEHICLE

    path = tmp_path / "f.trc"
    writers.write_trc(flight.log, path)
    markers = ingest(read_marker_log(path), IngestParameters(up="z"), DEFAULT_VEHICLE)
    with pytest.raises(StageError, match=r"world y axis .* --up y"):
        pose_stage(markers, DEFAULT_VEHICLE)
    good = pose_stage(ingest(read_marker_log(path), IngestParameters(), DEFAULT_VEHICLE), DEFAULT_VEHICLE)
    assert good.summary["spin_axis_tilt_deg"] < 30
    assert good.summary["implied_beta0_rad"] == pytest.approx(float(np.mean(flight.frames["beta0"])), abs=0.02)


@pytest.mark.parametrize("lost", [0, 1])
def test_simulate_host_clock_csv_then_ingest(tmp_path, lost):
    log = tmp_path / "h.csv"
    code, _, err = run_cli(["simulate", "-o", log, "--format", "csv", "--host-clock", "--lost-frames", str(lost),
                            "--rate", "250", "--input-rate", "50", "--trim", "2", "--manoeuvre", "1"])
    assert code == 0, err
    truth = json.loads((tmp_path / "h.truth.json").read_text())
    hc = truth["host_clock"]
    assert len(hc["lost_frames"]) == lost and hc["step_s"]["max"] > 0.02
    assert "frame" not in log.read_text().splitlines()[0].split(",")
    code, out, err = run_cli(["ingest", log, "-o", tmp_path / "m.parquet", "--json"])
    assert code == 0, err
    s = json.loads(out)["summary"]
    assert s["clock"]["method"] == "fitted" and s["clock"]["lost_frames"] == lost
    assert s["segments"] == 1 + lost and s["clock"]["duplicates_dropped"] == hc["duplicates"]
    if lost:
        assert s["breaks"][0]["frame"] == hc["lost_frames"][0] + 1
    code, out, err = run_cli(["ingest", log, "--clock", "stamps", "-o", tmp_path / "s.parquet", "--json"])
    assert code == 0 and json.loads(out)["summary"]["segments"] > 2          # what the stamps did before


@pytest.mark.parametrize("fmt", ["rb-motive", "rb-mocap4r2"])
def test_simulate_rigid_body_then_ingest_and_pose(tmp_path, fmt):
    ext = ".csv" if fmt == "rb-motive" else ".mcap"
    log = tmp_path / ("r" + ext)
    code, _, err = run_cli(["simulate", "-o", log, "--format", fmt, "--decoy-bodies", "2", "--spin", "cw",
                            "--rate", "250", "--input-rate", "50", "--trim", "2", "--manoeuvre", "1"])
    assert code == 0, err
    truth = json.loads((tmp_path / "r.truth.json").read_text())
    assert truth["rigid_body"]["decoys"] == ["wand1", "wand2"]
    code, _, err = run_cli(["ingest", log, "-o", tmp_path / "m.parquet"])
    assert code == 1 and "wand2" in err and "--rigid-body" in err
    code, _, err = run_cli(["ingest", log, "--rigid-body", "samara", "-o", tmp_path / "m.parquet"])
    assert code == 0, err
    code, out, err = run_cli(["pose", tmp_path / "m.parquet", "--vehicle", tmp_path / "r.vehicle.toml",
                              "-o", tmp_path / "p.parquet", "--json"])
    assert code == 0, err
    s = json.loads(out)["summary"]
    assert s["spin_sense"] == "cw" and s["origin_to_cg"]["given_m"] == truth["rigid_body"]["origin_to_cg_m"]
