"""Closed-form helical flights for the flap/trim tests.

A steady coordinated helical turn has everything in closed form: CG on a circle of radius r
at speed u (arc), climb vz, wing azimuth ψ_w = ψ_w0 + s Ω t, constant harmonics, so the
per-revolution truth (crossing times, v̄ = chord/period, arc-centroid mean position, heading
of the chord) is exact. Kinematics are built the way the velocity stage defines them
(central differences, ψ_w = unwrap(atan2), β = asin), either from the exact pose or from
noisy markers through an independent least-squares rigid fit (Kabsch/SVD) written here.

The tests of the generator itself are ``tests/test_flap_helical.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from samara_cli.vehicle import DEFAULT_VEHICLE

G = 9.80665
TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class Helix:
    duration_s: float = 6.0
    rate_hz: float = 500.0
    omega: float = 2 * math.pi * 10.0
    spin: int = 1                 # +1 ccw, -1 cw seen from above
    turn: int = 1                 # +1 left (heading increasing), -1 right
    u: float = 1.0                # arc speed, m/s
    r: float = 1.2                # path radius, m
    vz: float = 0.05              # climb rate, m/s
    beta0: float = math.radians(8.0)
    beta1c: float = math.radians(3.0)
    feather: float = math.radians(6.0)
    psi_w0: float = 0.3
    theta_p0: float = 0.2         # polar angle of the CG about the centre at t = 0
    center: tuple = (0.4, -0.3)
    z0: float = 1.5
    theta0: float = math.radians(9.0)
    t0: float = 0.0

    @property
    def psi_dot(self) -> float:  # CCW-positive heading rate
        return self.turn * self.u / self.r

    @property
    def beta1s(self) -> float:  # coordinated turn, aerospace heading rate = -psi_dot
        return math.atan(self.u * -self.psi_dot / G)


def helix_pose(h: Helix, t: np.ndarray) -> dict:
    """Exact CG, velocity, rotation and angles at times t."""
    tt = t - h.t0
    th = h.theta_p0 + h.psi_dot * tt
    cx, cy = h.center
    x = cx + h.r * np.cos(th)
    y = cy + h.r * np.sin(th)
    z = h.z0 + h.vz * tt
    psi_cg = th + h.turn * math.pi / 2
    vx, vy = h.u * np.cos(psi_cg), h.u * np.sin(psi_cg)
    psi_w = h.psi_w0 + h.spin * h.omega * tt
    psi = psi_w - psi_cg
    beta = h.beta0 + h.beta1s * np.sin(psi) + h.beta1c * np.cos(psi)
    es = np.stack([np.cos(beta) * np.cos(psi_w), np.cos(beta) * np.sin(psi_w), np.sin(beta)], -1)
    hvec = h.spin * np.stack([-np.sin(psi_w), np.cos(psi_w), np.zeros_like(t)], -1)
    z0 = np.cross(es, hvec)
    yb = math.cos(h.feather) * hvec + math.sin(h.feather) * z0
    zb = np.cross(es, yb)
    R = np.stack([es, yb, zb], -1)
    return {"t": t, "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": np.full_like(t, h.vz), "R": R,
            "psi_w": psi_w, "beta": beta, "psi_cg": psi_cg}


def helix_revolutions(h: Helix, t_first: float, t_last: float) -> dict:
    """Per-revolution truth of the complete turns strictly inside [t_first, t_last]."""
    phi0 = h.spin * h.psi_w0
    k0 = math.floor(phi0 / TWO_PI + (t_first - h.t0) * h.omega / TWO_PI) + 1
    k1 = math.floor(phi0 / TWO_PI + (t_last - h.t0) * h.omega / TWO_PI)
    k = np.arange(k0, k1)  # revolution k spans crossings k .. k+1
    ts = h.t0 + (TWO_PI * k - phi0) / h.omega
    te = ts + TWO_PI / h.omega
    T = te - ts
    a, b = helix_pose(h, ts), helix_pose(h, te)
    vbar = np.stack([(b[c] - a[c]) / T for c in ("x", "y", "z")], -1)
    tm = 0.5 * (ts + te)
    m = helix_pose(h, tm)
    alpha = abs(h.psi_dot) * T
    sinc = np.sin(alpha / 2) / (alpha / 2)
    cx, cy = h.center
    return {
        "t": tm, "t_start": ts, "t_end": te, "period": T, "omega": np.full(len(k), h.omega),
        "beta0": np.full(len(k), h.beta0), "beta1s": np.full(len(k), h.beta1s), "beta1c": np.full(len(k), h.beta1c),
        "vx": vbar[:, 0], "vy": vbar[:, 1], "vz": vbar[:, 2], "u": np.hypot(vbar[:, 0], vbar[:, 1]),
        "w": -vbar[:, 2], "psi_cg": m["psi_cg"], "psi_cg_dot": np.full(len(k), h.psi_dot),
        "r_turn": np.full(len(k), h.r),
        "x": cx + (m["x"] - cx) * sinc, "y": cy + (m["y"] - cy) * sinc, "z": m["z"],
        "theta0": np.full(len(k), h.theta0),
    }


def quat_from_R(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    return np.column_stack([q[:, 3], q[:, 0], q[:, 1], q[:, 2]])


def kinematics_from_pose(t, pos, R, theta0=None) -> dict:
    """Kinematics columns as the velocity stage defines them (central differences)."""
    n = len(t)
    es = R[:, :, 0]
    psi_w = np.unwrap(np.arctan2(es[:, 1], es[:, 0]))
    beta = np.arcsin(np.clip(es[:, 2], -1, 1))
    v = np.full((n, 3), np.nan)
    v[1:-1] = (pos[2:] - pos[:-2]) / (t[2:] - t[:-2])[:, None]
    q = quat_from_R(R)
    om = np.full(n, np.nan)
    om[1:-1] = np.abs(psi_w[2:] - psi_w[:-2]) / (t[2:] - t[:-2])
    cols = {"t": t, "frame": np.arange(n, dtype=np.int64), "segment": np.zeros(n, np.int64),
            "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
            "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3], "rms": np.zeros(n),
            "n_markers": np.full(n, 3, np.int64), "valid": np.ones(n, bool),
            "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2], "psi_w": psi_w, "beta": beta, "omega": om}
    if theta0 is not None:
        cols["theta0"] = np.broadcast_to(theta0, (n,)).astype(float).copy()
    return cols


def kabsch(markers_body: np.ndarray, cg_body: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equal-weight least-squares rigid fit per frame: CG position (n, 3) and R (n, 3, 3)."""
    mb = markers_body.mean(0)
    b = markers_body - mb
    oc = obs.mean(1)
    o = obs - oc[:, None, :]
    H = np.einsum("mi,nmj->nij", b, o)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))))
    D = np.zeros((len(obs), 3, 3))
    D[:, 0, 0] = 1
    D[:, 1, 1] = 1
    D[:, 2, 2] = d
    R = np.einsum("nij,njk,nkl->nil", Vt.transpose(0, 2, 1), D, U.transpose(0, 2, 1))
    return oc + np.einsum("nij,j->ni", R, cg_body - mb), R


