"""Unit-quaternion helpers shared by the stages: (w, x, y, z) order, body -> inertial.

Vectorised over frames; no Python loop over a log.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions (normalised here).

    Parameters
    ----------
    q : array_like, shape (..., 4)
        (w, x, y, z).

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    RT = matrix_t_soa(np.moveaxis(q, -1, 0).reshape(4, -1))
    return np.moveaxis(RT, -1, 0).swapaxes(-1, -2).reshape(q.shape[:-1] + (3, 3))


def sign_continuous(q: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Flip quaternion signs so that consecutive valid frames have a non-negative dot product.

    The first valid frame gets ``w >= 0``; frame ``k`` is flipped when the number of negative dot
    products along the chain of valid frames up to ``k`` is odd (a cumulative parity, no loop).
    Other frames are left as they are.

    Parameters
    ----------
    q : array_like, shape (n, 4)
    valid : array_like of bool, shape (n,), optional
        Frames to chain; default: frames with a finite quaternion.

    Returns
    -------
    ndarray, shape (n, 4)
        A new array (the transposed view of a contiguous (4, n) array).
    """
    qs = np.array(np.asarray(q, dtype=np.float64).T, order="C")
    sign_continuous_soa(qs, valid)
    return qs.T


#: frames per block of :func:`sign_continuous_soa` (its temporaries stay in cache)
CHAIN_BLOCK = 1 << 16


def sign_continuous_soa(qs: np.ndarray, valid: np.ndarray | None = None) -> None:
    """:func:`sign_continuous` in place on quaternions stored as rows, shape (4, n).

    In place, block by block (:data:`CHAIN_BLOCK` frames), without gathering the valid frames:
    each dot product is that of a valid frame with the valid frame before it, summed w, x, y, z
    in turn on the unflipped values, and the parity is carried from block to block -- the same
    decisions, so the same bits, as the chain of the valid frames gathered at once.
    """
    ok = np.isfinite(qs[0])
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    n = qs.shape[1]
    prev: np.ndarray | None = None      # the last valid frame so far, unflipped
    parity = False                      # whether it was flipped
    for s in range(0, n, CHAIN_BLOCK):
        e = min(s + CHAIN_BLOCK, n)
        okc = ok[s:e]
        sel = np.flatnonzero(okc)
        if sel.size == 0:
            continue
        q = qs[:, s:e]
        neg = np.zeros(e - s, dtype=np.int8)
        if e - s > 1:
            dot = q[0, 1:] * q[0, :-1]
            for i in range(1, 4):
                dot += q[i, 1:] * q[i, :-1]
            np.less(dot, 0.0, out=neg[1:], where=okc[1:] & okc[:-1])
        jump = np.flatnonzero(np.diff(sel) > 1)
        if jump.size:                    # a valid frame after invalid ones: the last valid before
            a, b = sel[jump], sel[jump + 1]
            d = q[0, b] * q[0, a]
            for i in range(1, 4):
                d += q[i, b] * q[i, a]
            neg[b] = d < 0.0
        first = int(sel[0])
        if prev is None:
            neg[first] = q[0, first] < 0
        else:
            d0 = q[0, first] * prev[0]
            for i in range(1, 4):
                d0 += q[i, first] * prev[i]
            neg[first] = (d0 < 0.0) != parity
        last = int(sel[-1])
        prev = q[:, last].copy()
        flip = np.bitwise_xor.accumulate(neg).view(bool)
        parity = bool(flip[last])
        flip &= okc
        if flip.any():
            np.negative(q, out=q, where=flip)


def chain_signs(qv: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
    """Flip (4, k) quaternions in place to be sign-continuous after ``prev``; return the last.

    Parameters
    ----------
    qv : ndarray, shape (4, k), k >= 1
        Quaternions as rows (w, x, y, z), all finite; changed in place.
    prev : ndarray, shape (4,), or None
        The quaternion just before ``qv[:, 0]`` (None: the first gets ``w >= 0``).

    Returns
    -------
    ndarray, shape (4,)
        A copy of the last quaternion after flipping (``prev`` of the next block).
    """
    k = qv.shape[1]
    neg = np.empty(k, dtype=np.int8)
    neg[0] = (qv[0, 0] < 0) if prev is None else (qv[:, 0] @ prev < 0)
    if k > 1:
        dot = qv[0, 1:] * qv[0, :-1]
        for i in range(1, 4):
            dot += qv[i, 1:] * qv[i, :-1]
        np.less(dot, 0.0, out=neg[1:])
    flip = np.bitwise_xor.accumulate(neg).view(bool)
    if flip.any():
        qv *= 1.0 - 2.0 * flip
    return qv[:, -1].copy()


def matrix_t_soa(q: np.ndarray) -> np.ndarray:
    """Transposed rotation matrices of unit quaternions stored as rows.

    Parameters
    ----------
    q : ndarray, shape (4, ...)
        Unit quaternions (w, x, y, z) along the first axis (not normalised here).

    Returns
    -------
    RT : ndarray, shape (3, 3, ...)
        ``RT[b, a] = R[a, b]``, R body -> inertial.
    """
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    RT = np.empty((3, 3) + w.shape)
    RT[0, 0] = 1 - 2 * (yy + zz)
    RT[1, 0] = 2 * (xy - wz)
    RT[2, 0] = 2 * (xz + wy)
    RT[0, 1] = 2 * (xy + wz)
    RT[1, 1] = 1 - 2 * (xx + zz)
    RT[2, 1] = 2 * (yz - wx)
    RT[0, 2] = 2 * (xz - wy)
    RT[1, 2] = 2 * (yz + wx)
    RT[2, 2] = 1 - 2 * (xx + yy)
    return RT

