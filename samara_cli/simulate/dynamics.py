"""The linear perturbation model of the simulator and its exact, vectorised integration.

States of Eq. 25 (Table 2 units): ``x = [u (m/s), w (m/s), Ω (rad/s), β0 (rad), β1c (rad)]``,
input ``θ0`` (rad). The simulator augments them with the turn-lag state and the integrals it
needs for the wing azimuth, heading and height, so that everything linear is integrated exactly:

====  ==========  =====================================================
index  name        meaning
====  ==========  =====================================================
0      du          forward-speed perturbation, m/s
1      dw          heave perturbation (w = -climb rate), m/s
2      dOmega      rotation-rate perturbation, rad/s
3      dbeta0      coning perturbation, rad
4      dbeta1c     TPP pitch perturbation, rad
5      f           dθ0 through the first-order turn lag, rad
6      I_u         ∫ du dt, m
7      I_f         ∫ f dt, rad s
8      I_Omega     ∫ dΩ dt, rad
9      I_w         ∫ dw dt, m
====  ==========  =====================================================

Integration: zero-order hold of the input on a uniform grid, exact discretisation by one
matrix exponential of the augmented ``[[A, B], [0, 0]]`` (Van Loan), and a blocked linear
recursion (:func:`lti_recursion`) whose Python loop runs once per block of ``block`` steps,
not once per sample.

References
----------
.. [1] C. Van Loan, "Computing integrals involving the matrix exponential",
   IEEE Trans. Automatic Control 23(3), 1978.
"""

from __future__ import annotations

import numpy as np

#: state names of Eq. 25, in order
STATE_NAMES = ("u", "w", "omega", "beta0", "beta1c")
INPUT_NAMES = ("theta0",)
N_AUG = 10

#: Table 2, output-error column (Ω in rad/s, angles in rad).
TABLE2_OE = {
    "X_u": 0.8978, "X_w": 1.6108, "X_theta0": 114.35,
    "Z_Omega": 0.2237, "Z_beta0": -17.695, "Z_theta0": 38.942,
    "Omega_Omega": -2.2649, "Omega_beta0": 1231.1,
    "beta0_Omega": -0.0063, "beta0_theta0": -2.3455,
    "beta1c_u": 0.5628, "beta1c_Omega": 0.0872, "beta1c_beta0": -22.543,
}
#: Table 2, equation-error column.
TABLE2_EE = {
    "X_u": 0.4165, "X_w": 3.7378, "X_theta0": -7.9875,
    "Z_Omega": 0.2538, "Z_beta0": -57.323, "Z_theta0": -14.718,
    "Omega_Omega": -1.3358, "Omega_beta0": 1001.5,
    "beta0_Omega": -0.0081, "beta0_theta0": -1.8922,
    "beta1c_u": -0.5881, "beta1c_Omega": -0.1145, "beta1c_beta0": 24.323,
}


def matrices_from_parameters(p: dict) -> tuple[tuple[tuple[float, ...], ...], tuple[float, ...]]:
    """A (5x5) and B (5,) of Eq. 25 from named derivatives, as nested tuples (hashable)."""
    A = (
        (p["X_u"], p["X_w"], 0.0, 0.0, 0.0),
        (0.0, 0.0, p["Z_Omega"], p["Z_beta0"], 0.0),
        (0.0, 0.0, p["Omega_Omega"], p["Omega_beta0"], 0.0),
        (0.0, 0.0, p["beta0_Omega"], 0.0, 0.0),
        (p["beta1c_u"], 0.0, p["beta1c_Omega"], p["beta1c_beta0"], 0.0),
    )
    B = (p["X_theta0"], p["Z_theta0"], 0.0, p["beta0_theta0"], 0.0)
    return tuple(tuple(float(x) for x in row) for row in A), tuple(float(x) for x in B)


TABLE2_OE_A, TABLE2_OE_B = matrices_from_parameters(TABLE2_OE)
TABLE2_EE_A, TABLE2_EE_B = matrices_from_parameters(TABLE2_EE)


