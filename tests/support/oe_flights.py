"""Output-error test flights written by a code path of their own: revolution means of
unequal length from a fine-grid integration of the Table 2 model under a stabilising LQR loop
and process noise (not the estimator's discretisation)."""

from __future__ import annotations

import numpy as np

from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.statespace import structure

from support.sysid_cases import TABLE2_OE


def process_noise_flight(seed: int, n: int = 900):
    """Interval means of the Table 2 model under process noise: every interval its own length,
    integrated on a fine grid (20 sub-steps, explicit midpoint) by this test's own loop."""
    st = structure(default_model())
    truth = np.array([TABLE2_OE[k] for k in st.names])
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(seed)
    dur = 0.1 * (1 + 0.01 * np.sin(np.arange(n) / 9.0) + 0.002 * rng.standard_normal(n))
    u = np.repeat(rng.choice([-1.0, 1.0], size=n) * 0.004, 5)[:n]
    # a stabilising LQR loop (SciPy's Riccati solver) keeps the unstable model bounded; the
    # applied input, command plus feedback, is what output error sees
    from scipy.linalg import solve_continuous_are

    K = B.T @ solve_continuous_are(A, B, np.eye(st.n), np.eye(1))            # (1, n)
    x = np.zeros(st.n)
    means = np.empty((n, st.n))
    applied = np.empty(n)
    for i in range(n):
        h = dur[i] / 20
        acc, uacc = np.zeros(st.n), 0.0
        for _ in range(20):
            w = 2e-4 * rng.standard_normal(st.n) / np.sqrt(h)           # process noise
            ui = u[i] - float((K @ x)[0])
            xm = x + 0.5 * h * (A @ x + B[:, 0] * ui + w)
            uh = u[i] - float((K @ xm)[0])
            x = x + h * (A @ xm + B[:, 0] * uh + w)
            acc += x
            uacc += uh
        means[i] = acc / 20
        applied[i] = uacc / 20
    u_applied = applied[:, None]
    z = means + 3e-4 * rng.standard_normal(means.shape)
    return st, truth, u_applied, z, dur
