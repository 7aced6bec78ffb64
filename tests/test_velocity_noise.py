"""The velocity stage's noise figures describe the full (three-or-more-marker) fits only.

The pose table is built here, not by the simulator or the pose stage: a closed-form helical
flight (:mod:`support.helix`), every marker displaced by Gaussian noise and the pose fitted by
the equal-weight least-squares rigid fit written in the support module (Kabsch/SVD). In
stretches flagged ``two_marker`` (30 % of the frames) the marker noise is four times larger,
as a pose from two markers is noisier than a full fit. The truth is the closed-form pose: the
measured figures must match the actual errors of the full-fit frames, and those of the
two-marker frames separately.
"""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.posequality import noise_model
from samara_cli.table import Table, stage_table
from samara_cli.vehicle import DEFAULT_VEHICLE
from samara_cli.velocity import VelocityParams, velocity_stage

from support.helix import Helix, helix_pose, kabsch, quat_from_R

SIGMA_M = 2e-4          # marker noise of the full fits, m
TWO_MARKER_FACTOR = 4.0


def _noisy_pose(seed: int = 11) -> tuple[object, dict, np.ndarray]:
    h = Helix(duration_s=4.0)
    n = int(round(h.duration_s * h.rate_hz)) + 1
    t = h.t0 + np.arange(n) / h.rate_hz
    truth = helix_pose(h, t)
    pos = np.stack([truth["x"], truth["y"], truth["z"]], -1)
    V = DEFAULT_VEHICLE
    rel = V.markers_body_m - V.cg_body_m
    mk = pos[:, None, :] + np.einsum("nij,mj->nmi", truth["R"], rel)
    two = (np.arange(n) % 130) >= 91                      # 39 of every 130 frames
    two[:20] = False
    sigma = np.where(two, TWO_MARKER_FACTOR * SIGMA_M, SIGMA_M)
    mk = mk + np.random.default_rng(seed).normal(0.0, 1.0, mk.shape) * sigma[:, None, None]
    cg, R = kabsch(V.markers_body_m, V.cg_body_m, mk)
    # per-frame fit residual RMS: rms² = Σ_i |r_i|² / m
    fitted_mk = cg[:, None, :] + np.einsum("nij,mj->nmi", R, rel)
    m = rel.shape[0]
    rms = np.sqrt(np.sum((mk - fitted_mk) ** 2, axis=(1, 2)) / m)
    q = quat_from_R(R)
    cols = {"t": t, "frame": np.arange(n, dtype=np.int64), "segment": np.zeros(n, np.int64),
            "x": cg[:, 0], "y": cg[:, 1], "z": cg[:, 2], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
            "rms": rms, "n_markers": np.where(two, 2, m).astype(np.int64), "valid": np.ones(n, bool),
            "filled": np.zeros(n, bool), "swapped": np.zeros(n, bool), "two_marker": two}
    pose = stage_table("pose", cols, {"t": "s", "x": "m", "y": "m", "z": "m", "rms": "m"},
                       summary={"noise_model": noise_model(V)})
    err = {"pos": cg[:, 0] - truth["x"], "beta": np.arcsin(np.clip(R[:, 2, 0], -1, 1)) - truth["beta"]}
    return pose, {"truth": truth, "err": err}, two


@pytest.fixture(scope="module")
def noisy():
    return _noisy_pose()


@pytest.mark.parametrize("method", ["central", "savgol"])
def test_noise_figures_use_the_full_fits_only(noisy, method):
    pose, ref, two = noisy
    k = velocity_stage(pose, VelocityParams(method=method))
    noise = k.summary["noise"]
    full = ~two
    # the construction is discriminating: the two-marker frames raise the overall error
    e_pos = ref["err"]["pos"]
    assert np.std(e_pos) > 1.8 * np.std(e_pos[full])
    # position and flap angle: the measured figures are the full fits' actual errors
    assert noise["position_m"]["measured"] == pytest.approx(np.std(e_pos[full]), rel=0.1)
    assert noise["beta_rad"]["measured"] == pytest.approx(np.std(ref["err"]["beta"][full]), rel=0.1)
    # velocity: the actual error on frames whose stencil holds full fits only
    half = 1 if method == "central" else 7
    clean = np.convolve(two.astype(float), np.ones(2 * half + 1), mode="same") == 0
    clean[:half + 1] = clean[-half - 1:] = False
    ev = k["vx"] - ref["truth"]["vx"]
    assert noise["velocity_m_s"]["measured"] == pytest.approx(np.std(ev[clean]), rel=0.12)
    # the expected figures (the full marker set's noise model) agree with the measured ones
    assert noise["marker_noise_m"] == pytest.approx(SIGMA_M, rel=0.05)
    for key in ("position_m", "velocity_m_s", "acceleration_m_s2", "psi_w_rad", "omega_rad_s", "beta_rad"):
        e, m = noise[key]["expected"], noise[key]["measured"]
        assert m == pytest.approx(e, rel=0.12), key
    assert noise["frames"] == int(full.sum())
    # the two-marker frames on their own: about four times noisier, as built
    tm = noise["two_marker"]
    assert tm["frames"] == int(two.sum())
    assert tm["position_m"] == pytest.approx(np.std(e_pos[two]), rel=0.15)
    assert tm["position_m"] / noise["position_m"]["measured"] == pytest.approx(TWO_MARKER_FACTOR, rel=0.15)
    if method == "central":     # a 15-frame Savitzky–Golay stencil needs longer stretches than 39 frames hold
        assert tm["velocity_m_s"] == pytest.approx(TWO_MARKER_FACTOR * noise["velocity_m_s"]["measured"], rel=0.2)


def test_no_two_marker_column_and_no_two_marker_frames(noisy):
    """A pose table without the column (an older table, a user's) counts every valid frame."""
    pose, _, _ = noisy
    cols = {c: pose[c] for c in pose.names if c != "two_marker"}
    k = velocity_stage(Table(cols, dict(pose.units)))
    noise = k.summary["noise"]
    assert noise["frames"] == len(pose["t"]) and noise["two_marker"]["frames"] == 0
    assert noise["two_marker"]["position_m"] is None       # no window: NaN, None in the summary
