"""Linear algebra of the output-error iteration shared by the problem and the solver: the
residual covariance, the damped Schur-complement solve with the per-segment initial states
eliminated, and the Levenberg–Marquardt step of the likelihood concentrated in R (rank-q
Woodbury correction).

Layout: M = Σ SᵀR⁻¹S in blocks ``Mgg`` (Kg, Kg) of the global parameters (structural and
biases), ``Mgl`` (S, Kg, n) global × each segment's initial state, ``Mll`` (S, n, n) per
segment (from :func:`samara_cli.sysid.oe_problem.normal_blocks`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.partsum import WHOLE, PartSum

FloatArray = npt.NDArray[np.float64]


def residual_gram(V: FloatArray) -> FloatArray:
    """Σvvᵀ over residuals V (..., q), (q, q); overflowing residuals give inf/NaN entries without
    a warning."""
    Vf = V.reshape(-1, V.shape[-1])
    with np.errstate(over="ignore", invalid="ignore"):
        out: FloatArray = Vf.T @ Vf
    return out


def noise_covariance(V: FloatArray, N: int, full: bool, floor: FloatArray, parts: PartSum = WHOLE) -> FloatArray:
    """Residual covariance Σvvᵀ/N of residuals V (..., q), diagonal unless ``full``, its
    variances at least ``floor``. Residuals of a trial step whose simulation grew past ~1e154
    give infinite (with ``full``, off the diagonal also NaN) entries, without a warning: the
    step's cost is then infinite or NaN, and rejected either way. ``parts``: V is one part of
    the residuals (:mod:`samara_cli.sysid.partsum`), N the count of all of them."""
    return gram_covariance(parts.total("noise covariance", residual_gram(V))[0], N, full, floor)


def gram_covariance(VtV: FloatArray, N: int, full: bool, floor: FloatArray) -> FloatArray:
    """The covariance of :func:`noise_covariance` from Σvvᵀ (:func:`residual_gram`)."""
    with np.errstate(over="ignore", invalid="ignore"):
        R = VtV / N
    if not full:
        R = np.diag(np.diag(R))
    R[np.diag_indices_from(R)] = np.maximum(np.diag(R), floor)
    return R


def schur_solve(Mgg: FloatArray, Mgl: FloatArray, Mll: FloatArray, gg: FloatArray, gl: FloatArray,
                lam: float, parts: PartSum = WHOLE) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Damped Schur-complement solve of M x = rhs for r right-hand sides.

    ``gg`` (Kg, r) and ``gl`` (S, n, r) are the global and per-segment parts of the
    right-hand sides. Returns (xg (Kg, r), xl (S, n, r), Schur matrix, Mll⁻¹ Mlg (S, n, Kg)).
    ``parts``: Mgl, Mll and gl are one part's segments (:mod:`samara_cli.sysid.partsum`; Mgg
    and gg are totals): the segments' terms of the Schur complement are summed over the parts.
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
    Tg, Tr = parts.total("schur", np.tensordot(Mgl, G, axes=([0, 2], [0, 1])),
                         np.tensordot(Mgl, Dinv @ gl, axes=([0, 2], [0, 1])))
    Sch = Dgg - Tg
    rhs = gg - Tr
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


def lm_step(Mgg: FloatArray, Mgl: FloatArray, Mll: FloatArray, ggq: FloatArray, glq: FloatArray, lam: float,
            N: int, concentrated: bool, rhs: tuple[FloatArray, FloatArray] | None = None,
            parts: PartSum = WHOLE) -> tuple[FloatArray, FloatArray]:
    """Levenberg–Marquardt step for the likelihood with R re-estimated.

    With ``concentrated`` (diagonal R) the Gauss–Newton Hessian of the concentrated likelihood
    (N/2) Σₐ ln σₐ²(θ) is used: M − (2/N) Σₐ gₐgₐᵀ with gₐ the per-output gradients, solved
    through the Schur complement plus a rank-q Woodbury correction. This keeps Newton's
    quadratic convergence where plain relaxation (M alone, R held) converges linearly.

    ``rhs`` (global (Kg,), local (S, n_l)): solve the same damped system for this right-hand
    side instead of the gradient (the geodesic acceleration of :class:`~samara_cli.sysid.oe_solver.LMFit`).

    ``parts``: the per-segment blocks are one part's (:mod:`samara_cli.sysid.partsum`); Mgg,
    ggq and the global right-hand side are totals.
    """
    q = ggq.shape[1]
    gg, gl = (ggq.sum(axis=1), glq.sum(axis=2)) if rhs is None else rhs
    if not concentrated:
        dg, dl, _, _ = schur_solve(Mgg, Mgl, Mll, gg[:, None], gl[..., None], lam, parts)
        return dg[:, 0], dl[..., 0]
    c = np.sqrt(2.0 / N)
    Ug, Ul = c * ggq, c * glq
    Xg, Xl, _, _ = schur_solve(Mgg, Mgl, Mll, np.concatenate([gg[:, None], Ug], 1),
                          np.concatenate([gl[..., None], Ul], 2), lam, parts)
    xg, xl, Yg, Yl = Xg[:, 0], Xl[..., 0], Xg[:, 1:], Xl[..., 1:]
    UY, Ux = parts.total("woodbury", np.tensordot(Ul, Yl, axes=([0, 1], [0, 1])),
                         np.tensordot(Ul, xl, axes=([0, 1], [0, 1])))
    cap = np.eye(q) - (Ug.T @ Yg + UY)
    w = np.linalg.eigvalsh(0.5 * (cap + cap.T))
    if w[0] <= 0.05:                   # far from the optimum: the plain Gauss–Newton step
        return xg, xl
    coef = np.linalg.solve(cap, Ug.T @ xg + Ux)
    return xg + Yg @ coef, xl + Yl @ coef
