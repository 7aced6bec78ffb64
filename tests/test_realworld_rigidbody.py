"""Rigid-body logs samara has never seen, run through ``samara run`` exactly as the README says.

The logs come from a second, independent generator (``tests/support/monocopter.py``, no
``samara_cli`` code): a monocopter spinning at 6.5–7.7 Hz about a tip-path plane banked into a
helical turn, the tracker's rigid-body frame rotated arbitrarily off the body frame and its
origin 5 cm off the CG, written as

- a Motive 1.23 CSV rigid-body export (three bodies, their Rigid Body Marker and labelled
  Marker columns, millimetres, y-up, blank cells, a frame counter starting at 10407 with frames
  missing),
- a plain ``t,x,y,z,qw,qx,qy,qz`` CSV stamped by a host PC (one-sided latency 0.8–34 ms, stalls
  and catch-up bursts, re-read duplicates, a 15 ppm clock drift),
- ROS 2 ``geometry_msgs/msg/PoseStamped`` in MCAP (two bodies, header stamps from the host).

Each goes through ``samara run`` in a subprocess with a vehicle file holding ``[rigid_body]``;
the spin rate, the number of revolutions, the turn radius and the speed are compared with
numbers computed here from the generator's parameters:

- Ω = 2π f (host clocks: in host seconds, Ω / (1 + drift)); mean of the revolutions within 0.05 %;
- revolutions: complete 2π turns of the span azimuth (in samara's z-up world: the file's world
  rotated by the documented Rx(+90°) for Motive) inside each run of contiguous frames (an
  untracked frame, even at a 2π crossing, does not lose a revolution: DESIGN.md §4);
- r_turn = R (trim divides the circle through per-revolution positions by the arc's sinc);
- u = the chord speed u·sin(Δ/2)/(Δ/2), Δ the heading change over one revolution.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from support import monocopter as mc

ROOT = Path(__file__).resolve().parents[1]
DRIFT_PPM = 15.0


def samara(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "samara_cli", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=300)


def runs_of(frames: np.ndarray) -> list[np.ndarray]:
    return np.split(np.arange(frames.size), np.flatnonzero(np.diff(frames) > 1) + 1)


def kept_revolutions(phi: np.ndarray, runs: list[np.ndarray], untracked: np.ndarray) -> tuple[int, int]:
    """(complete turns, complete turns whose two crossings have tracked samples either side)."""
    complete = kept = 0
    for r in runs:
        lev = np.floor(phi[r] / (2 * math.pi))
        cross = np.flatnonzero(np.diff(lev) != 0)          # crossing between r[c] and r[c + 1]
        clean = ~(untracked[r[cross]] | untracked[r[cross + 1]])
        complete += max(cross.size - 1, 0)
        kept += int(np.sum(clean[:-1] & clean[1:]))
    return complete, kept


def world_azimuth_track(track: mc.Track, yaw_deg: float) -> np.ndarray:
    Rz = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    return mc.span_azimuth(np.einsum("ij,njk->nik", Rz, track.R_wb))


def results(out: Path) -> dict[str, object]:
    rev = pq.read_table(out / "revolutions.parquet").to_pydict()
    trim = pq.read_table(out / "trim.parquet").to_pydict()
    ingest = json.loads(pq.read_schema(out / "markers.parquet").metadata[b"samara"])["summary"]
    return {"omega": float(np.mean(rev["omega"])), "revs": len(rev["omega"]),
            "r_turn": float(np.nanmedian(np.asarray(trim["r_turn"], float))),
            "u": float(np.median(trim["u"])), "psi_dot": float(np.nanmedian(np.asarray(trim["psi_cg_dot"], float))),
            "ingest": ingest}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, object]]:
    d = tmp_path_factory.mktemp("unseen")
    cases: dict[str, dict[str, object]] = {}

    # --- Motive 1.23 export: 240 Hz, ccw, left turn, frames missing, blank cells ---------------
    m = mc.Monocopter(rate_hz=240.0, spin=1, turn=1, noise_pos_m=5e-5, noise_att_rad=3e-4)
    frames_all = 10407 + np.arange(int(m.duration_s * m.rate_hz))
    drop = np.zeros(frames_all.size, bool)
    drop[[500]] = True
    drop[1200:1202] = True
    drop[1700:1705] = True
    frames = frames_all[~drop]
    tr = mc.fly(m, (frames - frames[0]) / m.rate_hz)
    yaw = 37.0
    pos, R = mc.plain_world(tr.origin, tr.R_wt, yaw, (1.2, -0.8, 0.05))
    pos, R = pos @ mc.ZUP_TO_YUP.T, np.einsum("ij,njk->nik", mc.ZUP_TO_YUP, R)
    q = mc.wxyz(R)
    untracked = np.random.default_rng(5).random(frames.size) < 0.004
    untracked[900:904] = True
    pos[untracked] = np.nan
    q[untracked] = np.nan
    n = frames.size
    pad = mc.MotiveBody("ground_pad", 1, np.tile([0.5, 0.01, -0.3], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)),
                        np.array([[0.05, 0, 0], [0, 0, 0.05], [-0.04, 0, -0.03]]))
    wq = Rotation.from_rotvec(np.outer(np.linspace(0, 3, n), [0.2, 1, 0.1])).as_quat()[:, [3, 0, 1, 2]]
    wand = mc.MotiveBody("wand", 3, np.stack([np.linspace(0, 1, n), np.full(n, 1.0), np.zeros(n)], 1), wq,
                         np.array([[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]))
    veh = mc.MotiveBody("Monocopter", 2, pos, q, np.array([[0.0, 0, 0], [0.12, 0.01, 0], [0.1, -0.03, 0.005]]))
    mc.write_motive_csv(str(d / "take.csv"), frames, m.rate_hz, [pad, veh, wand])
    (d / "motive.toml").write_text(mc.vehicle_toml(m, "axes"))
    complete, kept = kept_revolutions(m.spin * world_azimuth_track(tr, yaw), runs_of(frames), untracked)
    cases["motive"] = {"m": m, "src": "take.csv", "vehicle": "motive.toml", "extra": ["--rigid-body", "Monocopter"],
                       "omega": m.omega, "complete": complete, "revs": kept, "segments": 4, "duplicates": 0,
                       "dir": d}

    # --- plain pose CSV, host stamps: cw, right turn ------------------------------------------
    m2 = mc.Monocopter(spin=-1, turn=-1, seed=2, noise_pos_m=5e-5, noise_att_rad=3e-4)
    tr2 = mc.fly(m2)
    st, idx = mc.host_stamps(tr2.t.size, m2.rate_hz, 7, drift_ppm=DRIFT_PPM)
    p2, R2 = mc.plain_world(tr2.origin, tr2.R_wt, -65.0, (0.4, 2.2, 0.0))
    mc.write_plain_csv(str(d / "flight.csv"), st, p2[idx], mc.wxyz(R2)[idx])
    (d / "plain.toml").write_text(mc.vehicle_toml(m2))
    c2, k2 = kept_revolutions(m2.spin * world_azimuth_track(tr2, -65.0), [np.arange(tr2.t.size)],
                              np.zeros(tr2.t.size, bool))
    cases["plain"] = {"m": m2, "src": "flight.csv", "vehicle": "plain.toml", "extra": [],
                      "omega": m2.omega / (1 + DRIFT_PPM * 1e-6), "complete": c2, "revs": k2, "segments": 1,
                      "duplicates": int(idx.size - tr2.t.size)}

    # --- ROS 2 PoseStamped MCAP, host stamps: ccw, right turn, 7.7 Hz, two bodies -------------
    m3 = mc.Monocopter(spin=1, turn=-1, seed=3, noise_pos_m=5e-5, noise_att_rad=3e-4, spin_hz=7.7)
    tr3 = mc.fly(m3)
    st3, idx3 = mc.host_stamps(tr3.t.size, m3.rate_hz, 8, drift_ppm=DRIFT_PPM)
    q3 = mc.wxyz(tr3.R_wt)
    stg, _ = mc.host_stamps(300, 30.0, 9, dup_fraction=0.0)
    mc.write_ros2_mcap(str(d / "flight.mcap"), {
        "/vrpn_mocap/monocopter/pose": (st3, tr3.origin[idx3], q3[idx3]),
        "/vrpn_mocap/landing_pad/pose": (stg, np.zeros((300, 3)), np.tile([1.0, 0, 0, 0], (300, 1)))})
    (d / "ros.toml").write_text(mc.vehicle_toml(m3))
    c3, k3 = kept_revolutions(m3.spin * world_azimuth_track(tr3, 0.0), [np.arange(tr3.t.size)],
                              np.zeros(tr3.t.size, bool))
    cases["ros2"] = {"m": m3, "src": "flight.mcap", "vehicle": "ros.toml",
                     "extra": ["--rigid-body", "/vrpn_mocap/monocopter/pose"],
                     "omega": m3.omega / (1 + DRIFT_PPM * 1e-6), "complete": c3, "revs": k3, "segments": 1,
                     "duplicates": int(idx3.size - tr3.t.size)}

    for name, c in cases.items():
        out = d / f"build_{name}"
        # README: samara run SRC --vehicle V -o DIR (with --rigid-body NAME for several bodies)
        p = samara("run", str(c["src"]), "--vehicle", str(c["vehicle"]), *c["extra"], "-o", str(out), "--quiet",
                   cwd=d)
        assert p.returncode == 0, f"{name}: {p.stderr}"
        c["result"] = results(out)
        c["stderr"] = p.stderr
    return cases


@pytest.mark.parametrize("name", ["motive", "plain", "ros2"])
def test_unseen_rigid_body_logs_give_the_raw_numbers(logs: dict[str, dict[str, object]], name: str) -> None:
    c = logs[name]
    m: mc.Monocopter = c["m"]  # type: ignore[assignment]
    res: dict[str, object] = c["result"]  # type: ignore[assignment]
    ingest: dict[str, object] = res["ingest"]  # type: ignore[assignment]
    assert ingest["segments"] == c["segments"]
    clock: dict[str, object] = ingest["clock"]  # type: ignore[assignment]
    assert clock["duplicates_dropped"] == c["duplicates"]
    if name != "motive":
        assert clock["method"] == "fitted" and clock["lost_frames"] == 0
        lat: dict[str, float] = clock["latency"]  # type: ignore[assignment]
        assert lat["max_s"] < 0.035
    assert abs(float(res["omega"]) / float(c["omega"]) - 1) < 5e-4          # type: ignore[arg-type]
    assert res["revs"] == c["complete"]
    assert abs(float(res["r_turn"]) / m.R - 1) < 5e-3                        # type: ignore[arg-type]
    assert abs(float(res["u"]) / mc.chord_speed(m) - 1) < 3e-3               # type: ignore[arg-type]
    assert abs(float(res["psi_dot"]) / m.psi_dot - 1) < 1e-2                 # type: ignore[arg-type]
    assert "consistency" not in str(c["stderr"])                             # the checks pass on a true log


def test_motive_export_with_markers_read_as_markers_then_a_rigid_body_vehicle(
        logs: dict[str, dict[str, object]]) -> None:
    """Without a vehicle, a Motive export holding markers too is read as a marker log; pose with a
    [rigid_body]-only vehicle is then a one-line error saying what to do, not an internal error."""
    d: Path = logs["motive"]["dir"]  # type: ignore[assignment]
    assert samara("ingest", "take.csv", "-o", "m.parquet", cwd=d).returncode == 0
    p = samara("pose", "m.parquet", "--vehicle", "motive.toml", "-o", "p.parquet", cwd=d)
    assert p.returncode == 1 and "ingest the log again with --vehicle" in p.stderr
    assert "internal error" not in p.stderr and not (d / "p.parquet").exists()


def test_generator_is_what_it_says() -> None:
    """The generator's own geometry: bank into the turn, span azimuth rate spin·Ω, c_t offset."""
    m = mc.Monocopter(spin=-1, turn=1)
    tr = mc.fly(m)
    psi = mc.span_azimuth(tr.R_wb)
    rate = (psi[-1] - psi[0]) / (tr.t[-1] - tr.t[0])
    assert abs(rate / (m.spin * m.omega) - 1) < 2e-3
    np.testing.assert_allclose(np.einsum("nij,njk->nik", np.swapaxes(tr.R_wb, 1, 2), tr.R_wb),
                               np.broadcast_to(np.eye(3), tr.R_wb.shape), atol=1e-12)
    assert np.allclose(np.linalg.det(tr.R_wb), 1.0)
    np.testing.assert_allclose(tr.origin + np.einsum("nij,j->ni", tr.R_wt, m.c_t), tr.cg, atol=1e-12)
    v = np.gradient(tr.cg, tr.t, axis=0)
    np.testing.assert_allclose(np.hypot(v[5:-5, 0], v[5:-5, 1]), m.u, rtol=1e-4)
    st, idx = mc.host_stamps(5000, 250.0, 1)
    lat = st - 1712.25 - idx / 250.0 * (1 + 15e-6)
    assert lat.min() >= 0 and lat.max() <= 0.0345 and np.all(np.diff(st) >= 0)
    assert np.percentile(np.diff(st), 1) < 1e-4 and np.diff(st).max() > 0.018   # bursts and stalls