def augmented_system(A: np.ndarray, B: np.ndarray, turn_lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous augmented system (see module docstring) for the state layout above.

    Parameters
    ----------
    A : ndarray, shape (5, 5)
    B : ndarray, shape (5,)
    turn_lag_s : float
        Time constant of the first-order lag from dθ0 to the turn state ``f``, s. With 0 the
        lag state stays 0 and ``I_f`` integrates dθ0 directly (callers then use f = dθ0).

    Returns
    -------
    Ac : ndarray, shape (10, 10)
    Bc : ndarray, shape (10,)
    """
    Ac = np.zeros((N_AUG, N_AUG))
    Bc = np.zeros(N_AUG)
    Ac[:5, :5] = A
    Bc[:5] = B
    if turn_lag_s > 0:
        Ac[5, 5] = -1.0 / turn_lag_s
        Bc[5] = 1.0 / turn_lag_s
        Ac[7, 5] = 1.0
    else:
        Bc[7] = 1.0
    Ac[6, 0] = 1.0
    Ac[8, 2] = 1.0
    Ac[9, 1] = 1.0
    return Ac, Bc


def zoh_transition(Ac: np.ndarray, Bc: np.ndarray, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold transition over each ``tau``: x(τ) = P x(0) + S u.

    Parameters
    ----------
    Ac : ndarray, shape (n, n)
    Bc : ndarray, shape (n,)
    tau_s : array_like, shape (k,)
        Durations, s.

    Returns
    -------
    P : ndarray, shape (k, n, n)
        expm(A τ).
    S : ndarray, shape (k, n)
        ∫₀^τ expm(A s) ds B.
    """
    from scipy.linalg import expm

    n = Ac.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = Ac
    M[:n, n] = Bc
    tau = np.atleast_1d(np.asarray(tau_s, dtype=np.float64))
    E = expm(tau[:, None, None] * M[None])
    return E[:, :n, :n], E[:, :n, n]


def lti_recursion(F: np.ndarray, G: np.ndarray, v: np.ndarray, x0: np.ndarray, block: int = 64) -> np.ndarray:
    """States of x[j+1] = F x[j] + G v[j] for j = 0..J, vectorised by blocks.

    Within a block of ``block`` steps the zero-state response is one matrix product with the
    block's Toeplitz impulse-response matrix; the block start states follow from a loop over
    the J/block blocks.

    Parameters
    ----------
    F : ndarray, shape (n, n)
    G : ndarray, shape (n,)
    v : ndarray, shape (J,)
        Input sequence.
    x0 : ndarray, shape (n,)
    block : int

    Returns
    -------
    x : ndarray, shape (J + 1, n)
        x[0] = x0, ..., x[J].
    """
    n = F.shape[0]
    v = np.asarray(v, dtype=np.float64)
    J = v.shape[0]
    if J == 0:
        return np.asarray(x0, dtype=np.float64)[None].copy()
    L = int(max(1, min(block, J)))
    nb = -(-J // L)
    V = np.zeros(nb * L)
    V[:J] = v
    V = V.reshape(nb, L)
    Pw = np.empty((L + 1, n, n))
    Pw[0] = np.eye(n)
    for m in range(1, L + 1):
        Pw[m] = F @ Pw[m - 1]
    H = Pw[:L] @ G                                  # H[m] = F^m G, (L, n)
    T = np.zeros((L + 1, L, n))                     # T[m, i] = H[m-1-i] for i < m
    for m in range(1, L + 1):
        T[m, :m] = H[m - 1::-1]
    ZS = (V @ T.transpose(1, 0, 2).reshape(L, (L + 1) * n)).reshape(nb, L + 1, n)
    S = np.empty((nb + 1, n))
    S[0] = x0
    FL = Pw[L]
    for b in range(nb):
        S[b + 1] = FL @ S[b] + ZS[b, L]
    X = (S[:nb] @ Pw[:L].transpose(2, 0, 1).reshape(n, L * n)).reshape(nb, L, n) + ZS[:, :L]
    out = np.concatenate([X.reshape(nb * L, n), S[nb:nb + 1]], axis=0)
    return out[: J + 1]


def lqr_gain(F5: np.ndarray, G5: np.ndarray, state_scale: tuple[float, ...], input_scale_rad: float) -> np.ndarray:
    """Discrete LQR state-feedback gain K (θ0 = θ_cmd − K x) for the 5 states of Eq. 25.

    Weights are Bryson's rule: Q = diag(1/state_scale²), R = 1/input_scale².

    Parameters
    ----------
    F5 : ndarray, shape (5, 5)
        Discrete transition over one control period.
    G5 : ndarray, shape (5,)
    state_scale : tuple of 5 floats
        Acceptable excursion of [u (m/s), w (m/s), Ω (rad/s), β0 (rad), β1c (rad)].
    input_scale_rad : float

    Returns
    -------
    K : ndarray, shape (5,)
    """
    from scipy.linalg import solve_discrete_are

    Q = np.diag(1.0 / np.asarray(state_scale, dtype=np.float64) ** 2)
    R = np.array([[1.0 / input_scale_rad**2]])
    Gm = G5.reshape(5, 1)
    P = solve_discrete_are(F5, Gm, Q, R)
    K = np.linalg.solve(R + Gm.T @ P @ Gm, Gm.T @ P @ F5)
    return K.ravel()
