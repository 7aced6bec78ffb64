"""Linear algebra of the output-error iteration: normal equations with the per-segment
initial states eliminated by a Schur complement, the Levenberg–Marquardt step of the likelihood
concentrated in R (rank-q Woodbury correction), the Levenberg–Marquardt iteration on one
segmentation (:class:`LMFit`), and the Cramér–Rao bound with identifiability checks. Used by
:mod:`samara_cli.sysid.output_error`.

Layout: M = Σ SᵀR⁻¹S in blocks ``Mgg`` (Kg, Kg) of the global parameters (structural and
biases), ``Mgl`` (S, Kg, n) global × each segment's initial state, ``Mll`` (S, n, n) per
segment (from :func:`samara_cli.sysid.oe_problem.normal_blocks`).
"""

from __future__ import annotations

import numpy as np

from samara_cli.errors import IdentificationError
from samara_cli.sysid.oe_problem import SegmentProblem, normal_blocks

#: convergence also when the negative log-likelihood fell by less than STALL_COST over the last
#: STALL_ITERATIONS accepted steps
STALL_ITERATIONS = 5
STALL_COST = 1e-3


def noise_covariance(V: np.ndarray, N: int, full: bool, floor: np.ndarray) -> np.ndarray:
    Vf = V.reshape(-1, V.shape[-1])
    R = Vf.T @ Vf / N
    if not full:
        R = np.diag(np.diag(R))
    R[np.diag_indices_from(R)] = np.maximum(np.diag(R), floor)
    return R


def schur_solve(Mgg, Mgl, Mll, gg, gl, lam):
    """Damped Schur-complement solve of M x = rhs for r right-hand sides.

    ``gg`` (Kg, r) and ``gl`` (S, n, r) are the global and per-segment parts of the
    right-hand sides. Returns (xg (Kg, r), xl (S, n, r), Schur matrix, Mll⁻¹ Mlg (S, n, Kg)).
    """
    n = Mll.shape[-1]
    dii = np.einsum("sii->si", Mll)
    # a segment without observed samples has Mll = 0: a vanishing ridge keeps it invertible
    ridge = 1e-13 * np.max(dii, axis=1, keepdims=True) + 1e-300
    Dll = Mll + (lam * dii + ridge)[:, :, None] * np.eye(n)
    Dgg = Mgg + lam * np.diag(np.diag(Mgg))
    Dinv = np.linalg.inv(Dll)                                   # (S, n, n)
    Mlg = np.swapaxes(Mgl, 1, 2)                                # (S, n, Kg)
    G = Dinv @ Mlg                                              # Mll^-1 Mlg
    Sch = Dgg - np.tensordot(Mgl, G, axes=([0, 2], [0, 1]))
    rhs = gg - np.tensordot(Mgl, Dinv @ gl, axes=([0, 2], [0, 1]))
    if Sch.size:
        # Jacobi-scaled: the parameters' scales differ by many orders of magnitude, and an
        # unscaled pseudo-inverse (rcond ~ 1e-15 of the largest singular value) would drop a
        # weakly identified but well-defined direction (condition 1e18 unscaled, 1e8 scaled in
        # the shipped model), so that Gauss–Newton never moves along it
        ds = np.sqrt(np.abs(np.diag(Sch)))
        ds = np.where(ds > 0, ds, 1.0)
        dg = np.linalg.lstsq(Sch / np.outer(ds, ds), rhs / ds[:, None], rcond=None)[0] / ds[:, None]
    else:
        dg = np.zeros_like(gg)
    dl = Dinv @ (gl - Mlg @ dg)
    return dg, dl, Sch, G


def lm_step(Mgg, Mgl, Mll, ggq, glq, lam, N, concentrated):
    """Levenberg–Marquardt step for the likelihood with R re-estimated.

    With ``concentrated`` (diagonal R) the Gauss–Newton Hessian of the concentrated likelihood
    (N/2) Σₐ ln σₐ²(θ) is used: M − (2/N) Σₐ gₐgₐᵀ with gₐ the per-output gradients, solved
    through the Schur complement plus a rank-q Woodbury correction. This keeps Newton's
    quadratic convergence where plain relaxation (M alone, R held) converges linearly.
    """
    q = ggq.shape[1]
    gg, gl = ggq.sum(axis=1), glq.sum(axis=2)
    if not concentrated:
        dg, dl, _, _ = schur_solve(Mgg, Mgl, Mll, gg[:, None], gl[..., None], lam)
        return dg[:, 0], dl[..., 0]
    c = np.sqrt(2.0 / N)
    Ug, Ul = c * ggq, c * glq
    Xg, Xl, _, _ = schur_solve(Mgg, Mgl, Mll, np.concatenate([gg[:, None], Ug], 1),
                          np.concatenate([gl[..., None], Ul], 2), lam)
    xg, xl, Yg, Yl = Xg[:, 0], Xl[..., 0], Xg[:, 1:], Xl[..., 1:]
    cap = np.eye(q) - (Ug.T @ Yg + np.tensordot(Ul, Yl, axes=([0, 1], [0, 1])))
    w = np.linalg.eigvalsh(0.5 * (cap + cap.T))
    if w[0] <= 0.05:                   # far from the optimum: the plain Gauss–Newton step
        return xg, xl
    coef = np.linalg.solve(cap, Ug.T @ xg + np.tensordot(Ul, xl, axes=([0, 1], [0, 1])))
    return xg + Yg @ coef, xl + Yl @ coef


