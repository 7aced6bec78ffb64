"""trim at 0.2 mm marker noise: a Monte Carlo of short steady helices (markers -> Kabsch ->
flap -> trim) shows the trim values scatter about the truth by their standard errors."""

from __future__ import annotations

import math

import numpy as np

from samara_cli.flap import compute_revolutions
from samara_cli.trim import compute_trim

from support.helix import Helix, helix_kinematics

RUNS = 40


def test_trim_standard_errors_are_honest():
    z: dict[str, list[float]] = {}
    found = 0
    for seed in range(RUNS):
        h = Helix(duration_s=4.0, u=1.0, r=1.2, turn=1 if seed % 2 else -1, spin=1 if seed % 4 < 2 else -1)
        kin, tr = helix_kinematics(h, noise_m=0.2e-3, seed=100 + seed)
        revs, _ = compute_revolutions(kin)
        out, ts = compute_trim(revs)
        if not ts["segments"]:
            continue
        found += 1
        seg = max(ts["segments"], key=lambda s: s["revolutions"])
        truth = {"u": float(np.mean(tr["u"])), "w": -h.vz, "omega": h.omega, "beta0": h.beta0, "beta1s": h.beta1s,
                 "beta1c": h.beta1c, "psi_cg_dot": h.psi_dot, "r_turn": h.r}
        for k, v in truth.items():
            z.setdefault(k, []).append((seg["trim"][k]["value"] - v) / seg["trim"][k]["se"])
    # a steady flight is (almost) always one steady segment
    assert found >= RUNS - 1
    n = len(z["u"])
    lines = []
    for k, v in z.items():
        v = np.asarray(v)
        s = float(np.std(v))
        lines.append(f"{k:10s} std(z) {s:.2f}  mean(z) {np.mean(v):+.2f}")
        # honest: not smaller than the truth's scatter beyond the sampling error of a std over n
        # runs (4 sigma) and the heavier tails of a t with ~n_rev/3 degrees of freedom (1.15);
        # conservative at most by a factor 2.5 (quantities shared by neighbouring revolutions)
        assert s < 1.15 * (1 + 4 / math.sqrt(2 * n)), lines[-1]
        assert s > 0.4, lines[-1]
        assert abs(np.mean(v)) < 4 * max(s, 1.0) / math.sqrt(n), lines[-1]
    print("\n".join(lines))
