"""The batched fit's faster paths against scipy's per-frame ``align_vectors``: the eigenvector
from adjugate column 0 or 3 (and the largest-diagonal column where both are short), incomplete
frames fitted after all chunks, and sign continuity across gaps."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from samara_cli import posefit_horn
from samara_cli.posefit import fit_rigid
from samara_cli.quaternion import quat_to_matrix, sign_continuous
from samara_cli.vehicle import DEFAULT_VEHICLE

B = DEFAULT_VEHICLE.markers_body_m


def _align(body, P):
    """Rotation matrices of the per-frame scipy fit (unit weights, every marker present)."""
    out = np.empty((len(P), 3, 3))
    bc = body - body.mean(axis=0)
    for i, p in enumerate(P):
        out[i] = Rotation.align_vectors(p - p.mean(axis=0), bc)[0].as_matrix()
    return out


@pytest.mark.parametrize("axis_z", [0.0, 1e-3, 0.05, 0.3])
def test_half_turns_about_horizontal_axes(monkeypatch, axis_z):
    """w = cos(θ/2) ≈ 0 and z ≈ 0: adjugate columns 0 and 3 are short, the largest column is used."""
    rng = np.random.default_rng(1)
    n = 600
    ax = np.column_stack([rng.normal(size=(n, 2)), np.full(n, axis_z)])
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    ang = np.pi - rng.choice([0.0, 1e-6, 1e-3, 0.05], size=n)
    R = Rotation.from_rotvec(ax * ang[:, None]).as_matrix()
    P = np.einsum("nab,mb->nma", R, B) + rng.normal(size=(n, 1, 3)) + rng.normal(scale=2e-4, size=(n, 3, 3))
    used = []
    orig = posefit_horn._horn_max_column
    monkeypatch.setattr(posefit_horn, "_horn_max_column", lambda N, lam: used.append(lam.size) or orig(N, lam))
    fit = fit_rigid(B, P, chunk_frames=256)
    assert fit.valid.all()
    assert sum(used) > 0 if axis_z < 0.05 else True
    err = np.abs(quat_to_matrix(fit.quat_wxyz) - _align(B, P)).max()
    assert err < 1e-9


def test_spin_about_the_vertical_uses_columns_0_and_3(monkeypatch):
    """A samara-like spin (z up, coning): the common case never needs the largest-column path."""
    t = np.arange(3000) / 500.0
    psi = 50.0 * t
    R = (Rotation.from_euler("z", psi[:, None]) * Rotation.from_euler("y", (-0.15 - 0.03 * np.cos(psi))[:, None])
         * Rotation.from_euler("x", 0.14)).as_matrix()
    rng = np.random.default_rng(2)
    P = np.einsum("nab,mb->nma", R, B) + rng.normal(scale=2e-4, size=(3000, 3, 3))
    used = []
    orig = posefit_horn._horn_max_column
    monkeypatch.setattr(posefit_horn, "_horn_max_column", lambda N, lam: used.append(lam.size) or orig(N, lam))
    fit = fit_rigid(B, P, chunk_frames=1024)
    assert used == []
    assert np.abs(quat_to_matrix(fit.quat_wxyz) - _align(B, P)).max() < 1e-9


def test_incomplete_frames_of_every_chunk_are_fitted_together():
    """Incomplete frames spread over many mostly complete chunks: the same fit as the general path
    frame by frame, and the same reasons, whatever the chunk size."""
    rng = np.random.default_rng(3)
    n = 5000
    R = Rotation.random(n, random_state=4).as_matrix()
    P = np.einsum("nab,mb->nma", R, B) + rng.normal(size=(n, 1, 3)) + rng.normal(scale=2e-4, size=(n, 3, 3))
    P[rng.random((n, 3)) < 0.01] = np.nan
    P[rng.random(n) < 0.003] = np.inf
    ref = fit_rigid(B, P, np.ones((n, 3)), chunk_frames=n)   # weights: the general path everywhere
    for chunk in (97, 512, 4096):
        fit = fit_rigid(B, P, chunk_frames=chunk)
        np.testing.assert_array_equal(fit.reason, ref.reason)
        np.testing.assert_array_equal(fit.n_markers, ref.n_markers)
        np.testing.assert_allclose(fit.quat_wxyz, ref.quat_wxyz, atol=1e-12)
        np.testing.assert_allclose(fit.translation_m, ref.translation_m, atol=1e-12)
        assert np.array_equal(np.isnan(fit.residual_m), np.isnan(ref.residual_m))
    v = ref.valid
    assert 0 < (~v).sum() < 200
    assert np.abs(quat_to_matrix(ref.quat_wxyz[v]) - _align(B, P[v])).max() < 1e-9


def test_signs_continuous_across_gaps_and_empty_chunks():
    ang = np.linspace(0, 30 * np.pi, 3000)
    R = Rotation.from_rotvec(ang[:, None] * np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]))
    P = np.einsum("nab,mb->nma", R.as_matrix(), B)
    P[0:5] = np.nan             # the first frames
    P[250:520] = np.nan         # a whole chunk of 128 and parts of two more
    P[640] = np.nan             # a chunk's first frame
    P[1000:1003, 1] = np.nan
    fit = fit_rigid(B, P, chunk_frames=128)
    q = fit.quat_wxyz[fit.valid]
    assert q[0, 0] >= 0
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    np.testing.assert_array_equal(sign_continuous(fit.quat_wxyz, fit.valid)[fit.valid], q)
