"""The matrix exponential of stacks of small matrices and its Fréchet derivative, in numpy.

:func:`expm` is scaling and squaring with the degree-13 Padé approximant (the algorithm of
``scipy.linalg.expm``) over a stack (..., s, s), optionally with every sub-stack scaled by its
own norm (``groups``: a batch of discretisations in one call gives what a loop of calls would);
:func:`expm_frechet` the exponential and its derivatives along many directions at once, the
block-triangular structure of Van Loan's matrices [[M, E], [0, M]] used (the discretisation
of :mod:`.statespace` and its parameter sensitivities).

References
----------
Higham, N. J., "The scaling and squaring method for the matrix exponential revisited",
SIAM J. Matrix Anal. Appl. 26(4), 2005.
Al-Mohy, A. H. and Higham, N. J., "Computing the Fréchet derivative of the matrix
exponential, with an application to condition number estimation", SIAM J. Matrix Anal.
Appl. 30(4), 2009.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["expm", "expm_frechet"]

FloatArray = npt.NDArray[np.float64]

_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm(A: npt.ArrayLike, groups: int = 0) -> FloatArray:
    """Matrix exponential of a matrix or a stack of matrices (..., s, s).

    Scaling and squaring with the degree-13 Padé approximant (Higham 2005, the algorithm of
    ``scipy.linalg.expm``), written with numpy products and one batched solve. The matrices
    here are small (s ≈ 12-24) and exponentiated at every iteration; this keeps the hot loop in
    numpy, whose small products do not suffer from BLAS thread contention on a loaded machine
    (scipy's Padé kernel was measured at 20 µs idle and 4-8 ms with the two cores busy).

    Parameters
    ----------
    A : array_like (..., s, s)
    groups : int
        With 0 one scaling 2⁻ˢ for the whole stack (from its largest 1-norm). With g > 0 each
        index of the first g axes has its own scaling, from the largest norm of its sub-stack:
        one call gives exactly what a loop of calls on the sub-stacks would (batched
        discretisations, :func:`discretize_steps`); the squarings of a sub-stack that needs
        fewer are skipped.

    References
    ----------
    Higham, N. J., "The scaling and squaring method for the matrix exponential revisited",
    SIAM J. Matrix Anal. Appl. 26(4), 2005.
    """
    A = np.asarray(A, dtype=float)
    if groups <= 0 or A.ndim - 2 < groups:
        norm = np.max(np.sum(np.abs(A), axis=-2)) if A.size else 0.0
        s = max(0, int(np.ceil(np.log2(norm / _THETA13)))) if norm > _THETA13 else 0
        return _pade_square(A / 2.0**s, s, None)
    gshape = A.shape[:groups]
    if not A.size:
        return np.zeros(A.shape)
    norms = np.max(np.sum(np.abs(A), axis=-2).reshape(*gshape, -1), axis=-1)        # (groups...)
    with np.errstate(divide="ignore", invalid="ignore"):
        sg = np.where(norms > _THETA13, np.ceil(np.log2(norms / _THETA13)), 0.0)
    sg = np.where(np.isfinite(sg), sg, 0.0).astype(int)                                 # (inf/NaN: as the scalar call)
    sg = np.maximum(sg, 0)
    scale = np.ldexp(1.0, -sg).reshape(gshape + (1,) * (A.ndim - groups))
    return _pade_square(A * scale, int(sg.max()), sg)


def _pade_square(A: FloatArray, s: int, sg: npt.NDArray[np.int_] | None) -> FloatArray:
    """The Padé-13 approximant of the (scaled) stack A, squared s times (with ``sg``, the
    per-group counts of :func:`expm`, only the groups that still need it)."""
    b = _PADE13
    ident = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * ident)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * ident
    R: FloatArray = np.asarray(np.linalg.solve(V - U, V + U), dtype=np.float64)
    for k in range(s):
        if sg is None or bool(np.all(sg > k)):
            R = R @ R
        else:
            sel = sg > k                   # (groups that need another squaring)
            R[sel] = R[sel] @ R[sel]
    return R


def expm_frechet(M: npt.ArrayLike, E: npt.ArrayLike, rows: int | None = None) -> tuple[FloatArray, FloatArray]:
    """exp(Mᵤ) (U, s, s) and its Fréchet derivatives L(Mᵤ, Eᵤₖ) along K directions (U, K, r, s).

    The same result as the exponential of Van Loan's block matrices [[Mᵤ, Eᵤₖ], [0, Mᵤ]] (one
    :func:`expm` of the (U, K, 2s, 2s) stack with ``groups=1``: the same Padé-13 approximant and
    the same number of squarings per u, from the largest 1-norm of u's block matrices), with the
    structure used: the products of [[X, dX], [0, X]] are [[XY, X dY + dX Y], [0, XY]], so the
    diagonal block, common to the K directions, is formed once per u, and the Padé solve is one
    LU per u, (V − U)⁻¹ (V + U) and its derivative (V − U)⁻¹ (dV + dU − (dV − dU) R).

    Parameters
    ----------
    M : array_like (U, s, s)
    E : array_like (U, K, r, s)
        The directions' first r rows (r = s without ``rows``).
    rows : int, optional
        The directions are zero below row r and M is block upper triangular about r
        (M[r:, :r] = 0, the augmented matrices of :func:`discretize`: the input chain and the
        bias do not depend on the state): then every derivative is zero below row r too, and
        only its first r rows are formed, with the K directions side by side as the columns of
        one product per u ((r, r) @ (r, K·s) and (K·r, s) @ (s, s)), not K small products.

    References
    ----------
    Van Loan, C. F., "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
    Al-Mohy, A. H. and Higham, N. J., "Computing the Fréchet derivative of the matrix
    exponential, with an application to condition number estimation", SIAM J. Matrix Anal.
    Appl. 30(4), 2009.
    """
    M = np.asarray(M, dtype=float)
    E = np.asarray(E, dtype=float)
    U, K, s = E.shape[0], E.shape[1], M.shape[-1]
    r = s if rows is None else int(rows)
    if E.shape[2] != r:
        raise ValueError("E must hold the first r rows of each direction")
    if rows is not None and np.any(M[:, r:, :r]):
        raise ValueError("M must be block upper triangular about row r")
    if not M.size or not K:
        return expm(M, groups=1) if M.size else np.zeros(M.shape), np.zeros(E.shape)
    # the 1-norm of [[M, E], [0, M]]: its largest column sum is in the right block column
    norms = np.max(np.sum(np.abs(E), axis=-2) + np.sum(np.abs(M), axis=-2)[:, None], axis=(1, 2))   # (U,)
    with np.errstate(divide="ignore", invalid="ignore"):
        sg = np.where(norms > _THETA13, np.ceil(np.log2(norms / _THETA13)), 0.0)
    sg = np.maximum(np.where(np.isfinite(sg), sg, 0.0).astype(int), 0)
    scale = np.ldexp(1.0, -sg)
    X = M * scale[:, None, None]
    # the derivatives as (U', r, K, s): the K directions side by side (free reshapes to
    # (U', r, K·s) and (U', r·K, s))
    dX = np.ascontiguousarray(np.swapaxes(E, 1, 2)) * scale[:, None, None, None]

    def mul(a: FloatArray, da: FloatArray, c: FloatArray, dc: FloatArray) -> tuple[FloatArray, FloatArray]:
        u = a.shape[0]
        left = (a[:, :r, :r] @ dc.reshape(u, r, K * s)).reshape(u, r, K, s)
        left += (da.reshape(u, r * K, s) @ c).reshape(u, r, K, s)
        return a @ c, left

    b = _PADE13
    ident = np.broadcast_to(np.eye(s), X.shape)
    X2, dX2 = mul(X, dX, X, dX)
    X4, dX4 = mul(X2, dX2, X2, dX2)
    X6, dX6 = mul(X4, dX4, X2, dX2)
    Z1, dZ1 = mul(X6, dX6, b[13] * X6 + b[11] * X4 + b[9] * X2, b[13] * dX6 + b[11] * dX4 + b[9] * dX2)
    Z1 += b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * ident
    dZ1 += b[7] * dX6 + b[5] * dX4 + b[3] * dX2
    Up, dUp = mul(X, dX, Z1, dZ1)
    Vp, dVp = mul(X6, dX6, b[12] * X6 + b[10] * X4 + b[8] * X2, b[12] * dX6 + b[10] * dX4 + b[8] * dX2)
    Vp += b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * ident
    dVp += b[6] * dX6 + b[4] * dX4 + b[2] * dX2
    Pm = Vp - Up
    R: FloatArray = np.asarray(np.linalg.solve(Pm, Vp + Up), dtype=np.float64)
    rhs = (dVp + dUp).reshape(U, r * K, s)
    rhs -= (dVp - dUp).reshape(U, r * K, s) @ R
    # (V − U) is block upper triangular about r and rhs is zero below: its first r rows solve alone
    dR: FloatArray = np.asarray(np.linalg.solve(Pm[:, :r, :r], rhs.reshape(U, r, K * s)), dtype=np.float64).reshape(U, r, K, s)
    for k in range(int(sg.max())):
        if bool(np.all(sg > k)):
            R, dR = mul(R, dR, R, dR)
        else:
            sel = sg > k                   # (the steps that need another squaring)
            R[sel], dR[sel] = mul(R[sel], dR[sel], R[sel], dR[sel])
    out: FloatArray = np.swapaxes(dR, 1, 2)
    return R, out
