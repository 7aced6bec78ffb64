"""Reference simulator of revolution means for the identified linear model (tests, benchmarks).

The sysid stage's shipped model describes *revolution means* with *differenced* noise on the
states measured from the two ends of each revolution (u, w, Ω) and white noise on the
per-revolution harmonic fits (β0, β1c). This module simulates exactly that, independently of
the sysid engine: the mean of the state over each interval, exact by the matrix exponential
of the augmented system [[A, B, 0], [I, 0, 0], [0, 0, 0]] (Van Loan, "Computing integrals
involving the matrix exponential", IEEE Trans. Autom. Control 23(3), 1978), stepped interval
by interval in a plain loop (a reference, not the engine), and a trim-like table with the
pipeline's noise levels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from samara_cli.table import Table

FloatArray = npt.NDArray[np.float64]

#: one revolution at 10 Hz, s
DT_S = 0.1
#: noise standard deviation per revolution of u (m/s), w (m/s), Ω (rad/s), β0 (rad), β1c (rad),
#: as in the sample logs
NOISE_LEVELS: FloatArray = np.array([1.0e-3, 2.2e-3, 1.07e-2, 3.1e-4, 7.0e-4])
#: which states carry differenced noise (measured from the two ends of each revolution)
DIFFERENCED: npt.NDArray[np.bool_] = np.array([True, True, True, False, False])
#: the states of the default model, in its order
STATES = ("u", "w", "omega", "beta0", "beta1c")


def averaged_record(A: npt.ArrayLike, B: npt.ArrayLike, levels: npt.ArrayLike, *,
                    feedback: npt.ArrayLike | None = None, dt: float = DT_S,
                    x0: npt.ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Revolution means of ``ẋ = A x + B u`` with the input constant over each interval.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix, 1/s.
    B : (n,) array_like
        Input column (one input), state units per rad per s.
    levels : (N,) array_like
        Commanded input on interval k, rad.
    feedback : (n,) array_like, optional
        A stabilising loop: the applied input on interval k is ``levels[k] - feedback @ x_k``
        with ``x_k`` the state at the interval's start.
    dt : float
        Interval length, s.
    x0 : (n,) array_like, optional
        Initial state (zero by default).

    Returns
    -------
    u : (N,) ndarray
        Applied input per interval, rad.
    means : (N, n) ndarray
        Mean of the state over each interval, exact to rounding.
    """
    from scipy.linalg import expm

    A_ = np.asarray(A, dtype=np.float64)
    B_ = np.asarray(B, dtype=np.float64).reshape(-1)
    n = A_.shape[0]
    M = np.zeros((2 * n + 1, 2 * n + 1))
    M[:n, :n], M[:n, 2 * n] = A_, B_
    M[n:2 * n, :n] = np.eye(n)
    E = expm(M * dt)
    Phi, G, Psi, H = E[:n, :n], E[:n, 2 * n], E[n:2 * n, :n] / dt, E[n:2 * n, 2 * n] / dt
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=np.float64).copy()
    K = None if feedback is None else np.asarray(feedback, dtype=np.float64)
    lev = np.asarray(levels, dtype=np.float64)
    N = len(lev)
    u, means = np.empty(N), np.empty((N, n))
    for k in range(N):      # over intervals (a reference simulator, not the engine)
        u[k] = lev[k] - (float(K @ x) if K is not None else 0.0)
        means[k] = Psi @ x + H * u[k]
        x = Phi @ x + G * u[k]
    return u, means


def averaged_table(u: FloatArray, means: FloatArray, rng: np.random.Generator, dt: float = DT_S,
                   scale: float = 1.0, turn_angle: float = 0.0) -> Table:
    """A trim-like table of revolution means with the pipeline's noise.

    Differenced noise (half the variance from each end of the revolution) on u, w, Ω; white
    noise on β0, β1c; standard deviations ``NOISE_LEVELS * scale``. Columns ``t``, ``t_start``,
    ``t_end``, ``period`` (s), ``psi_cg_dot``, ``omega`` (the turn and spin rates, rad/s: the
    chord's turn per revolution is |psi_cg_dot| 2π/omega), ``d_theta0`` (rad) and ``d_<state>``
    for the five states of :data:`STATES`.

    ``turn_angle`` α (rad per revolution, the chord's heading change): u is then measured as
    a chord speed in a turn, its error ``ê_i·(e(i+1) − e(i))`` with the end-point error e
    isotropic in the horizontal plane and ê_i turning by α per revolution, i.e.
    ``cos α a(i+1) − a(i) + sin α c(i+1)`` from along- and cross-track parts a, c (written here
    directly, not through :mod:`samara_cli.sysid.noise_model`'s moving average); the
    cross-track draws come after every other draw, so α = 0 gives the same table as before.
    """
    from samara_cli.table import Table

    N = len(u)
    sig = NOISE_LEVELS * scale
    e = rng.normal(size=(N + 1, 5)) * sig / np.sqrt(2.0)
    z = means + np.where(DIFFERENCED, np.diff(e, axis=0), rng.normal(size=(N, 5)) * sig)
    if turn_angle:
        a = e[:, 0]
        c = rng.normal(size=N + 1) * sig[0] / np.sqrt(2.0)
        z[:, 0] = means[:, 0] + np.cos(turn_angle) * a[1:] - a[:-1] + np.sin(turn_angle) * c[1:]
    cols: dict[str, np.ndarray] = {"t": (np.arange(N) + 0.5) * dt, "t_start": np.arange(N) * dt,
                                   "t_end": np.arange(1, N + 1) * dt, "period": np.full(N, dt),
                                   "psi_cg_dot": np.full(N, turn_angle / dt), "omega": np.full(N, 2.0 * np.pi / dt),
                                   "d_theta0": u}
    for i, s in enumerate(STATES):
        cols[f"d_{s}"] = z[:, i]
    return Table(cols)
