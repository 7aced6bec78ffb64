"""flap at 0.2 mm marker noise: the per-revolution scatter against the truth equals the
scatter predicted by first-order propagation of the marker noise (tolerances from the
sampling error of a standard deviation, nothing tuned).

Propagation (equal-weight least-squares rigid fit of the vehicle's markers b_i, centred):
rotation error δθ (body frame) ~ N(0, σ² J⁻¹) with J = Σ (|b_i|² I − b_i b_iᵀ); centroid
error ~ N(0, σ²/m I); CG error δc − R [l×] δθ with l = cg − b̄. The span vector moves by
R (δθ × x̂), so δβ = δe_s,z / cos β and δψ_w = (e_x δe_y − e_y δe_x)/cos²β; the harmonic fit
sees δβ − (∂β/∂ψ) δψ_w per sample and gives var(β0) = σ_b²/n, var(β1s,c) = 2σ_b²/n (plus the
heading error rotating (β1s, β1c)). The revolution's mean velocity is a linear combination
of the CG positions near its two ends (trapezoid of central differences with linear
interpolation at the crossings): var(v̄) = σ_cg² Σc_j² / T², Σc_j² averaged over the
crossing's position between frames; u sees the along-track, the heading the cross-track
and w the vertical CG error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.flap import compute_revolutions
from samara_cli.vehicle import DEFAULT_VEHICLE

from support.helix import TWO_PI, Helix, helix_kinematics, helix_pose, match

SIGMA = 0.2e-3


def skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def end_weight_sum_sq() -> float:
    """E over the crossing fraction f ∈ [0,1) of Σc_j² at one end of the revolution."""
    f = (np.arange(10000) + 0.5) / 10000
    c = [-f**2 / 4, -(0.5 + f - f**2 / 2) / 2, (f**2 / 2 - 1) / 2, (f - f**2 / 2 - 0.5) / 2]
    return float(np.mean(sum(ci**2 for ci in c)))


def expected_scatter(h: Helix, vehicle=DEFAULT_VEHICLE) -> dict:
    b = vehicle.markers_body_m - vehicle.markers_body_m.mean(0)
    J = sum(np.dot(bi, bi) * np.eye(3) - np.outer(bi, bi) for bi in b)
    Jinv = np.linalg.inv(J)
    lever = vehicle.cg_body_m - vehicle.markers_body_m.mean(0)
    t = np.arange(int(h.rate_hz * TWO_PI / h.omega * 20)) / h.rate_hz  # 20 revolutions
    p = helix_pose(h, t)
    R, beta, psi = p["R"], p["beta"], p["psi_w"] - p["psi_cg"]
    es = R[:, :, 0]
    dEs = R @ -skew([1.0, 0, 0])  # δe_s = dEs δθ
    g_beta = dEs[:, 2, :] / np.cos(beta)[:, None]
    g_psi = (es[:, 0, None] * dEs[:, 1, :] - es[:, 1, None] * dEs[:, 0, :]) / (np.cos(beta) ** 2)[:, None]
    dbdpsi = h.beta1s * np.cos(psi) - h.beta1c * np.sin(psi)
    g = g_beta - dbdpsi[:, None] * g_psi
    var_b = SIGMA**2 * np.einsum("ni,ij,nj->n", g, Jinv, g)
    var_psiw = SIGMA**2 * np.einsum("ni,ij,nj->n", g_psi, Jinv, g_psi)
    L = skew(lever)
    cov_cg_body = SIGMA**2 * (np.eye(3) / len(b) + L @ Jinv @ L.T)
    cov_cg = np.einsum("nij,jk,nlk->nil", R, cov_cg_body, R)
    hd = p["psi_cg"]
    e_t = np.stack([np.cos(hd), np.sin(hd), 0 * hd], -1)
    e_n = np.stack([-np.sin(hd), np.cos(hd), 0 * hd], -1)
    var_along = np.einsum("ni,nij,nj->n", e_t, cov_cg, e_t).mean()
    var_cross = np.einsum("ni,nij,nj->n", e_n, cov_cg, e_n).mean()
    var_vert = cov_cg[:, 2, 2].mean()
    T = TWO_PI / h.omega
    n = h.rate_hz * T
    k2 = 2 * end_weight_sum_sq()
    sig_h = math.sqrt(k2 * var_cross) / (h.u * T)
    s_b = math.sqrt(var_b.mean())
    # crossing time from a local cubic over 2m = 20 samples: variance of the value at the root
    m = 10
    s = np.arange(-m, m) + 0.5
    X = np.vander(s, 4, increasing=True)
    var_c0 = var_psiw.mean() * np.linalg.inv(X.T @ X)[0, 0]
    return {
        "beta_sample_deg": math.degrees(s_b),
        "beta0": s_b / math.sqrt(n),
        "beta1s": math.sqrt(2 * s_b**2 / n + h.beta1c**2 * sig_h**2),
        "beta1c": math.sqrt(2 * s_b**2 / n + h.beta1s**2 * sig_h**2),
        "u": math.sqrt(k2 * var_along) / T,
        "w": math.sqrt(k2 * var_vert) / T,
        "psi_cg": sig_h,
        "omega": h.omega * math.sqrt(2 * var_c0) / h.omega / T,
    }


@pytest.fixture(scope="module")
def noisy_run():
    h = Helix(duration_s=80.0, u=1.0, r=1.2)
    kin, tr = helix_kinematics(h, noise_m=SIGMA, seed=11)
    out, summ = compute_revolutions(kin)
    return h, kin, tr, out, summ


def test_scatter_matches_propagated_marker_noise(noisy_run):
    h, kin, tr, out, summ = noisy_run
    exp = expected_scatter(h)
    i, j = match(out["t"], tr["t"], 0.01)
    assert len(i) == len(tr["t"]) and summ["dropped"] == {"crossing": 0, "few_samples": 0, "low_coverage": 0, "bad_fit": 0}
    N = len(i)
    err = {k: out[k][i] - tr[k][j] for k in ("beta0", "beta1s", "beta1c", "omega")}
    err["u"] = np.hypot(out["vx"][i], out["vy"][i]) - np.hypot(tr["vx"][j], tr["vy"][j])
    err["w"] = -out["vz"][i] - tr["w"][j]
    err["psi_cg"] = np.angle(np.exp(1j * (out["psi_cg"][i] - tr["psi_cg"][j])))
    # relative standard error of a sample standard deviation (with room for the lag-1
    # correlation of revolutions that share a boundary: factor sqrt(1.5))
    rel_se = math.sqrt(1.5 / (2 * N))
    lines = []
    for k, e in err.items():
        s = float(np.std(e))
        z = (s / exp[k] - 1) / rel_se
        lines.append(f"{k:7s} measured {s:.3e}  expected {exp[k]:.3e}  ratio {s / exp[k]:.3f}  z {z:+.2f}")
        assert abs(z) < 4.0, lines[-1]
        # no bias beyond sampling error
        assert abs(np.mean(e)) < 4 * s / math.sqrt(N) + 1e-12, k
    print("\n".join(lines))
    # the headline numbers of the issue: ~0.03 deg beta0, ~0.04 deg beta1s/1c, a few mm/s u
    assert 0.015 < math.degrees(exp["beta0"]) < 0.035 and 0.025 < math.degrees(exp["beta1s"]) < 0.05
    assert 1e-3 < exp["u"] < 5e-3
    # the fit RMS is the per-sample flap noise (n - 3 degrees of freedom)
    assert math.degrees(np.median(out["fit_rms"])) == pytest.approx(exp["beta_sample_deg"], rel=0.05)


def test_tpp_check_under_noise(noisy_run):
    h, _, _, out, summ = noisy_run
    b1 = math.hypot(h.beta1s, h.beta1c)
    # both fits see the same noisy tips: their difference stays at the noiseless level plus
    # the noise-induced part, far below the per-revolution scatter
    d = np.abs(out["tpp_pitch"] - out["beta1c"])
    assert np.median(d) < math.radians(0.01) + b1**3
    assert summ["tpp_check"]["max_diff_deg"] < 0.5
