"""Output error's start with the local parameters solved alone (``LMFit.settle``) and the
faster damping decrease after a step whose quadratic model held (``SURE``), issue 17.

``settle`` is checked against an independent optimiser of the same likelihood (SciPy's BFGS on
the initial states and offsets, the likelihood concentrated in a diagonal R written out here,
not the solver's cost); the damping rule against the plain rule's optimum (it may move only
the path). The data are revolution means of unequal length with process noise, from a
recursion of their own (``support.oe_flights``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from samara_cli.sysid import oe_solver
from samara_cli.sysid.oe_solver import LMFit
from samara_cli.sysid.options import OEOptions
from samara_cli.sysid.output_error import _problem, output_error

from support.oe_flights import process_noise_flight


def _flight_problem(seed: int, n: int, segment: int):
    st, truth, u, z, dur = process_noise_flight(seed, n)
    opts = OEOptions(segment_samples=segment, average=True, hold="zoh", differenced=(True, True, True, False, False))
    P = _problem(st, float(np.mean(dur)), [u.reshape(-1, 1)], [z], segment, opts, None, [dur])
    g = np.zeros(P.Kg)
    g[:P.K] = truth * (1 + 0.05 * np.random.default_rng(seed).standard_normal(len(truth)))
    floor = 1e-24 * np.maximum(np.mean(z ** 2, axis=0), 1e-300)
    return P, g, floor


def _concentrated(P, V) -> float:
    """−log-likelihood concentrated in a diagonal R, without its constant: (N/2) Σₐ ln(Σ vₐ²/N)."""
    v = V.reshape(-1, V.shape[-1])
    return 0.5 * P.N * float(np.sum(np.log(np.sum(v ** 2, axis=0) / P.N)))


def test_settle_reaches_the_optimum_of_the_locals_that_bfgs_finds(monkeypatch):
    P, g, floor = _flight_problem(3, 160, 40)
    assert P.S == 4 and P.nl > P.st.n                       # (initial states and offsets)
    fit = LMFit(P, False, floor)
    x0 = P.initial_states(g)
    V0 = P.simulate(g, x0)[2]
    monkeypatch.setattr(oe_solver, "SETTLE_PASSES", 200)
    monkeypatch.setattr(oe_solver, "SETTLE_GAIN", 1e-12)
    xs, V = fit.settle(g, x0, V0)

    scale = np.maximum(np.abs(x0), 1e-3)

    def f(y: np.ndarray) -> float:
        return _concentrated(P, P.simulate(g, (y * scale.ravel()).reshape(x0.shape))[2])

    ref = minimize(f, (x0 / scale).ravel(), method="BFGS", options={"gtol": 1e-9, "maxiter": 20000})
    c_settle, c_ref = _concentrated(P, V), float(ref.fun)
    assert abs(c_settle - c_ref) <= 1e-6 * abs(c_ref) + 1e-6      # (the same optimum)
    assert c_settle < _concentrated(P, V0) - 1.0            # (the start was far from it)
    # the residuals returned are those of a fresh simulation at the settled locals
    np.testing.assert_allclose(V, P.simulate(g, xs)[2], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", [4, 5])
def test_settle_never_raises_the_cost_and_stops_on_a_small_gain(seed, monkeypatch):
    P, g, floor = _flight_problem(seed, 300, 30)
    fit = LMFit(P, False, floor)
    x0 = P.initial_states(g)
    V0 = P.simulate(g, x0)[2]
    costs = [fit.cost(V0)]
    plain = P.refine_locals

    def counting(*a, **k):
        out = plain(*a, **k)
        costs.append(fit.cost(out[1]))
        return out

    monkeypatch.setattr(P, "refine_locals", counting)
    _, V = fit.settle(g, x0, V0)
    passes = len(costs) - 1
    kept = next((i for i in range(passes) if not costs[i + 1] < costs[i]), passes)   # passes kept
    assert 1 <= passes <= oe_solver.SETTLE_PASSES
    assert kept >= 1 and fit.cost(V) == costs[kept] < costs[0]
    # it stopped at a pass that did not lower the cost, or on a gain under SETTLE_GAIN, or at
    # the limit
    assert (kept == passes - 1 or costs[kept - 1] - costs[kept] < oe_solver.SETTLE_GAIN
            or passes == oe_solver.SETTLE_PASSES)


def test_settle_stops_when_a_pass_gains_less_than_settle_gain(monkeypatch):
    P, g, floor = _flight_problem(5, 300, 30)
    fit = LMFit(P, False, floor)
    x0 = P.initial_states(g)
    V0 = P.simulate(g, x0)[2]
    gains = []
    plain = P.refine_locals

    def counting(*a, **k):
        out = plain(*a, **k)
        gains.append(fit.cost(a[2]) - fit.cost(out[1]))
        return out

    monkeypatch.setattr(P, "refine_locals", counting)
    monkeypatch.setattr(oe_solver, "SETTLE_PASSES", 50)
    fit.settle(g, x0, V0)
    assert 2 <= len(gains) < 50                              # stopped by the gain, not the limit
    assert gains[-1] < oe_solver.SETTLE_GAIN <= min(gains[:-1])


@pytest.mark.parametrize("seed", [2, 6])
def test_faster_damping_decrease_moves_only_the_path(seed, monkeypatch):
    st, truth, u, z, dur = process_noise_flight(seed)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh", tol=1e-3)
    start = truth * (1 + 0.15 * np.random.default_rng(seed).standard_normal(len(truth)))
    dt = float(np.mean(dur))
    new = output_error(st, dt, [u], [z], start, opts, durations=[dur])
    monkeypatch.setattr(oe_solver, "SURE_FACTOR", 10.0)     # the plain rule: ÷10 above ρ = 0.75
    old = output_error(st, dt, [u], [z], start, opts, durations=[dur])
    assert new.converged and old.converged
    se = np.sqrt(np.diag(old.cov))[:len(truth)]
    assert np.max(np.abs(new.theta[:len(truth)] - old.theta[:len(truth)]) / se) < 0.01
    assert abs(new.cost - old.cost) < 1e-3


def test_output_error_settles_long_records_only_and_reaches_the_same_optimum(monkeypatch):
    from samara_cli.sysid import output_error as oe_module

    st, truth, u, z, dur = process_noise_flight(7)
    opts = OEOptions(segment_samples=30, average=True, hold="zoh", tol=1e-3)
    start = truth * (1 + 0.15 * np.random.default_rng(7).standard_normal(len(truth)))
    dt = float(np.mean(dur))
    settled = []
    plain = LMFit.settle

    def counting(self, *a):
        settled.append(self.P.N)
        return plain(self, *a)

    monkeypatch.setattr(LMFit, "settle", counting)
    short = output_error(st, dt, [u], [z], start, opts, durations=[dur])
    assert not settled                                     # 900 samples: not settled
    monkeypatch.setattr(oe_module, "SETTLE_SAMPLES", 100)
    long = output_error(st, dt, [u], [z], start, opts, durations=[dur])
    assert settled and short.converged and long.converged
    se = np.sqrt(np.diag(short.cov))[:len(truth)]
    assert np.max(np.abs(long.theta[:len(truth)] - short.theta[:len(truth)]) / se) < 0.01
    assert abs(long.cost - short.cost) < 1e-3
