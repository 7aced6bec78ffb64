"""A plausible synthetic run folder (every artifact of `samara run`) for the report/export tests.

Built independently of the stages: a known stable linear model (states u, w, Ω, β0, β1c, input θ0)
integrated with an exact zero-order-hold discretisation (scipy.linalg.expm of the augmented
matrix, stepped sample by sample) drives a samara spinning at ~8 Hz in a descending helical
turn; markers, pose, kinematics, revolutions and trim tables are derived from it by the column
list of DESIGN §3.2 and written with samara_cli.artifacts.write_table, plus model.json.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from samara_cli.artifacts import write_table
from samara_cli.table import stage_table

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

    warn = {"warnings": []}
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
        d = np.column_stack([trim_cols[f"d_{s}"] for s in STATES])
        recs, x0 = [], []
        for j in (0, 1):                     # one record per reference segment, as sysid would cut them
            rows = np.flatnonzero(ref_seg == j) if j else np.flatnonzero((ref >= 0) & (ref_seg == 0))
            if len(rows) >= 5:
                recs.append((f"trim#{j}", float(rev_t[rows[0]]), float(rev_t[rows[-1]])))
                x0.append(d[rows[0]])
        with open(os.path.join(folder, "model.json"), "w") as f:
            json.dump(model_json(recs, x0, dt=float(np.median(np.diff(rev_t)))), f, indent=1)
    return Run(folder, t, rev_t, d_true, n, nrev)


_NAMES = {("u", "u"): "X_u", ("u", "w"): "X_w", ("u", "theta0"): "X_theta0", ("w", "omega"): "Z_Omega",
          ("w", "beta0"): "Z_beta0", ("w", "theta0"): "Z_theta0", ("omega", "omega"): "Omega_Omega",
          ("omega", "beta0"): "Omega_beta0", ("beta0", "omega"): "beta0_Omega", ("beta0", "beta0"): "beta0_beta0",
          ("beta0", "theta0"): "beta0_theta0", ("beta1c", "u"): "beta1c_u", ("beta1c", "omega"): "beta1c_Omega",
          ("beta1c", "beta0"): "beta1c_beta0", ("beta1c", "beta1c"): "beta1c_beta1c", ("w", "w"): "Z_w"}


def model_json(records: list[tuple[str, float, float]] | None = None, x0: list | None = None,
               scale_ee: float = 1.05, dt: float | None = None) -> dict:
    """A model.json in the layout `samara sysid` writes (samara_cli.sysid.identify.identify):
    EE estimates = truth x ``scale_ee``, OE = truth; one OE shooting segment per record from ``x0``."""
    regs = STATES + ("theta0",)
    records = records or []

    def method(a, b, r2):
        params = {}
        for (eq, reg), name in _NAMES.items():
            i, j = STATES.index(eq), regs.index(reg)
            val = float(a[i, j] if j < 5 else b[i, 0])
            params[name] = {"estimate": val, "se": abs(val) * 0.05 + 1e-4, "se_corrected": abs(val) * 0.1 + 2e-4,
                            "equation": eq, "regressor": reg, "scale": 1.0}
        ev = np.linalg.eigvals(a)
        return {"parameters": params, "A": a.tolist(), "B": b.tolist(), "C": np.eye(5).tolist(),
                "D": np.zeros((5, 1)).tolist(),
                "fits": {"xdot": {s: {"r2": r2, "nrmse": 0.1} for s in STATES},
                         "x": {s: {"r2": r2 - 0.05} for s in STATES}},
                "eigenvalues": [{"re": float(e.real), "im": float(e.imag), "stable": bool(e.real < 0)} for e in ev],
                "zeros": {"w": {"theta0": {"zeros": [{"re": 2.5, "im": 0.0, "rhp": True}], "non_minimum_phase": True}},
                          "u": {"theta0": {"zeros": [{"re": -1.0, "im": 0.0, "rhp": False}]}},
                          "omega": {"theta0": {"zeros": None, "note": "no transmission"}}}}

    ee = method(A_TRUE * scale_ee, B_TRUE * scale_ee, 0.9)
    ee["equations"] = {s: {"lhs": s, "kind": "state", "r2": 0.9,
                           "biases": [{"record": r[0], "estimate": 0.0, "se": 1e-3, "se_corrected": 2e-3}
                                      for r in records]} for s in STATES}
    oe = method(A_TRUE, B_TRUE, 0.95)
    oe["biases"] = [{"name": f"{s}@{k}", "record": r[0], "variable": s, "estimate": 0.0, "se": 1e-3,
                     "se_corrected": 2e-3} for k, r in enumerate(records) for s in STATES]
    oe["solver"] = {"iterations": 5, "converged": True, "reason": "step below tolerance",
                    "segments": [{"record": r[0], "t_start_s": r[1], "t_end_s": r[2], "n": 0,
                                  "x0": {s: float(v) for s, v in zip(STATES, x0[k], strict=True)}}
                                 for k, r in enumerate(records)] if x0 is not None else []}
    return {"stage": "sysid",
            "model": {"name": "samara-eq25", "states": list(STATES), "inputs": ["theta0"], "time": "t",
                      "columns": {s: f"d_{s}" for s in STATES + ("theta0",)}},
            "data": {"dt_s": dt, "records": [{"name": r[0], "source": 0, "t_start_s": r[1], "t_end_s": r[2]}
                                               for r in records]},
            "equation_error": ee, "output_error": oe,
            "warnings": ["beta1c_Omega poorly identified (corrected s.e. > 50 %)"]}
