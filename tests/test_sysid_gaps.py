"""Output error through missing revolutions, unequal revolution periods, trim references.

The reference flights are revolution means of the default model with the STABLE (Table 2)
parameters, simulated here independently of the engine: per revolution, one
``scipy.linalg.expm`` of the system augmented with the integral of the state and a chain
generating the revolution's quadratic θ0 (given by its mean and shifted-Legendre
coefficients, the model's ``[moments]`` columns), over that revolution's own length.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from samara_cli.sysid import default_model
from samara_cli.sysid.identify import SysidParameters, identify
from samara_cli.sysid.prepare import prepare_records
from samara_cli.sysid.statespace import structure
from samara_cli.table import Table

from support.sysid_cases import STABLE, STATES, assert_replay_matches_state_fits

N_REV = 160


def _periods(spread: float, n: int = N_REV) -> np.ndarray:
    """Revolution periods around 0.1 s, varying smoothly by ±``spread`` (a large manoeuvre)."""
    k = np.arange(n)
    return 0.1 * (1.0 + spread * np.sin(2 * np.pi * k / 47.0) * np.cos(2 * np.pi * k / 131.0))


def _input(n: int, amp: float, seed: int) -> np.ndarray:
    """(n, 3) per revolution: θ0 mean a0 (a multistep of amplitude ``amp`` rad) and its shifted-
    Legendre coefficients a1, a2 (θ0 also varies within each revolution)."""
    rng = np.random.default_rng(seed)
    a0 = np.repeat(rng.choice([-1.0, 1.0], size=n) * amp, rng.integers(3, 9, size=n))[:n]
    a0[:10] = 0.0
    return np.column_stack([a0, 0.3 * amp * rng.uniform(-1, 1, n), 0.1 * amp * rng.uniform(-1, 1, n)])


def _flight(T: np.ndarray, a: np.ndarray) -> Table:
    """The trim-like table of revolution means (noise-free) over revolutions of lengths T."""
    st = structure(default_model())
    A, B, _, _ = st.matrices(np.array([STABLE[k] for k in st.names]))
    n = A.shape[0]
    # z = [x, ∫x, w0, w1, w2]: u(s) = w0, w0' = w1, w1' = w2 (u quadratic in s over a revolution)
    M = np.zeros((2 * n + 3, 2 * n + 3))
    M[:n, :n] = A
    M[:n, 2 * n] = B[:, 0]
    M[n:2 * n, :n] = np.eye(n)
    M[2 * n, 2 * n + 1] = M[2 * n + 1, 2 * n + 2] = 1.0
    x = np.zeros(n)
    means = np.empty((len(T), n))
    for k, Tk in enumerate(T):                     # the reference: a plain loop over revolutions
        a0, a1, a2 = a[k]
        c0, c1, c2 = a0 - a1 + a2, 2 * a1 - 6 * a2, 6 * a2          # u = c0 + c1 σ + c2 σ², σ = s/T
        z = expm(M * Tk) @ np.concatenate([x, np.zeros(n), [c0, c1 / Tk, 2 * c2 / Tk**2]])
        means[k] = z[n:2 * n] / Tk
        x = z[:n]
    edges = np.concatenate([[0.0], np.cumsum(T)])
    cols = {"t": 0.5 * (edges[:-1] + edges[1:]), "t_start": edges[:-1], "t_end": edges[1:],
            "d_theta0": a[:, 0], "theta0_l1": a[:, 1], "theta0_l2": a[:, 2]}
    for i, s in enumerate(STATES):
        cols[f"d_{s}"] = means[:, i]
    return Table(cols)


def _drop(tab: Table, rows: np.ndarray) -> Table:
    keep = np.ones(len(tab["t"]), bool)
    keep[rows] = False
    return Table({k: np.asarray(tab[k])[keep] for k in tab.names})


def _oe(tab: Table) -> dict[str, float]:
    res = identify([tab], params=SysidParameters(iv_lags=0))
    assert res.oe is not None, res.warnings
    return {k: res.oe.parameters[k].estimate for k in STABLE}


def _rel(est: dict[str, float], ref: dict[str, float]) -> float:
    return max(abs(est[k] / ref[k] - 1.0) for k in ref)


@pytest.fixture(scope="module")
def uniform_flight() -> Table:
    return _flight(np.full(N_REV, 0.1), _input(N_REV, 0.02, 1))


def test_missing_revolutions_keep_one_record():
    """Dropped revolutions where the input can be bridged: one record, every revolution but
    the missing ones observed; a dropped revolution at a step of θ0 (its timing unknown)
    still splits the record."""
    a = _input(N_REV, 0.02, 1)
    rows = _quiet_gaps(a, 5, 5)
    tab = _flight(np.full(N_REV, 0.1), a)
    prep = prepare_records([_drop(tab, rows)], default_model())
    assert len(prep.records) == 1
    r = prep.records[0]
    assert r.n == N_REV and np.array_equal(np.flatnonzero(~r.observed), rows)
    assert np.count_nonzero(r.observed) / N_REV >= 0.9
    # the inserted revolutions' lengths come from the neighbours' ends and starts
    np.testing.assert_allclose(r.durations, 0.1, rtol=1e-12)
    step = int(np.flatnonzero(np.diff(a[:, 0]) != 0)[3]) + 1        # the first revolution after a step
    recs = prepare_records([_drop(tab, np.array([step]))], default_model()).records
    assert [x.n for x in recs] == [step, N_REV - step - 1]


#: the shipped model's weakest direction (relative curvature ~1e-8 of the likelihood): even
#: noise-free it is resolved only to ~1e-4 at machine precision, whatever the data
WEAK = ("Z_beta0", "Omega_beta0", "beta0_Omega", "beta0_theta0", "beta1c_beta0")


def _quiet_gaps(a: np.ndarray, count: int, every: int) -> np.ndarray:
    """Revolutions to drop inside holds of θ0, with no variation within them or their
    neighbours (in place on ``a``): the bridged input (the line between the neighbours' end
    values) is then the true one, so the state is propagated through them exactly."""
    hold = np.flatnonzero((np.diff(a[:, 0], prepend=0) == 0) & (np.diff(a[:, 0], append=0) == 0))
    rows = hold[(hold > 12) & (hold < len(a) - 5)][::every][:count]
    for r in rows:
        a[r - 1:r + 2, 1:] = 0.0
    return rows


def test_noise_free_estimates_do_not_move_when_revolutions_are_removed():
    """Noise-free: the output-error optimum is the truth with and without missing revolutions
    (a missing one carries no residual; the differenced running sums restart after it with an
    offset of their own). "Noise-free" is a 1e-8 relative noise: with none at all the
    concentrated likelihood is degenerate (every residual variance at its floor, weights 1e20
    apart), and whether the solver reaches the floor in every output depends on its path."""
    a = _input(N_REV, 0.02, 1)
    rows = _quiet_gaps(a, 6, 9)
    tab = _noisy(_flight(np.full(N_REV, 0.1), a), 1e-8, 3)
    full = _oe(tab)
    gapped = _oe(_drop(tab, rows))
    assert len(rows) == 6
    strong = [k for k in STABLE if k not in WEAK]
    assert max(abs(gapped[k] / full[k] - 1) for k in strong) < 1e-6
    assert max(abs(full[k] / STABLE[k] - 1) for k in strong) < 1e-6
    assert _rel(full, STABLE) < 1e-3 and _rel(gapped, STABLE) < 1e-3


def _noisy(tab: Table, rel: float, seed: int) -> Table:
    """White noise of ``rel`` × each state's standard deviation on the states."""
    rng = np.random.default_rng(seed)
    cols = {k: np.asarray(tab[k]).copy() for k in tab.names}
    for s in STATES:
        cols[f"d_{s}"] += rel * cols[f"d_{s}"].std() * rng.normal(size=len(cols["t"]))
    return Table(cols)


