"""A plausible synthetic run folder (every artifact of `samara run`) for the report/export tests.

Built independently of the stages: a known stable linear model (states u, w, Ω, β0, β1c, input θ0)
integrated with an exact zero-order-hold discretisation (scipy.linalg.expm of the augmented
matrix, stepped sample by sample) drives a samara spinning at ~8 Hz in a descending helical
turn; markers, pose, kinematics, revolutions and trim tables are derived from it by the column
list of DESIGN §3.2 and written with samara_cli.artifacts.write_table, plus model.json: the
sysid stage's own result on that trim table (:func:`identified_model`), not a hand-made file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from samara_cli.artifacts import write_table
from samara_cli.sysid.result import IdentificationResult
from samara_cli.table import Table, stage_table

STATES = ("u", "w", "omega", "beta0", "beta1c")
MARKERS = ("root", "tip_le", "tip_te")
MARKERS_BODY = np.array([[0.0, 0.0, 0.0], [0.085, 0.012, 0.0], [0.080, -0.020, 0.0]])
CG_BODY = np.array([0.010, 0.0, -0.004])
A_TRUE = np.array([
    [-0.8, 0.3, 0.0, 0.0, 0.0],
    [0.0, -1.5, 0.05, -5.0, 0.0],
    [0.0, 0.0, -2.0, 100.0, 0.0],
    [0.0, 0.0, -0.002, -4.0, 0.0],
    [-0.05, 0.0, -0.001, 0.5, -3.0],
])
B_TRUE = np.array([[2.0], [-3.0], [0.0], [1.5], [0.0]])
TRIM = {"u": 0.6, "w": 0.9, "omega": 50.0, "beta0": 0.12, "beta1c": 0.02, "theta0": 0.20}


@dataclass
class Run:
    folder: str
    t: np.ndarray            # per-sample times
    rev_t: np.ndarray        # per-revolution times
    d_true: np.ndarray       # per-revolution mean perturbation (n_rev, 5), relative to segment 0's trim
    n_frames: int
    n_revs: int


def theta0_input(t: np.ndarray) -> np.ndarray:
    """Perturbation of θ0 (rad): doublet at 3 s, step at 5 s."""
    d = np.zeros_like(t)
    d[(t >= 3.0) & (t < 3.5)] = 0.05
    d[(t >= 3.5) & (t < 4.0)] = -0.05
    d[t >= 5.0] = 0.03
    return d


def zoh_simulate(a: np.ndarray, b: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """x[k+1] = Ad x[k] + Bd u[k], x[0] = 0, exact ZOH via expm (independent of scipy.signal.lsim)."""
    from scipy.linalg import expm

    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = expm(big * dt)
    ad, bd = e[:n, :n], e[:n, n:]
    x = np.zeros((len(u), n))
    for k in range(len(u) - 1):
        x[k + 1] = ad @ x[k] + bd @ u[k]
    return x


def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    return np.column_stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw])


def _rotmat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def make_run(folder: str | os.PathLike, seconds: float = 8.0, rate: float = 500.0, noise: float = 2e-4,
             omit: tuple[str, ...] = (), model: bool = True, seed: int = 1, fmt: str = ".parquet") -> Run:
    """Write markers/pose/kinematics/revolutions/trim (+ model.json) into ``folder``."""
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(seed)
    n_all = int(round(seconds * rate))
    t_all = np.arange(n_all) / rate
    dth_all = theta0_input(t_all)
    x_all = zoh_simulate(A_TRUE, B_TRUE, dth_all[:, None], 1.0 / rate)
    # dropped camera frames: remove a few rows (frame numbers jump)
    keep = np.ones(n_all, bool)
    keep[int(1.3 * rate):int(1.3 * rate) + 4] = False
    frame = np.flatnonzero(keep).astype(np.int64)
    t, dth, x = t_all[keep], dth_all[keep], x_all[keep]
    n = len(t)
    u, w, om, b0, b1c = (TRIM[s] + x[:, i] for i, s in enumerate(STATES))
    b1s = np.full(n, 0.01)
    theta0 = TRIM["theta0"] + dth
    # heading: turn rate follows the speed (r_turn = u/|psi_dot| grows with u)
    r_turn_s = 0.75 + 2.0 * (u - TRIM["u"])
    psi_rate = u / r_turn_s                      # counter-clockwise seen from above
    dt = np.diff(t, prepend=t[0])
    psi_cg = np.cumsum(psi_rate * dt)
    vx, vy, vz = u * np.cos(psi_cg), u * np.sin(psi_cg), -w
    cg = np.column_stack([np.cumsum(vx * dt), np.cumsum(vy * dt) - 0.75, 3.0 + np.cumsum(vz * dt)])
    psi_w = np.cumsum(om * dt)
    psi = psi_w - psi_cg
    beta = b0 + b1s * np.sin(psi) + b1c * np.cos(psi)
    qz = np.column_stack([np.cos(psi_w / 2), 0 * psi_w, 0 * psi_w, np.sin(psi_w / 2)])
    qy = np.column_stack([np.cos(-beta / 2), 0 * beta, np.sin(-beta / 2), 0 * beta])
    q = _quat_mul(qz, qy)
    rot = _rotmat(q)
    mk = cg[:, None, :] + np.einsum("nij,mj->nmi", rot, MARKERS_BODY - CG_BODY)
    mk = mk + rng.normal(0, noise, mk.shape)
    missing = rng.random((n, 3)) < 0.01
    missing[int(2.0 * rate):int(2.0 * rate) + 20, 1] = True
    mk[missing] = np.nan
    n_markers = (~missing).sum(axis=1).astype(np.int64)
    valid = n_markers == 3
    res = np.abs(rng.normal(0, noise, (n, 3)))
    res[missing] = np.nan
    rms = np.sqrt(np.nanmean(res ** 2, axis=1))
    swapped = np.zeros(n, bool)
    swapped[rng.choice(n, 5, replace=False)] = True
    seg_time = np.where(t < 2.8, 0, np.where(t > 6.4, 1, -1)).astype(np.int64)

    warn: dict[str, list[str]] = {"warnings": []}
    markers_cols = {"t": t, "frame": frame, "segment": seg_time}
    units = {"t": "s", "frame": "", "segment": "", "theta0": "rad"}
    for j, name in enumerate(MARKERS):
        for k, a in enumerate("xyz"):
            markers_cols[f"{name}.{a}"] = mk[:, j, k]
            units[f"{name}.{a}"] = "m"
    markers_cols["theta0"] = theta0
    markers = stage_table("markers", markers_cols, units, summary={"frames": n, "warnings": ["4 frames dropped at 1.3 s"]})

    pose_cols = {"t": t, "frame": frame, "segment": seg_time, "x": cg[:, 0], "y": cg[:, 1], "z": cg[:, 2],
                 "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3], "rms": rms, "n_markers": n_markers,
                 "valid": valid, "filled": ~valid, "swapped": swapped, "theta0": theta0}
    pu = {"t": "s", "x": "m", "y": "m", "z": "m", "rms": "m", "theta0": "rad"}
    for j, name in enumerate(MARKERS):
        pose_cols[f"{name}.res"] = res[:, j]
        pu[f"{name}.res"] = "m"
    pose = stage_table("pose", pose_cols, pu, summary={"valid_fraction": float(valid.mean()),
                                                      "warnings": ["5 marker swaps repaired"]})

    vel = np.gradient(cg, t, axis=0)
    acc = np.gradient(vel, t, axis=0)
    kin_cols = dict(pose_cols)
    kin_cols.update({"vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2], "ax": acc[:, 0], "ay": acc[:, 1],
                     "az": acc[:, 2], "psi_w": psi_w, "beta": beta, "omega": np.gradient(psi_w, t)})
    ku = dict(pu)
    ku.update({k: "m/s" for k in ("vx", "vy", "vz")})
    ku.update({k: "m/s^2" for k in ("ax", "ay", "az")})
    ku.update({"psi_w": "rad", "beta": "rad", "omega": "rad/s"})
    kin = stage_table("kinematics", kin_cols, ku, summary=warn)

    # revolutions: complete 2π turns of psi_w
    k = np.floor(psi_w / (2 * np.pi)).astype(np.int64)
    starts = np.flatnonzero(np.diff(k, prepend=k[0] - 1) != 0)
    starts, ends = starts[1:-1], starts[2:]          # complete revolutions only
    cnt = ends - starts

    def rmean(a):
        return np.add.reduceat(a, np.r_[starts, ends[-1]])[: len(starts)] / cnt

    rev_t = rmean(t)
    d_true = np.column_stack([rmean(x[:, i]) for i in range(5)])
    rv = {s: rmean(c) for s, c in zip(("omega", "beta0", "beta1c", "x", "y", "z", "vx", "vy", "vz", "theta0", "u",
                                      "w", "psi_cg"), (om, b0, b1c, cg[:, 0], cg[:, 1], cg[:, 2], vx, vy, vz, theta0,
                                                       u, w, psi_cg), strict=True)}
    nrev = len(rev_t)
    seg = np.where(t[ends - 1] < 2.8, 0, np.where(t[starts] > 6.4, 1, -1)).astype(np.int64)
    revs = stage_table("revolutions", {
        "rev": np.arange(nrev), "t": rev_t, "t_start": t[starts], "t_end": t[ends - 1], "period": t[ends] - t[starts],
        "omega": rv["omega"], "beta0": rv["beta0"], "beta1s": np.full(nrev, 0.01), "beta1c": rv["beta1c"],
        "fit_rms": np.full(nrev, 1e-4), "n": cnt.astype(np.int64), "coverage": np.full(nrev, 2 * np.pi),
        "x": rv["x"], "y": rv["y"], "z": rv["z"], "vx": rv["vx"], "vy": rv["vy"], "vz": rv["vz"],
        "psi_cg": rv["psi_cg"], "theta0": rv["theta0"], "segment": seg},
        {"t": "s", "omega": "rad/s", "beta0": "rad", "x": "m"}, summary={"dropped": {}, "warnings": []})

    r_turn = 0.75 + 2.0 * (rv["u"] - TRIM["u"])
    psi_dot = -rv["u"] / r_turn                     # aerospace: clockwise positive
    g = 9.80665
    p_ = -psi_dot * np.sin(rv["beta1c"])
    q_ = psi_dot * np.cos(rv["beta1c"]) * np.sin(0.01)
    r_ = psi_dot * np.cos(rv["beta1c"]) * np.cos(0.01)
    udot = np.gradient(rv["u"], rev_t)
    trim_cols = {"rev": np.arange(nrev), "t": rev_t, "u": rv["u"], "w": rv["w"],
                 "V": np.hypot(rv["u"], rv["w"]), "gamma": np.arctan2(-rv["w"], rv["u"]), "psi_cg": rv["psi_cg"],
                 "psi_cg_dot": psi_dot, "r_turn": r_turn, "p": p_, "q": q_, "r": r_,
                 "X": g * np.sin(rv["beta1c"]) + udot + rv["w"] * q_, "Y": -g * np.cos(rv["beta1c"]) * np.sin(0.01),
                 "Z": -g * np.cos(rv["beta1c"]) * np.cos(0.01), "omega": rv["omega"], "beta0": rv["beta0"],
                 "beta1s": np.full(nrev, 0.01), "beta1c": rv["beta1c"], "theta0": rv["theta0"], "segment": seg}
    # perturbations from the nearest preceding steady segment's trim (segment means)
    ref = np.where(seg >= 0, np.arange(nrev), -1)
    ref = np.maximum.accumulate(ref)
    ref_seg = seg[np.maximum(ref, 0)]
    for s in ("u", "w", "omega", "beta0", "beta1c", "theta0"):
        means = np.array([trim_cols[s][seg == j].mean() if np.any(seg == j) else np.nan for j in (0, 1)])
        trim_cols["d_" + s] = np.where(ref >= 0, trim_cols[s] - means[ref_seg], np.nan)
    tu = {"t": "s", "u": "m/s", "w": "m/s", "V": "m/s", "gamma": "rad", "psi_cg": "rad", "psi_cg_dot": "rad/s",
          "r_turn": "m", "omega": "rad/s", "beta0": "rad", "beta1c": "rad", "theta0": "rad"}
    trim = stage_table("trim", trim_cols, tu, summary={
        "segments": [{"segment": j, "t_start": float(rev_t[seg == j][0]), "t_end": float(rev_t[seg == j][-1]),
                      "n": int((seg == j).sum())} for j in (0, 1) if np.any(seg == j)],
        "warnings": ["coordinated-turn check: beta1s differs from atan(u psi_dot / g) by 0.4 deg"]})

    for name, tab in (("markers", markers), ("pose", pose), ("kinematics", kin), ("revolutions", revs),
                      ("trim", trim)):
        if name not in omit:
            write_table(tab, os.path.join(folder, name + fmt))
    if model and "model" not in omit:
        text = identified_model(trim, "trim" + fmt).to_json()
        with open(os.path.join(folder, "model.json"), "w", encoding="utf-8") as f:
            f.write(text)
    return Run(folder, t, rev_t, d_true, n, nrev)


_MODELS: dict[tuple[str, bytes], IdentificationResult] = {}


def identified_model(trim: Table, name: str = "trim.parquet") -> IdentificationResult:
    """The model.json of ``trim`` as ``samara sysid`` writes it: :func:`samara_cli.sysid.identify`
    with the default (Eq. 25) model and options, validated against the shipped schema
    (cached per trim content: the tests build the same run many times)."""
    from samara_cli.sysid.identify import identify
    from samara_cli.sysid.result import validate

    key = (name, b"".join(np.ascontiguousarray(trim[c], dtype=np.float64).tobytes() for c in trim.columns))
    if key not in _MODELS:
        result = identify([trim], names=[name])
        validate(result.to_dict())
        _MODELS[key] = result
    return _MODELS[key]
