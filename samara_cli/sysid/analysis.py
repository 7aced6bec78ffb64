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

import numpy as np

from samara_cli.sysid.statespace import simulate


def modes(A: np.ndarray) -> list[dict]:
    """Eigenvalues of A with damping, natural frequency and doubling/halving time.

    Returns
    -------
    list of dict
        ``{"re", "im", "natural_frequency_rad_s", "damping", "stable", "time_to_double_s" or
        "time_to_half_s"}``, sorted by real part then imaginary part.
    """
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    lam = lam[np.lexsort((lam.imag, lam.real))]
    out = []
    for z in lam:
        wn = float(abs(z))
        d = {"re": float(z.real), "im": float(z.imag), "natural_frequency_rad_s": wn,
             "damping": float(-z.real / wn) if wn > 0 else None, "stable": bool(z.real < 0)}
        if z.real > 1e-12:
            d["time_to_double_s"] = float(np.log(2.0) / z.real)
        elif z.real < -1e-12:
            d["time_to_half_s"] = float(np.log(2.0) / -z.real)
        out.append(d)
    return out


def markov_parameters(A, b, c, d, count: int | None = None) -> np.ndarray:
    """d, cb, cAb, ... (the first ``count`` = n + 1 Markov parameters of a SISO channel)."""
    n = A.shape[0]
    count = n + 1 if count is None else count
    out, v = [float(d)], np.asarray(b, dtype=float)
    for _ in range(count - 1):
        out.append(float(c @ v))
        v = A @ v
    return np.array(out)


def transmission_zeros(A, b, c, d=0.0) -> np.ndarray:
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
    """
    from scipy.linalg import eigvals

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    b = np.asarray(b, dtype=float).reshape(n)
    c = np.asarray(c, dtype=float).reshape(n)
    mk = markov_parameters(A, b, c, d)
    scale = np.linalg.norm(A) + 1.0
    ref = np.linalg.norm(b) * np.linalg.norm(c) * scale ** np.arange(n) + 1e-300
    if d == 0 and np.all(np.abs(mk[1:]) <= 1e-12 * ref):
        raise ValueError("the transfer function is identically zero")
    P = np.zeros((n + 1, n + 1))
    P[:n, :n], P[:n, n], P[n, :n], P[n, n] = A, b, c, d
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    z = eigvals(P, E)
    z = z[np.isfinite(z)]
    z = z[np.abs(z) < 1e8 * scale]
    return z[np.lexsort((z.imag, z.real))]


def zeros_per_output(A, B, C, D, outputs, inputs) -> dict:
    """Transmission zeros of every input -> output channel, with right-half-plane flags.

    Returns
    -------
    dict
        ``{"<output>": {"<input>": {"zeros": [{"re", "im", "rhp", "cancels_pole"}],
        "non_minimum_phase": bool, "dc_gain": float or None}}}``; ``cancels_pole`` marks a zero
        at an eigenvalue of A (an uncontrollable or unobservable mode of the channel, e.g. the
        integrators of Eq. 25); ``non_minimum_phase`` counts right-half-plane zeros that do not
        cancel a pole. A channel with no transmission (identically zero) has ``"zeros": None``.
    """
    A = np.asarray(A, dtype=float)
    out: dict = {}
    for i, oname in enumerate(outputs):
        out[oname] = {}
        for j, iname in enumerate(inputs):
            try:
                z = transmission_zeros(A, B[:, j], C[i], D[i, j])
            except ValueError:
                out[oname][iname] = {"zeros": None, "non_minimum_phase": False, "dc_gain": 0.0,
                                     "note": "no transmission (identically zero)"}
                continue
            tol = 1e-9 * (np.linalg.norm(A) + 1.0)
            lam = np.linalg.eigvals(A)
            ctol = 1e-6 * (np.linalg.norm(A) + 1.0)
            zs = [{"re": float(x.real), "im": float(x.imag), "rhp": bool(x.real > tol),
                   "cancels_pole": bool(len(lam) and np.min(np.abs(lam - x)) < ctol)} for x in z]
            try:
                gain = float(C[i] @ np.linalg.solve(-A, B[:, j]) + D[i, j])
                if not np.isfinite(gain) or np.linalg.cond(A) > 1e12:
                    gain = None
            except np.linalg.LinAlgError:
                gain = None
            out[oname][iname] = {"zeros": zs, "non_minimum_phase": any(x["rhp"] and not x["cancels_pole"] for x in zs),
                                 "dc_gain": gain}
    return out


def responses(A, B, C, D, horizon_s: float, points: int = 201, outputs=None, inputs=None) -> dict:
    """Unit step and unit impulse responses of every output to every input.

    Returns
    -------
    dict
        ``{"t_s": [...], "step": {input: {output: [...]}}, "impulse": {input: {output: [...]}}}``.
        The impulse response is C e^{At} b (plus nothing for D).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n, m = B.shape
    t = np.linspace(0.0, horizon_s, points)
    dt = t[1] - t[0]
    outputs = outputs or [f"y{i}" for i in range(C.shape[0])]
    inputs = inputs or [f"u{j}" for j in range(m)]
    res = {"t_s": t.tolist(), "step": {}, "impulse": {}}
    for j, iname in enumerate(inputs):
        u = np.zeros((points, m))
        u[:, j] = 1.0
        with np.errstate(over="ignore", invalid="ignore"):    # an unstable model may overflow: None
            _, ys = simulate(A, B, C, D, dt, u)
            xi, _ = simulate(A, B, C, D, dt, np.zeros((points, m)), x0=B[:, j])
            yi = xi @ C.T
            res["step"][iname] = {o: [float(v) if np.isfinite(v) else None for v in ys[:, i]] for i, o in enumerate(outputs)}
            res["impulse"][iname] = {o: [float(v) if np.isfinite(v) else None for v in yi[:, i]] for i, o in enumerate(outputs)}
    return res


def fit_metrics(z: np.ndarray, zhat: np.ndarray) -> dict:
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
    return {"r2": 1.0 - float(e @ e) / sst if sst > 0 else None,
            "nrmse": rms_e / rng if rng > 0 else None,
            "theil": rms_e / den if den > 0 else None,
            "rms_error": rms_e, "n": int(len(z))}
