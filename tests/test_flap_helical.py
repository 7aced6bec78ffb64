"""Checks of the closed-form helical-flight generator (:mod:`support.helix`) the flap and trim
tests build their flights with."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from samara_cli.vehicle import DEFAULT_VEHICLE

from support.helix import TWO_PI, Helix, helix_kinematics, helix_pose, helix_revolutions, kabsch

# --- the generator itself -------------------------------------------------------------------

def test_helix_geometry_and_conventions():
    h = Helix(turn=-1, spin=-1)
    t = np.linspace(0, 2, 2001)
    p = helix_pose(h, t)
    R = p["R"]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    # the span vector gives psi_w and beta back (DESIGN §4)
    es = R[:, :, 0]
    d = np.unwrap(np.arctan2(es[:, 1], es[:, 0])) - p["psi_w"]
    assert np.allclose(d, d[0], atol=1e-12) and abs(d[0] / TWO_PI - round(d[0] / TWO_PI)) < 1e-12
    assert np.allclose(np.arcsin(es[:, 2]), p["beta"], atol=1e-12)
    # CG speed, radius, heading = direction of motion
    r = np.hypot(p["x"] - h.center[0], p["y"] - h.center[1])
    assert np.allclose(r, h.r)
    dx, dy = np.gradient(p["x"], t), np.gradient(p["y"], t)
    assert np.allclose(np.arctan2(dy, dx)[5:-5], np.angle(np.exp(1j * p["psi_cg"][5:-5])), atol=1e-5)
    # a right turn with the coordinated bank: right side down, beta1s > 0
    assert h.beta1s > 0 and Helix(turn=1).beta1s < 0


def test_kabsch_recovers_exact_pose():
    h = Helix(duration_s=0.2)
    t = np.arange(100) / 500.0
    p = helix_pose(h, t)
    pos = np.stack([p["x"], p["y"], p["z"]], -1)
    v = DEFAULT_VEHICLE
    mk = pos[:, None, :] + np.einsum("nij,mj->nmi", p["R"], v.markers_body_m - v.cg_body_m)
    cg, R = kabsch(v.markers_body_m, v.cg_body_m, mk)
    assert np.allclose(cg, pos, atol=1e-12) and np.allclose(R, p["R"], atol=1e-12)


def test_helix_revolution_truth_is_consistent():
    h = Helix(u=1.3, r=0.9)
    rv = helix_revolutions(h, 0.0, 3.0)
    assert np.allclose(rv["period"], TWO_PI / h.omega)
    # chord speed = arc speed * sinc(alpha/2)
    alpha = h.u / h.r * rv["period"]
    assert np.allclose(rv["u"], h.u * np.sin(alpha / 2) / (alpha / 2), rtol=1e-12)
    # crossing times: spin*psi_w is a multiple of 2*pi there
    p = helix_pose(h, rv["t_start"])
    k = h.spin * p["psi_w"] / TWO_PI
    assert np.allclose(k, np.round(k), atol=1e-9)


@pytest.mark.parametrize("spin", [1, -1])
def test_kinematics_helper_shape(spin):
    kin, rv = helix_kinematics(replace(Helix(duration_s=1.0), spin=spin))
    assert len(kin["t"]) == 501 and np.isnan(kin["vx"][0]) and np.isfinite(kin["vx"][1])
    assert np.sign(np.nanmean(np.diff(kin["psi_w"]))) == spin
