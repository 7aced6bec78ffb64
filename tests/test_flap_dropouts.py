"""flap with missing samples (DESIGN.md §4, issue 14): one invalid frame does not drop a
revolution, and a revolution kept with samples missing gives what the same flight without
dropouts gives, within the sampling error of losing those samples.

Each flight is simulated twice with the same seed (same marker noise), once with dropouts,
and run through ingest, pose (no gap filling, no two-marker frames, so a dropout is a hole and the two fits are
nested least-squares problems), velocity and flap. Tolerances, none tuned:

* β0, β1s, β1c: the estimate from a subset of the same samples differs from the full one by
  a zero-mean error of covariance σ² [(X_sᵀX_s)⁻¹ − (XᵀX)⁻¹] (nested least squares; X the
  Eq. 11 regressors [1, sin ψ, cos ψ] of the revolution's samples, σ its fit RMS), plus, where a
  hole re-times a crossing, one sample changing revolution (leverage (1, 2, 2)/n times σ, in
  quadrature): |z| < 4.5 on that combined error; with single-frame holes the plain nested z
  has unit spread (0.6-1.4);
* Ω: a crossing timed across a hole moves by at most about σ_ψ/Ω (σ_ψ the per-sample azimuth
  noise, from the fourth difference of ψ_w), so |ΔΩ| < 4 √2 σ_ψ / T;
* u: the mean velocity across a hole is the displacement of the smoothed CG position
  (samara_cli.revmeans), so it changes only where a hole touches a crossing's stencil:
  |Δu| < 4 √2 σ_p / T (σ_p the CG position noise, fourth difference of x).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.flap import FlapParams, revolutions_table
from samara_cli.pose import PoseParams, pose_stage
from samara_cli.simulate.measure import Measurement
from samara_cli.simulate.montecarlo import markers_from_flight
from samara_cli.simulate.truth import FlightSpec, simulate_flight
from samara_cli.vehicle import DEFAULT_VEHICLE
from samara_cli.velocity import velocity_stage

from support.helix import Helix, helix_kinematics

BASE = FlightSpec(seed=7, duration_s=20.0, trim_s=4.0, manoeuvre_s=16.0, loop="stabilised",
                  amplitude_rad=math.radians(1.0))
NOISE = 2e-4


def _tables(meas: Measurement):
    fl = simulate_flight(BASE.replace(measurement=meas))
    with np.errstate(all="ignore"):
        pose = pose_stage(markers_from_flight(fl), DEFAULT_VEHICLE, PoseParams(max_gap_frames=0, two_marker_max_gap_s=0))
        kin = velocity_stage(pose)
        rev = revolutions_table(kin, FlapParams())
    return kin, rev


@pytest.fixture(scope="module")
def clean():
    return _tables(Measurement(noise_m=NOISE))


def _noise(x: np.ndarray) -> float:
    d4 = np.diff(x[np.isfinite(x)], 4)
    return float(np.std(d4) / math.sqrt(70.0))


def _compare(clean, dropped):
    kin0, r0 = clean
    kin1, r1 = dropped
    t = np.asarray(kin0["t"])
    j = np.clip(np.searchsorted(r0["t"], r1["t"]), 1, len(r0["t"]) - 1)
    j = np.where(np.abs(r0["t"][j - 1] - r1["t"]) < np.abs(r0["t"][j] - r1["t"]), j - 1, j)
    same = np.abs(r0["t"][j] - r1["t"]) < 1e-3
    sig_psi, sig_p = _noise(np.asarray(kin0["psi_w"])), _noise(np.asarray(kin0["x"]))
    v0 = np.asarray(kin0["valid"], bool)
    v1 = np.asarray(kin1["valid"], bool)
    psi_cg = np.interp(t, r0["t"], r0["psi_cg"])
    z, zb, n_holes = [], [], 0
    for k in np.flatnonzero(same):
        i = j[k]
        rows = (t >= r0["t_start"][i]) & (t < r0["t_end"][i])
        full, sub = rows & v0, rows & v0 & v1
        if sub.sum() == full.sum():
            continue
        n_holes += 1
        psi = np.asarray(kin0["psi_w"])[full] - psi_cg[full]
        X = np.column_stack([np.ones(psi.size), np.sin(psi), np.cos(psi)])
        keep = sub[full]
        cov = r0["fit_rms"][i] ** 2 * (np.linalg.inv(X[keep].T @ X[keep]) - np.linalg.inv(X.T @ X))
        d = np.array([r1[c][k] - r0[c][i] for c in ("beta0", "beta1s", "beta1c")])
        sd = np.sqrt(np.maximum(np.diag(cov), 1e-30))
        z.append(d / sd)
        # plus one sample moving across a re-timed crossing: leverage (1, 2, 2)/n times σ
        lev = r0["fit_rms"][i] * np.array([1.0, 2.0, 2.0]) / full.sum()
        zb.append(d / np.hypot(sd, lev))
        T = r0["period"][i]
        assert abs(r1["omega"][k] - r0["omega"][i]) < 4 * math.sqrt(2) * sig_psi / T
        u0, u1 = math.hypot(r0["vx"][i], r0["vy"][i]), math.hypot(r1["vx"][k], r1["vy"][k])
        assert abs(u1 - u0) < 4 * math.sqrt(2) * sig_p / T
    return np.array(z), np.array(zb), n_holes, int(same.sum())


def test_single_frame_dropouts_keep_revolutions(clean):
    """1 % of marker samples missing at random: every frame with a missing marker is invalid
    (about 3 % of frames), nearly every revolution has a hole, and nearly all are kept."""
    kin1, r1 = dropped = _tables(Measurement(noise_m=NOISE, dropout_rate=0.01))
    s = r1.summary
    assert 0.01 < 1 - np.mean(kin1["valid"]) < 0.05
    assert s["revolutions"] >= 0.97 * s["complete_revolutions"]
    assert s["kept_with_missing_samples"]["revolutions"] >= 0.5 * s["revolutions"]
    z, zb, n_holes, matched = _compare(clean, dropped)
    assert matched == s["revolutions"] and n_holes >= 0.5 * matched
    assert np.max(np.abs(zb)) < 4.5
    assert abs(np.mean(z)) < 4 / math.sqrt(z.size) and 0.6 < np.std(z) < 1.4   # the stated error, not looser


def test_burst_dropouts_keep_ninety_percent(clean):
    """Burst dropouts (0.2 per second per marker, 50 ms mean: 1.8 % of frames invalid on this
    seed): at least 90 % of the revolutions are kept, those with a hole agree with the clean
    flight."""
    kin1, r1 = dropped = _tables(Measurement(noise_m=NOISE, burst_rate_hz=0.2))
    s = r1.summary
    assert 0.01 < 1 - np.mean(kin1["valid"]) < 0.03
    assert s["revolutions"] >= 0.9 * clean[1].summary["revolutions"]
    _, zb, n_holes, _ = _compare(clean, dropped)
    assert n_holes >= 3 and np.max(np.abs(zb)) < 4.5


def test_velocity_mean_is_the_trapezoid_of_central_differences_without_holes():
    """Gap-free revolutions: the bridged estimator (samara_cli.revmeans) is the old one -- the
    trapezoid of the central-difference velocity with linear interpolation at the crossings,
    computed here revolution by revolution -- to round-off, on a noisy helix."""
    h = Helix(duration_s=3.0)
    kin, _ = helix_kinematics(h, noise_m=NOISE, seed=3)
    from samara_cli.flap import compute_revolutions

    out, _ = compute_revolutions(kin)
    t = kin["t"]
    for c, p in (("vx", "x"), ("vy", "y"), ("vz", "z")):
        v = kin[c]
        for k in range(len(out["t"])):
            ts, te = out["t_start"][k], out["t_end"][k]
            inner = (t > ts) & (t < te)
            tt = np.concatenate([[ts], t[inner], [te]])
            vv = np.concatenate([[np.interp(ts, t[1:-1], v[1:-1])], v[inner], [np.interp(te, t[1:-1], v[1:-1])]])
            old = np.trapezoid(vv, tt) / (te - ts)
            assert out[c][k] == pytest.approx(old, abs=1e-12)
            # and the displacement of the linearly interpolated CG over the period, to O(h²) and noise
            disp = (np.interp(te, t, kin[p]) - np.interp(ts, t, kin[p])) / (te - ts)
            assert abs(out[c][k] - disp) < 4 * NOISE / (te - ts) + 1e-6
