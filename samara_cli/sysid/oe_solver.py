"""The Levenberg–Marquardt iteration of output error on one segmentation (:class:`LMFit`, its
outcome :class:`LMRun`) and the Cramér–Rao bound with identifiability checks
(:func:`crb_bounds`). The linear algebra of a step is :mod:`samara_cli.sysid.oe_linalg`. Used by
:mod:`samara_cli.sysid.output_error`.

Layout: M = Σ SᵀR⁻¹S in blocks ``Mgg`` (Kg, Kg) of the global parameters (structural and
biases), ``Mgl`` (S, Kg, n) global × each segment's initial state, ``Mll`` (S, n, n) per
segment (from :func:`samara_cli.sysid.oe_problem.normal_blocks`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.oe_linalg import gram_covariance, lm_step, noise_covariance, residual_gram
from samara_cli.sysid.oe_problem import SegmentProblem, Sensitivities, normal_blocks

FloatArray = npt.NDArray[np.float64]

#: convergence also when the negative log-likelihood fell by less than STALL_COST over the last
#: STALL_ITERATIONS accepted steps
STALL_ITERATIONS = 5
STALL_COST = 1e-3
#: the Levenberg–Marquardt damping λ (relative to the diagonal of M) of a fresh run
LAMBDA0 = 1e-3
#: a step whose gain ratio ρ is within SURE of 1 (the quadratic model held) divides λ by
#: SURE_FACTOR, not by 10 (:meth:`LMFit.run`)
SURE = 0.25
SURE_FACTOR = 100.0
#: a run from a start (``settle=True``) first solves the local parameters alone, by at most
#: SETTLE_PASSES alternations of least squares and R, until a pass gains less than SETTLE_GAIN
SETTLE_PASSES = 3
SETTLE_GAIN = 1.0


def crb_bounds(Sch: FloatArray, g: FloatArray, names: Sequence[str],
               warnings: list[str]) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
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


@dataclass(frozen=True)
class LMRun:
    """Outcome of :meth:`LMFit.run`.

    Attributes
    ----------
    theta : ndarray (Kg,)
        Global parameters (structural, then biases).
    local : ndarray (S, n_l)
        Local parameters of every segment (initial states, offsets).
    history : list of float
        Negative log-likelihood at the start and after every accepted step.
    converged : bool
    reason : str
    iterations : int
    damping : float
        The Levenberg–Marquardt λ at the end (a run continued from here starts with it).
    """

    theta: FloatArray
    local: FloatArray
    history: list[float]
    converged: bool
    reason: str
    iterations: int
    damping: float = LAMBDA0

    @property
    def cost(self) -> float:
        return self.history[-1]


class LMFit:
    """Levenberg–Marquardt on one segmentation (the inner loop of :func:`output_error`)."""

    #: also try the local parameters re-solved after each step (variable projection)
    varpro = True
    #: double-precision sensitivities in all iterations. Single precision (``False``) resolves
    #: relative curvatures down to ~1e-7 only: along the weakest direction of the shipped model
    #: (~1e-8) it stops short, and the stop has to be confirmed and the iteration finished in
    #: double precision, several iterations more than double precision throughout on long logs
    #: (the unequal-interval state sensitivities are float64 either way); the final statistics
    #: always use double
    precise = True
    #: second-order (geodesic acceleration) correction of the trial steps, from the first
    #: rejected one of a run on (a well-posed problem whose plain steps are accepted does not
    #: pay the extra simulation)
    accelerate = True
    #: finite-difference fraction of the step for the second directional derivative
    ACCEL_H = 0.1
    #: lengthen an accepted, (nearly) undamped step whose decrease beat the model (:meth:`_extend`):
    #: when λ is at most EXTEND_DAMPING and the gain ratio above EXTEND_RATIO, by at most EXTEND_MAX
    extend = True
    EXTEND_DAMPING = 1e-8
    EXTEND_RATIO = 1.1
    EXTEND_MAX = 4.0

    def __init__(self, P: SegmentProblem, full: bool, floor: FloatArray) -> None:
        self.P, self.full, self.floor = P, full, floor

    def cost(self, V: FloatArray) -> float:
        """The negative log-likelihood of residuals V (of this part, summed over the parts of a
        split problem): ½ tr(R⁻¹ Σvvᵀ) + (N/2) ln det R with R from Σvvᵀ; inf when a residual
        is not finite (Σvvᵀ is not then)."""
        P = self.P
        (VtV,) = P.parts.total("cost", residual_gram(V))
        if not np.all(np.isfinite(VtV)):
            return np.inf
        R = gram_covariance(VtV, P.N, self.full, self.floor)
        return 0.5 * float(np.sum(np.linalg.inv(R) * VtV)) + 0.5 * P.N * float(np.linalg.slogdet(R)[1])

    def _norm2(self, Mgg: FloatArray, Mgl: FloatArray, Mll: FloatArray, dg: FloatArray, dl: FloatArray) -> float:
        """δᵀMδ of a step (global and local parts)."""
        (segs,) = self.P.parts.total("norm", np.asarray(2 * np.einsum("k,skj,sj->", dg, Mgl, dl)
                                                        + np.einsum("si,sij,sj->", dl, Mll, dl)))
        return float(dg @ (Mgg @ dg) + segs)

    def _acceleration(self, g: FloatArray, xs: FloatArray, V: FloatArray, sens: Sensitivities, Ri: FloatArray,
                      dg: FloatArray, dl: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """Right-hand side of the geodesic acceleration of the step (dg, dl): Jᵀ R⁻¹ r_vv with
        r_vv the second directional derivative of the residuals along the step, by the finite
        difference (2/h)((v(θ + hδ) − v(θ))/h + Jδ) (one simulation); None where it overflows."""
        P, h = self.P, self.ACCEL_H
        V1 = P.simulate(g + h * dg, xs + h * dl)[2]
        finite = bool(np.all(np.isfinite(V1)))
        rg, rl = np.zeros(len(g)), np.zeros_like(dl)
        if finite:
            Jd = (np.einsum("lsak,k->sla", sens.Jg, dg.astype(sens.Jg.dtype)).astype(np.float64)
                  + np.einsum("lsaj,sj->sla", sens.Jl, dl) * P.mask[..., None])
            rw = ((2.0 / h) * ((V1 - V) / h + Jd)) @ Ri                   # (S, L, q), R⁻¹-weighted
            rg = np.einsum("lsak,sla->k", sens.Jg, rw.astype(sens.Jg.dtype)).astype(np.float64)
            rl = np.einsum("lsaj,sla->sj", sens.Jl, rw)
        bad, rg = P.parts.total("acceleration", np.asarray(0.0 if finite else 1.0), rg)
        if bad > 0:
            return None
        return rg, rl

    def _extend(self, g: FloatArray, xs: FloatArray, dg: FloatArray, dl: FloatArray, xt: FloatArray,
                gg: FloatArray, gl: FloatArray, c0: float, c1: float) -> tuple[FloatArray, FloatArray, float]:
        """Lengthen an accepted step δ = (dg, dl) along itself (a line search by quadratic
        interpolation, Dennis & Schnabel 1996, §6.3.2). Along δ the cost is
        f(α) ≈ f(0) − α a + ½ α² h with the slope a = δᵀJᵀR⁻¹v known and the curvature h
        fitted to the decrease: f(0) − f(1) = a − h/2. Its minimum is at α* = a/h, beyond 1
        when the decrease beat the Gauss–Newton model (gain ratio ρ > 1, h < δᵀMδ: the
        second-order terms of the residuals, which Gauss–Newton drops, are negative along δ).
        Near the optimum of the one-hour log the undamped steps have ρ = 1.15–1.4 along the
        weakest direction, so Gauss–Newton converges there linearly (a third of the error
        left per iteration); the lengthened step removes most of it in one trial. It is kept
        (its local parameters re-solved, as every trial's) only when it lowers the cost
        further; the trial costs one simulation. Returns (dg, x, cost)."""
        (segs,) = self.P.parts.total("extend", np.asarray(np.sum(gl * dl)))
        a = float(gg @ dg + segs)
        h = 2.0 * (a - (c0 - c1))
        if a <= 0:
            return dg, xt, c1
        alpha = self.EXTEND_MAX if h <= a / self.EXTEND_MAX else a / h
        if alpha <= 1.0:
            return dg, xt, c1
        P = self.P
        xe = xs + alpha * dl
        Ve = P.simulate(g + alpha * dg, xe)[2]
        ce = self.cost(Ve)
        if self.varpro and np.isfinite(ce):
            xp, Vp = P.refine_locals(g + alpha * dg, xe, Ve, P.N, not self.full, self.full, self.floor)
            cp = self.cost(Vp)
            if cp < ce:
                xe, ce = xp, cp
        if ce < c1:
            return alpha * dg, xe, ce
        return dg, xt, c1

    def settle(self, g: FloatArray, xs: FloatArray, V: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The local parameters (initial states, offsets) at the global ones g solved alone,
        from xs with residuals V: least squares with R held, then R re-estimated, alternated
        (each half lowers the likelihood, so the cost never rises), at most
        :data:`SETTLE_PASSES` times, until a pass gains less than :data:`SETTLE_GAIN`. Returns
        (xs, V).

        A start's initial states come from each segment's first sample, noise and all: on the
        one-hour log the likelihood there is 460 000 below its value with the states solved,
        and the first Levenberg–Marquardt iterations were spent on the locals' share of that
        (gain ratios 7.5, 0.5, 0.24 with λ ≥ 3e-5) before the global steps' quadratic model
        held (ρ ≈ 1 from the first iteration on from settled states: 9 iterations instead of 11
        from the instrumental-variable start, issue 17)."""
        P = self.P
        c = self.cost(V)                 # (a total over the parts of a split problem: all agree)
        if not np.isfinite(c):
            return xs, V
        for _ in range(SETTLE_PASSES):
            xn, Vn = P.refine_locals(g, xs, V, P.N, False, self.full, self.floor)
            cn = self.cost(Vn)
            if not cn < c:
                break
            xs, V, c, gain = xn, Vn, cn, c - cn
            if gain < SETTLE_GAIN:
                break
        return xs, V

    def run(self, g: FloatArray, xs: FloatArray, max_iterations: int, tol: float,
            damping: float = LAMBDA0, settle: bool = False) -> LMRun:
        """Levenberg–Marquardt on the global and local parameters together, with the local
        ones (initial states, offsets), after every step, also re-solved by a Gauss–Newton
        step of their own (they enter the residuals linearly, so
        this is exact in one step up to the concentration in R; kept when it lowers the cost:
        variable projection, which removes the slow linear convergence that the coupling of
        many initial states to the dynamics otherwise causes). The damping follows the gain
        ratio ρ of actual to predicted decrease (÷100 within :data:`SURE` of 1, ÷10 above
        0.75, ÷3 above 0.25, ×2 below; doubled, then redoubled, on a failed step: on the
        one-hour log λ must fall from 1e-3 to ~1e-9 before the weakest direction moves, and
        with ÷10 at ρ ≈ 1 that took an iteration per decade). With ``settle`` the local
        parameters are first solved alone at the start (:meth:`settle`). Convergence is judged on the undamped
        Gauss–Newton step (Newton decrement), not on the damped one; a stop in single
        precision switches to double-precision sensitivities and goes on.

        With :attr:`accelerate`, from the first rejected trial step of the run on (a sign of a
        curved valley; a problem whose plain steps are accepted does not pay the extra
        simulation), every trial step δ is corrected by half its geodesic
        acceleration a, the solution of the same damped normal equations for the second
        directional derivative of the residuals along δ (Transtrum & Sethna 2012): the step
        then follows the curvature of a narrow curved valley of the likelihood instead of its
        tangent. The shipped model on a long log has one (the β0 couplings Ω_β0, β0_Ω, β0_θ0,
        Z_β0, β1c_β0 and the biases move together, near a rescaling of β0), where the tangent
        step of one standard error was rejected for a thousandfold cost increase and damping
        reduced the iteration to a linear crawl (26 Jacobians on the one-hour log, 19 with the
        correction). A step is still accepted only when it lowers the cost; the acceleration
        is not used to reject steps (Transtrum's ratio test rejected every useful step here),
        and convergence is judged as before on the undamped Gauss–Newton step.

        References
        ----------
        Transtrum, M. K. and Sethna, J. P., "Improvements to the Levenberg–Marquardt algorithm
        for nonlinear least-squares minimization", arXiv:1201.5885, 2012 (§3 geodesic
        acceleration).
        """
        P = self.P
        if settle and P.nl:
            # (whether the start can be settled is decided on its cost, a total: a part's own
            # residuals would let the parts of a split problem take different branches)
            xs, V = self.settle(g, xs, P.simulate(g, xs)[2])
        # (with the sensitivities at once: the first iteration asks for them at this point, and
        # gets them from the problem's cache instead of simulating it again)
        try:
            V = P.simulate(g, xs, jac=True, precise=self.precise)[2]
        except np.linalg.LinAlgError:    # (a start too wild to differentiate: judged by its simulation)
            V = P.simulate(g, xs)[2]
        # (not finite when a residual is not, in any part of a split problem)
        history = [self.cost(V)]
        if not np.isfinite(history[0]):
            raise IdentificationError("output error: the starting model diverges in simulation "
                                      "(unstable over the segments used); use shorter segments (--segment)")
        lam, nu = damping, 2.0
        precise, since = self.precise, 0
        accel = False                    # (from the first rejected trial step on)
        converged, reason, it = False, f"iteration limit ({max_iterations}) reached", 0
        for it in range(1, max_iterations + 1):  # noqa: B007 (it is reported after the loop)
            _, _, V, sens = P.simulate(g, xs, jac=True, precise=precise)
            R = noise_covariance(V, P.N, self.full, self.floor, P.parts)   # re-estimated at every iteration
            Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, R)
            Mgg, ggq = P.parts.total("normal", Mgg, ggq)
            gg, gl = ggq.sum(axis=1), glq.sum(axis=2)
            dgg, dll = np.diag(Mgg), np.einsum("sii->si", Mll)
            # the undamped Gauss–Newton step (its M-norm is the Newton decrement): convergence
            # is judged on it, not on the damped step, which a large damping λ makes small
            # along a weakly identified direction (relative curvature ≪ λ) however far the
            # optimum is along it
            dg0, dl0 = lm_step(Mgg, Mgl, Mll, ggq, glq, 0.0, P.N, not self.full, parts=P.parts)
            gn2 = self._norm2(Mgg, Mgl, Mll, dg0, dl0)
            stop = None
            if gn2 < tol ** 2:
                # (negative: the single-precision normal matrix is not positive definite along
                # a direction weaker than its rounding, relative curvature below ~1e-7)
                stop = f"Gauss–Newton step below {tol:g} standard deviations"
            else:
                Ri: FloatArray = np.asarray(np.linalg.inv(R), dtype=np.float64)
                for _ in range(16):
                    dg, dl = lm_step(Mgg, Mgl, Mll, ggq, glq, lam, P.N, not self.full, parts=P.parts)
                    segs = P.parts.total("prediction", np.array([np.sum(gl * dl), np.sum(dll * dl * dl)]))[0]
                    pred = 0.5 * float(gg @ dg + segs[0] + lam * (dg @ (dgg * dg) + segs[1]))
                    rhs = self._acceleration(g, xs, V, sens, Ri, dg, dl) if accel else None
                    if rhs is not None:
                        ag, al = lm_step(Mgg, Mgl, Mll, ggq, glq, lam, P.N, not self.full, rhs=rhs, parts=P.parts)
                        dg, dl = dg + 0.5 * ag, dl + 0.5 * al
                    # the linearised local update, and the exact re-solve of the locals (variable
                    # projection): the better of the two
                    xt = xs + dl
                    Vt = P.simulate(g + dg, xt)[2]
                    c_try = self.cost(Vt)
                    if self.varpro and np.isfinite(c_try):
                        xp, Vp = P.refine_locals(g + dg, xt, Vt, P.N, not self.full, self.full, self.floor)
                        c_p = self.cost(Vp)
                        if c_p < c_try:
                            xt, c_try = xp, c_p
                    if c_try < history[-1]:
                        rho = (history[-1] - c_try) / pred if pred > 0 else 1.0
                        if self.extend and lam <= self.EXTEND_DAMPING and rho > self.EXTEND_RATIO:
                            dg, xt, c_try = self._extend(g, xs, dg, dl, xt, gg, gl, history[-1], c_try)
                        lam = max(lam * (1.0 / SURE_FACTOR if abs(rho - 1.0) < SURE else 0.1 if rho > 0.75
                                         else 1.0 / 3.0 if rho > 0.25 else 2.0), 1e-12)
                        nu = 2.0
                        break
                    lam *= nu
                    nu *= 2.0
                    accel = self.accelerate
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
        return LMRun(g, xs, history, converged, reason, it, lam)