def crb_bounds(Sch: np.ndarray, g: np.ndarray, names, warnings: list) -> tuple[np.ndarray, np.ndarray]:
    """Cramér–Rao bound M⁻¹ of the global parameters with identifiability checks.

    A parameter whose 100 % change moves the fit by less than 1e-6 noise standard deviations
    has no sensitivity: its variance is infinite (warning). The others are inverted exactly
    (not pseudo-inverted, which would hide a singular direction behind a small variance); a
    near-singular information matrix is reported with the parameters of its weakest direction.
    """
    K = len(g)
    d = np.sqrt(np.maximum(np.diag(Sch), 0.0))
    eff = d * np.where(np.abs(g) > 0, np.abs(g), 1.0)
    alive = eff > 1e-6
    dead = [names[k] for k in range(K) if not alive[k]]
    if dead:
        warnings.append(f"output error: the outputs do not depend on {', '.join(dead)} "
                        "(no sensitivity, no excitation): not identifiable, bounds infinite")
    cov = np.full((K, K), np.nan)
    cov[~alive, ~alive] = np.inf
    ia = np.flatnonzero(alive)
    if not len(ia):
        return cov, alive
    sub = 0.5 * (Sch[np.ix_(ia, ia)] + Sch[np.ix_(ia, ia)].T)
    ds = d[ia]
    w, vec = np.linalg.eigh(sub / np.outer(ds, ds))
    if w[0] < 1e-10 * max(w[-1], 1e-300):
        v = np.abs(vec[:, 0])
        involved = [names[ia[k]] for k in np.argsort(-v) if v[k] > 0.2 * v.max()]
        warnings.append("output error: the information matrix is (nearly) singular: "
                        f"{', '.join(involved)} cannot be separated from the data; their bounds are unreliable")
    try:
        ca = np.linalg.inv(sub / np.outer(ds, ds)) / np.outer(ds, ds)
    except np.linalg.LinAlgError:
        ca = np.linalg.pinv(sub, hermitian=True)
    cov[np.ix_(ia, ia)] = 0.5 * (ca + ca.T)
    return cov, alive


