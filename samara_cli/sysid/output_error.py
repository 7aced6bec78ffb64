"""Maximum-likelihood output error for linear state models, with colored-residual bounds.

What it does
------------
- Model: x(i+1) = Φ x(i) + Gu u(i) + Gv u(i+1) + Γ₁ b_r, y(i) = C x(i) + D u(i) + c_r, the
  exact discretisation of ẋ = Ax + Bu + b on the uniform grid (:mod:`.statespace`) for an
  input held over each step (zero-order hold, Gv = 0) or linear between samples (first-order
  hold: what linear resampling of per-revolution averages implies; the stage's default).
- Parameters: the structural θ (A, B, C, D entries), per record r the equation biases b_r and
  output biases c_r, and per *segment* an initial state x0.
- **Unstable models (multiple shooting without continuity constraints).** A record may be cut
  into segments, each with its own free initial state, so that an unstable mode cannot grow
  without bound inside a segment; the segment length is chosen by the caller (see
  :func:`segment_length`: the fastest unstable mode of the starting model may grow by at most
  a factor ``max_growth`` over a segment). Segments are not constrained to join: this is the
  "short records" form of multiple shooting; it gives up the information carried by the
  continuity between segments, in exchange for a well-posed problem whatever the instability.
  Residuals stay in time order per record, so the colored-residual correction spans segments.
- Cost: the negative log-likelihood J = ½ Σᵢ v(i)ᵀR⁻¹v(i) + (N/2) ln det R, with the residual
  covariance R re-estimated from the residuals at every iteration (diagonal by default, as
  SIDPAC; ``noise="full"`` for the full matrix). Each iteration is a Levenberg–Marquardt step
  with analytic sensitivities (exact discrete sensitivities via the Fréchet derivative of
  expm, propagated by the same prefix scan as the states); with a diagonal R the Hessian is
  that of the likelihood concentrated in R (M − (2/N)Σₐ gₐgₐᵀ, a rank-q correction of the
  Gauss–Newton M = Σ SᵀR⁻¹S), which converges quadratically where plain relaxation (R held
  during the step) converges linearly; a step is accepted when J decreases. The per-segment initial states are eliminated by a Schur complement
  (block-diagonal), so the cost of an iteration grows linearly with the number of segments.
- Convergence: the accepted step is below ``tol`` standard deviations
  (√(δᵀMδ) < tol) or the cost changes by less than 1e-12 relative; otherwise the iteration
  limit, or a cost that cannot be decreased, is reported (``converged=False``).
- Bounds: Cramér–Rao M⁻¹, M = Σ SᵀR⁻¹S, and the colored-residual correction
  M⁻¹[Σᵢ Σⱼ S(i)ᵀR⁻¹R̂vv(i−j)R⁻¹S(j)]M⁻¹ with R̂vv the biased residual auto/cross-correlation
  (pooled over records, sums within records, by FFT). Reported for the structural parameters
  and biases; the initial-state directions are projected out exactly (Schur complement).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, Ch. 6 (output
error, Gauss–Newton, relaxation for R), §6.4 (colored residuals).
Bock, H. G. and Plitt, K. J., "A multiple shooting algorithm for direct solution of optimal
control problems", IFAC 1984 (multiple shooting).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from samara_cli.errors import IdentificationError
from samara_cli.sysid.oe_solver import (
    apply_stack,
    crb_bounds,
    left_stack,
    lm_step,
    noise_covariance,
    normal_blocks,
    schur_solve,
)
from samara_cli.sysid.regression import residual_autocorrelation, toeplitz_quadratic_form
from samara_cli.sysid.statespace import Structure, affine_scan, discretize


@dataclass(frozen=True)
class OEResult:
    """Output-error estimate.

    Attributes
    ----------
    names : tuple of str
        Structural parameters then biases (``bias_<state>@<r>``, ``bias_y_<output>@<r>``).
    theta : ndarray
    cov, cov_colored : ndarray
        Cramér–Rao bound and its colored-residual correction, for ``names``.
    n_structural : int
    segments : list of (record, start, stop)
    x0 : ndarray (S, n)
        Estimated initial state of each segment.
    bias, out_bias : ndarray (R, n), (R, q)
    R : ndarray (q, q)
        Residual covariance at convergence.
    states, outputs, residuals : list of ndarray
        Per record: model states (N, n), model outputs (N, q), residuals (N, q).
    iterations : int
    cost : float
        Negative log-likelihood (without the constant).
    cost_history : list of float
    converged : bool
    reason : str
    warnings : list of str
    """

    names: tuple
    theta: np.ndarray
    cov: np.ndarray
    cov_colored: np.ndarray
    n_structural: int
    segments: list
    x0: np.ndarray
    bias: np.ndarray
    out_bias: np.ndarray
    R: np.ndarray
    states: list
    outputs: list
    residuals: list
    iterations: int
    cost: float
    cost_history: list
    converged: bool
    reason: str
    warnings: list = field(default_factory=list)

    @property
    def se(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    @property
    def se_colored(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov_colored), 0.0))


def segment_length(A: np.ndarray, dt: float, max_growth: float = 10.0, min_samples: int = 10) -> int | None:
    """Longest segment (samples) over which the fastest unstable mode of A grows by at most
    ``max_growth``; None when A has no growing mode (whole records are used)."""
    lam = np.linalg.eigvals(A)
    sigma = float(np.max(lam.real)) if len(lam) else 0.0
    if sigma <= 1e-12:
        return None
    return max(int(min_samples), int(np.floor(np.log(max_growth) / sigma / dt)) + 1)


def split_segments(lengths: list[int], segment_samples: int | None) -> list[tuple[int, int, int]]:
    """(record, start, stop) segments: each record cut into ⌊N/L⌋ near-equal parts."""
    segs = []
    for r, n in enumerate(lengths):
        k = 1 if not segment_samples or segment_samples >= n else max(1, n // int(segment_samples))
        edges = np.round(np.linspace(0, n, k + 1)).astype(int)
        segs += [(r, int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return segs


class _Problem:
    """The output-error problem on padded segment arrays (S segments × L samples)."""

    def __init__(self, st: Structure, dt, inputs, outputs, segments, hold: str = "zoh"):
        self.st, self.dt, self.hold = st, dt, hold
        self.segments = segments
        self.nrec = len(inputs)
        S = len(segments)
        L = max(b - a for _, a, b in segments)
        m, q = st.m, st.q
        self.S, self.L = S, L
        self.U = np.zeros((S, L, m))
        self.Z = np.zeros((S, L, q))
        self.mask = np.zeros((S, L), dtype=bool)
        for s, (r, a, b) in enumerate(segments):  # over segments
            self.U[s, :b - a] = inputs[r][a:b]
            self.Z[s, :b - a] = outputs[r][a:b]
            self.mask[s, :b - a] = True
        self.rec = np.array([r for r, _, _ in segments])
        self.K = len(st.names)
        self.nb, self.nc = len(st.bias_states), len(st.bias_outputs)
        self.Kg = self.K + self.nrec * (self.nb + self.nc)
        self.N = int(self.mask.sum())

    # parameter vector: [structural K | b (nrec*nb) | c (nrec*nc)] + x0 (S*n) kept separately
    def unpack(self, g):
        st = self.st
        b = np.zeros((self.nrec, st.n))
        c = np.zeros((self.nrec, st.q))
        o = self.K
        b[:, list(st.bias_states)] = g[o:o + self.nrec * self.nb].reshape(self.nrec, self.nb)
        o += self.nrec * self.nb
        c[:, list(st.bias_outputs)] = g[o:o + self.nrec * self.nc].reshape(self.nrec, self.nc)
        return g[:self.K], b, c

    def simulate(self, g, x0, jac=False):
        st = self.st
        th, b, c = self.unpack(g)
        A, B, C, D = st.matrices(th)
        d = discretize(A, B, self.dt, st.dA, st.dB, hold=self.hold) if jac else \
            discretize(A, B, self.dt, hold=self.hold)
        Phi, G1 = d.Phi, d.G1
        bs, cs = b[self.rec], c[self.rec]
        e = np.zeros((self.S, self.L, st.n))
        e[:, 0] = x0
        e[:, 1:] = self.U[:, :-1] @ d.Gu.T + self.U[:, 1:] @ d.Gv.T + (bs @ G1.T)[:, None, :]
        with np.errstate(over="ignore", invalid="ignore"):
            X = affine_scan(Phi, e)
            Y = X @ C.T + self.U @ D.T + cs[:, None, :]
        V = np.where(self.mask[..., None], self.Z - Y, 0.0)
        if not jac:
            return X, Y, V
        S, L, n, q = self.S, self.L, st.n, st.q
        # structural sensitivities: e_k(i) = dPhi_k x(i-1) + dGu_k u(i-1) + dGv_k u(i) + dG1_k b
        eS = np.zeros((S, L, n, self.K))
        eS[:, 1:] = (apply_stack(d.dPhi, X[:, :-1]) + apply_stack(d.dGu, self.U[:, :-1]) + apply_stack(d.dGv, self.U[:, 1:])
                     + apply_stack(d.dG1, bs[:, None, :]))
        with np.errstate(over="ignore", invalid="ignore"):
            XS = affine_scan(Phi, eS)
            Jg = np.zeros((S, L, q, self.Kg))
            Jg[..., :self.K] = left_stack(C, XS) + apply_stack(st.dC, X) + apply_stack(st.dD, self.U)
            # bias sensitivities (same for every segment): response to a unit constant bias
            if self.nb:
                eb = np.zeros((1, L, n, self.nb))
                eb[0, 1:] = G1[:, list(st.bias_states)]
                Yb = left_stack(C, affine_scan(Phi, eb))[0]
            # initial-state sensitivities C Phi^i
            ex = np.zeros((1, L, n, n))
            ex[0, 0] = np.eye(n)
            Jl = np.broadcast_to(left_stack(C, affine_scan(Phi, ex))[0], (S, L, q, n)).copy()
        eyeq = np.eye(q)[:, list(st.bias_outputs)]
        for r in range(self.nrec):  # over records: place each record's bias columns
            segs = self.rec == r
            if self.nb:
                o = self.K + r * self.nb
                Jg[segs, :, :, o:o + self.nb] = Yb
            if self.nc:
                o = self.K + self.nrec * self.nb + r * self.nc
                Jg[segs, :, :, o:o + self.nc] = eyeq
        Jg *= self.mask[:, :, None, None]
        Jl *= self.mask[:, :, None, None]
        return X, Y, V, Jg, Jl


def output_error(st: Structure, dt: float, inputs: list, outputs: list, theta0: np.ndarray,
                 bias0: np.ndarray | None = None, out_bias0: np.ndarray | None = None,
                 segment_samples: int | None = None, max_iterations: int = 50, tol: float = 1e-3,
                 noise: str = "diagonal", x0: np.ndarray | None = None, hold: str = "zoh") -> OEResult:
    """Maximum-likelihood output-error estimate (see the module docstring).

    Parameters
    ----------
    st : Structure
        From :func:`samara_cli.sysid.statespace.structure`.
    dt : float
        Sample interval, s.
    inputs : list of ndarray (N_r, m)
    outputs : list of ndarray (N_r, q)
        Measured outputs per record.
    theta0 : ndarray (K,)
        Starting structural parameters (the equation-error estimates).
    bias0 : ndarray (R, n), optional
        Starting equation biases per record (entries of equations without bias ignored).
    out_bias0 : ndarray (R, q), optional
    segment_samples : int, optional
        Shooting segment length (None: whole records).
    max_iterations : int
    tol : float
        Convergence when the step is below ``tol`` standard deviations.
    noise : {"diagonal", "full"}
        Form of the residual covariance R.
    x0 : ndarray (S, n), optional
        Starting initial states (default: least squares from the first sample of each segment).
    hold : {"zoh", "linear"}
        Input between samples: held (zero-order hold) or linear (first-order hold).

    Returns
    -------
    OEResult

    Raises
    ------
    IdentificationError
        Too few samples, or the starting model cannot be simulated (diverges).
    """
    nrec = len(inputs)
    lengths = [len(z) for z in outputs]
    segs = split_segments(lengths, segment_samples)
    P = _Problem(st, dt, [np.asarray(u, float).reshape(len(u), -1) for u in inputs],
                 [np.asarray(z, float).reshape(len(z), -1) for z in outputs], segs, hold)
    n, q = st.n, st.q
    nparam = P.Kg + P.S * n
    if P.N * q <= nparam:
        raise IdentificationError(f"output error: {P.N * q} measurements for {nparam} parameters "
                                  f"({P.S} segments with their initial states): too few samples")
    full = noise == "full"
    floor = 1e-24 * np.maximum(np.mean(P.Z[P.mask] ** 2, axis=0), 1e-300)
    g = np.zeros(P.Kg)
    g[:P.K] = theta0
    b0 = np.zeros((nrec, n)) if bias0 is None else np.asarray(bias0, float)
    c0 = np.zeros((nrec, q)) if out_bias0 is None else np.asarray(out_bias0, float)
    if P.nb:
        g[P.K:P.K + nrec * P.nb] = b0[:, list(st.bias_states)].ravel()
    if P.nc:
        g[P.K + nrec * P.nb:] = c0[:, list(st.bias_outputs)].ravel()
    _, _, C, D = st.matrices(theta0)
    if x0 is None:
        y0 = P.Z[:, 0] - P.U[:, 0] @ D.T - c0[P.rec]
        xs = (np.linalg.pinv(C) @ y0.T).T
    else:
        xs = np.asarray(x0, float)
    warnings: list[str] = []
    X, Y, V = P.simulate(g, xs)
    if not np.all(np.isfinite(V)):
        raise IdentificationError("output error: the starting model diverges in simulation "
                                  "(unstable over the segments used); use shorter segments (--segment)")
    lam = 1e-4
    history: list[float] = []
    converged, reason, it = False, f"iteration limit ({max_iterations}) reached", 0

    def nll(V, R):
        Ri = np.linalg.inv(R)
        return 0.5 * float(np.einsum("sla,ab,slb->", V, Ri, V)) + 0.5 * P.N * float(np.linalg.slogdet(R)[1])

    def concentrated_cost(V):
        return nll(V, noise_covariance(V, P.N, full, floor)) if np.all(np.isfinite(V)) else np.inf

    history.append(concentrated_cost(V))
    for it in range(1, max_iterations + 1):  # noqa: B007 (it is reported after the loop)
        X, Y, V, Jg, Jl = P.simulate(g, xs, jac=True)
        R = noise_covariance(V, P.N, full, floor)     # re-estimated at every iteration
        Rinv = np.linalg.inv(R)
        Mgg, Mgl, Mll, ggq, glq = normal_blocks(Jg, Jl, V, Rinv)
        for _ in range(12):
            dg, dl = lm_step(Mgg, Mgl, Mll, ggq, glq, lam, P.N, not full)
            Vt = P.simulate(g + dg, xs + dl)[2]
            c_try = concentrated_cost(Vt)
            if c_try < history[-1]:
                break
            lam *= 10.0
        else:
            converged = True
            reason = "the cost cannot be decreased further (minimum to machine precision)"
            break
        step = float(dg @ (Mgg @ dg) + 2 * np.einsum("k,skj,sj->", dg, Mgl, dl)
                     + np.einsum("si,sij,sj->", dl, Mll, dl))
        g, xs = g + dg, xs + dl
        lam = max(lam / 10.0, 1e-12)
        history.append(c_try)
        rel = abs(history[-1] - history[-2]) / max(abs(history[-1]), P.N)
        if np.sqrt(max(step, 0.0)) < tol:
            converged, reason = True, f"step below {tol:g} standard deviations"
            break
        if rel < 1e-12:
            converged, reason = True, "relative change of the cost below 1e-12"
            break
    # final statistics at the estimate
    X, Y, V, Jg, Jl = P.simulate(g, xs, jac=True)
    R = noise_covariance(V, P.N, full, floor)
    Rinv = np.linalg.inv(R)
    Mgg, Mgl, Mll, ggq, glq = normal_blocks(Jg, Jl, V, Rinv)
    _, _, Sch, G = schur_solve(Mgg, Mgl, Mll, ggq, glq, 0.0)
    names = _names(st, nrec)
    cov, alive = crb_bounds(Sch, g, names, warnings)
    # colored residuals: effective sensitivities with the initial-state directions projected out
    St = Jg - Jl @ G[:, None]
    Wt = left_stack(Rinv, St)
    res_list, w_list, bounds, o = [], [], [], 0
    for r in range(nrec):
        idx = np.flatnonzero(P.rec == r)
        vr = np.concatenate([V[s][P.mask[s]] for s in idx])
        res_list.append(vr)
        w_list.append(np.concatenate([Wt[s][P.mask[s]] for s in idx]))
        bounds.append((o, o + len(vr)))
        o += len(vr)
    Rvv = residual_autocorrelation(np.concatenate(res_list), bounds)
    T = sum(toeplitz_quadratic_form(w[..., alive], Rvv) for w in w_list)
    ca = cov[np.ix_(alive, alive)]
    cov_c = np.full_like(cov, np.nan)
    cov_c[np.ix_(alive, alive)] = ca @ T @ ca
    cov_c[~alive, ~alive] = np.inf
    cov_c = 0.5 * (cov_c + cov_c.T)
    if not converged:
        warnings.append(f"output error did not converge: {reason}")
    th, b, c = P.unpack(g)
    states = [np.concatenate([X[s][P.mask[s]] for s in np.flatnonzero(P.rec == r)]) for r in range(nrec)]
    outs = [np.concatenate([Y[s][P.mask[s]] for s in np.flatnonzero(P.rec == r)]) for r in range(nrec)]
    return OEResult(names=names, theta=g.copy(), cov=cov, cov_colored=cov_c, n_structural=P.K,
                    segments=segs, x0=xs, bias=b, out_bias=c, R=R, states=states, outputs=outs,
                    residuals=res_list, iterations=it, cost=history[-1], cost_history=history,
                    converged=converged, reason=reason, warnings=warnings)


def _names(st: Structure, nrec: int) -> tuple:
    out = list(st.names)
    out += [f"bias_{st.states[i]}@{r}" for r in range(nrec) for i in st.bias_states]
    out += [f"bias_y_{st.outputs[j]}@{r}" for r in range(nrec) for j in st.bias_outputs]
    return tuple(out)


def predict(st: Structure, dt: float, inputs: list, outputs: list, theta: np.ndarray,
            bias: np.ndarray | None = None, out_bias: np.ndarray | None = None,
            segment_samples: int | None = None, x0: np.ndarray | None = None, hold: str = "zoh"):
    """Simulate a model over the records' segments, each started from the state that best
    matches its first measured sample (least squares through C), or from ``x0`` (S, n).

    Returns
    -------
    states, outputs : list of ndarray per record, (N_r, n) and (N_r, q); NaN where the
    simulation overflows.
    """
    nrec = len(inputs)
    segs = split_segments([len(z) for z in outputs], segment_samples)
    P = _Problem(st, dt, [np.asarray(u, float).reshape(len(u), -1) for u in inputs],
                 [np.asarray(z, float).reshape(len(z), -1) for z in outputs], segs, hold)
    b = np.zeros((nrec, st.n)) if bias is None else np.asarray(bias, float)
    c = np.zeros((nrec, st.q)) if out_bias is None else np.asarray(out_bias, float)
    g = np.concatenate([np.asarray(theta, float), b[:, list(st.bias_states)].ravel(),
                        c[:, list(st.bias_outputs)].ravel()])
    _, _, C, D = st.matrices(theta)
    if x0 is None:
        y0 = P.Z[:, 0] - P.U[:, 0] @ D.T - c[P.rec]
        x0 = (np.linalg.pinv(C) @ y0.T).T
    X, Y, _ = P.simulate(g, x0)
    X = np.where(np.isfinite(X), X, np.nan)
    Y = np.where(np.isfinite(Y), Y, np.nan)
    states = [np.concatenate([X[s][P.mask[s]] for s in np.flatnonzero(P.rec == r)]) for r in range(nrec)]
    outs = [np.concatenate([Y[s][P.mask[s]] for s in np.flatnonzero(P.rec == r)]) for r in range(nrec)]
    return states, outs