def test_unequal_periods_identified_exactly():
    """Revolution periods spread by ±15 % (more than the 5 % that used to resample the record
    and drop the moments, 5 % errors): each revolution discretised over its own length, the
    Legendre hold kept, the truth recovered. In the noiseless limit (noise 1e-4 of each
    state's sd: with none at all the likelihood, R re-estimated, degenerates and the solver
    stalls along the model's weak direction, with equal periods as well)."""
    T = _periods(0.15)
    assert np.ptp(T) / np.median(T) > 0.2
    a = _input(N_REV, 0.05, 2)
    rows = _quiet_gaps(a, 2, 7)
    tab = _noisy(_flight(T, a), 1e-4, 3)
    res = identify([tab], params=SysidParameters(iv_lags=0))
    assert res.simulation is not None and res.simulation.input_hold == "legendre"
    assert not any("resampled" in w for w in res.warnings)
    assert res.oe is not None and res.oe.solver.converged
    est = {k: res.oe.parameters[k].estimate for k in STABLE}
    assert _rel(est, STABLE) < 1e-3
    # and with missing revolutions too
    gapped = _oe(_drop(tab, rows))
    assert _rel(gapped, STABLE) < 1e-3


def test_unequal_interval_sensitivities_match_finite_differences():
    """The sensitivities of unequal intervals (every interval's own Φ, directions interpolated
    between nodes of length, per-segment initial-state and bias responses) against central
    differences of the exact simulation, with missing samples and differenced outputs."""
    from samara_cli.sysid.oe_problem import SegmentProblem, split_segments

    st = structure(default_model())
    rng = np.random.default_rng(0)
    n = 60
    dur = [0.1 * np.exp(0.01 * rng.uniform(-3, 3, n)) for _ in range(2)]
    U = [rng.normal(size=(n, 3)) * 0.01 for _ in range(2)]
    Z = [rng.normal(size=(n, 5)) * 0.01 for _ in range(2)]
    obs = [np.ones(n, bool), rng.random(n) > 0.1]
    for hold, diff in (("legendre", [1, 1, 1, 0, 0]), ("zoh", None)):
        ins = [u[:, :1] for u in U] if hold == "zoh" else U
        P = SegmentProblem(st, 0.1, ins, Z, split_segments([n, n], 25), hold, obs, True, diff, dur)
        assert P.stretch
        g = np.concatenate([[STABLE[k] for k in st.names], rng.normal(size=P.Kg - P.K) * 0.01])
        loc = rng.normal(size=(P.S, P.nl)) * 0.01
        _, _, _, sens = P.simulate(g, loc, jac=True)
        Jg = np.swapaxes(sens.Jg, 0, 1)
        Jl = np.swapaxes(sens.Jl, 0, 1) * P.mask[:, :, None, None]
        for k in range(P.Kg):
            h = 1e-6 * max(abs(g[k]), 1e-3)
            gp, gm = g.copy(), g.copy()
            gp[k] += h
            gm[k] -= h
            fd = -(P.simulate(gp, loc)[2] - P.simulate(gm, loc)[2]) / (2 * h)
            np.testing.assert_allclose(Jg[..., k], fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max() + 1e-14)
        for j in range(P.nl):
            lp = loc.copy()
            lp[2, j] += 1e-6
            fd = -(P.simulate(g, lp)[2] - P.simulate(g, loc)[2]) / 1e-6
            np.testing.assert_allclose(Jl[2, ..., j], fd[2], rtol=1e-5, atol=1e-6 * np.abs(fd).max() + 1e-12)


