"""Output error on simulated data with known A, B (scipy.signal.cont2discrete + dlsim as the
independent simulator): exact discretisation and sensitivities, convergence to the truth as the
noise goes to zero, multiple shooting on Table 2's unstable model, honest error bounds."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.errors import IdentificationError
from samara_cli.sysid.model_file import default_model
from samara_cli.sysid.oe_problem import SegmentProblem
from samara_cli.sysid.output_error import OEOptions, output_error, segment_length, split_segments
from samara_cli.sysid.statespace import affine_scan, discretize, structure

from support.sysid_cases import DT, STABLE, TABLE2_OE
from support.sysid_cases import sim_record as _sim


@pytest.fixture(scope="module")
def st():
    return structure(default_model())


def _theta(st, d):
    return np.array([d[k] for k in st.names])


def test_discretisation_and_scan_match_scipy(st):
    from scipy.signal import cont2discrete, dlsim

    A, B, C, D = st.matrices(_theta(st, STABLE))
    d = discretize(A, B, DT)
    Phi, Gu = d.Phi, d.Gu
    Ad, Bd, *_ = cont2discrete((A, B, C, D), DT)
    np.testing.assert_allclose(Phi, Ad, atol=1e-12)
    np.testing.assert_allclose(Gu, Bd, atol=1e-12)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(300, 1)) * 0.01
    x0 = rng.normal(size=5) * 0.01
    _, _, xref = dlsim((Ad, Bd, C, D, DT), u, x0=x0)
    e = np.zeros((1, 300, 5))
    e[0, 0] = x0
    e[0, 1:] = u[:-1] @ Gu.T
    np.testing.assert_allclose(affine_scan(Phi, e)[0], xref, atol=1e-12 * np.abs(xref).max())


@pytest.mark.parametrize("hold, average, differenced", [
    ("zoh", False, None), ("linear", False, None), ("cubic", False, [1, 0, 1, 0, 0]),
    ("zoh", True, None), ("parabolic", True, [1, 1, 1, 0, 0])])
def test_sensitivities_match_finite_differences(st, hold, average, differenced):
    rng = np.random.default_rng(1)
    A, B, _, _ = st.matrices(_theta(st, STABLE))
    recs = [_sim(A, B[:, 0], 60, rng, 0.01, bias=[0.01, 0, 0.02, 0, 0.001]) for _ in range(2)]
    observed = [np.ones(60, bool), rng.random(60) > 0.1]              # some missing samples
    P = SegmentProblem(st, DT, [r[0] for r in recs], [r[1] for r in recs], split_segments([60, 60], 25), hold,
                       observed, average, differenced)
    assert P.S == 6 and P.L == 20 and P.N == 60 + observed[1].sum()
    g = np.concatenate([_theta(st, STABLE) * (1 + 0.05 * rng.normal(size=13)), rng.normal(size=P.Kg - 13) * 0.01])
    loc = rng.normal(size=(P.S, P.nl)) * 0.01
    _, _, _, sens = P.simulate(g, loc, jac=True)
    Jg, Jl = np.swapaxes(sens.Jg, 0, 1), np.swapaxes(sens.Jl, 0, 1) * P.mask[:, :, None, None]
    for k in list(range(13)) + [13, 17, 20, P.Kg - 1]:
        h = 1e-6 * max(abs(g[k]), 1e-3)
        gp, gm = g.copy(), g.copy()
        gp[k] += h
        gm[k] -= h
        fd = -(P.simulate(gp, loc)[2] - P.simulate(gm, loc)[2]) / (2 * h)      # V = z - y (whitened)
        np.testing.assert_allclose(Jg[..., k], fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max() + 1e-14)
    h = 1e-6
    for j in [3] + ([5] if P.nl > 5 else []):
        lp = loc.copy()
        lp[2, j] += h
        fd = -(P.simulate(g, lp)[2] - P.simulate(g, loc)[2]) / h
        np.testing.assert_allclose(Jl[2, ..., j], fd[2], rtol=1e-5, atol=1e-9)
        assert np.all(fd[[0, 1, 3]] == 0)     # a local parameter only moves its own segment


def test_converges_to_truth_as_noise_goes_to_zero(st):
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    errs = []
    for noise in (1e-2, 1e-4, 1e-6):
        rng = np.random.default_rng(3)
        bias = np.array([0.01, -0.002, 0.05, 0.0, 0.001])
        recs = [_sim(A, B[:, 0], 150, rng, noise, bias=bias) for _ in range(2)]
        start = truth * (1 + 0.15 * np.random.default_rng(4).normal(size=13))
        res = output_error(st, DT, [r[0] for r in recs], [r[1] for r in recs], start)
        assert res.converged, res.reason
        errs.append(np.max(np.abs(res.theta[:13] / truth - 1)))
        np.testing.assert_allclose(res.bias[0], bias, atol=max(1e3 * noise, 1e-6) * 0.1 + 1e-9)
    assert errs[2] < 1e-5 and errs[1] < 1e-3
    assert errs[0] > errs[1] > errs[2]


def test_table2_unstable_model_with_multiple_shooting(st):
    truth = _theta(st, TABLE2_OE)
    A, B, _, _ = st.matrices(truth)
    assert np.max(np.linalg.eigvals(A).real) > 0.8        # the note's model is unstable
    L = segment_length(A, DT, max_growth=3.0)
    assert 10 <= L < 20
    rng = np.random.default_rng(5)
    recs = [_sim(A, B[:, 0], 50, rng, 1e-3) for _ in range(4)]   # 5 s records: growth e^4.5
    start = truth * (1 + 0.1 * np.random.default_rng(6).normal(size=13))
    res = output_error(st, DT, [r[0] for r in recs], [r[1] for r in recs], start, OEOptions(segment_samples=L))
    assert len(res.segments) == 4 * -(-50 // L)                  # at most L samples each
    assert all(b - a <= L for _, a, b in res.segments)
    assert res.converged, res.reason
    np.testing.assert_allclose(res.theta[:13], truth, rtol=0.03)
    assert np.all(np.abs(res.theta[:13] - truth) < 4 * res.se_colored[:13])
    # each segment's initial state is the true state at its start
    for s, (r, a, _) in enumerate(res.segments):
        assert np.all(np.abs(res.x0[s] - recs[r][2][a]) <= 2e-2 * np.abs(recs[r][2]).max(axis=0))


def test_bounds_white_vs_colored_noise(st):
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(9)
    white = [_sim(A, B[:, 0], 300, rng, 0.05) for _ in range(2)]
    colored = [_sim(A, B[:, 0], 300, rng, 0.05, rho=0.9) for _ in range(2)]
    rw = output_error(st, DT, [r[0] for r in white], [r[1] for r in white], truth)
    rc = output_error(st, DT, [r[0] for r in colored], [r[1] for r in colored], truth)
    ratio_w = rw.se_colored[:13] / rw.se[:13]
    ratio_c = rc.se_colored[:13] / rc.se[:13]
    # white: the residual model is white (order 0) and the corrected bounds are the Cramér–Rao
    # ones, not the noisy all-lag sum (which scatters by tens of per cent)
    assert rw.noise_model.order == 0 and rc.noise_model.order >= 1
    assert np.all(np.abs(ratio_w - 1) < 0.05)
    ratio_all = np.sqrt(np.diag(rw.cov_colored_all_lags)[:13]) / rw.se[:13]
    assert np.max(np.abs(ratio_all - 1)) > 0.2
    assert np.median(ratio_c) > 1.8


def test_monte_carlo_coverage_small(st):
    """30 flights (the >= 100-flight version is benchmarks/bench_sysid.py): the truth lies
    within ±2 corrected standard errors near 95 % of the time, with colored noise too, where
    the conventional Cramér–Rao bounds are far too small; the raw all-lag autocorrelation
    (SIDPAC's estimate, kept for comparison) covers less."""
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(11)
    hits_c, hits_conv, hits_all, est, var_c = [], [], [], [], []
    for _ in range(30):
        recs = [_sim(A, B[:, 0], 200, rng, 0.05, rho=0.8) for _ in range(2)]
        res = output_error(st, DT, [r[0] for r in recs], [r[1] for r in recs], truth * (1 + 0.1 * rng.normal(size=13)))
        assert res.converged
        assert res.noise_model.order >= 1              # the AR(1) noise is seen as colored
        err = np.abs(res.theta[:13] - truth)
        hits_c.append(err <= 2 * res.se_colored[:13])
        hits_conv.append(err <= 2 * res.se[:13])
        hits_all.append(err <= 2 * np.sqrt(np.diag(res.cov_colored_all_lags)[:13]))
        est.append(res.theta[:13])
        var_c.append(res.se_colored[:13] ** 2)
    cov_c, cov_conv, cov_all = np.mean(hits_c), np.mean(hits_conv), np.mean(hits_all)
    ratio = np.mean(var_c, axis=0) / np.var(est, axis=0)
    print(f"coverage ±2 SE: corrected {cov_c:.3f}, all lags {cov_all:.3f}, conventional {cov_conv:.3f}, "
          f"per parameter min {np.min(np.mean(hits_c, axis=0)):.2f}; mean variance / empirical median {np.median(ratio):.2f}")
    assert 0.92 <= cov_c <= 0.99, cov_c
    assert cov_c > cov_all
    assert cov_conv < 0.75
    assert np.min(np.mean(hits_c, axis=0)) >= 0.8
    assert 0.75 < np.median(ratio) < 1.35          # 30 flights: the empirical variance is itself ±26 %


def _var_acf(A, U, n_lags):
    """Exact autocovariance of a stationary VAR from the companion form's Lyapunov equation
    (scipy), Γ(k) = E[v(n+k) v(n)ᵀ]."""
    from scipy.linalg import solve_discrete_lyapunov

    p, q = A.shape[0], A.shape[1]
    F = np.zeros((p * q, p * q))
    F[:q] = np.concatenate(list(A), axis=1)
    F[q:, :-q] = np.eye((p - 1) * q)
    Q = np.zeros((p * q, p * q))
    Q[:q, :q] = U
    S = solve_discrete_lyapunov(F, Q)
    out, Fk = [], np.eye(p * q)
    for _ in range(n_lags):
        out.append((Fk @ S)[:q, :q])
        Fk = F @ Fk
    return np.array(out)


VAR2 = (np.array([[[0.5, 0.2, 0.0], [-0.1, 0.3, 0.1], [0.0, 0.2, -0.4]],
                  [[0.2, 0.0, 0.1], [0.0, -0.2, 0.0], [0.1, 0.0, 0.3]]]),
        np.array([[1.0, 0.3, 0.0], [0.3, 2.0, -0.2], [0.0, -0.2, 0.5]]))


def test_whittle_matches_levinson_and_block_yule_walker():
    from statsmodels.tsa.stattools import levinson_durbin

    from samara_cli.sysid.oe_bounds import fit_autoregression, whittle

    # univariate: statsmodels' Levinson–Durbin on the autocovariance of an AR(2)
    acov = 0.8 ** np.arange(12) + 0.3 * (-0.5) ** np.arange(12)
    A, V = whittle(acov[:, None, None], 5)[5]
    ld = levinson_durbin(acov, nlags=5, isacov=True)
    np.testing.assert_allclose(A[:, 0, 0], ld.arcoefs, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(V[0, 0], ld.sigma_v, rtol=1e-10)
    # multivariate: the dense block Yule–Walker system R(k) = Σ_j A_j R(k−j), k = 1..p
    G = _var_acf(*VAR2, 8)
    G = G + 0.05 * np.random.default_rng(0).normal(size=G.shape) * (np.arange(8) > 0)[:, None, None]
    p, q = 3, 3
    Rm = lambda k: G[k] if k >= 0 else G[-k].T        # noqa: E731
    big = np.block([[Rm(j - i) for j in range(p)] for i in range(p)])       # block (i, j): R(j−i)
    rhs = np.concatenate([Rm(k + 1) for k in range(p)], axis=1)              # [R(1) … R(p)]
    Aref = np.linalg.solve(big.T, rhs.T).T.reshape(q, p, q).transpose(1, 0, 2)
    A, V = whittle(G, p)[p]
    np.testing.assert_allclose(A, Aref, atol=1e-10)
    np.testing.assert_allclose(V, G[0] - sum(A[j] @ Rm(-(j + 1)) for j in range(p)), atol=1e-10)
    # the order criterion: white autocovariances give order 0, the VAR(2)'s own give 2
    assert fit_autoregression(np.concatenate([np.eye(3)[None], np.zeros((6, 3, 3))]), 400, 6)[0].shape[0] == 0
    A2, U2 = fit_autoregression(_var_acf(*VAR2, 9), 4000, 6)
    assert A2.shape[0] == 2
    np.testing.assert_allclose(A2, VAR2[0], atol=1e-9)
    np.testing.assert_allclose(U2, VAR2[1], atol=1e-9)


def test_autoregression_acf_and_noise_match_the_lyapunov_solution():
    from samara_cli.sysid.oe_bounds import autoregression_acf, pooled_autocovariance, var_noise

    A, U = VAR2
    G = _var_acf(A, U, 300)
    acf = autoregression_acf(G[:3], A, 300)          # from Γ(0..2) and A, block recursion
    assert 100 < len(acf) <= 300                      # stops where it has decayed
    np.testing.assert_allclose(acf, G[:len(acf)], atol=1e-12 * np.abs(G[0]).max())
    draws = var_noise(A, U, np.random.default_rng(1), 400, [250], len(acf))[0]      # (250, 3, 400)
    Rh = pooled_autocovariance([draws], 250 * 400, 4)
    np.testing.assert_allclose(Rh, G[:5], atol=0.03 * np.abs(G[0]).max())


def test_projection_bias_equals_the_exact_expectation(st):
    """The simulated bias of the residual autocovariances, E[R̂((I − H)e)] − E[R̂(e)], against
    the dense formula (I − H)Σ(I − H)ᵀ − Σ with H = Z(ZᵀR⁻¹Z)⁻¹ZᵀR⁻¹ over every global and local
    parameter (records of 40 samples in two segments)."""
    from samara_cli.sysid.oe_bounds import autoregression_acf, projection_bias, var_noise
    from samara_cli.sysid.oe_linalg import noise_covariance
    from samara_cli.sysid.oe_problem import normal_blocks

    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(21)
    recs = [_sim(A, B[:, 0], 40, rng, 0.05) for _ in range(2)]
    P = SegmentProblem(st, DT, [r[0] for r in recs], [r[1] for r in recs], split_segments([40, 40], 20), "zoh",
                       None, True, [1, 1, 1, 0, 0])
    g = np.concatenate([truth, np.zeros(P.Kg - 13)])
    V, sens = P.simulate(g, P.initial_states(g), jac=True)[2:]
    R = noise_covariance(V, P.N, False, np.zeros(5))
    Mgg, Mgl, Mll, _, _ = normal_blocks(P, sens, V, R)
    Av, Uv = np.array([np.diag([0.7, 0.5, 0.0, 0.6, 0.3])]), np.diag(np.diag(R))
    acf = autoregression_acf(_var_acf(Av, Uv, 2), Av, 40)
    b = projection_bias(P, sens, R, (Mgg, Mgl, Mll), acf, Av, Uv, 3, draws=3000)
    # dense reference, samples in record order
    Z = np.zeros((P.S, P.L, 5, P.Kg + P.S * P.nl))
    Z[..., :P.Kg] = np.swapaxes(sens.Jg, 0, 1)
    for s in range(P.S):
        Z[s, :, :, P.Kg + s * P.nl:P.Kg + (s + 1) * P.nl] = sens.Jl[:, s] * P.mask[s][:, None, None]
    Zr = P.per_record(Z)
    Zf = np.concatenate([z.reshape(-1, Z.shape[-1]) for z in Zr])
    w = np.tile(1.0 / np.diag(R), len(Zf) // 5)
    H = Zf @ np.linalg.solve(Zf.T @ (Zf * w[:, None]), (Zf * w[:, None]).T)
    G = _var_acf(Av, Uv, 40)
    Sig = np.zeros((len(Zf), len(Zf)))
    for r in range(2):
        idx = np.arange(40)
        k = idx[:, None] - idx[None, :]
        blk = np.where((k >= 0)[..., None, None], G[np.abs(k)], np.swapaxes(G[np.abs(k)], -1, -2))
        Sig[r * 200:(r + 1) * 200, r * 200:(r + 1) * 200] = blk.transpose(0, 2, 1, 3).reshape(200, 200)
    IH = np.eye(len(H)) - H
    D = (IH @ Sig @ IH.T - Sig).reshape(2, 40, 5, 2, 40, 5)
    ref = np.array([sum(D[r, i + k, :, r, i, :] for r in range(2) for i in range(40 - k)) for k in range(4)]) / P.N
    scale = np.abs(ref).max()
    assert scale > 0.02 * np.abs(G[0]).max()               # the bias is not negligible (~P/N)
    print("projection bias: max error", np.abs(b - ref).max() / scale, "of its largest entry; largest", scale / np.abs(G[0]).max())
    np.testing.assert_allclose(b, ref, atol=0.03 * scale)
    assert var_noise(Av, Uv, np.random.default_rng(0), 2, [40], 40)[0].shape == (40, 5, 2)


def test_ill_posed_output_error(st):
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(12)
    u, y, _ = _sim(A, B[:, 0], 4, rng, 0.01)
    with pytest.raises(IdentificationError, match="too few samples"):
        output_error(st, DT, [u], [y], truth)
    # no input excitation: the input derivatives cannot be identified -> warning naming them
    u0, y0, _ = _sim(A, B[:, 0], 200, rng, 0.01, amp=0.0)
    res = output_error(st, DT, [u0], [y0], truth)
    dead = ("X_theta0", "Z_theta0", "beta0_theta0")
    assert any(all(k in w for k in dead) and "no excitation" in w for w in res.warnings), res.warnings
    assert all(np.isinf(res.se[st.names.index(k)]) for k in dead)
    assert np.all(np.isfinite(res.se_colored[[i for i, k in enumerate(st.names) if k not in dead]]))


def test_linear_input_hold_matches_scipy_foh(st):
    """Inputs linear between samples (scipy's first-order-hold discretisation as the independent
    simulator): hold="linear" recovers the truth, the zero-order hold does not."""
    from scipy.signal import cont2discrete, dlsim

    truth = _theta(st, STABLE)
    A, B, C, D = st.matrices(truth)
    rng = np.random.default_rng(13)
    ins, outs = [], []
    for _ in range(2):
        u = np.repeat(rng.choice([-1.0, 1.0], size=200) * 0.004, rng.integers(2, 6, size=200))[:200]
        u = np.convolve(u, np.ones(3) / 3, mode="same")     # a smooth (averaged) input
        u[0] = 0.0                                           # scipy's FOH state equals x when u(0) = 0
        _, y, _ = dlsim(cont2discrete((A, B, C, D), DT, method="foh"), u[:, None],
                        x0=rng.normal(size=5) * np.array([0.02, 0.02, 0.3, 0.002, 0.002]))
        ins.append(u[:, None])
        outs.append(y + 1e-5 * rng.normal(size=y.shape) * y.std(axis=0))
    lin = output_error(st, DT, ins, outs, truth * 1.05, OEOptions(hold="linear"))
    zoh = output_error(st, DT, ins, outs, truth * 1.05, OEOptions(hold="zoh"))
    assert lin.converged
    np.testing.assert_allclose(lin.theta[:13], truth, rtol=2e-3)
    assert np.max(np.abs(zoh.theta[:13] / truth - 1)) > 10 * np.max(np.abs(lin.theta[:13] / truth - 1))


def test_no_convergence_is_reported(st):
    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(14)
    u, y, _ = _sim(A, B[:, 0], 150, rng, 0.01)
    res = output_error(st, DT, [u], [y], truth * 1.3, OEOptions(max_iterations=1))
    assert not res.converged and "iteration limit" in res.reason
    assert any("did not converge" in w for w in res.warnings)


def test_expm_matches_scipy():
    from scipy.linalg import expm as scipy_expm

    from samara_cli.sysid.statespace import expm

    rng = np.random.default_rng(15)
    for scale in (1e-3, 0.3, 3.0, 40.0):
        A = rng.normal(size=(6, 12, 12)) * scale
        A[:, 6:, :] = 0.0                                   # block-triangular, as the augmented matrices
        ref = scipy_expm(A)
        np.testing.assert_allclose(expm(A), ref, rtol=1e-11, atol=1e-13 * np.abs(ref).max())


def test_residual_autoregression_is_never_explosive():
    """A projection-corrected autocovariance need not be positive definite: a Yule-Walker fit to
    R(1)/R(0) = 1.2 is AR(1) with coefficient 1.2 (explosive, meaningless long-run variance);
    the admissible fit is white. A genuine AR(1) of 0.6 is found as such."""
    from samara_cli.sysid.oe_bounds import fit_autoregression, spectral_radius

    bad = np.array([[[1.0]], [[1.2]], [[1.0]]])
    A, V = fit_autoregression(bad, 500, 2)
    assert A.shape[0] == 0 and V[0, 0] == pytest.approx(1.0)
    good = np.array([[[0.6**k / (1 - 0.36)]] for k in range(4)])
    A, V = fit_autoregression(good, 500, 3)
    assert A.shape[0] == 1 and A[0, 0, 0] == pytest.approx(0.6) and spectral_radius(A) == pytest.approx(0.6)
    assert V[0, 0] == pytest.approx(1.0)


def _averaged_flight(A, B, rng, N=200, scale=3.0):
    """Revolution means of the shipped model's flights from the benchmark's reference simulator
    (``samara_cli.simulate.averaged.averaged_record``: the state's integral over each interval by expm of the
    augmented system, input constant over it), with the pipeline's noise: differenced on u, w,
    Ω, white on β0, β1c."""
    from samara_cli.simulate import averaged as bench

    n = A.shape[0]
    levels = np.repeat(rng.choice([-1.0, 1.0], size=N) * 0.004, rng.integers(3, 9, size=N))[:N]
    x0 = rng.normal(size=n) * np.array([0.02, 0.02, 0.3, 0.002, 0.002])
    u, means = bench.averaged_record(A, B, levels, dt=DT, x0=x0)
    sig = bench.NOISE_LEVELS * scale
    e = rng.normal(size=(N + 1, n)) * sig / np.sqrt(2.0)
    return u[:, None], means + np.where(bench.DIFFERENCED, np.diff(e, axis=0), rng.normal(size=(N, n)) * sig)


def test_converges_along_weakly_identified_directions(st):
    """Revolution means with differenced noise (the shipped model): the information matrix's
    weakest direction (β0_Ω with β0_θ0) has a relative curvature ~1e-8, below what
    single-precision sensitivities, an unscaled pseudo-inverse or a step damped by λ ≫ 1e-8
    can see. Levenberg–Marquardt once stopped there on a small damped step, 3.8 short of the
    maximum likelihood. Checked by an independent optimiser: scipy's BFGS on the same cost
    (initial states and offsets profiled out), in coordinates whitened by the Cramér–Rao
    bound, started at the estimate, finds nothing better."""
    from scipy.optimize import minimize

    from samara_cli.sysid.oe_solver import LMFit

    truth = _theta(st, STABLE)
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(5)
    recs = [_averaged_flight(A, B[:, 0], rng) for _ in range(2)]
    start = truth * (1 + 0.2 * rng.normal(size=13))
    diff = [True, True, True, False, False]
    ins, outs = [r[0] for r in recs], [r[1] for r in recs]
    res = output_error(st, DT, ins, outs, start, OEOptions(average=True, differenced=tuple(diff)))
    assert res.converged, res.reason
    P = SegmentProblem(st, DT, ins, outs, res.segments, "zoh", None, True, diff)
    fit = LMFit(P, False, np.zeros(5))
    Lc = np.linalg.cholesky(res.cov)

    def cost(z):
        g = res.theta + Lc @ z
        x = P.with_offsets(g, res.x0_boundary)
        V = P.simulate(g, x)[2]
        for _ in range(4):      # the locals enter linearly: a few Gauss–Newton steps profile them
            x, V = P.refine_locals(g, x, V, P.N, True, False, fit.floor)
        return fit.cost(V) - res.cost

    assert abs(cost(np.zeros(len(res.theta)))) < 1e-6
    m = minimize(cost, np.zeros(len(res.theta)), method="BFGS", options={"eps": 1e-5, "gtol": 1e-4, "maxiter": 60})
    assert -m.fun < 1e-3, f"BFGS raised the log-likelihood by {-m.fun:.3g} from the estimate"


def test_residual_covariance_of_a_diverged_trial_is_infinite_without_a_warning():
    """A trial step whose simulation grew past ~1e154 (finite residuals whose squares overflow)
    gives an infinite covariance, hence an infinite cost that rejects the step, and no
    RuntimeWarning on the user's terminal; ordinary residuals give Σvvᵀ/N exactly."""
    import warnings

    from samara_cli.sysid.oe_linalg import noise_covariance

    rng = np.random.default_rng(3)
    V = rng.normal(size=(40, 3))
    np.testing.assert_allclose(noise_covariance(V, 40, True, np.zeros(3)), V.T @ V / 40, rtol=1e-14)
    V[7, 1] = 1e200
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        R = noise_covariance(V, 40, False, np.zeros(3))
    assert R[1, 1] == np.inf and np.isfinite(R[0, 0]) and np.isfinite(R[2, 2])
