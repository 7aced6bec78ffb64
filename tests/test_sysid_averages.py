"""Interval means, differenced noise, unequal intervals, quiet closed-loop logs: output error
checked against an independent simulator (scipy.linalg.expm on a fine grid, interval means by
the trapezoid rule) and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.output_error import OEOptions, output_error
from samara_cli.sysid.statespace import discretize, input_taps, structure

from support.sysid_cases import STABLE, TABLE2_OE

T = 0.1          # interval (one revolution), s
FINE = 40        # fine steps per interval of the reference simulation


@pytest.fixture(scope="module")
def st():
    return structure(default_model())


def _theta(st, d):
    return np.array([d[k] for k in st.names])


def averaged_record(A, B, levels, rng, durations=None, x0=None, bias=None, feedback=None):
    """Interval means of x for an input constant over each interval (level k on interval k):
    fine-step exact simulation (expm of the augmented matrix over T/FINE), trapezoid means.
    ``feedback`` (gain K): the level applied over interval k is levels[k] − K x(start of k),
    a stabilising loop on the flight computer; the applied levels are returned."""
    from scipy.linalg import expm

    n = A.shape[0]
    N = len(levels)
    dur = np.full(N, T) if durations is None else np.asarray(durations, float)
    b = np.zeros(n) if bias is None else np.asarray(bias, float)
    x = np.zeros(n) if x0 is None else np.asarray(x0, float).copy()
    means, applied = np.zeros((N, n)), np.zeros(N)
    for k in range(N):       # over intervals (a reference simulator, not the engine)
        h = dur[k] / FINE
        M = np.zeros((n + 2, n + 2))
        M[:n, :n], M[:n, n], M[:n, n + 1] = A, B, b
        E = expm(M * h)
        u = levels[k] - (feedback @ x if feedback is not None else 0.0)
        applied[k] = u
        traj = [x]
        for _ in range(FINE):
            x = E[:n, :n] @ x + E[:n, n] * u + E[:n, n + 1]
            traj.append(x)
        traj = np.array(traj)
        means[k] = (0.5 * (traj[0] + traj[-1]) + traj[1:-1].sum(axis=0)) / FINE
    return applied, means


def _noisy(means, rng, rel, differenced):
    """White noise on some outputs, differenced (e(k+1) − e(k)) on the others."""
    scale = rel * means.std(axis=0)
    e = rng.normal(size=(len(means) + 1, means.shape[1])) * scale / np.sqrt(2.0)
    w = rng.normal(size=means.shape) * scale
    return means + np.where(differenced, np.diff(e, axis=0), w)


def test_interval_means_and_polynomial_holds_are_exact():
    """Φ̄, Ḡ, Ḡ1 (interval means) and the cubic / parabolic / quartic holds against quadrature."""
    from scipy.integrate import quad_vec
    from scipy.linalg import expm

    rng = np.random.default_rng(0)
    A, B, dt = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), 0.1
    for hold in ("cubic", "parabolic", "quartic"):
        d = discretize(A, B, dt, hold=hold, average=True)
        cf = rng.normal(size=(len(d.offsets), 2))          # a polynomial input of the hold's degree

        def u(s, cf=cf):
            return sum(cf[k] * (s / dt) ** k for k in range(len(cf)))

        if hold == "cubic":           # through point samples
            vals = np.array([u(o * dt) for o in d.offsets])
        else:                         # through interval means
            vals = np.array([quad_vec(u, o * dt, (o + 1) * dt)[0] / dt for o in d.offsets])
        x_end = quad_vec(lambda s: expm(A * (dt - s)) @ B @ u(s), 0, dt)[0]
        np.testing.assert_allclose(np.einsum("jnm,jm->n", d.G, vals), x_end, atol=1e-12)
        mean = quad_vec(lambda t: quad_vec(lambda s: expm(A * (t - s)) @ B @ u(s), 0, t)[0], 0, dt)[0] / dt
        np.testing.assert_allclose(np.einsum("jnm,jm->n", d.Gb, vals), mean, atol=1e-12)
    d = discretize(A, B, dt, average=True)
    np.testing.assert_allclose(d.Phib, quad_vec(lambda t: expm(A * t), 0, dt)[0] / dt, atol=1e-13)
    np.testing.assert_allclose(input_taps(np.arange(4.0)[:, None], (-1, 0, 1), cells=True)[:, :, 0],
                               [[-1, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4]])


def test_step_length_derivatives_match_finite_differences():
    rng = np.random.default_rng(1)
    A, B, dt, h = rng.normal(size=(4, 4)), rng.normal(size=(4, 1)), 0.1, 1e-6
    d = discretize(A, B, dt, rng.normal(size=(2, 4, 4)), rng.normal(size=(2, 4, 1)), hold="parabolic",
                   average=True, step_derivative=True)
    p, m = (discretize(A, B, dt + s, hold="parabolic", average=True) for s in (h, -h))
    for f in ("Phi", "G", "G1", "Phib", "Gb", "G1b"):
        np.testing.assert_allclose(getattr(d, f + "_T"), (getattr(p, f) - getattr(m, f)) / (2 * h), atol=1e-8)


def test_interval_means_converge_to_truth_as_noise_goes_to_zero(st):
    """Exact model (input constant over each interval, zoh): interval means with differenced noise
    on u, w, Ω and white noise on β0, β1c; the estimates converge to the truth."""
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    diff = np.array([1, 1, 1, 0, 0], bool)
    errs = []
    for noise in (3e-2, 1e-3, 3e-4):
        rng = np.random.default_rng(2)
        ins, outs = [], []
        for _ in range(2):
            lev = np.repeat(rng.choice([-1.0, 1.0], size=150) * 0.004, rng.integers(2, 6, size=150))[:150]
            u, m = averaged_record(A, B[:, 0], lev, rng, x0=rng.normal(size=5) * [0.02, 0.02, 0.3, 0.002, 0.002],
                                   bias=[0.01, -0.002, 0.05, 0.0, 0.001])
            ins.append(u[:, None])
            outs.append(_noisy(m, rng, noise, diff))
        start = truth * (1 + 0.1 * np.random.default_rng(3).normal(size=13))
        res = output_error(st, T, ins, outs, start, OEOptions(hold="zoh", average=True, differenced=diff))
        assert res.converged, res.reason
        errs.append(np.max(np.abs(res.theta[:13] / truth - 1)))
        if noise == 3e-2:
            z = (res.theta[:13] - truth) / res.se_colored[:13]
            assert np.mean(np.abs(z) < 2) >= 0.6 and np.all(np.abs(z) < 4.5), z
    assert errs[2] < 2e-3 and errs[0] > errs[1] > errs[2], errs


def test_unequal_intervals_are_corrected_to_first_order(st):
    """Revolutions of unequal length (±1.5 %): with ``durations`` the estimate is near exact,
    taking every interval as dt biases it."""
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(4)
    ins, outs, durs = [], [], []
    for _ in range(2):
        N = 160
        dur = T * (1 + 0.015 * np.sin(np.arange(N) / 6.0))
        lev = np.repeat(rng.choice([-1.0, 1.0], size=N) * 0.004, rng.integers(2, 6, size=N))[:N]
        u, m = averaged_record(A, B[:, 0], lev, rng, durations=dur, x0=rng.normal(size=5) * 0.01)
        ins.append(u[:, None])
        outs.append(m + 1e-7 * rng.normal(size=m.shape))
        durs.append(dur)
    dt = float(np.mean(np.concatenate(durs)))
    exact = output_error(st, dt, ins, outs, truth, OEOptions(hold="zoh", average=True), durations=durs)
    plain = output_error(st, dt, ins, outs, truth, OEOptions(hold="zoh", average=True))
    e_exact = np.max(np.abs(exact.theta[:13] / truth - 1))
    e_plain = np.max(np.abs(plain.theta[:13] / truth - 1))
    assert e_exact < 2e-3 and e_plain > 5 * e_exact, (e_exact, e_plain)


def test_quiet_closed_loop_log_converges(st):
    """Table 2's unstable model under a stabilising state-feedback loop: a short excitation, then
    a long quiet trim (most of the log is noise); output error from the equation-error start
    converges, within the corrected bounds (closed loop: the input is a measured, noise-free
    function of the true states, so the output-error residuals stay independent of it)."""
    from scipy.linalg import solve_discrete_are

    from samara_cli.sysid import SysidParameters, identify
    from samara_cli.table import Table

    truth = _theta(st, TABLE2_OE)
    A, B, _, _ = st.matrices(truth)
    d = discretize(A, B, T)                    # a discrete LQR at the interval rate (Bryson weights)
    Q, Rw = np.diag(1.0 / np.array([0.05, 0.1, 3.0, 0.01, 0.03]) ** 2), np.array([[1.0 / 0.0087 ** 2]])
    Pr = solve_discrete_are(d.Phi, d.Gu, Q, Rw)
    K = np.linalg.solve(Rw + d.Gu.T @ Pr @ d.Gu, d.Gu.T @ Pr @ d.Phi)[0]
    assert np.max(np.abs(np.linalg.eigvals(d.Phi - np.outer(d.Gu[:, 0], K)))) < 1
    rng = np.random.default_rng(5)
    N, n_exc = 1500, 80
    lev = np.zeros(N)
    lev[:n_exc] = np.repeat(rng.choice([-1.0, 1.0], size=n_exc) * 0.004, rng.integers(2, 5, size=n_exc))[:n_exc]
    u, m = averaged_record(A, B[:, 0], lev, rng, feedback=K)
    z = _noisy(m, rng, 0.0, np.zeros(5, bool))
    sig = np.array([1e-3, 2e-3, 1e-2, 3e-4, 5e-4]) * 0.3
    e = rng.normal(size=(N + 1, 5)) * sig / np.sqrt(2)
    z = m + np.where([1, 1, 1, 0, 0], np.diff(e, axis=0), rng.normal(size=(N, 5)) * sig).astype(float)
    tab = Table({"t": np.arange(N) * T + T / 2, "t_start": np.arange(N) * T, "t_end": np.arange(1, N + 1) * T,
                 "d_theta0": u, **{f"d_{s}": z[:, i] for i, s in enumerate(st.states)}})
    doc = identify([tab], default_model(), SysidParameters(stepwise=False, input_hold="zoh")).to_dict()
    sv = doc["output_error"]["solver"]
    assert sv["converged"], sv["reason"]
    oe = doc["output_error"]["parameters"]
    zs = np.array([(oe[k]["estimate"] - TABLE2_OE[k]) / oe[k]["se_corrected"] for k in st.names])
    assert np.mean(np.abs(zs) < 2) >= 0.6 and np.all(np.abs(zs) < 4.5), dict(zip(st.names, zs.round(1), strict=True))


def test_legendre_hold_is_exact_for_a_quadratic_input():
    """The "legendre" hold: input a0 + a1 (2σ−1) + a2 (6σ²−6σ+1) over the step, taps = the
    three coefficients; state at the end and mean over the step against quadrature."""
    from scipy.integrate import quad_vec
    from scipy.linalg import expm

    rng = np.random.default_rng(5)
    A, B, dt = rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), 0.1
    d = discretize(A, B, dt, hold="legendre", average=True)
    a = rng.normal(size=(3, 2))

    def u(s):
        g = s / dt
        return a[0] + a[1] * (2 * g - 1) + a[2] * (6 * g * g - 6 * g + 1)

    x_end = quad_vec(lambda s: expm(A * (dt - s)) @ B @ u(s), 0, dt)[0]
    np.testing.assert_allclose(np.einsum("jnm,jm->n", d.G, a), x_end, atol=1e-12)
    mean = quad_vec(lambda t: quad_vec(lambda s: expm(A * (t - s)) @ B @ u(s), 0, t)[0], 0, dt)[0] / dt
    np.testing.assert_allclose(np.einsum("jnm,jm->n", d.Gb, a), mean, atol=1e-12)
    # taps of a record: (N, 3m) = means | first | second coefficients
    rows = np.arange(12.0).reshape(2, 6)
    np.testing.assert_array_equal(input_taps(rows, d.offsets, cells=True, m=2), rows.reshape(2, 3, 2))


def _stepping_record(A, B, switch, levels, T_=T, fine=400):
    """Interval means of x and the exact mean and Legendre coefficients of an input that steps
    at ``switch[k]`` (fraction of interval k) from the previous level to ``levels[k]``."""
    from scipy.linalg import expm

    n = A.shape[0]
    h = T_ / fine
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = expm(M * h)
    x = np.zeros(n)
    sig = (np.arange(fine) + 0.5) / fine
    means, mom, prev = [], [], 0.0
    for k in range(len(levels)):   # over intervals (the reference simulator, not the engine)
        u = np.where(sig < switch[k], prev, levels[k])
        prev = levels[k]
        traj = [x]
        for i in range(fine):
            x = E[:n, :n] @ x + E[:n, n] * u[i]
            traj.append(x)
        traj = np.array(traj)
        means.append((0.5 * (traj[0] + traj[-1]) + traj[1:-1].sum(axis=0)) / fine)
        mom.append([u.mean(), 3 * np.mean(u * (2 * sig - 1)), 5 * np.mean(u * (6 * sig**2 - 6 * sig + 1))])
    return np.array(means), np.array(mom)


def test_legendre_hold_places_steps_inside_intervals(st):
    """θ0 stepping at random points inside the revolutions, noise-free interval means: with its
    Legendre coefficients output error lands near the truth; the parabola through the
    neighbouring means (which spreads each step over three intervals) does not."""
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(8)
    N = 160
    lev = np.repeat(rng.choice([-1.0, 1.0], size=N) * 0.004, rng.integers(2, 6, size=N))[:N]
    switch = np.where(np.diff(np.concatenate([[0.0], lev])) != 0, rng.uniform(0.05, 0.95, N), 0.0)
    means, mom = _stepping_record(A, B[:, 0], switch, lev)
    diff = np.zeros(5, bool)
    inputs = [st.names.index(k) for k in ("X_theta0", "Z_theta0", "beta0_theta0")]
    err = {}
    for hold, ins in (("legendre", [mom]), ("parabolic", [mom[:, :1]]), ("zoh", [mom[:, :1]])):
        res = output_error(st, T, ins, [means], truth * 1.05, OEOptions(hold=hold, average=True, differenced=diff))
        assert res.converged, (hold, res.reason)
        err[hold] = np.max(np.abs(res.theta[inputs] / truth[inputs] - 1))
        # (the Ω-scale combination Z_Ω, Ω_β0, β0_Ω, β1c_Ω is weakly excited here: ~2e-3 for every hold)
        assert np.max(np.abs(res.theta[:13] / truth - 1)) < 0.05, hold
    assert err["legendre"] < 1e-5 and err["parabolic"] > 5e-4 and err["zoh"] > 5e-3, err
