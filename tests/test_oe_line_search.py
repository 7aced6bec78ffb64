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
from samara_cli.sysid.options import OEOptions
from samara_cli.sysid.output_error import output_error

from support.oe_flights import process_noise_flight


@pytest.mark.parametrize("seed", [2, 6])
def test_lengthened_steps_and_carried_damping_keep_the_optimum(seed, monkeypatch):
    st, truth, u, z, dur = process_noise_flight(seed)
    # (converged to 1e-3 standard deviations, so that two paths to the one optimum agree to
    # well within the 0.01 compared below; the default stops each within 0.01 of it)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh", tol=1e-3)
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

    def fresh(self, g, xs, it, tol, damping=oe_solver.LAMBDA0, settle=False):
        return plain_run(self, g, xs, it, tol, settle=settle)        # every run from λ₀

    monkeypatch.setattr(oe_solver.LMFit, "run", fresh)
    old = output_error(st, dt, [u], [z], start, opts, durations=[dur], starts=alt)
    assert new.converged and old.converged
    assert calls["accepted"] >= 1                   # lengthened steps were taken ...
    se = np.sqrt(np.diag(old.cov))[:len(truth)]
    # ... and the optimum is the plain iteration's, to a small fraction of a standard error
    assert np.max(np.abs(new.theta[:len(truth)] - old.theta[:len(truth)]) / se) < 0.01
    assert abs(new.cost - old.cost) < 1e-3
    assert new.iterations <= old.iterations + 1
