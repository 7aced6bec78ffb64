"""Input channels may not take the name of a column the stages write (``RESERVED_NAMES``):
the pose, velocity, flap and trim stages carry every input channel into their tables beside
their own columns (trim also as ``d_<name>``, flap with ``<name>_l1``, ``<name>_l2``), so a
channel named like one of them would overwrite it. The reserved names are checked against the
columns the stages actually write.

The markers and kinematics tables are built here from a closed-form helical flight
(:mod:`support.helix`), not by the simulator; the input log is written with the csv module.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from samara_cli.errors import InputError
from samara_cli.flap import revolutions_table
from samara_cli.formats.inputs import RESERVED_NAMES, channel_name, read_table_channels
from samara_cli.pose import pose_stage
from samara_cli.table import Table, stage_table
from samara_cli.trim import trim_table
from samara_cli.vehicle import DEFAULT_VEHICLE
from samara_cli.velocity import velocity_stage

from support.helix import Helix, helix_kinematics, helix_pose


def _markers() -> Table:
    h = Helix(duration_s=0.4)
    t = h.t0 + np.arange(int(round(h.duration_s * h.rate_hz)) + 1) / h.rate_hz
    p = helix_pose(h, t)
    V = DEFAULT_VEHICLE
    pos = np.stack([p["x"], p["y"], p["z"]], -1)
    mk = pos[:, None, :] + np.einsum("nij,mj->nmi", p["R"], V.markers_body_m - V.cg_body_m)
    mk = mk + np.random.default_rng(4).normal(0.0, 1e-4, mk.shape)
    mk[100:110, 2] = np.nan              # one marker lost for a while: two-marker frames
    cols: dict[str, np.ndarray] = {"t": t, "frame": np.arange(t.size, dtype=np.int64),
                                   "segment": np.zeros(t.size, np.int64)}
    for i, name in enumerate(V.marker_names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = mk[:, i, c]
    return Table(cols, {"t": "s"})


def _lower(names: set[str]) -> set[str]:
    """The names a channel can take (:func:`channel_name` gives lower case only)."""
    return {c for c in names if channel_name(c) == c}


def test_every_column_the_pose_and_velocity_stages_write_is_reserved():
    pose = pose_stage(_markers(), DEFAULT_VEHICLE)
    assert "two_marker" in pose and np.asarray(pose["two_marker"]).any()
    own = {c for c in pose.names if not c.endswith(".res")}       # per-marker residuals: any marker name
    assert own - RESERVED_NAMES == set()
    kin = velocity_stage(pose)
    assert set(kin.names) - set(pose.names) - RESERVED_NAMES == set()


def test_every_column_the_flap_and_trim_stages_write_is_reserved():
    """θ0 is the one input here: its mean ``theta0`` is the input channel itself, its moments
    and perturbation are reserved (another channel named so would overwrite them)."""
    kin, _ = helix_kinematics(Helix(duration_s=3.0), noise_m=1e-4)
    revs = revolutions_table(stage_table("kinematics", kin, {"t": "s"}))
    assert _lower(set(revs.names)) - {"theta0"} - RESERVED_NAMES == set()
    trim = trim_table(revs)
    assert {"d_theta0", "theta0_l1"} <= set(trim.names)
    assert _lower(set(trim.names)) - {"theta0"} - RESERVED_NAMES == set()


@pytest.mark.parametrize("name", ["two_marker", "n_markers", "filled", "t_start", "d_u"])
def test_an_input_channel_named_like_a_pose_column_is_refused(tmp_path: Path, name: str):
    path = tmp_path / "inputs.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "theta0_deg", name])
        for k in range(50):
            w.writerow([f"{0.01 * k:.3f}", f"{0.5 * np.sin(0.3 * k):.6f}", "1"])
    with pytest.raises(InputError, match=f"input column '{name}' would overwrite"):
        read_table_channels(str(path), ("theta0_deg", name))
    assert read_table_channels(str(path), ("theta0_deg",)).channels[0].name == "theta0"
