"""The pose command's speed-ups change no bit: the rigid fit on several threads against one
thread, the pose table in two parts (:func:`samara_cli.pose.pose_begin`) against the whole stage,
and ``samara pose`` (columns written while the summary is computed, the inputs hashed on a
second thread) against the plain chain ``write_artifact(pose_step(...))``; an error in the
summary leaves no file. On a simulated flight with dropouts and label swaps, and on a real
Vicon export."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from samara_cli import posefit
from samara_cli.artifacts import read_table, write_table
from samara_cli.errors import StageError
from samara_cli.pose import PoseParams, marker_columns, pose_begin, pose_stage
from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
from samara_cli.steps import pose_step, pose_step_begin, write_artifact, write_artifact_overlapped
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

from support.clihelp import run_cli
from support.vicon_box import BOX, vicon_box

V = DEFAULT_VEHICLE
FIELDS = [f.name for f in dataclasses.fields(posefit.RigidFit)]


def _markers(seed: int = 4, duration_s: float = 3.0) -> Table:
    fl = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4, dropout_rate=0.03, burst_rate_hz=1.0,
                                                            swap_rate_hz=1.0), duration_s=duration_s, seed=seed), V)
    log = fl.log
    cols = {"t": log.t_s, "frame": log.frame, "segment": np.zeros(log.n_frames, np.int64)}
    for i, name in enumerate(log.names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = log.xyz_m[:, i, c]
    return Table(cols, {"t": "s"}, {"stage": "markers"})


def _same_bits(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.dtype == b.dtype and a.shape == b.shape and np.ascontiguousarray(a).tobytes() == \
        np.ascontiguousarray(b).tobytes()


@pytest.fixture(scope="module")
def markers() -> Table:
    return _markers()


@pytest.mark.parametrize("workers", [2, 3, 7])
@pytest.mark.parametrize("chunk", [97, 256])
def test_fit_on_threads_has_the_bits_of_one_thread(markers, workers, chunk):
    cols = marker_columns(markers, V.marker_names)
    n = markers.n_rows
    rng = np.random.default_rng(workers)
    # whole chunks mostly incomplete (the general path) besides the scattered dropouts (deferred)
    cols = [[c.copy() for c in trip] for trip in cols]
    for s in range(0, n, 5 * chunk):
        k = slice(s, s + chunk)
        cols[1][0][k][rng.random(min(chunk, n - s)) < 0.7] = np.nan
    track = np.asarray(V.cg_body_m)[None, :]
    one = posefit.fit_rigid_columns(V.markers_body_m, cols, chunk_frames=chunk, track_m=track)
    assert (one.reason == posefit.REASON_MISSING).any() and one.valid.mean() > 0.3
    many = posefit.fit_rigid_columns(V.markers_body_m, cols, chunk_frames=chunk, track_m=track, workers=workers)
    for f in FIELDS:
        assert _same_bits(getattr(many, f), getattr(one, f)), f
    w = [np.full(n, 1.0 + i) for i in range(len(cols))]            # the weighted path too
    one_w = posefit.fit_rigid_columns(V.markers_body_m, cols, w, chunk_frames=chunk)
    many_w = posefit.fit_rigid_columns(V.markers_body_m, cols, w, chunk_frames=chunk, workers=workers)
    for f in FIELDS:
        assert _same_bits(getattr(many_w, f), getattr(one_w, f)), f


def test_pose_stage_is_the_same_on_one_thread(markers, monkeypatch):
    two = pose_stage(markers, V)
    monkeypatch.setenv("SAMARA_THREADS", "1")
    one = pose_stage(markers, V)
    assert one.meta == two.meta and one.names == two.names
    for c in one.names:
        assert _same_bits(one[c], two[c]), c
    assert two.summary["swaps_repaired"] > 0 and two.summary["gaps_filled"]["frames"] > 0


def test_pose_begin_gives_the_columns_of_pose_stage(markers):
    whole = pose_stage(markers, V)
    columns, finish = pose_begin(markers, V)
    assert columns.names == whole.names and dict(columns.units) == dict(whole.units)
    for c in whole.names:
        assert _same_bits(columns[c], whole[c]), c
        assert not columns[c].flags.writeable
    out = finish()
    assert out.meta == whole.meta
    for c in whole.names:
        assert _same_bits(out[c], columns[c]), c


@pytest.mark.parametrize("ext", ["parquet", "mcap"])
def test_overlapped_write_gives_the_bytes_of_write_artifact(tmp_path, markers, ext):
    src = tmp_path / "markers.parquet"
    write_table(markers, src)
    veh = tmp_path / "vehicle.toml"
    veh.write_text(vehicle_toml(V))
    params = PoseParams(max_gap_frames=2)
    ref = write_artifact(pose_step(read_table(src), V, params, src), tmp_path / f"ref.{ext}", [src, veh])
    columns, finish = pose_step_begin(read_table(src), V, params, src)
    out = write_artifact_overlapped(columns, finish, tmp_path / "sub" / f"pose.{ext}", lambda: [src, veh])
    assert (tmp_path / "sub" / f"pose.{ext}").read_bytes() == (tmp_path / f"ref.{ext}").read_bytes()
    assert out.meta == ref.meta


def test_command_writes_the_bytes_of_the_plain_chain(tmp_path, markers, monkeypatch):
    src = tmp_path / "markers.parquet"
    write_table(markers, src)
    veh = tmp_path / "vehicle.toml"
    veh.write_text(vehicle_toml(V))
    write_artifact(pose_step(read_table(src), V, PoseParams(), src), tmp_path / "ref.parquet", [src, veh])
    for threads in ("1", "2"):
        monkeypatch.setenv("SAMARA_THREADS", threads)
        code, _, err = run_cli(["pose", src, "--vehicle", veh, "-o", tmp_path / f"pose{threads}.parquet", "--json"])
        assert code == 0, err
        assert (tmp_path / f"pose{threads}.parquet").read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def test_an_error_in_the_summary_leaves_no_file(tmp_path, markers):
    p = tmp_path / "pose.parquet"
    write_table(markers, p)
    before = p.read_bytes()
    columns, _ = pose_begin(markers, V)

    def finish() -> Table:
        raise StageError("the vehicle spins about the world y axis")

    with pytest.raises(StageError, match="world y axis"):
        write_artifact_overlapped(columns, finish, p, lambda: [])
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["pose.parquet"]


def test_command_spin_axis_error_leaves_no_output(tmp_path, markers):
    """A log ingested with the wrong up axis (y and z swapped): the spin axis, found in the
    summary part while the columns are being written, is horizontal -> exit 1, no file."""
    cols = dict(markers.columns)
    for name in V.marker_names:
        cols[f"{name}.y"], cols[f"{name}.z"] = markers[f"{name}.z"], -markers[f"{name}.y"]
    src = tmp_path / "markers.parquet"
    write_table(Table(cols, markers.units, markers.meta), src)
    veh = tmp_path / "vehicle.toml"
    veh.write_text(vehicle_toml(V))
    code, out, err = run_cli(["pose", src, "--vehicle", veh, "-o", tmp_path / "pose.parquet"])
    assert code == 1 and "spins about the world" in err, err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["markers.parquet", "vehicle.toml"]


def test_real_vicon_export_same_bits_and_bytes(tmp_path, monkeypatch):
    """A box carried by hand in a Vicon Nexus export (100 Hz, mm, real gaps): the pose on two
    threads in small chunks and written by the overlapped path, against one thread and the
    plain write."""
    tab, _, veh = vicon_box()
    body = veh.markers_body_m
    cols = marker_columns(tab, BOX)
    one = posefit.fit_rigid_columns(body, cols, chunk_frames=64)
    two = posefit.fit_rigid_columns(body, cols, chunk_frames=64, workers=2)
    assert (~one.valid).any()                         # the export's own gaps
    for f in FIELDS:
        assert _same_bits(getattr(two, f), getattr(one, f)), f
    params = PoseParams(max_gap_frames=0)
    monkeypatch.setenv("SAMARA_THREADS", "1")
    ref = pose_stage(tab, veh, params)
    write_artifact(ref, tmp_path / "ref.parquet", [])
    monkeypatch.setenv("SAMARA_THREADS", "2")
    columns, finish = pose_begin(tab, veh, params)
    write_artifact_overlapped(columns, finish, tmp_path / "pose.parquet", lambda: [])
    assert (tmp_path / "pose.parquet").read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def _chain_reference(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """sign_continuous by its definition, one frame at a time in Python: a valid frame is
    flipped when the negative dot products (w, x, y, z summed in turn, unflipped values) along
    the chain of valid frames up to it are odd in number; the first valid one when w < 0."""
    out = q.copy()
    prev = None
    odd = False
    for k in range(q.shape[1]):
        if not (valid[k] and np.isfinite(q[0, k])):
            continue
        if prev is None:
            odd = bool(q[0, k] < 0)
        else:
            d = q[0, k] * q[0, prev]
            for i in range(1, 4):
                d += q[i, k] * q[i, prev]
            odd ^= bool(d < 0)
        if odd:
            out[:, k] = -q[:, k]
        prev = k
    return out


@pytest.mark.parametrize("n", [0, 1, 7, 4096 + 3])
@pytest.mark.parametrize("block", [1, 5, 1 << 16])
def test_sign_chain_in_blocks_is_the_definition(n, block, monkeypatch):
    from samara_cli import quaternion

    monkeypatch.setattr(quaternion, "CHAIN_BLOCK", block)
    rng = np.random.default_rng(n + block)
    q = rng.normal(size=(4, n))
    q /= np.linalg.norm(q, axis=0)
    if n > 3:                  # neighbours exactly 90° apart in the 4-space (dot exactly ±0)
        q[:, 1::5] = np.array([[0.0], [1.0], [0.0], [-0.0]])
        q[:, 2::5] = np.array([[1.0], [0.0], [-0.0], [0.0]])
    q[:, rng.random(n) < 0.2] = np.nan
    valid = rng.random(n) > 0.3
    for v in (valid, np.ones(n, bool)):
        got = q.copy()
        quaternion.sign_continuous_soa(got, v)
        assert got.tobytes() == _chain_reference(q, v).tobytes()