def test_record_split_where_the_trim_reference_changes(uniform_flight):
    cols = {k: np.asarray(uniform_flight[k]) for k in uniform_flight.names}
    ref = np.zeros(N_REV, dtype=np.int64)
    ref[90:] = 1
    recs = prepare_records([Table({**cols, "reference": ref})], default_model()).records
    assert [r.n for r in recs] == [90, N_REV - 90]
    assert len(prepare_records([uniform_flight], default_model()).records) == 1


def test_replay_simulates_fixed_initial_states_as_the_stage_did():
    """A model with ``initial_state = "zero"``: the replay starts every simulation at zero, as
    the stage did (not at a least-squares state from the first sample), so its fits are the
    stage's."""
    from dataclasses import replace

    from samara_cli.simulate import averaged as bench
    from samara_cli.sysid.result import IdentificationResult

    model = replace(default_model(), initial_state="zero")
    st = structure(model)
    A, B, _, _ = st.matrices(np.array([STABLE[k] for k in st.names]))
    rng = np.random.default_rng(22)
    lev = np.repeat(rng.choice([-1.0, 1.0], size=150) * 0.004, rng.integers(2, 6, size=150))[:150]
    lev[:5] = 0.0
    u, means = bench.averaged_record(A, B[:, 0], lev, x0=np.zeros(5))
    tab = bench.averaged_table(u, means, rng)
    res = IdentificationResult.from_json(identify([tab], model, SysidParameters(iv_lags=0)).to_json())
    assert assert_replay_matches_state_fits([tab], res) == 2 * len(STATES)


def _with_missing(tab: Table, rows: np.ndarray) -> Table:
    """``tab`` without ``rows``, their timing and input handed on in the summary the way the
    trim stage does it (``missing_revolutions``, :mod:`samara_cli.trim_missing`)."""
    kept = _drop(tab, rows)
    miss = {c: np.asarray(tab[c])[rows].tolist() for c in ("t", "t_start", "t_end", "d_theta0", "theta0_l1",
                                                          "theta0_l2")}
    return Table(kept.columns, meta={"summary": {"missing_revolutions": miss}})


def test_missing_revolutions_at_steps_propagated_with_the_input_as_flown():
    """Revolutions dropped where θ0 steps (a pulse edge inside the gap): with their timing and
    input handed on (trim summary) the record is not split, they are unobserved, and the
    noise-free output-error optimum is still the truth; without them the record splits there."""
    a = _input(N_REV, 0.02, 1)
    tab = _flight(np.full(N_REV, 0.1), a)
    steps = np.flatnonzero(np.diff(a[:, 0]) != 0) + 1
    rows = np.unique(np.concatenate([steps[2:8], steps[2:5] + 1]))       # single and double gaps at steps
    assert len(prepare_records([_drop(tab, rows)], default_model()).records) > 1      # as before: split
    prep = prepare_records([_with_missing(tab, rows)], default_model())
    assert len(prep.records) == 1
    r = prep.records[0]
    assert r.n == N_REV and np.array_equal(np.flatnonzero(~r.observed), rows)
    assert r.n_raw == N_REV - len(rows)                           # only measured revolutions count as used
    np.testing.assert_allclose(r.values["theta0"][rows], a[rows, 0], rtol=0, atol=0)   # the input as flown
    gapped = _oe(_with_missing(tab, rows))
    strong = [k for k in STABLE if k not in WEAK]
    assert max(abs(gapped[k] / STABLE[k] - 1) for k in strong) < 1e-6
    assert _rel(gapped, STABLE) < 1e-3