def _plain_log(d: Path, m: mc.Monocopter, fault: str) -> str:
    tr = mc.fly(m)
    st, idx = mc.host_stamps(tr.t.size, m.rate_hz, 11)
    q = mc.wxyz(tr.R_wt)
    pos = tr.origin
    if fault == "mirrored quaternion":   # a left-handed frame converted in the positions only: (w, x, -y, -z)
        q = q * np.array([1.0, 1.0, -1.0, -1.0])
    if fault == "world x and y swapped":  # a wrong axis map of the export's positions (left-handed)
        pos = pos[:, [1, 0, 2]]
    mc.write_plain_csv(str(d / "log.csv"), st, pos[idx], q[idx])
    return "log.csv"


@pytest.mark.parametrize("fault", ["none", "mirrored quaternion", "world x and y swapped"])
def test_consistency_checks_catch_a_mirrored_log(tmp_path: Path, fault: str) -> None:
    """DESIGN.md §4: the consistency checks warn (with their thresholds) on a mirrored quaternion
    or a wrong axis map of the positions, and stay silent on a true log. (A span/leading-edge
    swap in [rigid_body] is invisible to them: any vector in the tip-path plane has the same
    harmonics about its own azimuth; it shows as the pose summary's implied β0.)"""
    m = mc.Monocopter(spin=1, turn=1, seed=4, duration_s=7.0, noise_pos_m=5e-5, noise_att_rad=3e-4)
    src = _plain_log(tmp_path, m, fault)
    (tmp_path / "v.toml").write_text(mc.vehicle_toml(m, "axes"))
    p = samara("run", src, "--vehicle", "v.toml", "-o", "build", "--quiet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    failed = [ln for ln in p.stderr.splitlines() if "consistency check failed" in ln]
    pose = json.loads(pq.read_schema(tmp_path / "build" / "pose.parquet").metadata[b"samara"])["summary"]
    if fault == "none":
        assert failed == [] and pose["spin_sense_check"]["agrees"] is True
        return
    assert any("beta1s" in ln and "threshold ±3 deg" in ln for ln in failed), p.stderr
    assert any("disagree in handedness" in ln for ln in failed), p.stderr
    assert pose["spin_sense_check"]["agrees"] is False


def test_a_header_rate_that_is_no_rate_is_ignored(logs: dict[str, dict[str, object]], tmp_path: Path) -> None:
    """A Motive rigid-body export whose header states -500 Hz (capture and export): the clock
    comes from the time column, increasing at the true rate, and the summary says why (the
    marker readers' fix, found by the TRC fuzzer, applied to rigid-body logs too)."""
    import re

    from samara_cli.formats.rigidbody import read_rigid_body_log
    from samara_cli.rigidingest import ingest_rigid_body

    d: Path = logs["motive"]["dir"]  # type: ignore[assignment]
    m: mc.Monocopter = logs["motive"]["m"]  # type: ignore[assignment]
    lines = (d / "take.csv").read_text().split("\n")
    lines[0] = re.sub(r"(Frame Rate,)[0-9.]+", r"\g<1>-500", lines[0])
    src = tmp_path / "take.csv"
    src.write_text("\n".join(lines))
    rb = read_rigid_body_log(str(src), "motive", "Monocopter")
    assert rb.rate_hz is None
    said = rb.meta["warnings"]
    assert any("Export Frame Rate '-500' is not a frame rate: ignored" in w for w in said)
    table = ingest_rigid_body(rb)
    t, seg = table["t"], table["segment"]
    same = seg[1:] == seg[:-1]
    assert (np.diff(t)[same] > 0).all()
    assert abs(np.median(np.diff(t)) * m.rate_hz - 1) < 1e-3
    assert abs(table.summary["rate_hz"] / m.rate_hz - 1) < 1e-3


def _turn_in_the_frame_of_the_heading(m: mc.Monocopter) -> np.ndarray:
    """The body's rotation over one sample seen in the frame that turns with the heading:
    ``Q_{k+1} Q_kᵀ`` with ``Q = Rz(−ψ̇ t) R_wb`` (one matrix for every k in a steady turn)."""
    tr = mc.fly(m)
    q = Rotation.from_euler("z", -m.psi_dot * tr.t[:, None]).as_matrix() @ tr.R_wb
    return np.einsum("nij,nkj->nik", q[1:], q[:-1])


def test_generator_spin_references() -> None:
    """``spin_reference="heading"`` is a steady helical turn (the body's motion, seen from the frame
    that turns with the heading, is one rotation repeated); the default "world" reference wobbles
    about the tip-path-plane normal at twice the turn frequency by O(bank²)."""
    m = mc.Monocopter(spin=-1, turn=-1, R=0.5, duration_s=6.0, spin_reference="heading")
    a = _turn_in_the_frame_of_the_heading(m)
    np.testing.assert_allclose(a, np.broadcast_to(a[0], a.shape), atol=1e-12)
    psi = mc.span_azimuth(mc.fly(m).R_wb)
    assert abs((psi[-1] - psi[0]) / (m.duration_s - 1 / m.rate_hz) / (m.spin * m.omega) - 1) < 2e-3
    w = _turn_in_the_frame_of_the_heading(mc.Monocopter(spin=-1, turn=-1, R=0.5, duration_s=6.0))
    assert np.abs(w - w[0]).max() > 1e-5
    with pytest.raises(ValueError, match="spin_reference"):
        mc.fly(mc.Monocopter(spin_reference="body"))


@pytest.mark.parametrize("reference", ["world", "heading"])
def test_a_tight_turn_steady_or_not(tmp_path: Path, reference: str) -> None:
    """A 0.5 m turn at 6.5 Hz (0.35 rad of heading a revolution, 15° of bank), a host-stamped pose
    CSV, through ``samara run``.

    - The "world" reference's spin rate wobbles by 0.4 % peak to peak at the turn harmonics: not a
      steady turn, and trim's warning names Ω as the variable that never settles, and what to
      change (which then works: the interval named in the same command).
    - The steady helical turn ("heading") gives steady segments whose turn rate, radius and
      chord speed are the generator's. Their Ω is within 0.2 % of the spin: samara's per-revolution
      Ω = 2π/period carries a turn-periodic error in a banked turn (the span's azimuth is not
      uniform on a tilted cone, and the crossings move around the cone as the heading turns) of
      at most about (tan β0 · bank + bank²/2) · (turn angle)/2π ≈ 0.4 % here (sd 0.17 %,
      measured); the segments are where it
      is flat (notes/tight_turn_omega.md).
    """
    m = mc.Monocopter(spin=-1, turn=-1, seed=4, noise_pos_m=5e-5, noise_att_rad=3e-4, duration_s=60.0, R=0.5,
                      spin_reference=reference)
    tr = mc.fly(m)
    st, idx = mc.host_stamps(tr.t.size, m.rate_hz, 7, drift_ppm=DRIFT_PPM)
    pos, rot = mc.plain_world(tr.origin, tr.R_wt, -65.0, (0.4, 2.2, 0.0))
    mc.write_plain_csv(str(tmp_path / "log.csv"), st, pos[idx], mc.wxyz(rot)[idx])
    (tmp_path / "v.toml").write_text(mc.vehicle_toml(m))
    p = samara("run", "log.csv", "--vehicle", "v.toml", "-o", "build", "--quiet", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    summary = json.loads(pq.read_schema(tmp_path / "build" / "trim.parquet").metadata[b"samara"])["summary"]
    said = [ln for ln in p.stderr.splitlines() if "no steady segment" in ln]
    if reference == "world":
        assert summary["n_segments"] == 0
        assert len(said) == 1 and "omega is steady in 0 % of the 10-revolution windows" in said[0], p.stderr
        assert "--trim-from/--trim-to" in said[0]
        # what the warning says to do works in the same command: the interval named, one segment
        p = samara("run", "log.csv", "--vehicle", "v.toml", "-o", "named", "--quiet", "--trim-from", "5",
                   "--trim-to", "55", cwd=tmp_path)
        assert p.returncode == 0 and "no steady segment" not in p.stderr, p.stderr
        named = json.loads(pq.read_schema(tmp_path / "named" / "trim.parquet").metadata[b"samara"])["summary"]
        assert named["segment_detection"] == "given interval" and named["n_segments"] == 1
        assert named["segments"][0]["trim"]["omega"]["value"] == pytest.approx(m.omega, rel=1e-3)
        return
    assert said == [] and summary["n_segments"] >= 1
    trim = summary["segments"][0]["trim"]
    assert trim["psi_cg_dot"]["value"] == pytest.approx(m.psi_dot, rel=1e-3)
    assert trim["r_turn"]["value"] == pytest.approx(m.R, rel=1e-3)
    assert trim["u"]["value"] == pytest.approx(mc.chord_speed(m), rel=1e-3)
    assert trim["omega"]["value"] == pytest.approx(m.omega, rel=2e-3)
