"""Body orientation of the simulated wing and small vectorised geometry helpers.

Conventions (DESIGN.md §4): inertial z up; body x = span root→tip, y = chordwise toward the
leading edge, z = x × y; ψ_w = atan2(e_s,y, e_s,x) CCW from above; β = asin(e_s,z).
"""

from __future__ import annotations

import numpy as np


def body_rotation(psi_w: np.ndarray, beta: np.ndarray, feather: np.ndarray, spin_sign: int) -> np.ndarray:
    """Body→inertial rotation matrices from span azimuth, flap and feathering.

    The span is e_s = [cos β cos ψ_w, cos β sin ψ_w, sin β]. The chord (body y, toward the
    leading edge) is the direction of the tip's motion, s·h with h = [−sin ψ_w, cos ψ_w, 0]
    and s = +1 (CCW spin) or −1 (CW), rotated about the span by the feathering angle θ_f so
    that the leading edge goes up for θ_f > 0: e_c = cos θ_f · s·h + sin θ_f · e_u, with
    e_u = [−sin β cos ψ_w, −sin β sin ψ_w, cos β] (up, perpendicular to the span).
    Body z = e_s × e_c (up for a CCW wing, down for a CW wing at zero feathering).

    Parameters
    ----------
    psi_w, beta, feather : ndarray, shape (n,)
        Span azimuth (rad, CCW from above), flap angle (rad, tip up +), feathering (rad, LE up +).
    spin_sign : {+1, -1}

    Returns
    -------
    R : ndarray, shape (n, 3, 3)
        Columns are the body x, y, z axes in inertial coordinates.
    """
    cp, sp = np.cos(psi_w), np.sin(psi_w)
    cb, sb = np.cos(beta), np.sin(beta)
    cf, sf = np.cos(feather), np.sin(feather)
    n = psi_w.shape[0]
    R = np.empty((3, 3, n)).transpose(2, 0, 1)   # shape (n, 3, 3); R[:, i, j] contiguous
    ex, ey, ez = cb * cp, cb * sp, sb
    cx = -spin_sign * cf * sp - sf * sb * cp
    cy = spin_sign * cf * cp - sf * sb * sp
    cz = sf * cb
    R[:, 0, 0], R[:, 1, 0], R[:, 2, 0] = ex, ey, ez
    R[:, 0, 1], R[:, 1, 1], R[:, 2, 1] = cx, cy, cz
    R[:, 0, 2] = ey * cz - ez * cy
    R[:, 1, 2] = ez * cx - ex * cz
    R[:, 2, 2] = ex * cy - ey * cx
    return R


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (vectorised Shepperd).

    Parameters
    ----------
    R : ndarray, shape (n, 3, 3)

    Returns
    -------
    q : ndarray, shape (n, 4)
    """
    n = R.shape[0]
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((n, 4))
    # case 0: w largest
    m = k == 0
    s = np.sqrt(1.0 + tr[m]) * 2
    q[m] = np.stack([0.25 * s, (R[m, 2, 1] - R[m, 1, 2]) / s, (R[m, 0, 2] - R[m, 2, 0]) / s,
                     (R[m, 1, 0] - R[m, 0, 1]) / s], axis=1)
    m = k == 1
    s = np.sqrt(1.0 + R[m, 0, 0] - R[m, 1, 1] - R[m, 2, 2]) * 2
    q[m] = np.stack([(R[m, 2, 1] - R[m, 1, 2]) / s, 0.25 * s, (R[m, 0, 1] + R[m, 1, 0]) / s,
                     (R[m, 0, 2] + R[m, 2, 0]) / s], axis=1)
    m = k == 2
    s = np.sqrt(1.0 + R[m, 1, 1] - R[m, 0, 0] - R[m, 2, 2]) * 2
    q[m] = np.stack([(R[m, 0, 2] - R[m, 2, 0]) / s, (R[m, 0, 1] + R[m, 1, 0]) / s, 0.25 * s,
                     (R[m, 1, 2] + R[m, 2, 1]) / s], axis=1)
    m = k == 3
    s = np.sqrt(1.0 + R[m, 2, 2] - R[m, 0, 0] - R[m, 1, 1]) * 2
    q[m] = np.stack([(R[m, 1, 0] - R[m, 0, 1]) / s, (R[m, 0, 2] + R[m, 2, 0]) / s,
                     (R[m, 1, 2] + R[m, 2, 1]) / s, 0.25 * s], axis=1)
    q[q[:, 0] < 0] *= -1.0
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def hermite(y0, y1, d0, d1, tau, h):
    """Cubic Hermite interpolation on [0, h] from end values and end derivatives.

    All arguments broadcast; ``tau`` in [0, h]. Error O(h⁴ · y'''').
    """
    s = tau / h
    s2 = s * s
    s3 = s2 * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)
