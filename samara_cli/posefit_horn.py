"""The eigen-solver of :mod:`samara_cli.posefit`: the optimal unit quaternion of Horn's 4x4 key
matrix for every frame at once, with elementwise array operations only.

:func:`horn_quaternion` takes the scaled cross-covariances ``S`` (3, 3, k) (largest eigenvalue of
``N(S)`` <= 1), finds that eigenvalue by Newton's method on the characteristic quartic (Theobald's
QCP [2]_), and the eigenvector from a column of the adjugate of ``N - λI`` (Horn [1]_); see the
steps in :mod:`samara_cli.posefit`.

References
----------
.. [1] B. K. P. Horn, "Closed-form solution of absolute orientation using unit quaternions",
       J. Opt. Soc. Am. A 4(4), 629-642, 1987.
.. [2] D. L. Theobald, "Rapid calculation of RMSDs using a quaternion-based characteristic
       polynomial", Acta Cryst. A61, 478-480, 2005.
"""

from __future__ import annotations

import numpy as np

__all__ = ["horn_quaternion"]

#: squared norm (scaled units) of the chosen adjugate column below which eigh is used instead
_ADJ_FALLBACK = 1e-6
#: squared norm (scaled units) of adjugate column 0 or 3 below which the largest one is used
_COLUMN_MIN = 0.1
#: a Newton step below this (root <= 1 in scaled units) leaves an error ~ its square: converged
_NEWTON_TOL = 1e-12


def _key_matrix(S: np.ndarray) -> list[list[np.ndarray]]:
    """Horn's symmetric 4x4 matrix N from S[a, b] = Σ w b'_a p'_b, as nested lists of (k,)."""
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = S
    n01, n02, n03 = syz - szy, szx - sxz, sxy - syx
    n12, n13, n23 = sxy + syx, szx + sxz, syz + szy
    return [[sxx + syy + szz, n01, n02, n03],
            [n01, sxx - syy - szz, n12, n13],
            [n02, n12, syy - sxx - szz, n23],
            [n03, n13, n23, szz - sxx - syy]]


def _newton_step(lam, c2, c1, c0, c2x2=None, out=None, t=None, u=None):
    """One Newton step on ``λ⁴ + c₂λ² + c₁λ + c₀`` (``c2x2 = 2c₂``, work arrays optional)."""
    if out is None:
        out, t, u = np.empty_like(lam), np.empty_like(lam), np.empty_like(lam)
    if c2x2 is None:
        c2x2 = 2.0 * c2
    np.multiply(lam, lam, out=t)                              # λ²
    np.add(t, c2, out=u)
    u *= t
    np.multiply(c1, lam, out=out)
    u += out
    u += c0                                                   # f = (λ² + c₂)λ² + c₁λ + c₀
    t *= 4.0
    t += c2x2
    t *= lam
    t += c1                                                   # f' = (4λ² + 2c₂)λ + c₁
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        np.divide(u, t, out=u)
    np.subtract(lam, u, out=out)
    return out


def _largest_root(S: np.ndarray, N: list) -> np.ndarray:
    """Largest eigenvalue of N(S) by Newton on the characteristic quartic (scaled S: root <= 1)."""
    t, u = np.empty(S.shape[2]), np.empty(S.shape[2])
    c2 = np.einsum("abk,abk->k", S, S)
    c2 *= -2.0
    c1 = S[1, 1] * S[2, 2]                                    # c₁ = -8 det S
    np.multiply(S[1, 2], S[2, 1], out=t)
    c1 -= t
    c1 *= S[0, 0]
    np.multiply(S[1, 0], S[2, 2], out=t)
    np.multiply(S[1, 2], S[2, 0], out=u)
    t -= u
    t *= S[0, 1]
    c1 -= t
    np.multiply(S[1, 0], S[2, 1], out=t)
    np.multiply(S[1, 1], S[2, 0], out=u)
    t -= u
    t *= S[0, 2]
    c1 += t
    c1 *= -8.0
    s0, s1, s2, s3, s4, s5, m0, m1, m2, m3, m4, m5 = _minors(N)
    c0 = s0 * m5                                              # det N (Laplace, 2x2 minors)
    for sgn, x, y in ((-1, s1, m4), (1, s2, m3), (1, s3, m2), (-1, s4, m1), (1, s5, m0)):
        np.multiply(x, y, out=t)
        if sgn < 0:
            c0 -= t
        else:
            c0 += t
    c2x2 = 2.0 * c2
    lam = np.add(c2x2, 4.0, out=s0)                           # the first step, from 1
    lam += c1
    np.add(c2, 1.0, out=s1)
    s1 += c1
    s1 += c0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        np.divide(s1, lam, out=s1)
    np.subtract(1.0, s1, out=lam)
    lam2 = _newton_step(lam, c2, c1, c0, c2x2, s2, t, u)
    nxt = _newton_step(lam2, c2, c1, c0, c2x2, s3, t, u)
    np.subtract(nxt, lam2, out=t)
    np.abs(t, out=t)
    slow = np.flatnonzero(~(t <= _NEWTON_TOL))
    lam = nxt
    if slow.size:   # near-double roots converge linearly: iterate on those frames only
        ls, a2, a1, a0 = lam[slow], c2[slow], c1[slow], c0[slow]
        for _ in range(200):
            nxt = _newton_step(ls, a2, a1, a0)
            done = not np.any(np.abs(nxt - ls) > _NEWTON_TOL)
            ls = nxt
            if done:
                break
        lam[slow] = ls
    return lam


