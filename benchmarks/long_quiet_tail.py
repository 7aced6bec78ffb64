"""Output error on long logs with a quiet tail, when the noise of the differenced outputs has a
small low-frequency share: a measurement of an open defect (notes/long_log_honesty.md), not a
budget of ``make bench``.

The flight is ``bench_sysid.long_log_table``'s (Table 2's unstable model under a stabilising
loop, a 6 s random multistep of θ0, then quiet trim; exact revolution means at 8 rev/s by
``samara_cli.simulate.averaged.averaged_record``, so the truth is exact), with its noise written
here: on u, w and Ω the differenced noise of the sample logs plus ``share`` times a unit-variance
AR(1) sequence of coefficient ``phi`` (scaled by the same noise level), on β0 and β1c white noise.
With share 0.037 and phi 0.98 the lag-1 autocorrelation of the differenced outputs' noise is
−0.498 against the model's −½: the low-frequency share is invisible there, and a real
measurement chain (tracker drift, a turn centre or radius estimated slowly) can have it.

Printed per record length and share: the RMS, largest and count beyond 2 of the standardised
errors (estimate − truth) / corrected s.e. of the 13 parameters of ``samara sysid``'s output
error (defaults, zero-order hold, as ``bench_sysid`` runs these flights), one line per seed.

Run: ``python benchmarks/long_quiet_tail.py [--seconds 60 600 3600] [--seeds 7 11 23]
[--shares 0 0.037 0.1] [--phi 0.98] [-o out.json]`` (about 6 s a flight on this machine for an
hour).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_sysid  # noqa: E402

from samara_cli.simulate.averaged import DIFFERENCED, NOISE_LEVELS, STATES, averaged_record  # noqa: E402

DT = 0.125          # s: 8 rev/s, as long_log_table
EXCITED_S = 6.0     # s of multistep at the start


def quiet_tail_table(seconds: float, seed: int, share: float, phi: float):
    """The long-log flight with differenced noise plus ``share`` × AR(1)(``phi``) on u, w, Ω."""
    from scipy.signal import lfilter

    from samara_cli.sysid.statespace import structure
    from samara_cli.table import Table

    st = structure(bench_sysid.point_model())
    truth = dict(bench_sysid.TRUTH, X_u=0.8978)
    A, B, _, _ = st.matrices(np.array([truth[k] for k in st.names]))
    rng = np.random.default_rng(seed)
    N = int(round(seconds / DT))
    n_exc = int(round(EXCITED_S / DT))
    lev = np.zeros(N)
    lev[:n_exc] = np.repeat(rng.choice([-1.0, 1.0], size=n_exc) * 0.0035, rng.integers(2, 6, size=n_exc))[:n_exc]
    u, means = averaged_record(A, B[:, 0], lev, feedback=bench_sysid.stabilising_gain(A, B[:, 0], DT), dt=DT)
    noise = np.random.default_rng(seed + 1000)
    e = noise.normal(size=(N + 1, 5)) * NOISE_LEVELS / np.sqrt(2.0)
    white = noise.normal(size=(N, 5)) * NOISE_LEVELS
    slow = lfilter([np.sqrt(1.0 - phi ** 2)], [1.0, -phi], noise.normal(size=(N, 5)), axis=0) * NOISE_LEVELS
    z = means + np.where(DIFFERENCED, np.diff(e, axis=0) + share * slow, white)
    cols = {"t": (np.arange(N) + 0.5) * DT, "t_start": np.arange(N) * DT, "t_end": np.arange(1, N + 1) * DT,
            "d_theta0": u}
    for i, s in enumerate(STATES):
        cols[f"d_{s}"] = z[:, i]
    return Table(cols), truth


def standardised_errors(seconds: float, seed: int, share: float, phi: float) -> dict:
    from samara_cli.sysid import SysidParameters, identify

    tab, truth = quiet_tail_table(seconds, seed, share, phi)
    doc = identify([tab], params=SysidParameters(input_hold="zoh"))
    assert doc.oe is not None, doc.oe_skipped
    z = np.array([(v.estimate - truth[k]) / v.se_corrected for k, v in doc.oe.parameters.items()])
    return {"seconds": seconds, "seed": seed, "share": share, "phi": phi,
            "rms_z": round(float(np.sqrt(np.mean(z ** 2))), 2), "max_abs_z": round(float(np.max(np.abs(z))), 2),
            "beyond_2": int(np.sum(np.abs(z) > 2)), "parameters": len(z),
            "iterations": doc.oe.solver.iterations, "converged": doc.oe.solver.converged}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, nargs="+", default=[60.0, 600.0, 3600.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[7, 11, 23])
    ap.add_argument("--shares", type=float, nargs="+", default=[0.0, 0.037, 0.1])
    ap.add_argument("--phi", type=float, default=0.98)
    ap.add_argument("-o", "--output", type=Path)
    a = ap.parse_args()
    rows = []
    print(f"{'length s':>9} {'share':>6} {'seed':>5} {'RMS z':>6} {'max |z|':>8} {'>2':>3}")
    for seconds in a.seconds:
        for share in a.shares:
            for seed in a.seeds:
                r = standardised_errors(seconds, seed, share, a.phi)
                rows.append(r)
                print(f"{seconds:9.0f} {share:6.3f} {seed:5d} {r['rms_z']:6.2f} {r['max_abs_z']:8.2f} "
                      f"{r['beyond_2']:3d}", flush=True)
    if a.output:
        a.output.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
