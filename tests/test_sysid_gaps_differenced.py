"""Differenced measurement noise across missing samples: the exact likelihood, in closed form.

A revolution-mean output such as the mean velocity over a revolution is the difference of an
end-point quantity, z(i) = (p(i+1) − p(i)) / T, with white error on p (the tracker's position at
each crossing). When sample k is missing, nothing links p(k) and p(k+1): the positions after
the gap are known up to an offset of their own. The maximum-likelihood estimate is then the
least-squares fit of the positions with one free intercept per run of observed samples (per
shooting segment) -- ordinary regression algebra, computed here densely from positions
generated directly (exact double integrals of a piecewise-constant input), independently of
the engine's running sums, state recursion and projections. Without the free offsets the
unknown p(k+1) − p(k) stays as a common shift of everything after the gap: an estimate that is
not the ML one and a Cramér–Rao bound below its scatter (the end-to-end Monte Carlo with 1 %
burst dropouts: corrected s.e. 0.6–0.8 × the spread for the parameters of u, w and Ω).
"""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.sysid import parse_model
from samara_cli.sysid.output_error import OEOptions, output_error
from samara_cli.sysid.statespace import structure

from support.integrator import INTEGRATOR, integrator_flight

DT = 0.1
N = 60
X0, B = 0.3, 2.0
SIGMA_P = 2e-3


def _flight(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Input u (N,), crossing times t (N+1,), the first and second integrals I1, I2 of u at the
    crossings, and measured positions p (N+1,) = x0 t + b I2 + white error."""
    return integrator_flight(seed, N, DT, X0, B, SIGMA_P)[:5]


def _closed_form(t: np.ndarray, I1: np.ndarray, I2: np.ndarray, p: np.ndarray, observed: np.ndarray,
                 segments: list[tuple[int, int]]) -> tuple[float, float, int]:
    """Least squares of the positions: per segment [a, c) its own initial state x0_s (the
    state at t_a), b shared, an intercept per run of observed samples. Returns b̂, its
    standard error from RSS / (n − p), and the number of runs."""
    rows: list[tuple[int, int, float, float]] = []
    y = []
    runs = 0
    ncol = 1 + len(segments)
    for s, (a, c) in enumerate(segments):
        prev = False
        for i in range(a, c):
            if not observed[i]:
                prev = False
                continue
            if not prev:          # a new run: its reference position p(i) carries its intercept
                runs += 1
            prev = True
            j = i + 1            # sample i observes p(i+1) - p(i); the run sees p(i+1) about its intercept
            tau = t[j] - t[a]
            rows.append((s, runs - 1, tau, I2[j] - I2[a] - I1[a] * tau))
            y.append(p[j])
    X = np.zeros((len(rows), ncol + runs))
    for r, (s, k, tau, i2) in enumerate(rows):
        X[r, 0] = i2
        X[r, 1 + s] = tau
        X[r, ncol + k] = 1.0
    yv = np.array(y)
    beta, *_ = np.linalg.lstsq(X, yv, rcond=None)
    rss = float(np.sum((yv - X @ beta) ** 2))
    cov = rss / (len(yv) - X.shape[1]) * np.linalg.inv(X.T @ X)
    return float(beta[0]), float(np.sqrt(cov[0, 0])), runs


@pytest.mark.parametrize("segment", [None, 25])
@pytest.mark.parametrize("seed", [1, 2])
def test_gapped_differenced_record_is_the_fixed_effects_least_squares(seed, segment):
    """Output error on revolution means with differenced noise and two missing samples (whole
    record, and 3 shooting segments of ≤ 25 with the gaps inside them): its estimate is the
    closed-form least squares with a free intercept after each gap (to 0.02 s.e.: twice the
    solver's default stopping rule, 0.01 s.e.), and its
    Cramér–Rao standard error (with the Nq/(Nq − p) factor that counts the new offsets) is
    that regression's (to 1e-4)."""
    u, t, I1, I2, p = _flight(seed)
    z = np.diff(p) / DT                                    # the revolution means as measured
    observed = np.ones(N, bool)
    observed[[12, 37]] = False
    z[~observed] = -1e3                                    # not data: never a residual
    st = structure(parse_model(INTEGRATOR))
    res = output_error(st, DT, [u[:, None]], [z[:, None]], np.array([1.5]),
                       OEOptions(hold="zoh", average=True, differenced=(True,), segment_samples=segment),
                       observed=[observed])
    segs = [(a, c) for _, a, c in res.segments]
    assert len(segs) == (1 if segment is None else 3)
    b, se, runs = _closed_form(t, I1, I2, p, observed, segs)
    assert runs == len(segs) + 2
    assert OEOptions().tol == 0.01
    assert abs(res.theta[0] - b) < 0.02 * se             # (the solver stops within 0.01 s.e.)
    assert np.sqrt(res.cov[0, 0]) == pytest.approx(se, rel=1e-4)
    # as if the positions after each gap kept the run's intercept (what the bound assumed
    # without the free offsets): a different estimate, and a bound 0.71-0.96 x the true one
    b_joined, se_joined, _ = _closed_form(t, I1, I2, p, np.ones(N, bool), segs)
    assert abs(b_joined - b) > 0.1 * se and se_joined < 0.97 * se


def test_no_gap_is_unchanged():
    """Every sample observed: the same fit as the closed form with one intercept per segment."""
    u, t, I1, I2, p = _flight(3)
    z = np.diff(p) / DT
    st = structure(parse_model(INTEGRATOR))
    res = output_error(st, DT, [u[:, None]], [z[:, None]], np.array([1.5]),
                       OEOptions(hold="zoh", average=True, differenced=(True,)))
    b, se, runs = _closed_form(t, I1, I2, p, np.ones(N, bool), [(0, N)])
    assert runs == 1
    assert abs(res.theta[0] - b) < 0.02 * se
    assert np.sqrt(res.cov[0, 0]) == pytest.approx(se, rel=1e-4)


def test_projection_bias_counts_the_offsets_after_gaps():
    """The residual-variance bias the colored-residual correction simulates: for white noise
    (in the whitened form) it is −σ² p / N, p the rank of the fit -- every fitted parameter and
    one offset per run after a gap (trace of a projection): here b, x0, the first run's offset
    and two more, 5 over 58 observed samples (3 without the gaps' offsets)."""
    from samara_cli.sysid.oe_bounds import projection_bias
    from samara_cli.sysid.oe_problem import SegmentProblem, normal_blocks

    u, _, _, _, p = _flight(4)
    z = np.diff(p) / DT
    observed = np.ones(N, bool)
    observed[[12, 37]] = False
    st = structure(parse_model(INTEGRATOR))
    P = SegmentProblem(st, DT, [u[:, None]], [z[:, None]], [(0, 0, N)], "zoh", [observed], True, [True])
    g = np.array([B])
    _, _, V, sens = P.simulate(g, P.initial_states(g), jac=True)
    R = np.array([[2.5]])
    blocks = normal_blocks(P, sens, V, R)[:3]
    b = projection_bias(P, sens, R, blocks, R[None], np.zeros((0, 1, 1)), R, 0, draws=4000)
    rank = P.Kg + P.S * P.nl + P.gap_runs * P.nd
    assert (P.N, rank) == (58, 5)
    assert b[0, 0, 0] == pytest.approx(-R[0, 0] * rank / P.N, rel=0.05)
