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


def sign_continuous_soa(qs: np.ndarray, valid: np.ndarray | None = None) -> None:
    """:func:`sign_continuous` in place on quaternions stored as rows, shape (4, n)."""
    ok = np.isfinite(qs[0])
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    if ok.all():
        if qs.shape[1]:
            chain_signs(qs, None)
        return
    idx = np.flatnonzero(ok)
    if idx.size:
        qv = qs[:, idx]
        chain_signs(qv, None)
        qs[:, idx] = qv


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