def _minors(a: list) -> tuple:
    """2x2 minors of rows (0, 1) (s0..s5) and rows (2, 3) (c0..c5) of a symmetric 4x4."""
    s0 = a[0][0] * a[1][1] - a[0][1] * a[0][1]
    s1 = a[0][0] * a[1][2] - a[0][1] * a[0][2]
    s2 = a[0][0] * a[1][3] - a[0][1] * a[0][3]
    s3 = a[0][1] * a[1][2] - a[1][1] * a[0][2]
    s4 = a[0][1] * a[1][3] - a[1][1] * a[0][3]
    s5 = a[0][2] * a[1][3] - a[1][2] * a[0][3]
    c5 = a[2][2] * a[3][3] - a[2][3] * a[2][3]
    c4 = a[1][2] * a[3][3] - a[1][3] * a[2][3]
    c3 = a[1][2] * a[2][3] - a[1][3] * a[2][2]
    c2 = a[0][2] * a[3][3] - a[0][3] * a[2][3]
    c1 = a[0][2] * a[2][3] - a[0][3] * a[2][2]
    c0 = a[0][2] * a[1][3] - a[0][3] * a[1][2]
    return s0, s1, s2, s3, s4, s5, c0, c1, c2, c3, c4, c5


def horn_quaternion(S: np.ndarray, provisional: np.ndarray | None = None) -> np.ndarray:
    """Optimal unit quaternions (4, k) for scaled cross-covariances S (3, 3, k).

    The eigenvector is column 0 or column 3 of ``adj(N - λI)``, whichever is longer (70
    elementwise operations instead of the 140 of the full adjugate); their squared norms are
    ``P² w²`` and ``P² z²`` with ``P = Π_{j≠1}(λ_j - λ)``, so both are short only when the
    rotation is a half turn about an axis near the x-y plane (or the eigen-gap is small): those
    frames take :func:`_horn_max_column` (the column with the largest diagonal, or LAPACK).
    A column of squared norm >= 0.1 is accurate to ~1e-13 rad. Frames ``provisional`` (indices;
    fitted again later) never take the slower path: a short column gives them the identity.
    """
    N = _key_matrix(S)
    lam = _largest_root(S, N)
    a01, a02, a03, a12, a13, a23 = N[0][1], N[0][2], N[0][3], N[1][2], N[1][3], N[2][3]
    a00, a11, a22, a33 = N[0][0] - lam, N[1][1] - lam, N[2][2] - lam, N[3][3] - lam
    # 2x2 minors (as in _minors) and the cofactors of columns 0 and 3 (o03 is in both)
    s0 = a00 * a11 - a01 * a01
    s1 = a00 * a12 - a01 * a02
    s2 = a00 * a13 - a01 * a03
    s3 = a01 * a12 - a11 * a02
    s4 = a01 * a13 - a11 * a03
    s5 = a02 * a13 - a12 * a03
    c5 = a22 * a33 - a23 * a23
    c4 = a12 * a33 - a13 * a23
    c3 = a12 * a23 - a13 * a22
    q0 = np.empty((4,) + lam.shape)
    q0[0] = a11 * c5 - a12 * c4 + a13 * c3
    q0[1] = a02 * c4 - a01 * c5 - a03 * c3
    q0[2] = a13 * s5 - a23 * s4 + a33 * s3
    o03 = a22 * s4 - a12 * s5 - a23 * s3
    q0[3] = o03
    q3 = np.empty_like(q0)
    q3[0] = o03
    q3[1] = a02 * s5 - a22 * s2 + a23 * s1
    q3[2] = a12 * s2 - a02 * s4 - a23 * s0
    q3[3] = a02 * s3 - a12 * s1 + a22 * s0
    n0 = np.einsum("ik,ik->k", q0, q0)
    n3 = np.einsum("ik,ik->k", q3, q3)
    pick3 = n3 > n0
    np.copyto(q0, q3, where=pick3)
    nrm2 = np.maximum(n0, n3)
    with np.errstate(divide="ignore", invalid="ignore"):
        q0 *= 1.0 / np.sqrt(nrm2)
    short = ~(nrm2 >= _COLUMN_MIN)
    if provisional is not None and provisional.size:
        pw = provisional[short[provisional]]
        q0[:, pw] = np.array([[1.0], [0.0], [0.0], [0.0]])
        short[pw] = False
    weak = np.flatnonzero(short)
    if weak.size:
        q0[:, weak] = _horn_max_column([[x[weak] for x in row] for row in N], lam[weak])
    return q0


