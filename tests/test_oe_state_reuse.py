"""Unequal intervals: the states that the local re-solve of output error moves to the new
initial states (instead of simulating again, issue 17) against a new simulation of a problem
without that cache, by the state recursion itself."""

from __future__ import annotations

import numpy as np

from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.oe_problem import SegmentProblem, split_segments
from samara_cli.sysid.statespace import structure

from support.sysid_cases import TABLE2_OE


def _problem(st, u, z, dur, dt):
    return SegmentProblem(st, dt, [u], [z], split_segments([len(z)], 40), "parabolic", None, True,
                          [i == 0 for i in range(st.q)], [dur])


def test_states_moved_by_the_local_re_solve_equal_a_new_simulation():
    st = structure(default_model())
    truth = np.array([TABLE2_OE[k] for k in st.names])          # unstable: short segments
    rng = np.random.default_rng(3)
    N, T = 300, 0.1
    dur = T * (1 + 0.015 * np.sin(np.arange(N) / 6.0) + 0.002 * rng.standard_normal(N))
    u = np.repeat(rng.choice([-1.0, 1.0], size=N) * 0.004, 4)[:N, None]
    z = 1e-3 * rng.standard_normal((N, st.q))
    dt = float(np.mean(dur))
    P = _problem(st, u, z, dur, dt)
    assert P.stretch and P.S > 5 and P.nl > st.n
    g = np.zeros(P.Kg)
    g[:P.K] = truth
    loc = P.initial_states(g) + 1e-3 * rng.standard_normal((P.S, P.nl))
    V = P.simulate(g, loc)[2]
    loc1, V1 = P.refine_locals(g, loc, V, P.N, True, False, np.full(st.q, 1e-30))
    assert np.max(np.abs(loc1[:, :st.n] - loc[:, :st.n])) > 1e-4       # the states did move
    X1, _, Vb = P.simulate(g, loc1, boundary=True)                    # from the moved states
    Xm1, _, V2 = P.simulate(g, loc1)
    Q = _problem(st, u, z, dur, dt)                                    # no cache: simulated
    X0, _, Vq = Q.simulate(g, loc1, boundary=True)
    Xm0 = Q.simulate(g, loc1)[0]
    for a, b in ((X1, X0), (Xm1, Xm0), (Vb, Vq), (V2, Vq)):
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), np.max(np.abs(a - b))
    # the re-solve's own (linear) residuals are those of the simulation at its solution
    assert np.max(np.abs(V1 - Vq)) <= 1e-9 * np.max(np.abs(Vq))
