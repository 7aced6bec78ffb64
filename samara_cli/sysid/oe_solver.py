"""Linear algebra of the output-error iteration: normal equations with the per-segment
initial states eliminated by a Schur complement, the Levenberg–Marquardt step of the likelihood
concentrated in R (rank-q Woodbury correction), and the Cramér–Rao bound with identifiability
checks. Used by :mod:`samara_cli.sysid.output_error`.

Layout: M = Σ SᵀR⁻¹S in blocks ``Mgg`` (Kg, Kg) of the global parameters (structural and
biases), ``Mgl`` (S, Kg, n) global × each segment's initial state, ``Mll`` (S, n, n) per
segment (from :func:`samara_cli.sysid.oe_problem.normal_blocks`).
"""

from __future__ import annotations

import numpy as np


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
    dg = np.linalg.lstsq(Sch, rhs, rcond=None)[0] if Sch.size else np.zeros_like(gg)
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
