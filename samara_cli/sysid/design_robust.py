"""What the current model's own uncertainty does to a planned flight and to its prediction.

A plan is made on the current model θ̂; the flight flies the true vehicle, which differs from θ̂
by about the model's corrected standard errors. In closed loop the applied input -- what the
flight logs and what every parameter's information scales with -- is u = T(z)·dθ_cmd with
T(z) = 1 − K (zI − F + GK)⁻¹ G, and T can depend steeply on the parameters: an LQR designed on
θ̂ may feed a state back with a gain whose product with B nearly cancels the other terms of K·B
(for the sample flights' model 102 + 142 − 223 = 21 on u, w and β0), and then a fraction of a
standard error of the flap parameters moves the applied input by tens of percent.

This module measures that from what the model file holds (θ̂ and its corrected covariance):

- :func:`model_samples`: parameter sets drawn from N(θ̂, Cov_corrected) (a fixed seed, antithetic
  pairs: the same samples at every run);
- :func:`loop_spread`: over those samples, the spread q90/q10 of |T(e^{jωΔ})| of a loop, the
  worst over a frequency grid (inf when a sample is not stabilised);
- :func:`robust_lqr`: the LQR whose flight the model predicts best -- the simulator's Bryson
  weights with the flap states' scales (β0, β1c) relaxed by 1, 3, 10, 30 or 100, the one of
  least spread (the least relaxed within 2 % of it);
- :func:`prediction_band`: the predicted standard errors of a planned command recomputed on
  every sample (its flight, sensitivities and information at that sample), each with its own
  residual variances R_jj·ν/χ²_ν (:func:`noise_level_draws`: today's R̂ is an estimate with ν
  residual degrees of freedom per output; the posterior of a Gaussian variance under Jeffreys'
  prior), their 10 %, 50 % and 90 % quantiles -- how far the point prediction can move with
  the model's and the residual levels' uncertainty.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §9.3 (an input is
designed on an a priori model, whose errors the design must tolerate).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.design_information import (
    ModelView,
    closed_loop,
    predicted_bounds,
    revolution_inputs,
    zoh_matrices,
)

FloatArray = npt.NDArray[np.float64]

__all__ = ["FLAP_RELAX", "ROBUST_SAMPLES", "PredictionBand", "applied_gain", "loop_spread", "model_samples",
           "noise_level_draws", "prediction_band", "quantiles", "robust_lqr"]

#: relaxations of the flap states' Bryson scales tried by :func:`robust_lqr`
FLAP_RELAX = (1.0, 3.0, 10.0, 30.0, 100.0)
#: parameter sets drawn from the model's covariance (antithetic pairs)
ROBUST_SAMPLES = 32


def lqr_gain(F: npt.ArrayLike, G: npt.ArrayLike, state_scale: Sequence[float], input_scale: float) -> FloatArray:
    """Discrete LQR state feedback K (u = cmd − K x) with Bryson weights Q = diag(1/scale²),
    R = 1/input_scale² -- the simulator's law (:func:`samara_cli.simulate.dynamics.lqr_gain`,
    written again here: sysid does not import the simulator; a test keeps them equal).

    Parameters
    ----------
    F : (n, n)
        Discrete transition over one control period.
    G : (n,)
    state_scale : n floats
        Acceptable excursion of each state (its unit).
    input_scale : float
        Acceptable input, rad.
    """
    from scipy.linalg import solve_discrete_are

    Fm = np.asarray(F, dtype=np.float64)
    Gm = np.asarray(G, dtype=np.float64).reshape(Fm.shape[0], 1)
    Q = np.diag(1.0 / np.asarray(state_scale, dtype=np.float64) ** 2)
    Rm = np.array([[1.0 / input_scale**2]])
    P = solve_discrete_are(Fm, Gm, Q, Rm)
    K: FloatArray = np.linalg.solve(Rm + Gm.T @ P @ Gm, Gm.T @ P @ Fm).ravel()
    return K


def quantiles(x: npt.ArrayLike, q: Sequence[float]) -> FloatArray:
    """Order-statistic quantiles (``inverted_cdf``: a sample value, so a monotone map of the
    samples maps the quantiles)."""
    out: FloatArray = np.quantile(np.asarray(x, dtype=np.float64), np.asarray(q, dtype=np.float64),
                                  method="inverted_cdf")
    return out


def model_samples(view: ModelView, n: int = ROBUST_SAMPLES, seed: int = 0) -> FloatArray:
    """Parameter sets θ̂ ± L z, L L ᵀ = the corrected covariance of the structural parameters
    (negative eigenvalues clipped), z standard normal with a fixed seed, in antithetic pairs.

    Returns
    -------
    ndarray (n, K)
        In ``view.names`` order; all equal to θ̂ when the model file carries no covariance.
    """
    oe = view.result.oe
    assert oe is not None
    names = list(oe.covariance_names)
    C = np.asarray(oe.covariance_corrected, dtype=np.float64)
    K = len(view.names)
    if C.shape != (len(names), len(names)) or any(k not in names for k in view.names):
        return np.tile(view.theta, (n, 1))
    idx = [names.index(k) for k in view.names]
    Cs = C[np.ix_(idx, idx)]
    Cs = np.where(np.isfinite(Cs), 0.5 * (Cs + Cs.T), 0.0)
    w, V = np.linalg.eigh(Cs)
    L = V * np.sqrt(np.clip(w, 0.0, None))
    z = np.random.default_rng(seed).standard_normal((max(n // 2, 1), K))
    Z = np.concatenate([z, -z])[:n]
    out: FloatArray = view.theta[None, :] + Z @ L.T
    return out


def noise_level_draws(nu: float, n: int, q: int, seed: int = 1) -> FloatArray:
    """Factors ν/χ²_ν (n, q) by which a residual variance estimated with ν degrees of freedom
    may differ from the true one (Gaussian residuals, Jeffreys' prior: σ²/σ̂² ~ ν/χ²_ν); all 1
    when ν is infinite."""
    if not math.isfinite(nu):
        return np.ones((n, q))
    out: FloatArray = nu / np.random.default_rng(seed).chisquare(nu, size=(n, q))
    return out


def applied_gain(A: npt.ArrayLike, B: npt.ArrayLike, gain: npt.ArrayLike | None, dt_s: float,
                 f_hz: npt.ArrayLike) -> FloatArray:
    """|T(e^{j2πfΔ})| of the command-to-applied-input transfer of u = cmd − K x held over Δ
    (1 in open loop; inf where the loop is not stable)."""
    f = np.asarray(f_hz, dtype=np.float64)
    if gain is None:
        return np.ones_like(f)
    F, G = zoh_matrices(A, B, dt_s)
    Kv = np.asarray(gain, dtype=np.float64)
    Fc = F - np.outer(G[:, 0], Kv)
    if not np.all(np.isfinite(Fc)) or np.max(np.abs(np.linalg.eigvals(Fc))) >= 1.0:
        return np.full_like(f, np.inf)
    z = np.exp(2j * np.pi * f * dt_s)
    n = Fc.shape[0]
    out = np.empty(f.size)
    for i, zi in enumerate(z):
        out[i] = abs(1.0 - Kv @ np.linalg.solve(zi * np.eye(n) - Fc, G[:, 0]))
    return out


def loop_spread(view: ModelView, gain: npt.ArrayLike | None, samples: FloatArray, dt_s: float,
                f_hz: npt.ArrayLike) -> float:
    """max over f of q90/q10 over the samples of |T(f)| (:func:`applied_gain`); inf when a
    sample's loop is unstable."""
    G = np.array([applied_gain(*view.st.matrices(th)[:2], gain, dt_s, f_hz) for th in samples])
    if not np.all(np.isfinite(G)):
        return math.inf
    q = np.array([quantiles(G[:, j], (0.1, 0.9)) for j in range(G.shape[1])])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(q[:, 0] > 0, q[:, 1] / np.where(q[:, 0] > 0, q[:, 0], 1.0), np.inf)
    return float(np.max(r))


def robust_lqr(view: ModelView, dt_s: float, scale: Sequence[float], input_scale: float,
               relax_states: Sequence[int], samples: FloatArray,
               f_hz: npt.ArrayLike) -> tuple[FloatArray, float, dict[float, float]]:
    """The LQR of least :func:`loop_spread` over relaxations of ``relax_states``' scales.

    Returns
    -------
    K : ndarray (n,)
    relax : float
        The chosen relaxation (the least relaxed within 2 % of the least spread).
    spreads : dict
        Spread per relaxation tried.
    """

    F, G = zoh_matrices(view.A, view.B, dt_s)
    gains: dict[float, FloatArray] = {}
    spreads: dict[float, float] = {}
    for m in FLAP_RELAX:
        sc = [s * (m if i in relax_states else 1.0) for i, s in enumerate(scale)]
        try:
            gains[m] = lqr_gain(F, G[:, 0], sc, input_scale)
        except (np.linalg.LinAlgError, ValueError):
            continue
        spreads[m] = loop_spread(view, gains[m], samples, dt_s, f_hz)
    if not spreads:
        raise np.linalg.LinAlgError("no LQR gain")
    best = min(spreads.values())
    pick = min(m for m, s in spreads.items() if s <= best * 1.02) if math.isfinite(best) else FLAP_RELAX[0]
    return gains[pick], pick, spreads


@dataclass(frozen=True)
class PredictionBand:
    """Predicted standard errors over the model's uncertainty (:func:`prediction_band`).

    Attributes
    ----------
    se_q10, se_q50, se_q90 : dict
        Per parameter.
    peak_q90 : float
        q90 over the samples of the largest |x|/limit (and |dθ0|/limit) of the planned flight.
    samples : int
    unstable : int
        Samples whose planned flight diverges (left out).
    residual_dof : float
        ν of the residual-level draws (inf: levels held).
    """

    se_q10: dict[str, float]
    se_q50: dict[str, float]
    se_q90: dict[str, float]
    peak_q90: float
    samples: int
    unstable: int
    residual_dof: float = math.inf


def prediction_band(view: ModelView, command_full: FloatArray, dt_c: float, gain: npt.ArrayLike | None,
                    n_rev: int, R: FloatArray, limits: dict[str, float], samples: FloatArray,
                    residual_dof: float = math.inf) -> PredictionBand:
    """The planned command flown on every sample: its applied input, states, sensitivities and
    Cramér–Rao standard errors at that sample, with the residual covariance ``R`` scaled per
    output by :func:`noise_level_draws` (held when ``residual_dof`` is inf); quantiles.

    Parameters
    ----------
    command_full : (J,)
        dθ_cmd over lead-in + manoeuvre on the control grid, rad.
    limits : dict
        Limit per state name and input name (the variables limited).
    """
    from samara_cli.errors import IdentificationError

    rows: list[list[float]] = []
    peaks: list[float] = []
    bad = 0
    lim_in = limits.get(view.st.inputs[0])
    Rm = np.asarray(R, dtype=np.float64)
    scale = np.sqrt(noise_level_draws(residual_dof, len(samples), Rm.shape[0]))
    for th, sc in zip(samples, scale, strict=True):
        A, B, C, D = view.st.matrices(th)
        X, u = closed_loop(A, B, command_full, dt_c, gain)
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(u))) or \
                (gain is not None and not np.isfinite(applied_gain(A, B, gain, dt_c, [0.0])[0])):
            bad += 1
            continue
        pk = [float(np.max(np.abs(X[:, i]))) / limits[s] for i, s in enumerate(view.st.states) if s in limits]
        if lim_in:
            pk.append(float(np.max(np.abs(u))) / lim_in)
        v = dataclasses.replace(view, theta=np.asarray(th, dtype=np.float64), A=A, B=B, C=C, D=D)
        try:
            pb = predicted_bounds(v, revolution_inputs(u, dt_c, view.dt_s, n_rev), R=Rm * np.outer(sc, sc))
        except IdentificationError:
            bad += 1
            continue
        rows.append([pb.se[k] for k in view.names])
        peaks.append(max(pk) if pk else math.nan)
    if not rows:
        nan = {k: math.nan for k in view.names}
        return PredictionBand(nan, nan, nan, math.nan, len(samples), bad, residual_dof)
    Mx = np.array(rows)
    q = np.array([quantiles(Mx[:, j], (0.1, 0.5, 0.9)) for j in range(Mx.shape[1])])
    return PredictionBand({k: float(q[j, 0]) for j, k in enumerate(view.names)},
                          {k: float(q[j, 1]) for j, k in enumerate(view.names)},
                          {k: float(q[j, 2]) for j, k in enumerate(view.names)},
                          float(quantiles(peaks, (0.9,))[0]), len(samples), bad, residual_dof)
