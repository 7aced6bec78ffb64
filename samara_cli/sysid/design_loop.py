"""The loop a planned flight flies with, and the band of its multisine
(:func:`samara_cli.sysid.design.design_input`, steps 1 and 2 of its module docstring).

References
----------
Bryson, A. E. and Ho, Y.-C., *Applied Optimal Control*, 1975 (the weights of the LQR).
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §9.3 (the band of an
input from the modes to be identified).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import ConfigError, IdentificationError
from samara_cli.sysid.design_information import ModelView, zoh_matrices
from samara_cli.sysid.design_limits import Limit
from samara_cli.sysid.design_robust import lqr_gain, model_samples, robust_lqr

FloatArray = npt.NDArray[np.float64]

__all__ = ["EQ25_STATES", "SIM_INPUT_SCALE_RAD", "SIM_STATE_SCALE", "LoopPlan", "band", "features_hz", "loop_plan",
           "lqr_gain"]

#: the states of Eq. 25, for which the simulator's LQR scales are used
EQ25_STATES = ("u", "w", "omega", "beta0", "beta1c")
#: the simulator's Bryson scales of its ``--loop stabilised`` LQR (``FlightSpec.loop_state_scale``,
#: ``loop_input_scale_rad``; a test keeps them equal): [m/s, m/s, rad/s, rad, rad] and rad
SIM_STATE_SCALE = (0.05, 0.1, 3.0, 0.01, 0.03)
SIM_INPUT_SCALE_RAD = math.radians(0.5)


@dataclass(frozen=True)
class LoopPlan:
    """The loop the flight flies with: law, gain K (rad per state unit), where K comes from,
    and the closed-loop eigenvalues of the current model (1/s)."""

    law: str
    gain: tuple[float, ...] | None
    source: str
    eigenvalues: tuple[complex, ...]
    open_loop_unstable: bool



def loop_plan(view: ModelView, loop: str, gain: Sequence[float] | None, control_rate_hz: float,
              limits: Mapping[str, Limit], f_max_hz: float | None = None) -> LoopPlan:
    """The loop of the planned flight (module docstring of :mod:`samara_cli.sysid.design`, 1).

    Parameters
    ----------
    view : ModelView
    loop : {"auto", "open", "stabilised"}
    gain : sequence of float, optional
        The flight computer's K (rad per state unit); None: an LQR designed on the model.
    control_rate_hz : float
    limits : mapping
        Bryson weights of the LQR for a model other than Eq. 25.
    f_max_hz : float, optional
        Top of the band the loop is judged over (:func:`samara_cli.sysid.design_robust.robust_lqr`;
        default f_rev/6).

    Notes
    -----
    For the states of Eq. 25 the LQR is the simulator's with the flap states' (β0, β1c) scales
    relaxed by the factor, of 1, 3, 10, 30 and 100, whose command-to-applied-input gain varies
    least over parameter sets drawn from the model's corrected covariance
    (:func:`samara_cli.sysid.design_robust.robust_lqr`): a loop whose flight the current model
    predicts. The source line states the factor and the spreads.
    """
    unstable = view.unstable
    dt_c = 1.0 / control_rate_hz
    closed = loop == "stabilised" or (loop == "auto" and unstable)
    ev_open = tuple(complex(e) for e in np.linalg.eigvals(view.A))
    if not closed:
        why = "open loop (the model is open-loop stable)" if not unstable else \
            "open loop, as asked, although the model is open-loop unstable"
        return LoopPlan(f"{why}: θ0 = θ0_trim + dθ_cmd", None, "none", ev_open, unstable)
    n = view.st.n
    if gain is not None:
        if len(gain) != n:
            raise ConfigError(f"design: the loop gain has {len(gain)} entries, the model {n} states")
        K = np.asarray(gain, dtype=np.float64)
        source = "given (the flight computer's gain)"
    else:
        F, G = zoh_matrices(view.A, view.B, dt_c)
        if tuple(view.st.states) == EQ25_STATES:
            scale: tuple[float, ...] = SIM_STATE_SCALE
            in_scale = SIM_INPUT_SCALE_RAD
            w = (f"state scales {', '.join(f'{s:g}' for s in scale)} [m/s, m/s, rad/s, rad, rad], input scale "
                 f"{math.degrees(in_scale):.3g} deg (the simulator's defaults)")
        else:
            if any(s not in limits for s in view.st.states) or view.st.inputs[0] not in limits:
                raise ConfigError("design: an LQR loop for this model needs a --max for every state and the input "
                                  "(Bryson weights), or give --loop-gain")
            scale = tuple(limits[s].value for s in view.st.states)
            in_scale = limits[view.st.inputs[0]].value
            w = "Bryson weights from the limits"
        robust = ""
        try:
            if tuple(view.st.states) == EQ25_STATES:

                f_top = f_max_hz if f_max_hz is not None else 1.0 / (6.0 * view.dt_s)
                K, relax, spreads = robust_lqr(view, dt_c, scale, in_scale, (3, 4), model_samples(view),
                                               np.linspace(f_top / 25, f_top, 25))
                robust = (f"; the flap states' scales (beta0, beta1c) x{relax:g}: the relaxation, of "
                          f"{', '.join(f'{m:g}' for m in spreads)}, whose command-to-applied-theta0 gain varies "
                          "least over parameter sets drawn from the model's corrected covariance (q90/q10 up to "
                          f"{f_top / 25:.3g}-{f_top:.3g} Hz: {', '.join(f'{v:.3g}' for v in spreads.values())})")
            else:
                K = lqr_gain(F, G[:, 0], scale, in_scale)
        except (np.linalg.LinAlgError, ValueError) as e:
            raise IdentificationError(f"design: no stabilising LQR gain for the current model ({e})") from None
        source = (f"designed: discrete LQR on the current model at {control_rate_hz:g} Hz, {w} -- the method "
                  f"of the simulator's --loop stabilised{robust}; the vehicle file carries no gains")
    F, G = zoh_matrices(view.A, view.B, dt_c)
    evd = np.linalg.eigvals(F - np.outer(G[:, 0], K))
    ev = tuple(complex(np.log(z) / dt_c) if z != 0 else complex(-np.inf) for z in evd)
    law = (f"θ0 = θ0_trim + dθ_cmd − K·x at {control_rate_hz:g} Hz, held over each period; the logged θ0 is "
           "the applied one")
    if np.max(np.abs(evd)) >= 1.0:
        law += " (WARNING: this gain does not stabilise the current model)"
    return LoopPlan(law, tuple(float(k) for k in K), source, ev, unstable)


def features_hz(view: ModelView, loop: LoopPlan) -> list[float]:
    """|s|/2π of the poles (open and closed loop) and of the transmission zeros of every output
    (not at a pole, not at the origin), Hz, sorted."""
    from samara_cli.sysid.analysis import zeros_per_output

    mags = [abs(e) for e in np.linalg.eigvals(view.A)] + [abs(e) for e in loop.eigenvalues if np.isfinite(e)]
    zs = zeros_per_output(view.A, view.B, view.C, view.D, view.st.outputs, view.st.inputs)
    for per in zs.values():
        for ch in per.values():
            for z in ch.zeros or ():
                if not z.cancels_pole:
                    mags.append(math.hypot(z.re, z.im))
    return sorted(m / (2 * math.pi) for m in mags if m > 1e-6 and math.isfinite(m))


def band(view: ModelView, loop: LoopPlan, duration_s: float, band_hz: tuple[float, float] | None,
         rev_fraction: float) -> tuple[tuple[float, float], str, float]:
    """((f_lo, f_hi), why, f_max) of the multisine, Hz (module docstring of
    :mod:`samara_cli.sysid.design`, 2); f_max = f_rev · ``rev_fraction``."""
    f_rev = 1.0 / view.dt_s
    f_max = f_rev * rev_fraction
    T = duration_s
    if band_hz is not None:
        lo, hi = band_hz
        if hi > f_max * (1 + 1e-9):
            raise ConfigError(f"design: band up to {hi:g} Hz is above the per-revolution limit f_rev/6 = "
                              f"{f_max:.3g} Hz (f_rev = {f_rev:.3g} Hz)")
        return (lo, hi), "as asked (--band)", f_max
    feats = features_hz(view, loop)
    if not feats:
        return (1.0 / T, f_max), "no poles or zeros away from the origin: 1/T to the per-revolution limit", f_max
    lo = max(1.0 / T, 0.5 * feats[0])
    hi = min(f_max, 2.0 * feats[-1])
    if hi < lo + 2.0 / T:
        hi = min(f_max, lo + 2.0 / T)
    reason = (f"poles and zeros of the model as flown at {feats[0]:.3g}-{feats[-1]:.3g} Hz: from max(1/T, half the "
              f"lowest) to min(f_rev/6 = {f_max:.3g} Hz, twice the highest)")
    return (lo, hi), reason, f_max