def helix_kinematics(h: Helix, noise_m: float = 0.0, seed: int = 0, vehicle=DEFAULT_VEHICLE) -> tuple[dict, dict]:
    """(kinematics columns, per-revolution truth). With noise: markers + Gaussian noise -> Kabsch."""
    n = int(round(h.duration_s * h.rate_hz)) + 1
    t = h.t0 + np.arange(n) / h.rate_hz
    p = helix_pose(h, t)
    pos = np.stack([p["x"], p["y"], p["z"]], -1)
    R = p["R"]
    if noise_m > 0:
        rel = vehicle.markers_body_m - vehicle.cg_body_m
        mk = pos[:, None, :] + np.einsum("nij,mj->nmi", R, rel)
        mk = mk + np.random.default_rng(seed).normal(0.0, noise_m, mk.shape)
        pos, R = kabsch(vehicle.markers_body_m, vehicle.cg_body_m, mk)
    kin = kinematics_from_pose(t, pos, R, h.theta0)
    return kin, helix_revolutions(h, t[0], t[-1])


def match(est_t: np.ndarray, truth_t: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices pairing estimated and true revolutions by mid-time."""
    j = np.clip(np.searchsorted(truth_t, est_t), 1, len(truth_t) - 1)
    j = np.where(np.abs(truth_t[j - 1] - est_t) < np.abs(truth_t[j] - est_t), j - 1, j)
    ok = np.abs(truth_t[j] - est_t) < tol
    return np.flatnonzero(ok), j[ok]