class LMFit:
    """Levenberg–Marquardt on one segmentation (the inner loop of :func:`output_error`)."""

    #: also try the local parameters re-solved after each step (variable projection)
    varpro = True
    #: double-precision sensitivities in all iterations (single precision is ample for a step
    #: direction until the iteration stops; it is then confirmed and finished in double, and
    #: the final statistics always use double)
    precise = False

    def __init__(self, P: SegmentProblem, full: bool, floor: np.ndarray):
        self.P, self.full, self.floor = P, full, floor

    def cost(self, V) -> float:
        if not np.all(np.isfinite(V)):
            return np.inf
        R = noise_covariance(V, self.P.N, self.full, self.floor)
        Ri = np.linalg.inv(R)
        Vf = V.reshape(-1, V.shape[-1])
        return 0.5 * float(np.einsum("ia,ab,ib->", Vf, Ri, Vf)) + 0.5 * self.P.N * float(np.linalg.slogdet(R)[1])

    @staticmethod
    def _norm2(Mgg, Mgl, Mll, dg, dl) -> float:
        """δᵀMδ of a step (global and local parts)."""
        return float(dg @ (Mgg @ dg) + 2 * np.einsum("k,skj,sj->", dg, Mgl, dl)
                     + np.einsum("si,sij,sj->", dl, Mll, dl))

    def run(self, g, xs, max_iterations: int, tol: float):
        """Levenberg–Marquardt on the global and local parameters together, with the local
        ones (initial states, offsets), after every step, also re-solved by a Gauss–Newton
        step of their own (they enter the residuals linearly, so
        this is exact in one step up to the concentration in R; kept when it lowers the cost:
        variable projection, which removes the slow linear convergence that the coupling of
        many initial states to the dynamics otherwise causes). The damping follows the gain
        ratio ρ of actual to predicted decrease (÷10 above 0.75, ÷3 above 0.25, ×2 below;
        doubled, then redoubled, on a failed step). Convergence is judged on the undamped
        Gauss–Newton step (Newton decrement), not on the damped one; a stop in single
        precision switches to double-precision sensitivities and goes on. Returns (g, loc, cost history, converged,
        reason, iterations)."""
        P = self.P
        V = P.simulate(g, xs)[2]
        if not np.all(np.isfinite(V)):
            raise IdentificationError("output error: the starting model diverges in simulation "
                                      "(unstable over the segments used); use shorter segments (--segment)")
        history = [self.cost(V)]
        if not np.isfinite(history[0]):
            raise IdentificationError("output error: the starting model diverges in simulation "
                                      "(unstable over the segments used); use shorter segments (--segment)")
        lam, nu = 1e-3, 2.0
        precise, since = self.precise, 0
        converged, reason, it = False, f"iteration limit ({max_iterations}) reached", 0
        for it in range(1, max_iterations + 1):  # noqa: B007 (it is reported after the loop)
            _, _, V, sens = P.simulate(g, xs, jac=True, precise=precise)
            R = noise_covariance(V, P.N, self.full, self.floor)     # re-estimated at every iteration
            Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, R)
            gg, gl = ggq.sum(axis=1), glq.sum(axis=2)
            dgg, dll = np.diag(Mgg), np.einsum("sii->si", Mll)
            # the undamped Gauss–Newton step (its M-norm is the Newton decrement): convergence
            # is judged on it, not on the damped step, which a large damping λ makes small
            # along a weakly identified direction (relative curvature ≪ λ) however far the
            # optimum is along it
            dg0, dl0 = lm_step(Mgg, Mgl, Mll, ggq, glq, 0.0, P.N, not self.full)
            gn2 = self._norm2(Mgg, Mgl, Mll, dg0, dl0)
            stop = None
            if gn2 < tol ** 2:
                # (negative: the single-precision normal matrix is not positive definite along
                # a direction weaker than its rounding, relative curvature below ~1e-7)
                stop = f"Gauss–Newton step below {tol:g} standard deviations"
            else:
                for _ in range(16):
                    dg, dl = lm_step(Mgg, Mgl, Mll, ggq, glq, lam, P.N, not self.full)
                    # the linearised local update, and the exact re-solve of the locals (variable
                    # projection): the better of the two
                    xt = xs + dl
                    Vt = P.simulate(g + dg, xt)[2]
                    c_try = self.cost(Vt)
                    pred = 0.5 * float(gg @ dg + np.sum(gl * dl) + lam * (dg @ (dgg * dg) + np.sum(dll * dl * dl)))
                    if self.varpro and np.isfinite(c_try):
                        xp, Vp = P.refine_locals(g + dg, xt, Vt, P.N, not self.full, self.full, self.floor)
                        c_p = self.cost(Vp)
                        if c_p < c_try:
                            xt, c_try = xp, c_p
                    if c_try < history[-1]:
                        rho = (history[-1] - c_try) / pred if pred > 0 else 1.0
                        lam = max(lam * (0.1 if rho > 0.75 else 1.0 / 3.0 if rho > 0.25 else 2.0), 1e-12)
                        nu = 2.0
                        break
                    lam *= nu
                    nu *= 2.0
                else:
                    stop = "the cost cannot be decreased further (minimum to machine precision)"
            if stop is None:
                g, xs = g + dg, xt
                history.append(c_try)
                rel = abs(history[-1] - history[-2]) / max(abs(history[-1]), P.N)
                if rel < 1e-12:
                    stop = "relative change of the cost below 1e-12"
                elif len(history) - since > STALL_ITERATIONS and history[-STALL_ITERATIONS - 1] - history[-1] < STALL_COST:
                    # crawling along a flat valley: a likelihood gain of Δ is √(2Δ) standard
                    # deviations along the step, here under 0.05 over the last iterations
                    stop = (f"the likelihood gained less than {STALL_COST:g} over {STALL_ITERATIONS} iterations "
                            "(within 0.05 standard deviations of the optimum along the valley)")
            if stop is not None:
                if precise:
                    converged, reason = True, stop
                    break
                # single-precision sensitivities resolve directions down to a relative
                # curvature of ~1e-7 only (the weakest of the shipped model is ~1e-8): every
                # stop is confirmed, and the iteration finished, in double precision
                precise, since, lam, nu = True, len(history) - 1, min(lam, 1e-3), 2.0
        return g, xs, history, converged, reason, it