def _horn_max_column(N: list, lam: np.ndarray) -> np.ndarray:
    """Unit eigenvectors (4, k) of N for its eigenvalues λ: the adjugate column with the largest
    diagonal (the largest norm, at least half the largest possible), or LAPACK ``eigh`` where
    even that is short."""
    a = [row[:] for row in N]
    for i in range(4):
        a[i][i] = N[i][i] - lam
    s0, s1, s2, s3, s4, s5, c0, c1, c2, c3, c4, c5 = _minors(a)
    # adjugate of the symmetric A = N - λI (10 distinct cofactors)
    d0 = a[1][1] * c5 - a[1][2] * c4 + a[1][3] * c3
    d1 = a[0][0] * c5 - a[0][2] * c2 + a[0][3] * c1
    d2 = a[0][3] * s4 - a[1][3] * s2 + a[3][3] * s0
    d3 = a[0][2] * s3 - a[1][2] * s1 + a[2][2] * s0
    o01 = -a[0][1] * c5 + a[0][2] * c4 - a[0][3] * c3
    o02 = a[1][3] * s5 - a[2][3] * s4 + a[3][3] * s3
    o03 = -a[1][2] * s5 + a[2][2] * s4 - a[2][3] * s3
    o12 = -a[0][3] * s5 + a[2][3] * s2 - a[3][3] * s1
    o13 = a[0][2] * s5 - a[2][2] * s2 + a[2][3] * s1
    o23 = -a[0][2] * s4 + a[1][2] * s2 - a[2][3] * s0
    # the column with the largest |diagonal| (adj = P v vᵀ with P < 0: the diagonal is <= 0),
    # picked by a one-hot blend: elementwise arithmetic is much faster than argmax + gather
    h1 = (d1 < d0).astype(np.float64)
    h3 = (d3 < d2).astype(np.float64)
    g = (np.minimum(d2, d3) < np.minimum(d0, d1)).astype(np.float64)
    e1 = h1 - g * h1
    e0 = 1.0 - g - e1
    e3 = g * h3
    e2 = g - e3
    q = np.empty((4,) + lam.shape)
    q[0] = d0 * e0 + o01 * e1 + o02 * e2 + o03 * e3
    q[1] = o01 * e0 + d1 * e1 + o12 * e2 + o13 * e3
    q[2] = o02 * e0 + o12 * e1 + d2 * e2 + o23 * e3
    q[3] = o03 * e0 + o13 * e1 + o23 * e2 + d3 * e3
    nrm2 = np.einsum("ik,ik->k", q, q)
    with np.errstate(divide="ignore", invalid="ignore"):
        q *= 1.0 / np.sqrt(nrm2)
    weak = np.flatnonzero(~(nrm2 >= _ADJ_FALLBACK))
    if weak.size:   # eigen-gap too small for cofactors: LAPACK on these frames only
        Nw = np.empty((weak.size, 4, 4))
        for i in range(4):
            for j in range(4):
                Nw[:, i, j] = N[i][j][weak]
        Nw[~np.isfinite(Nw)] = 0.0
        q[:, weak] = np.linalg.eigh(Nw)[1][:, :, -1].T
    return q
