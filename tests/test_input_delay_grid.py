"""The input-delay search over a grid of delays (:mod:`samara_cli.input_delay_problem`) against
a brute-force loop, on a signal built here (not by the simulator):

a multisine θ0 logged by a host PC (100 Hz with ±3 ms stamp jitter and a repeated stamp),
acting 23 ms late on the coning β0 and through it on the spin Ω (solved exactly between events
through the eigenvectors of the system matrix), frames at 250 Hz with random and burst dropouts and a break.

The brute force computes, for every frame of the delays searched, the repeated integrals of the
zero-order hold by another formula (moments of the input's jumps, ``I_m(τ) = Σ Δu_k (τ − s_k)^m
/ m!`` over the samples before τ) and the least-squares fit on all rows with one
intercept and slope per piece of flight as columns (projected out by a QR basis) -- no normal
equations, blocks or batches.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from samara_cli.input_delay import estimate_input_delay
from samara_cli.input_delay_problem import DelayProblem, delay_problem

DELAY = 0.023


def _flight(seed: int = 11) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    dur, fs = 10.0, 250.0
    # input log: a host loop at 100 Hz, stamps jittered by ±3 ms (kept in order), one stamp repeated
    s = np.sort(np.arange(-0.5, dur + 0.5, 0.01) + rng.uniform(-0.003, 0.003, 1100))
    s[400] = s[399]
    freqs = np.array([0.4, 0.9, 1.7, 2.6, 3.9])
    th = 0.14 + math.radians(1.5) * np.sin(2 * math.pi * freqs[:, None] * s + rng.uniform(0, 6, 5)[:, None]).sum(0) / 3
    # truth, exact for the piecewise-constant input: z = [β0, Ω, ψ], ż = M z + f(θ0(t − d)),
    # β̇0 = -2.3 (θ0(t − d) − 0.14) + 0.25 − 0.005 Ω,  Ω̇ = 800 β0 − 2 Ω − 20,  ψ̇ = Ω; between events
    # z ← e^{MΔ} z + φ₁(MΔ) Δ f by the eigenvectors of M (φ₁(x) = (eˣ − 1)/x, 1 at 0)
    mat = np.array([[0.0, -0.005, 0.0], [800.0, -2.0, 0.0], [0.0, 1.0, 0.0]])
    lam, vec = np.linalg.eig(mat)
    ivec = np.linalg.inv(vec)
    t = np.arange(0.0, dur, 1 / fs)
    events = np.union1d(t, (s + DELAY)[(s + DELAY > 0) & (s + DELAY < dur)])
    steps = np.diff(events)
    x = lam[None, :] * steps[:, None]
    ex = np.exp(x)
    small = np.abs(x) < 1e-12
    phi = np.where(small, 1.0, (ex - 1) / np.where(small, 1.0, x)) * steps[:, None]
    u = th[np.maximum(np.searchsorted(s + DELAY, events[:-1], side="right") - 1, 0)] - 0.14
    force = np.column_stack([-2.3 * u + 0.25, np.full(u.size, -20.0), np.zeros(u.size)])
    w = ivec @ np.array([0.15, 50.0, 0.0])
    modal = np.empty((events.size, 3), complex)
    modal[0] = w
    fm = force @ ivec.T
    for i in range(steps.size):
        w = ex[i] * w + phi[i] * fm[i]
        modal[i + 1] = w
    out = (modal @ vec.T).real[np.searchsorted(events, t)]
    b0, om, psi = out[:, 0], out[:, 1], out[:, 2]
    valid = rng.random(t.size) > 0.01                     # 1 % random dropouts
    valid[700:715] = False                                # a 60 ms burst
    segment = (t >= 6.0).astype(np.int64)                 # a break (frames lost) at 6 s
    kin = {"t": t, "beta": b0 + 0.03 * np.sin(psi + 0.4) + rng.normal(0.0, 2e-3, t.size),
           "omega": om + rng.normal(0.0, 0.05, t.size), "psi_w": psi + rng.normal(0.0, 2e-3, t.size),
           "valid": valid, "segment": segment}
    return kin, s, th


def _hold_integral_by_moments(s: np.ndarray, u: np.ndarray, m: int, tau: np.ndarray) -> np.ndarray:
    """I_m(τ) = Σ_{s_k ≤ τ} Δu_k (τ − s_k)^m / m! (Δu_0 = 0: the hold of u − u_0), by prefix sums of
    the jumps' moments Σ Δu_k s_k^j, about the log's middle for conditioning."""
    c = 0.5 * (s[0] + s[-1])
    du = np.diff(u, prepend=u[0])
    sc, tc = s - c, tau - c
    k = np.searchsorted(s, tau, side="right")
    total = np.zeros(tau.shape)
    for jj in range(m + 1):
        moment = np.concatenate([[0.0], np.cumsum(du * sc ** jj)])[k]
        total += math.comb(m, jj) * tc ** (m - jj) * (-1.0) ** jj * moment
    return total / math.factorial(m)


def _brute_force_costs(prob: DelayProblem, s: np.ndarray, th: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """J(d), one delay after another: the residual of the response on the base, the input term and
    one intercept and slope per piece of flight, by an orthonormal basis of the fixed columns (QR)."""
    m = prob.order["theta0"] + 1
    lines = np.column_stack([np.column_stack([prob.run == r, (prob.run == r) * prob.te]) for r in np.unique(prob.run)])
    q = np.linalg.qr(np.column_stack([prob.base, lines.astype(float)]))[0]
    y_r = prob.y - q @ (q.T @ prob.y)
    out = []
    for d in grid:
        x = (_hold_integral_by_moments(s, th, m, prob.tb - d) - _hold_integral_by_moments(s, th, m, prob.ta - d))
        x /= prob.span
        x_r = x - q @ (q.T @ x)
        out.append(float(y_r @ y_r - (x_r @ y_r) ** 2 / (x_r @ x_r)))
    return np.array(out)


def _brute_force_base_cost(prob: DelayProblem) -> float:
    c = np.linalg.lstsq(prob.base, prob.y, rcond=None)[0]
    return float(np.sum((prob.y - prob.base @ c) ** 2))


@pytest.fixture(scope="module")
def flight() -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, DelayProblem]:
    kin, s, th = _flight()
    prob, out = delay_problem(kin, s, {"theta0": th})
    assert prob is not None, out
    return kin, s, th, prob


def test_grid_of_delays_is_one_delay_at_a_time(flight: tuple) -> None:
    """The regressors of a grid, to the last bit, those of each delay alone (any order)."""
    _, _, _, prob = flight
    grid = np.arange(-6, 7) * prob.h + 0.3 * prob.h
    full = prob.design(grid)
    one = np.stack([prob.design(grid[i:i + 1])[0] for i in range(grid.size)])
    assert np.array_equal(full, one)
    assert np.array_equal(prob.design(grid[::-1]), full[::-1])
    xtx, xty, yty = prob.block_stats(grid)
    assert np.allclose(xtx.sum(1), np.einsum("gnp,gnq->gpq", full, full), rtol=1e-12, atol=1e-9)
    assert np.allclose(xty.sum(1), np.einsum("gnp,n->gp", full, prob.y), rtol=1e-12, atol=1e-9)


def test_costs_equal_a_brute_force_loop(flight: tuple) -> None:
    """J(d) on every frame of the delays searched: the grid evaluation and the lstsq loop with the
    hold integrals by another formula agree; the estimate's peak is the loop's least cost."""
    kin, s, th, prob = flight
    n = int(math.ceil(0.25 / prob.h))
    every = np.arange(-n, n + 1) * prob.h
    j_bf = _brute_force_costs(prob, s, th, every)
    j = prob.costs(every)
    np.testing.assert_allclose(j, j_bf, rtol=1e-9)
    est = estimate_input_delay(kin, s, {"theta0": th})
    assert est["identified"], est
    i = int(np.argmin(j_bf))
    second = np.sort(j_bf)[1]
    assert (second - j_bf[i]) / j_bf[i] > 1e-7          # no near tie: the least cost is one frame
    assert est["cross_correlation_peak_s"] == pytest.approx(every[i], abs=1e-12)
    assert est["cost_reduction"]["omega"] == pytest.approx(1 - j_bf[i] / _brute_force_base_cost(prob), rel=1e-8)
    # the refinement: a tenth of a frame around the peak, a parabola through the least three
    fine = est["cross_correlation_peak_s"] + np.arange(-20, 21) * (prob.h / 10)
    jf = _brute_force_costs(prob, s, th, fine)
    k = int(np.argmin(jf))
    assert 0 < k < fine.size - 1
    d_hat = fine[k] - 0.5 * (prob.h / 10) * (jf[k + 1] - jf[k - 1]) / (jf[k + 1] - 2 * jf[k] + jf[k - 1])
    assert est["estimate_s"] == pytest.approx(d_hat, abs=1e-4 * prob.h)
    assert abs(est["estimate_s"] - DELAY) < 3 * est["se_s"], est


def test_coarse_to_fine_equals_every_frame(flight: tuple) -> None:
    kin, s, th, _ = flight
    auto = estimate_input_delay(kin, s, {"theta0": th})
    every = estimate_input_delay(kin, s, {"theta0": th}, scan_step=1)
    assert auto["cross_correlation_peak_s"] == pytest.approx(every["cross_correlation_peak_s"], abs=1e-12)
    assert auto["estimate_s"] == pytest.approx(every["estimate_s"], abs=1e-9)
    assert auto["se_s"] == pytest.approx(every["se_s"], rel=1e-6)
