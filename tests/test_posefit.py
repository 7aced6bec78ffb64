"""The batched rigid-fit kernel against independent computations (scipy's align_vectors, LAPACK,
closed-form error propagation)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from samara_cli import posefit
from samara_cli.posefit import fit_rigid
from samara_cli.quaternion import quat_to_matrix, sign_continuous
from samara_cli.vehicle import DEFAULT_VEHICLE

B = DEFAULT_VEHICLE.markers_body_m


def _frames(n, body, noise, seed, offset=1.0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(scale=offset, size=(n, 3))
    P = np.einsum("nab,mb->nma", R, body) + t[:, None, :] + rng.normal(scale=noise, size=(n, len(body), 3))
    return R, t, P


def _reference(body, P, w):
    """Per-frame weighted fit with scipy: rotation matrix, translation, loss."""
    valid = np.isfinite(P).all(axis=1) & (w > 0)
    wv = w[valid]
    b, p = body[valid], P[valid]
    bb = wv @ b / wv.sum()
    pb = wv @ p / wv.sum()
    rot, _ = Rotation.align_vectors(p - pb, b - bb, weights=wv)
    Rm = rot.as_matrix()
    t = pb - Rm @ bb
    loss = float(np.sum(wv * np.sum((b @ Rm.T + t - p) ** 2, axis=1)))
    return Rm, t, loss


def _loss(body, P, w, q, t):
    Rm = quat_to_matrix(q)
    valid = np.isfinite(P).all(axis=1) & (w > 0)
    r = body[valid] @ Rm.T + t - P[valid]
    return float(np.sum(w[valid] * np.sum(r * r, axis=1)))


@pytest.mark.parametrize("weighted", [False, True])
def test_matches_align_vectors_on_random_frames(weighted):
    n = 400
    _, _, P = _frames(n, B, 0.01, seed=1)
    w = np.random.default_rng(2).uniform(0.2, 3.0, size=(n, 3)) if weighted else np.ones((n, 3))
    fit = fit_rigid(B, P, w if weighted else None, chunk_frames=128)
    assert fit.valid.all()
    for i in range(n):
        Rm, t, _ = _reference(B, P[i], w[i])
        assert np.abs(quat_to_matrix(fit.quat_wxyz[i]) - Rm).max() < 1e-9
        assert np.abs(fit.translation_m[i] - t).max() < 1e-9


def test_matches_align_vectors_with_missing_markers_and_many_markers():
    rng = np.random.default_rng(5)
    body = rng.normal(scale=0.05, size=(6, 3))
    n = 300
    _, _, P = _frames(n, body, 0.005, seed=6)
    w = rng.uniform(0.5, 2.0, size=(n, 6))
    drop = rng.random((n, 6)) < 0.3
    P[drop] = np.nan
    w[rng.random((n, 6)) < 0.05] = 0.0
    fit = fit_rigid(body, P, w, chunk_frames=64)
    nvalid = (np.isfinite(P).all(axis=2) & (w > 0)).sum(axis=1)
    assert np.array_equal(fit.n_markers, nvalid)
    assert np.array_equal(fit.valid, nvalid >= 3)
    assert np.all(fit.reason[nvalid < 3] == posefit.REASON_MISSING)
    for i in np.flatnonzero(fit.valid):
        Rm, t, _ = _reference(body, P[i], w[i])
        assert np.abs(quat_to_matrix(fit.quat_wxyz[i]) - Rm).max() < 1e-9
        assert np.abs(fit.translation_m[i] - t).max() < 1e-9
        res = np.linalg.norm(body @ Rm.T + t - P[i], axis=1)
        ok = np.isfinite(P[i]).all(axis=1) & (w[i] > 0)
        np.testing.assert_allclose(fit.residual_m[i][ok], res[ok], atol=1e-12)
        assert np.isnan(fit.residual_m[i][~ok]).all()
        np.testing.assert_allclose(fit.rms_m[i], np.sqrt(np.sum(w[i][ok] * res[ok] ** 2) / w[i][ok].sum()), rtol=1e-9)
    assert np.isnan(fit.quat_wxyz[~fit.valid]).all() and np.isnan(fit.rms_m[~fit.valid]).all()


def test_arbitrary_point_sets_are_optimal():
    """Measured points that are not a rigid image at all: the loss is the minimum."""
    rng = np.random.default_rng(7)
    n = 300
    P = rng.normal(scale=0.05, size=(n, 3, 3))
    fit = fit_rigid(B, P)
    for i in range(n):
        _, _, ref = _reference(B, P[i], np.ones(3))
        assert _loss(B, P[i], np.ones(3), fit.quat_wxyz[i], fit.translation_m[i]) <= ref + 1e-12


def test_noiseless_frames_give_the_true_pose():
    R, t, P = _frames(5000, B, 0.0, seed=3, offset=50.0)   # far from the origin too
    fit = fit_rigid(B, P)
    err = np.abs(quat_to_matrix(fit.quat_wxyz) - R).max()
    assert err < 1e-12
    assert np.abs(fit.translation_m - t).max() < 1e-11
    assert np.nanmax(fit.rms_m) < 1e-11


def test_chunking_does_not_change_the_result():
    _, _, P = _frames(1000, B, 1e-3, seed=4)
    P[::7, 1] = np.nan
    a = fit_rigid(B, P, chunk_frames=1000)
    b = fit_rigid(B, P, chunk_frames=37)
    np.testing.assert_allclose(a.quat_wxyz, b.quat_wxyz, atol=1e-14)
    np.testing.assert_array_equal(a.valid, b.valid)


def test_sign_continuity():
    # a slow spin: consecutive quaternions close, so the continuous sign is unambiguous
    ang = np.linspace(0, 40 * np.pi, 4001)
    R = Rotation.from_rotvec(ang[:, None] * np.array([0.1, 0.2, 1.0]) / np.linalg.norm([0.1, 0.2, 1.0]))
    P = np.einsum("nab,mb->nma", R.as_matrix(), B)
    P[100:120] = np.nan
    fit = fit_rigid(B, P, chunk_frames=333)
    q = fit.quat_wxyz[fit.valid]
    assert q[0, 0] >= 0
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    flipped = fit.quat_wxyz * np.where(np.arange(len(P)) % 3 == 0, -1.0, 1.0)[:, None]
    again = sign_continuous(flipped, fit.valid)
    np.testing.assert_allclose(again[fit.valid], q, atol=0)


@pytest.mark.filterwarnings("ignore:Optimal rotation is not uniquely")
def test_degenerate_frames():
    # a 4-marker body whose first three markers are (almost) on a line
    body = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 2e-4, 0], [0.05, 0.04, 0.01]])
    P = np.tile(body, (7, 1, 1)).astype(float) + 1.0
    P[1, 2:] = np.nan                                         # 2 markers
    P[2] = np.nan                                             # none
    P[3, 3] = np.nan                                          # the three nearly collinear ones
    P[4, 3] = np.nan
    w = np.ones((7, 4))
    w[4, 1] = 0.5                                             # still collinear when weighted
    w[5, 0] = w[5, 1] = 0.0                                   # zero weight = missing
    P[6] = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])  # measured on a line
    fit = fit_rigid(body, P, w)
    assert list(fit.reason) == [0, 1, 1, 2, 2, 1, 0]
    assert list(fit.n_markers) == [4, 2, 0, 3, 3, 2, 4]
    assert np.all(np.isnan(fit.quat_wxyz[1:6])) and np.all(~fit.valid[1:6])
    # measured points on a line: a (non-unique) optimum with a large residual, still a rotation
    assert fit.rms_m[6] > 0.01
    _, _, ref = _reference(body, P[6], w[6])
    assert _loss(body, P[6], w[6], fit.quat_wxyz[6], fit.translation_m[6]) <= ref + 1e-12
    # the spread threshold is a parameter
    assert fit_rigid(body, P[3:4], min_spread_m=1e-5).valid[0]
    # a collinear body model: every frame collinear
    line = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]])
    lf = fit_rigid(line, np.tile(line, (3, 1, 1)))
    assert np.all(lf.reason == posefit.REASON_COLLINEAR) and np.isnan(lf.quat_wxyz).all() and np.isnan(lf.rms_m).all()


@pytest.mark.filterwarnings("ignore:Optimal rotation is not uniquely")
def test_double_eigenvalue_falls_back_and_stays_optimal(monkeypatch):
    """S = diag(1, 1, -1)-like cross-covariance: the largest eigenvalue of N is double (a whole
    family of optimal rotations). The result must still be a rotation with the minimal loss."""
    body = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 0.05
    P = (body * np.array([1, 1, -1]))[None]  # reflected, non-coplanar: no rotation fits exactly
    calls = []
    eigh = np.linalg.eigh
    monkeypatch.setattr(posefit.np.linalg, "eigh", lambda a: calls.append(a.shape) or eigh(a))
    fit = fit_rigid(body, P)
    assert calls == [(1, 4, 4)]                               # the LAPACK fallback was used
    assert fit.valid[0]
    R = quat_to_matrix(fit.quat_wxyz[0])
    assert np.isclose(np.linalg.det(R), 1.0)
    _, _, ref = _reference(body, P[0], np.ones(6))
    assert _loss(body, P[0], np.ones(6), fit.quat_wxyz[0], fit.translation_m[0]) <= ref + 1e-12


finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(st.lists(finite, min_size=9, max_size=9), st.lists(finite, min_size=4, max_size=4),
       st.floats(0.0, 0.3), st.integers(0, 2**31 - 1), st.booleans())
def test_proper_rotation_for_reflections_and_near_reflections(bvals, qvals, eps, seed, four):
    """A mirror image (plus a perturbation) of the markers: det R = +1 always, unit quaternion,
    loss no larger than scipy's optimum. For 3 markers a reflection is a rotation: zero loss."""
    rng = np.random.default_rng(seed)
    body = np.array(bvals).reshape(3, 3) * 0.1
    if four:
        body = np.vstack([body, rng.normal(scale=0.05, size=(1, 3))])
    centred = body - body.mean(axis=0)
    if np.linalg.eigvalsh(centred.T @ centred / len(body))[1] < 4e-6:
        return                                # within ~√3 of min_spread of a line: may be refused
    q = np.array(qvals)
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    Rm = quat_to_matrix(q)
    mirror = np.diag([1.0, 1.0, -1.0])
    P = (body @ mirror.T @ Rm.T + rng.normal(scale=eps * 0.05, size=body.shape) + 2.0)[None]
    fit = fit_rigid(body, P)
    assert fit.valid[0]
    qq = fit.quat_wxyz[0]
    assert abs(np.linalg.norm(qq) - 1.0) < 1e-12
    R = quat_to_matrix(qq)
    assert abs(np.linalg.det(R) - 1.0) < 1e-12
    w = np.ones(len(body))
    _, _, ref = _reference(body, P[0], w)
    mine = _loss(body, P[0], w, qq, fit.translation_m[0])
    assert mine <= ref + 1e-10 * max(1.0, np.sum(centred**2))
    if not four and eps == 0.0:
        assert mine < 1e-20


