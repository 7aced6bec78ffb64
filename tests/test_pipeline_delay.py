"""`samara run` estimates the input delay of a short flight from its own kinematics table
(:attr:`samara_cli.pipeline.FlightOptions.delay_from_kinematics`): the pose is computed once,
and the run folder holds the same bytes as the estimate computing its own pose and velocity;
a velocity stage that fails still leaves the markers and pose tables on disk."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from samara_cli import pose, steps
from samara_cli.errors import StageError
from samara_cli.pipeline import FlightOptions, run_flight

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_logs"
LOG = SAMPLE / "3211_right_ccw.trc"
INPUTS = SAMPLE / "3211_right_ccw.inputs.csv"
NAMES = ("markers.parquet", "pose.parquet", "kinematics.parquet", "revolutions.parquet", "trim.parquet")


def _count_pose(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    real = pose.pose_stage

    def counted(*a: Any, **k: Any) -> Any:
        calls[0] += 1
        return real(*a, **k)

    monkeypatch.setattr(pose, "pose_stage", counted)
    return calls


def test_one_pose_and_the_same_bytes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count_pose(monkeypatch)
    opt = FlightOptions(sysid=None)
    res = run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "a", opt)
    assert calls[0] == 1
    assert res.tables["ingest"].summary["input_delay"]["identified"]
    assert sum(res.seconds.values()) > 0
    for other, beside in (("b", True), ("c", False)):
        run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / other,
                   dataclasses.replace(opt, delay_from_kinematics=False, delay_beside_pose=beside))
        for name in NAMES:
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / other / name).read_bytes(), (other, name)
    assert calls[0] == 5                         # the estimate's own pose in runs b and c


def test_not_default_pose_parameters_computes_its_own(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count_pose(monkeypatch)
    opt = FlightOptions(pose=dataclasses.replace(pose.PoseParams(), max_gap_frames=5), sysid=None)
    run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "a", opt)
    assert calls[0] == 2


@pytest.mark.parametrize("from_kinematics", [True, False])
def test_failing_pose_leaves_the_complete_markers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   from_kinematics: bool) -> None:
    """Both ways of estimating the delay (from this run's kinematics; beside the pose): a pose
    that fails leaves the markers table of a good run, and no pose table."""
    ref = run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "good", FlightOptions(sysid=None))
    assert ref.tables["ingest"].summary["input_delay"]["identified"]

    def fail(*a: Any, **k: Any) -> Any:
        raise StageError("pose broke")

    monkeypatch.setattr(steps, "pose_step", fail)
    opt = FlightOptions(sysid=None, delay_from_kinematics=from_kinematics)
    with pytest.raises(StageError, match="pose broke"):
        run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "a", opt)
    assert (tmp_path / "a" / "markers.parquet").read_bytes() == (tmp_path / "good" / "markers.parquet").read_bytes()
    assert not (tmp_path / "a" / "pose.parquet").exists()


@pytest.mark.parametrize("from_kinematics", [True, False])
def test_failing_velocity_leaves_markers_and_pose(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  from_kinematics: bool) -> None:
    ref = run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "good", FlightOptions(sysid=None))
    assert ref.paths

    def fail(*a: Any, **k: Any) -> Any:
        raise StageError("velocity broke")

    monkeypatch.setattr(steps, "velocity_step", fail)
    opt = FlightOptions(sysid=None, delay_from_kinematics=from_kinematics)
    with pytest.raises(StageError, match="velocity broke"):
        run_flight(LOG, SAMPLE / "vehicle.toml", INPUTS, tmp_path / "a", opt)
    for name in ("markers.parquet", "pose.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "good" / name).read_bytes(), name
    assert not (tmp_path / "a" / "kinematics.parquet").exists()
