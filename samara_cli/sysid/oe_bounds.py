"""Cramér–Rao bounds of output error and their correction for colored residuals.

The correction is Morelli's sandwich (Klein & Morelli §6.4; Morelli & Klein 1994)

    Cov(θ̂) = M⁻¹ [Σᵢ Σⱼ S̃(i)ᵀR⁻¹ Γ(i−j) R⁻¹S̃(j)] M⁻¹,

with M the information of the structural parameters and biases (the segments' local
parameters, initial states and offsets, projected out by the Schur complement), S̃ the
effective sensitivities (the same projection), both in the whitened form of the residuals that
the likelihood uses (running sums of the differenced outputs), Γ(k) = E[v(n+k) v(n)ᵀ] the
autocovariance of the residual noise, double sums within records. The estimator is the
weighted least squares of the likelihood (weight R⁻¹ on the whitened form), so this is its
exact linearised covariance; what remains to choose is the estimate of Γ.

**Why not the raw residual autocorrelation over all lags** (SIDPAC's estimate, kept as
:func:`all_lag_sandwich` and ``OEResult.cov_colored_all_lags`` for comparison). The residuals
are the noise minus its projection on the sensitivities, v̂ = (I − H) e, and the
sensitivities of records a few seconds long are narrow-band (slow modes, integrators, biases,
initial-state transients): the residuals lose their power at exactly the frequencies that
carry the information. Summed over all lags, the biased autocorrelation gives
(1/N) Σ_μ c(μ)c(μ)ᵀ with c(μ) = Σᵢ W(i)ᵀ v̂(i+μ), and c(μ) ≈ 0 for every lag over which the
sensitivities stay inside their own span (c(0) is the gradient, exactly zero).
``benchmarks/sysid_honesty.py`` (``linearised_bias``: exact dense projection of noise drawn from
a known Σ, 200 draws, 2 records × 200 samples, 33–39 fitted parameters) measures the expected
all-lag variance at 0.58–0.94 of the true one with white noise (median 0.89), 0.51–0.94 with
AR(1) ρ = 0.8 noise and 0.62–1.0 for revolution means with differenced noise, while computed
from the noise itself it is unbiased (0.98–1.04). The Nq/(Nq − p) degrees-of-freedom factor
does not cover it: with colored noise the projected directions carry the noise's
low-frequency power, and the lag-0 residual variance alone is 8–15 % low against the 1.7 % of
that factor. An all-lag sum is also a noisy variance estimate (it lowers coverage further).

**What is done instead** (:func:`residual_model`, :func:`colored_covariance`):

1. The pooled biased autocovariances R̂(k) of the whitened residuals, lags 0..p_max
   (p_max = min(MAX_ORDER, longest record / 4)).
2. Their bias from the projection, b(k) = E[R̂(k)] − Γ(k), by simulation: noise drawn from
   the current residual model, projected on the sensitivities by the same normal equations
   and Schur complement as the estimate (linear in the noise: exact for the linearised
   problem); b̂(k) = the mean of R̂ of the projected draws minus R̂ of the draws (common random
   numbers, fixed seed: the bounds are a deterministic function of the data). This is the
   colored-noise form of the N − p correction (for white noise, at lag 0, it is that
   correction, output by output).
3. A vector autoregression fitted to the corrected autocovariances R̂ − b̂ by Whittle's
   multivariate Levinson recursion (Yule–Walker: always stationary, it reproduces Γ(0..p)),
   the order chosen by Akaike's criterion: a VAR sieve (den Haan & Levin's VARHAC applied to
   the residual process), whose autocovariance then enters the double sum at every lag.
   Steps 2–3 are iterated BIAS_PASSES times **starting from white noise** (Γ = R̂(0)). Started
   from the raw autocovariances the iteration stalls where the projection removes a band
   completely (the per-segment offsets of short segments remove every segment's mean; the
   data say nothing about the noise there and the correction map has an eigenvalue near −1):
   on the one-hour benchmark log (1310 segments of 22 samples, white noise in the whitened
   form) the corrected lags 1..20 still summed to −0.44 to −0.51 of lag 0 and the order was
   20, against −0.01 and order 0 from white.
4. Γ of the fitted model at all lags (until it has decayed, or the record length) and the
   double sum by FFT (:func:`toeplitz_form`).

White residuals give order 0 almost always (the Cramér–Rao bound with the bias-corrected
residual covariance, with the precision of the conventional bound instead of the noise of an
all-lag sum). In the linearised benchmark the expected corrected variance is 0.99–1.01 of the
true one for white and differenced noise and 0.96–1.03 for AR(1) ρ = 0.8.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §6.4 and §5.5.
Morelli, E. A. and Klein, V., "Determining the accuracy of maximum likelihood parameter
estimates with colored residuals", NASA CR-194893, 1994.
Whittle, P., "On the fitting of multivariate autoregressions, and the approximate canonical
factorization of a spectral density matrix", Biometrika 50, 1963.
den Haan, W. J. and Levin, A., "A practitioner's guide to robust covariance matrix
estimation", Handbook of Statistics 15, 1997 (VARHAC).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.forked import FORK_SAMPLES, both
from samara_cli.sysid.oe_autoregression import (
    DECAY_TOL,
    MAX_RADIUS,
    ARFit,
    autoregression_acf,
    choose_autoregression,
    fit_autoregression,
    spectral_radius,
    var_noise,
    whittle,
)
from samara_cli.sysid.oe_linalg import noise_covariance, schur_solve
from samara_cli.sysid.oe_problem import SegmentProblem, Sensitivities, effective_sensitivities, normal_blocks
from samara_cli.sysid.oe_solver import crb_bounds
from samara_cli.sysid.regression import colored_sandwich, fft_length

__all__ = ["CORRECTION_ALL_LAGS", "CORRECTION_AR", "DECAY_TOL", "MAX_ORDER", "MAX_RADIUS", "ARFit", "FinalBounds",
           "ResidualModel", "all_lag_sandwich", "autoregression_acf", "choose_autoregression", "colored_covariance",
           "final_bounds", "fit_autoregression", "pooled_autocovariance", "projection_bias", "residual_model",
           "segment_index", "spectral_radius", "toeplitz_form", "var_noise", "whittle"]
from samara_cli.sysid.result import ResidualModelInfo

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
#: the normal equations (Mgg, Mgl, Mll) of :func:`samara_cli.sysid.oe_problem.normal_blocks`
Blocks = tuple[FloatArray, FloatArray, FloatArray]

#: highest order of the residual autoregression
MAX_ORDER = 20
#: noise draws for the projection bias of the autocovariances
BIAS_DRAWS = 8
#: passes of (bias of the autocovariances, autoregression). Not a converged fixed point on the
#: one-hour log (issue 17; order 3 throughout, innovation variances still moving by 0.1-0.4 %
#: a pass): the largest corrected s.e. differs from three passes' by 2.0e-2 after one pass,
#: 6.4e-3 after two, 3.3e-3 after four, 5.1e-3 after five, so a stop "once the noise model
#: stops changing" is not within 1e-3 of the three passes, and it saves no time there
BIAS_PASSES = 3


#: the correction's name in model.json (``ResidualModelInfo.correction``)
CORRECTION_AR = "autoregression"
CORRECTION_ALL_LAGS = "all-lag autocorrelation"


@dataclass(frozen=True)
class ResidualModel:
    """Vector autoregression v(n) = Σⱼ Aⱼ v(n−j) + u(n) of the whitened residuals.

    Attributes
    ----------
    order : int
    A : ndarray (order, q, q)
    innovation : ndarray (q, q)
        Covariance of u.
    acf : ndarray (K, q, q)
        Model autocovariance Γ(k) = E[v(n+k) v(n)ᵀ], k = 0..K−1 (zero beyond).
    max_order : int
    lag0_bias : ndarray (q,)
        Relative bias of the residual variances from the projection, b(0)/Γ(0) (diagonal).
    rejected_order, rejected_radius : int, float or None
        The model is rejected (:func:`choose_autoregression`): Akaike's order and its spectral
        radius; the corrected bounds are then the all-lag double sum.
    """

    order: int
    A: FloatArray
    innovation: FloatArray
    acf: FloatArray
    max_order: int
    lag0_bias: FloatArray
    rejected_order: int | None = None
    rejected_radius: float | None = None

    @property
    def rejected(self) -> bool:
        return self.rejected_order is not None

    def summary(self) -> ResidualModelInfo:
        """The model and the correction it led to, as model.json describes them."""
        ar = ("vector autoregression of the whitened residuals (Whittle / Yule-Walker), order by AIC, "
              "autocovariances corrected for the projection on the sensitivities")
        if self.rejected:
            why = (f"residual autoregression rejected: AIC chose order {self.rejected_order} with spectral radius "
                   f"{self.rejected_radius:.4f} >= {MAX_RADIUS} (near a unit root: its long-run variance is not "
                   "determined, and the admissible fits miss the coloring)")
            method = ("Morelli's double sum over the raw residual autocorrelation at all lags, within records "
                      "(Klein & Morelli §6.4; SIDPAC m_colores), scaled by Nq/(Nq - p): " + why)
            correction, rejected = CORRECTION_ALL_LAGS, why
        else:
            method, correction, rejected = ar + "; the corrected bounds use its autocovariance over all lags", \
                CORRECTION_AR, None
        return ResidualModelInfo(method=method, order=int(self.order), max_order=int(self.max_order),
                                 lag0_bias=tuple(float(x) for x in self.lag0_bias), correction=correction,
                                 rejected=rejected)


@functools.lru_cache(maxsize=16)
def _first_lags_of_irfft(L: int, k: int) -> tuple[FloatArray, FloatArray]:
    """(Cᵀ, Sᵀ), (k, L//2+1) each: ``irfft(X, L)[:k] = Cᵀ Re X − Sᵀ Im X`` (the inverse real
    DFT at the first k lags only, the weights of the half spectrum included; read-only)."""
    f = np.arange(L // 2 + 1)
    w = np.full(len(f), 2.0 / L)
    w[0] = 1.0 / L
    if L % 2 == 0:
        w[-1] = 1.0 / L                       # (the Nyquist bin of an even length counts once)
    ang = (2.0 * np.pi / L) * np.outer(np.arange(k), f)
    C, S = np.cos(ang) * w, np.sin(ang) * w
    C.flags.writeable = S.flags.writeable = False
    return C, S


def pooled_autocovariance(v_list: Sequence[FloatArray], n_total: int, max_lag: int) -> FloatArray:
    """R̂(k) = (1/n_total) Σ_records Σₙ v(n+k) v(n)ᵀ, k = 0..max_lag, (max_lag+1, q, q), by FFT.

    ``v_list``: per record (N_r, q) or (N_r, q, d) for d draws (summed over the draws). The
    cross-spectra go back to the first lags by a direct sum over frequencies (one BLAS product;
    an inverse FFT would compute all L lags: 10.6 against 1.9 ms on a one-hour log's 28 799
    samples × 5 outputs × 8 draws)."""
    from numpy.fft import rfft

    q = v_list[0].shape[1]
    out = np.zeros((max_lag + 1, q, q))
    lags: dict[int, FloatArray] = {}
    for n in sorted({len(v) for v in v_list}):     # records of one length: one transform (the same bits)
        idx = [i for i, v in enumerate(v_list) if len(v) == n]
        L = fft_length(n + max_lag)
        F = rfft(np.stack([v_list[i].reshape(n, q, -1) for i in idx]), L, axis=1)   # (r, f, q, d)
        X = (F @ np.conj(F).swapaxes(-1, -2)).reshape(len(idx), L // 2 + 1, q * q)  # Σ_d cross-spectra
        k = min(max_lag + 1, n)
        Ck, Sk = _first_lags_of_irfft(L, k)
        C = (Ck @ X.real - Sk @ X.imag).reshape(len(idx), k, q, q)             # Σ_d c_ab(k)
        for i, c in zip(idx, C, strict=True):
            lags[i] = c
    for i in range(len(v_list)):  # over records, in order
        out[:len(lags[i])] += lags[i]
    return out / n_total


def toeplitz_form(W: FloatArray, acf: FloatArray) -> FloatArray:
    """Σᵢ Σⱼ W(i)ᵀ Γ(i−j) W(j) for one record, W (n, q, p), Γ (K, q, q) zero beyond K lags:
    a sum over one lag when K = 1, else the convolution with the two-sided Γ by FFT on
    n + 2K points (instead of the 3n of a full-length Γ)."""
    from numpy.fft import irfft, rfft

    n, q, p = W.shape
    K = min(len(acf), n)
    if K == 1:
        out1: FloatArray = W.reshape(n * q, p).T @ (acf[0] @ W).reshape(n * q, p)
        return 0.5 * (out1 + out1.T)
    r = np.concatenate([np.transpose(acf[1:K], (0, 2, 1))[::-1], acf[:K]])  # Γ(−K+1..K−1)
    L = fft_length(n + 2 * K - 2)
    Fr = rfft(r, L, axis=0)                                                   # (f, q, q)
    out = np.zeros((p, p))
    chunk = max(1, int(2**22 // max(L * q, 1)))
    Wf = W.reshape(n * q, p)
    for c0 in range(0, p, chunk):  # over column chunks
        cols = slice(c0, min(p, c0 + chunk))
        TW = irfft(Fr @ rfft(W[..., cols], L, axis=0), L, axis=0)[K - 1:K - 1 + n]
        out[:, cols] = Wf.T @ np.ascontiguousarray(TW).reshape(n * q, -1)
    return 0.5 * (out + out.T)


def segment_index(P: SegmentProblem) -> npt.NDArray[np.intp]:
    """Index into the concatenated records of every (segment, position), (S, L) (0 on padding)."""
    offs = np.concatenate([[0], np.cumsum([int(np.max([b for r, _, b in P.segments if r == k], initial=0))
                                           for k in range(P.nrec)])])
    starts = np.array([offs[r] + a for r, a, _ in P.segments])
    return np.where(P.valid, starts[:, None] + np.arange(P.L)[None], 0)


def projection_bias(P: SegmentProblem, sens: Sensitivities, R: FloatArray, blocks: Blocks, acf: FloatArray, A: FloatArray, U: FloatArray,
                    max_lag: int, rng_seed: int = 0, draws: int = BIAS_DRAWS) -> FloatArray:
    """b(k) = E[R̂_v̂(k) − R̂_e(k)], k = 0..max_lag, for noise e from the autoregression (A, U),
    v̂ = (I − H) e its residual after the fit of every parameter (global and local) by the
    normal equations ``blocks`` = (Mgg, Mgl, Mll) in the R⁻¹ metric (see the module docstring)."""
    Mgg, Mgl, Mll = blocks
    lengths = [len(x) for x in P.per_record(np.zeros((P.S, P.L)))]
    rng = np.random.default_rng(rng_seed)
    e_rec = var_noise(A, U, rng, draws, lengths, len(acf))
    e = np.concatenate(e_rec)[segment_index(P)]                              # (S, L, q, d)
    e0 = np.swapaxes(e, 0, 1) * P.m[:, :, None, None]                         # (L, S, q, d), masked
    e = P.restart_runs(e0.copy())            # the free offsets after gaps project the noise too
    # (the contractions as BLAS products on reshaped views, not einsum: 2-3x faster for five
    # records of 200 samples, where these bounds are half of output error's time)
    L, S, q, d = e.shape
    Jg, Jl = sens.Jg, sens.Jl
    K, nl = Jg.shape[-1], Jl.shape[-1]
    ew = np.linalg.inv(R) @ e                                                 # R⁻¹e, (L, S, q, d)
    rg = (Jg.reshape(L * S * q, K).T @ ew.astype(Jg.dtype).reshape(-1, d)).astype(float)      # Σ JgᵀR⁻¹e, (K, d)
    rl = np.matmul(np.swapaxes(Jl, 0, 1).reshape(S, L * q, nl).transpose(0, 2, 1),
                   np.swapaxes(ew, 0, 1).reshape(S, L * q, d))               # per segment Σ JlᵀR⁻¹e, (S, nl, d)
    dg, dl, _, _ = schur_solve(Mgg, Mgl, Mll, rg, rl, 0.0)
    He = ((Jg.reshape(L * S * q, K) @ dg.astype(Jg.dtype)).reshape(L, S, q, d)
          + (Jl @ dl) * P.m[:, :, None, None])
    v = np.swapaxes(e - He, 0, 1)                                             # (S, L, q, d)
    e = np.swapaxes(e0, 0, 1)
    Rv = pooled_autocovariance(P.per_record(v), P.N * draws, max_lag)
    Re = pooled_autocovariance(P.per_record(e), P.N * draws, max_lag)
    return Rv - Re


def residual_model(P: SegmentProblem, sens: Sensitivities, V: FloatArray, R: FloatArray, blocks: Blocks, max_order: int = MAX_ORDER,
                   passes: int = BIAS_PASSES) -> ResidualModel:
    """The autoregression of the whitened residuals V (S, L, q) with autocovariances corrected
    for the projection (steps 1–3 of the module docstring)."""
    v_list = P.per_record(V)
    longest = max(len(v) for v in v_list)
    pmax = int(max(0, min(max_order, longest // 4)))
    Rh = pooled_autocovariance(v_list, P.N, pmax)
    Rc = Rh
    A, U = np.zeros((0,) + Rh.shape[1:]), Rh[0]          # the iteration starts from white noise
    bias = np.zeros_like(Rh)
    for _ in range(passes):  # fixed point of (bias, fit)
        acf = autoregression_acf(Rc, A, longest)
        bias = projection_bias(P, sens, R, blocks, acf, A, U, pmax)
        Rc = Rh - bias
        Rc[0] = 0.5 * (Rc[0] + Rc[0].T)
        if np.any(np.diag(Rc[0]) <= 0):          # degenerate (noise-free outputs): no correction
            Rc = Rh
        choice = choose_autoregression(Rc, P.N, pmax)
        A, U = choice.A, choice.V
    acf = autoregression_acf(Rc, A, longest)
    lag0 = np.diag(bias[0]) / np.maximum(np.diag(Rc[0]), 1e-300)
    return ResidualModel(order=A.shape[0], A=A, innovation=U, acf=acf, max_order=pmax, lag0_bias=lag0,
                         rejected_order=choice.rejected_order, rejected_radius=choice.rejected_radius)


def colored_covariance(P: SegmentProblem, sens: Sensitivities, V: FloatArray, R: FloatArray, blocks: Blocks,
                       St: npt.NDArray[np.floating[Any]], cov: FloatArray, alive: BoolArray
                       ) -> tuple[FloatArray, FloatArray, ResidualModel]:
    """Colored-residual covariance of the global parameters and the residual model.

    Parameters
    ----------
    P : SegmentProblem
    sens : Sensitivities
        At the estimate (double precision).
    V : ndarray (S, L, q)
        Whitened residuals.
    R : ndarray (q, q)
        Residual covariance of the likelihood.
    blocks : (Mgg, Mgl, Mll)
        Normal equations (:func:`samara_cli.sysid.oe_problem.normal_blocks`).
    St : ndarray (S, L, q, Kg)
        Effective sensitivities (:func:`samara_cli.sysid.oe_problem.effective_sensitivities`).
    cov : ndarray (Kg, Kg)
        Cramér–Rao bound M⁻¹ (infinite entries for the parameters without sensitivity).
    alive : ndarray of bool (Kg,)

    Returns
    -------
    cov_colored, cov_all_lags : ndarray (Kg, Kg)
        With the autoregressive residual model, and with SIDPAC's raw autocorrelation over all
        lags. When the residual model is rejected (``model.rejected``: Akaike's criterion wants
        a near-unit-root autoregression) ``cov_colored`` *is* the all-lag sum: never white
        by default (the admissible order is then 0, whose bounds are the Cramér–Rao ones,
        while such residuals call for bounds several times larger).
    model : ResidualModel
    """
    Rinv = np.linalg.inv(R)
    Wt = Rinv @ St[..., alive]                                                # R⁻¹S̃, (S, L, q, ·)
    W_list = P.per_record(Wt)
    # (SIDPAC's all-lag sum, independent of the residual model, in a forked child on long
    # records while the model's passes run here: :mod:`samara_cli.sysid.forked`)
    model, T_all = both(lambda: residual_model(P, sens, V, R, blocks),
                        lambda: all_lag_sandwich(W_list, P.per_record(V), P.N), fork=P.N >= FORK_SAMPLES)
    if model.rejected:
        T = T_all
    else:
        T = toeplitz_form(W_list[0], model.acf)
        for W in W_list[1:]:  # over records
            T = T + toeplitz_form(W, model.acf)
    ca = cov[np.ix_(alive, alive)]
    out: list[FloatArray] = []
    for mid in (T, T_all):
        c = np.full_like(cov, np.nan)
        c[np.ix_(alive, alive)] = ca @ mid @ ca
        c[~alive, ~alive] = np.inf
        out.append(0.5 * (c + c.T))
    return out[0], out[1], model


def all_lag_sandwich(W_list: Sequence[FloatArray], v_list: Sequence[FloatArray], n_total: int) -> FloatArray:
    """Σ_records Σᵢ Σⱼ W(i)ᵀ R̂(i−j) W(j) with the raw pooled residual autocorrelation over all
    lags (SIDPAC's estimate; biased low here, see the module docstring)."""
    return colored_sandwich(W_list, v_list, n_total)


class FinalBounds(NamedTuple):
    """What :func:`final_bounds` returns (see there)."""

    X: FloatArray
    Y: FloatArray
    V: FloatArray
    R: FloatArray
    cov: FloatArray
    cov_colored: FloatArray
    cov_all_lags: FloatArray
    model: ResidualModel


def final_bounds(P: SegmentProblem, g: FloatArray, xs: FloatArray, full: bool, floor: FloatArray,
                 names: Sequence[str], warnings: list[str]) -> FinalBounds:
    """Statistics of the output-error estimate (g, local parameters xs) on problem P.

    Returns
    -------
    FinalBounds
        A named tuple of:
    X, Y, V : ndarray (S, L, ·)
        Model states, outputs and whitened residuals at the estimate.
    R : ndarray (q, q)
        Residual covariance.
    cov : ndarray (Kg, Kg)
        Cramér–Rao bound M⁻¹ scaled by Nq/(Nq − p) for the p fitted parameters (global and
        local; R̂ = Σvvᵀ/N is low by that share for white residuals).
    cov_colored : ndarray (Kg, Kg)
        Colored-residual correction (:func:`colored_covariance`; its residual autocovariances
        carry their own projection correction, so no degrees-of-freedom factor; the all-lag
        sum when the residual model is rejected, with the factor).
    cov_all_lags : ndarray (Kg, Kg)
        SIDPAC's all-lag estimate with the same Nq/(Nq − p) factor (for comparison).
    model : ResidualModel
    """
    q = P.st.q
    X, Y, V, sens = P.simulate(g, xs, jac=True)
    R = noise_covariance(V, P.N, full, floor)
    Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, R)
    _, _, Sch, G = schur_solve(Mgg, Mgl, Mll, ggq, glq, 0.0)
    cov, alive = crb_bounds(Sch, g, names, warnings)
    # colored residuals: effective sensitivities with the local (initial-state) directions projected out
    St = effective_sensitivities(P, sens, G)
    cov_c, cov_all, model = colored_covariance(P, sens, V, R, (Mgg, Mgl, Mll), St, cov, alive)
    dof = P.N * q / max(P.N * q - P.fitted, 1)
    return FinalBounds(X, Y, V, R, cov * dof, cov_c * dof if model.rejected else cov_c, cov_all * dof, model)