def test_orientation_and_cg_noise_match_error_propagation():
    """0.2 mm marker noise: the small-angle rotation error (body frame) has covariance
    σ² M⁻¹, M = Σ(|r|²I - r rᵀ); the CG error σ²(I/m + [d]ₓ M⁻¹ [d]ₓᵀ); E[rms²] = σ²(3m-6)/m."""
    from samara_cli.pose import noise_model

    sigma = 2e-4
    n = 40000
    R, t, P = _frames(n, B, sigma, seed=11)
    fit = fit_rigid(B, P)
    Rf = quat_to_matrix(fit.quat_wxyz)
    dtheta = Rotation.from_matrix(np.einsum("nba,nbc->nac", R, Rf)).as_rotvec()   # R_trueᵀ R_fit
    r = B - B.mean(axis=0)
    M = np.sum(r * r) * np.eye(3) - r.T @ r
    expected = sigma**2 * np.linalg.inv(M)
    emp = np.cov(dtheta.T)
    # each variance within 4 % (its relative standard error is sqrt(2/n) = 0.7 %)
    np.testing.assert_allclose(np.diag(emp), np.diag(expected), rtol=0.04)
    corr = emp / np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    ecorr = expected / np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    assert np.abs(corr - ecorr).max() < 0.03
    chi2 = np.einsum("ni,ij,nj->n", dtheta, np.linalg.inv(expected), dtheta)
    assert abs(chi2.mean() - 3.0) < 0.06
    # residuals: 3m - 6 degrees of freedom
    m = len(B)
    assert abs(np.mean(fit.rms_m**2) / (sigma**2 * (3 * m - 6) / m) - 1.0) < 0.03
    # CG: error propagated to a body point off the centroid, against the pose stage's noise model
    cg = DEFAULT_VEHICLE.cg_body_m
    cg_fit = np.einsum("nab,b->na", Rf, cg) + fit.translation_m
    cg_true = np.einsum("nab,b->na", R, cg) + t
    err_body = np.einsum("nba,nb->na", R, cg_fit - cg_true)
    gains = noise_model(DEFAULT_VEHICLE)
    np.testing.assert_allclose(err_body.std(axis=0) / sigma, gains["cg_gain_body_xyz"], rtol=0.03)
    np.testing.assert_allclose(np.sqrt(np.mean(err_body**2)) / sigma, gains["cg_gain"], rtol=0.03)
    np.testing.assert_allclose(dtheta.std(axis=0) / sigma, gains["rotation_gain_body_xyz_per_m"], rtol=0.03)


