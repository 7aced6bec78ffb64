"""Analysis of an identified linear model: modes, transmission zeros, responses, fit metrics.

- Modes: eigenvalues λ of A with damping ζ = −Re λ/|λ| and natural frequency ωₙ = |λ|
  (rad/s); time to double (unstable) or half (stable) amplitude ln 2/|Re λ|.
- Transmission zeros of each single-input single-output channel (input j -> output i): the
  finite generalized eigenvalues of the Rosenbrock pencil ([[A, bⱼ], [cᵢ, dᵢⱼ]], diag(I, 0)),
  i.e. the zeros of cᵢ(sI − A)⁻¹bⱼ + dᵢⱼ (``scipy.linalg.eigvals``), with a right-half-plane
  flag (a non-minimum-phase channel: the step response starts the wrong way, as the note
  reports for heave).
- Step and impulse responses by exact zero-order-hold discretisation.
- Fit metrics: R² = 1 − Σe²/Σ(z − z̄)², NRMSE = RMS(e)/(max z − min z), and Theil's
  inequality coefficient TIC = RMS(e)/(RMS(z) + RMS(ẑ)) (0 perfect, 1 no fit).

References
----------
Emami-Naeini, A. and Van Dooren, P., "Computation of zeros of linear multivariable systems",
Automatica 18(4), 1982.
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.1 (R²), §12
(Theil's inequality coefficient, model validation).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.result import Channel, Fit, Mode, Responses, Zero
from samara_cli.sysid.statespace import simulate

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: a real part within this of zero is neutral (an integrator), neither stable nor unstable
NEUTRAL_TOL = 1e-12


def modes(A: npt.ArrayLike) -> tuple[Mode, ...]:
    """Eigenvalues of A with damping, natural frequency and doubling/halving time, sorted by
    real part then imaginary part (:class:`~samara_cli.sysid.result.Mode`)."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    lam = lam[np.lexsort((lam.imag, lam.real))]
    out = []
    for z in lam:
        wn = float(abs(z))
        re = float(z.real)
        stability = "unstable" if re > NEUTRAL_TOL else "stable" if re < -NEUTRAL_TOL else "neutral"
        out.append(Mode(re=re, im=float(z.imag), natural_frequency_rad_s=wn,
                        damping=float(-re / wn) if wn > 0 else None, stable=stability == "stable",
                        stability=stability,
                        time_to_double_s=float(np.log(2.0) / re) if re > NEUTRAL_TOL else None,
                        time_to_half_s=float(np.log(2.0) / -re) if re < -NEUTRAL_TOL else None))
    return tuple(out)


def markov_parameters(A: FloatArray, b: npt.ArrayLike, c: npt.ArrayLike, d: float,
                      count: int | None = None) -> FloatArray:
    """d, cb, cAb, ... (the first ``count`` = n + 1 Markov parameters of a SISO channel)."""
    n = A.shape[0]
    count = n + 1 if count is None else count
    out, v = [float(d)], np.asarray(b, dtype=float)
    for _ in range(count - 1):
        out.append(float(c @ v))
        v = A @ v
    return np.array(out)


