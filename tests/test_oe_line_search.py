"""Output error's lengthened steps (``LMFit._extend``, a line search by quadratic
interpolation along an accepted undamped step) and the damping carried from the race of
starts into the continued run (issue 17): neither may move the optimum, only the path to it.

The reference is the plain Levenberg–Marquardt iteration (no extension, every run from the
fresh damping), whose optimum the Twin Otter tests check against an independent optimiser;
the data are revolution means of unequal length with process noise (colored residuals,
where Gauss–Newton's model of the cost is least accurate), simulated here by a recursion of
their own, not by the estimator's."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.sysid import oe_solver
from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.options import OEOptions
from samara_cli.sysid.output_error import output_error
from samara_cli.sysid.statespace import structure

from support.sysid_cases import TABLE2_OE


def _flight(seed: int, n: int = 900):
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


@pytest.mark.parametrize("seed", [2, 6])
def test_lengthened_steps_and_carried_damping_keep_the_optimum(seed, monkeypatch):
    st, truth, u, z, dur = _flight(seed)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh")
    start = truth * (1 + 0.15 * np.random.default_rng(seed).standard_normal(len(truth)))
    alt = [(truth * (1 + 0.1 * np.random.default_rng(seed + 1).standard_normal(len(truth))), None)]
    dt = float(np.mean(dur))
    calls = {"extend": 0, "accepted": 0}
    plain_extend = oe_solver.LMFit._extend

    def counting(self, *a):
        out = plain_extend(self, *a)
        calls["extend"] += 1
        calls["accepted"] += out[2] < a[-1]
        return out

    monkeypatch.setattr(oe_solver.LMFit, "_extend", counting)
    new = output_error(st, dt, [u], [z], start, opts, durations=[dur], starts=alt)
    monkeypatch.setattr(oe_solver.LMFit, "extend", False)
    plain_run = oe_solver.LMFit.run

    def fresh(self, g, xs, it, tol, damping=oe_solver.LAMBDA0):
        return plain_run(self, g, xs, it, tol)                       # every run from λ₀

    monkeypatch.setattr(oe_solver.LMFit, "run", fresh)
    old = output_error(st, dt, [u], [z], start, opts, durations=[dur], starts=alt)
    assert new.converged and old.converged
    assert calls["accepted"] >= 1                   # lengthened steps were taken ...
    se = np.sqrt(np.diag(old.cov))[:len(truth)]
    # ... and the optimum is the plain iteration's, to a small fraction of a standard error
    assert np.max(np.abs(new.theta[:len(truth)] - old.theta[:len(truth)]) / se) < 0.01
    assert abs(new.cost - old.cost) < 1e-3
    assert new.iterations <= old.iterations + 1