def test_quat_to_matrix_matches_scipy():
    q = Rotation.random(50, random_state=1)
    xyzw = q.as_quat()
    wxyz = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    np.testing.assert_allclose(quat_to_matrix(wxyz), q.as_matrix(), atol=1e-15)
    np.testing.assert_allclose(quat_to_matrix(wxyz[0]), q.as_matrix()[0], atol=1e-15)


def test_bad_shapes():
    with pytest.raises(ValueError):
        fit_rigid(B, np.zeros((4, 3)))
    with pytest.raises(ValueError):
        fit_rigid(B[:2], np.zeros((4, 2, 3)))
    empty = fit_rigid(B, np.zeros((0, 3, 3)))
    assert empty.valid.shape == (0,)


def test_mostly_complete_chunks_take_the_split_path():
    """A few frames with a missing marker inside mostly complete chunks: the fast path plus the
    general path on the incomplete frames give the same as the general path everywhere."""
    _, _, P = _frames(3000, B, 2e-4, seed=12)
    rng = np.random.default_rng(13)
    P[rng.random((3000, 3)) < 0.02] = np.nan
    P[5] = np.nan
    split = fit_rigid(B, P, chunk_frames=256)
    general = fit_rigid(B, P, np.ones((3000, 3)), chunk_frames=256)   # weights force the general path
    np.testing.assert_array_equal(split.reason, general.reason)
    np.testing.assert_allclose(split.quat_wxyz, general.quat_wxyz, atol=1e-12)
    np.testing.assert_allclose(split.residual_m, general.residual_m, atol=1e-15)
    assert (split.n_markers < 3).sum() > 0 and split.valid.sum() > 2800
    q = split.quat_wxyz[split.valid]
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0) and q[0, 0] >= 0


def test_tracked_points():
    _, _, P = _frames(500, B, 1e-3, seed=14)
    P[::5, 0] = np.nan
    pts = np.array([[0.01, 0.0, -0.004], [0.3, -0.2, 0.1]])
    for w in (None, np.ones((500, 3))):
        fit = fit_rigid(B, P, w, track_m=pts, chunk_frames=64)
        R = quat_to_matrix(fit.quat_wxyz)
        ref = np.einsum("nab,jb->nja", R, pts) + fit.translation_m[:, None, :]
        np.testing.assert_allclose(fit.track_m, ref, atol=1e-14)
        assert fit.track_m.shape == (500, 2, 3)
    assert fit_rigid(B, P).track_m is None