def transmission_zeros(A: npt.ArrayLike, b: npt.ArrayLike, c: npt.ArrayLike, d: float = 0.0) -> ComplexArray:
    """Finite zeros of the SISO channel c(sI − A)⁻¹b + d.

    Parameters
    ----------
    A : ndarray (n, n)
    b : ndarray (n,)
    c : ndarray (n,)
    d : float

    Returns
    -------
    ndarray of complex, sorted by real part (empty if none; NaN-free). A transfer function
    that is identically zero has no zeros defined: raises ValueError.

    Notes
    -----
    The finite generalised eigenvalues of the system pencil [[A − sI, b], [c, d]] (the
    invariant zeros, those at an uncontrollable or unobservable mode included), by the SISO
    case of Emami-Naeini & Van Dooren's orthogonal reduction: while the feedthrough d is
    zero, a Householder reflection H with H b = β e_n makes the last state the only one the
    input drives; deleting the input's column and that state's row leaves the pencil of the
    system (H A H)₁₁, input (H A H)₁₂, output (c H)₁, feedthrough (c H)ₙ, with the same
    finite zeros and one fewer at infinity. Once d ≠ 0 the zeros are the eigenvalues of
    A − b c / d. b and c are scaled to a largest entry of 1 first (the zeros do not depend
    on their scale; the norm of a b of 1e-160 underflows), d with them. The given d is zero only when it is
    exactly zero, a reduced one when it is below rounding (64 n ε of its c); zeros beyond
    1e8 (‖A‖ + 1) are dropped as at infinity, as the filter of the QZ form this replaces had
    them. A feedthrough far below ‖b‖‖c‖ leaves an absolute error of ~ε‖b‖‖c‖/|d| on the
    finite zeros (the QZ form's is ~ε); d = 0 exactly, as in models without a D term, is
    reduced exactly. NumPy only: ``scipy.linalg``'s import (0.2–0.3 s here) was the only SciPy of
    ``samara sysid``. Checked against SciPy's QZ (``scipy.linalg.eigvals`` of the pencil) and
    ``scipy.signal.ss2zpk`` in the tests.

    References
    ----------
    Emami-Naeini, A. and Van Dooren, P., "Computation of zeros of linear multivariable
    systems", Automatica 18(4), 415–430, 1982.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    b = np.asarray(b, dtype=float).reshape(n)
    c = np.asarray(c, dtype=float).reshape(n)
    mk = markov_parameters(A, b, c, float(d))
    scale = np.linalg.norm(A) + 1.0
    ref = np.linalg.norm(b) * np.linalg.norm(c) * scale ** np.arange(n) + 1e-300
    if d == 0 and np.all(np.abs(mk[1:]) <= 1e-12 * ref):
        raise ValueError("the transfer function is identically zero")
    nb0, nc0 = float(np.max(np.abs(b), initial=0.0)), float(np.max(np.abs(c), initial=0.0))
    nb0, nc0 = nb0 if nb0 > 0 else 1.0, nc0 if nc0 > 0 else 1.0        # (max-abs: a norm can underflow)
    Ak, bk, ck, dk = A, b / nb0, c / nc0, float(d) / (nb0 * nc0)
    z: ComplexArray = np.zeros(0, dtype=np.complex128)
    while True:
        if dk != 0.0:
            if len(Ak):
                z = np.linalg.eigvals(Ak - np.outer(bk, ck) / dk).astype(np.complex128)
            break
        nb = float(np.linalg.norm(bk))
        if not len(Ak) or nb == 0.0:
            break
        v = bk / nb
        v[-1] += np.copysign(1.0, v[-1])
        H = np.eye(len(Ak)) - (2.0 / float(v @ v)) * np.outer(v, v)   # H bk = −sign(bkₙ)‖bk‖ eₙ
        Ah, ch = H @ Ak @ H, ck @ H
        Ak, bk, ck, dk = Ah[:-1, :-1], Ah[:-1, -1], ch[:-1], float(ch[-1])
        if abs(dk) <= 64 * len(Ah) * np.finfo(float).eps * float(np.linalg.norm(ch)):
            dk = 0.0                     # (rounding of a zero feedthrough: one more zero at infinity)
    z = z[np.isfinite(z)]
    z = z[np.abs(z) < 1e8 * scale]
    return np.asarray(z[np.lexsort((z.imag, z.real))], dtype=np.complex128)


def zeros_per_output(A: npt.ArrayLike, B: FloatArray, C: FloatArray, D: FloatArray, outputs: Sequence[str],
                     inputs: Sequence[str]) -> dict[str, dict[str, Channel]]:
    """Transmission zeros of every input -> output channel, with right-half-plane flags.

    Returns
    -------
    dict
        ``{output: {input: Channel}}``; ``Zero.cancels_pole`` marks a zero at an eigenvalue of
        A (an uncontrollable or unobservable mode of the channel, e.g. the integrators of
        Eq. 25); ``Channel.non_minimum_phase`` counts right-half-plane zeros that do not
        cancel a pole. A channel with no transmission (identically zero) has ``zeros`` None.
    """
    A = np.asarray(A, dtype=float)
    out: dict[str, dict[str, Channel]] = {}
    for i, oname in enumerate(outputs):
        out[oname] = {}
        for j, iname in enumerate(inputs):
            try:
                z = transmission_zeros(A, B[:, j], C[i], float(D[i, j]))
            except ValueError:
                out[oname][iname] = Channel(zeros=None, non_minimum_phase=False, dc_gain=0.0,
                                            note="no transmission (identically zero)")
                continue
            tol = 1e-9 * (np.linalg.norm(A) + 1.0)
            lam = np.linalg.eigvals(A)
            ctol = 1e-6 * (np.linalg.norm(A) + 1.0)
            zs = tuple(Zero(re=float(x.real), im=float(x.imag), rhp=bool(x.real > tol),
                            cancels_pole=bool(len(lam) and np.min(np.abs(lam - x)) < ctol)) for x in z)
            gain: float | None
            try:
                gain = float(C[i] @ np.linalg.solve(-A, B[:, j]) + D[i, j])
                if not np.isfinite(gain) or np.linalg.cond(A) > 1e12:
                    gain = None
            except np.linalg.LinAlgError:
                gain = None
            out[oname][iname] = Channel(zeros=zs, non_minimum_phase=any(x.non_minimum_phase for x in zs),
                                        dc_gain=gain)
    return out


def responses(A: npt.ArrayLike, B: npt.ArrayLike, C: npt.ArrayLike, D: npt.ArrayLike, horizon_s: float,
              points: int = 201, outputs: Sequence[str] | None = None,
              inputs: Sequence[str] | None = None) -> Responses:
    """Unit step and unit impulse responses of every output to every input
    (``step[input][output]``; the impulse response is C e^{At} b, nothing for D; None where an
    unstable model overflows)."""
    A2, B2, C2, D2 = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n, m = B2.shape
    t = np.linspace(0.0, horizon_s, points)
    dt = float(t[1] - t[0])
    outs = list(outputs) if outputs else [f"y{i}" for i in range(C2.shape[0])]
    ins = list(inputs) if inputs else [f"u{j}" for j in range(m)]
    step: dict[str, dict[str, tuple[float | None, ...]]] = {}
    impulse: dict[str, dict[str, tuple[float | None, ...]]] = {}
    for j, iname in enumerate(ins):
        u = np.zeros((points, m))
        u[:, j] = 1.0
        with np.errstate(over="ignore", invalid="ignore"):    # an unstable model may overflow: None
            _, ys = simulate(A2, B2, C2, D2, dt, u)
            xi, _ = simulate(A2, B2, C2, D2, dt, np.zeros((points, m)), x0=B2[:, j])
            yi = xi @ C2.T
            step[iname] = {o: tuple(float(v) if np.isfinite(v) else None for v in ys[:, i]) for i, o in enumerate(outs)}
            impulse[iname] = {o: tuple(float(v) if np.isfinite(v) else None for v in yi[:, i]) for i, o in enumerate(outs)}
    return Responses(t_s=tuple(float(x) for x in t), step=step, impulse=impulse)


def fit_metrics(z: npt.ArrayLike, zhat: npt.ArrayLike) -> Fit:
    """R², NRMSE (by range) and Theil's inequality coefficient of a model output.

    Parameters
    ----------
    z : ndarray (N,)
        Measured.
    zhat : ndarray (N,)
        Model.
    """
    z = np.asarray(z, dtype=float)
    zhat = np.asarray(zhat, dtype=float)
    e = z - zhat
    rms_e = float(np.sqrt(np.mean(e**2)))
    sst = float(np.sum((z - z.mean()) ** 2))
    rng = float(np.ptp(z))
    den = float(np.sqrt(np.mean(z**2)) + np.sqrt(np.mean(zhat**2)))
    return Fit(r2=1.0 - float(e @ e) / sst if sst > 0 else None,
               nrmse=rms_e / rng if rng > 0 else None,
               theil=rms_e / den if den > 0 else None,
               rms_error=rms_e, n=int(len(z)))


def unavailable_fit(n: int, note: str) -> Fit:
    """The fit of a model that cannot be simulated over the data."""
    return Fit(r2=None, nrmse=None, theil=None, rms_error=None, n=int(n), note=note)
