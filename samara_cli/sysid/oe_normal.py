"""The normal equations of output error from the sensitivities of a
:class:`~samara_cli.sysid.oe_problem.SegmentProblem`: whitening by the residual covariance, the
blocks of the information matrix with the per-segment local parameters kept apart (for the
Schur complement of :mod:`samara_cli.sysid.oe_linalg`), and the effective sensitivities with
the local directions projected out (:mod:`samara_cli.sysid.oe_bounds`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from samara_cli.sysid.oe_problem import SegmentProblem, Sensitivities

FloatArray = npt.NDArray[np.float64]
FloatingArray = npt.NDArray[np.floating[Any]]


def whiten(W: FloatArray, J: FloatArray) -> FloatArray:
    """W J over the output axis of (L, S, q, k) sensitivities (a row scaling for a diagonal W)."""
    if not np.count_nonzero(W - np.diag(np.diag(W))):
        out: FloatArray = J * np.diag(W)[:, None]
        return out
    full: FloatArray = np.matmul(W, J)
    return full


def segment_gram(A: FloatArray, B: FloatArray, w: FloatArray) -> FloatArray:
    """Σ over positions and outputs of w[l, s] A[l, s]ᵀ B[l, s], per segment: (S, a, b) from
    (L, S, q, a), (L, S, q, b) and weights (L, S) (one batched product over segments)."""
    L, S, q, a = A.shape
    if S >= L:
        # many short segments: one batched product per position, accumulated (no transposed
        # copies of the sensitivities; twice as fast on a long log's 1 000 segments of 27)
        out: FloatArray = np.zeros((S, a, B.shape[-1]), dtype=np.result_type(A, B))
        for i in range(L):        # over positions within a segment
            out += np.matmul(np.swapaxes(A[i], 1, 2), B[i] * w[i][:, None, None])
        return out
    As = np.swapaxes(A, 0, 1).reshape(S, L * q, a)
    Bs = np.swapaxes(B * w[:, :, None, None], 0, 1).reshape(S, L * q, B.shape[-1])
    whole: FloatArray = np.matmul(np.swapaxes(As, 1, 2), Bs)
    return whole


def whitening(R: FloatArray) -> FloatArray:
    """W with W R Wᵀ = I (the inverse Cholesky factor; 1/σ for a diagonal R)."""
    if np.count_nonzero(R - np.diag(np.diag(R))):
        return np.linalg.inv(np.linalg.cholesky(R))
    return np.diag(1.0 / np.sqrt(np.diag(R)))


def normal_blocks(P: SegmentProblem, sens: Sensitivities, V: FloatArray, R: FloatArray
                  ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Blocks of the information M = Σ SᵀR⁻¹S and the per-output gradients, from whitened
    sensitivities J̃ = W J and residuals ṽ = W v (W R Wᵀ = I).

    Returns
    -------
    Mgg : (Kg, Kg), Mgl : (S, Kg, n_l), Mll : (S, n_l, n_l)
    ggq : (Kg, q), glq : (S, n_l, q)
        Per-output gradients Σ S̃ₐᵀ ṽₐ in whitened coordinates (for a diagonal R,
        Σ Sₐᵀ vₐ / σₐ²; their sum over a is the gradient).

    The last result is kept on P (``P.blocks_cache``, for the same ``sens`` and ``V`` objects
    and the same R: the final bounds ask again for the last iteration's); it is read only.
    """
    key = np.ascontiguousarray(R, dtype=float).tobytes()
    kept = P.blocks_cache
    if kept is not None and kept[0] is sens and kept[1] is V and kept[2] == key:
        return kept[3]
    W = whitening(R)
    diag = not np.count_nonzero(W - np.diag(np.diag(W)))
    L, S, q, Kg = sens.Jg.shape
    dt = sens.Jg.dtype                   # the global blocks in the sensitivities' precision
    Jw = sens.Jg * np.diag(W).astype(dt)[:, None] if diag else np.einsum("ab,lsbk->lsak", W.astype(dt), sens.Jg)
    Jlw = whiten(W, sens.Jl)
    Vw = np.swapaxes(V, 0, 1).reshape(-1, q) @ W.T                          # (L·S, q)
    J2 = Jw.reshape(-1, Kg)
    Mgg = (J2.T @ J2).astype(np.float64)
    Mgl = segment_gram(Jw, Jlw.astype(dt), P.mf.astype(dt)).astype(np.float64)
    Mll = segment_gram(Jlw, Jlw, P.mf)
    ggq = np.einsum("xak,xa->ka", Jw.reshape(L * S, q, Kg), Vw.astype(dt)).astype(np.float64)
    glq = np.einsum("lsaj,lsa->sja", Jlw, Vw.reshape(L, S, q))
    for a in (Mgg, Mgl, Mll, ggq, glq):
        a.flags.writeable = False
    P.blocks_cache = (sens, V, key, (Mgg, Mgl, Mll, ggq, glq))
    return Mgg, Mgl, Mll, ggq, glq


def effective_sensitivities(P: SegmentProblem, sens: Sensitivities, G: FloatArray) -> FloatingArray:
    """Sensitivities to the global parameters with each segment's local directions projected
    out, S̃ = Jg − Jl Mll⁻¹Mlg: (S, L, q, Kg) (segment-major, for the per-record views), zero
    where masked."""
    proj: FloatArray = np.einsum("lsaj,sjk->lsak", sens.Jl, G, optimize=True)
    out: FloatingArray = np.swapaxes((sens.Jg - proj * P.m[:, :, None, None]), 0, 1)
    return out
