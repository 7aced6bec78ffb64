"""The delay between an input log and the flight it drives (servo, radio, logger clock),
estimated from the data (DESIGN.md §3.1c).

The response is the spin rate, per frame (a kinematics table: its spin angle ψ_w). Every
series is averaged over one revolution centred on each row — the window ``[t_a, t_b]`` with
``ψ_w(t_b) − ψ_w(t_a) = 2π`` — which removes the once-per-revolution harmonics exactly and
is symmetric in ψ; the mean spin rate over it is exactly ``2π / (t_b − t_a)``. The linear
model of the note (Eq. 25) is closed in Ω for a collective-pitch input (Ω̇ = a Ω + b β0,
β̇0 = c Ω + d θ0, so Ω̈ = a Ω̇ + b c Ω + b d θ0): integrated twice,

    Ω(t) = C₀ + C₁ t + c₂ t² + α ψ(t) + γ ∫ψ + κ ∬θ0(t − d),      ψ = ∫Ω,

and for another input (a motor command acts on the spin directly) once,
``Ω = C₀ + C₁ t + α ψ + κ ∫u(t − d)``. The same one-revolution average is applied to every
term (``C₀, C₁`` per run: each run's straight line is projected out), the input's repeated
integrals are exact (polynomials between the log's own samples — no quantisation to the
frames), and no derivative of a measured signal is taken. The cost ``J(d)`` (sum of squared
residuals of the linear least-squares fit at each ``d``) is then

1. scanned over ``applied ± max_delay`` every 1/20 revolution, then every frame around the
   least cost: for one input this is the cross-correlation of the input with the response
   (``J = J₀ (1 − ρ²(d))``, ρ the partial correlation of the delayed input term with Ω given
   the other regressors), whose peak is the first estimate;
2. refined by least squares on a grid of a tenth of a frame around it, and a parabola
   through the three points at the minimum;
3. given a standard error by a delete-one-block jackknife over ``blocks`` contiguous
   segments of the flight (the residuals are serially correlated, so the curvature of ``J``
   alone misstates the uncertainty; ``se_curvature_s`` is reported beside it).

Normal equations are accumulated per block, so the jackknife costs one small solve per
block and grid point. The regressors of a whole grid of delays are built at once
(:mod:`samara_cli.input_delay_problem`), by the same operations as one delay at a time. ``response="beta"`` reads the delay from the revolution mean of the
flap angle instead (β̇0 = c Ω + d θ0 integrated once); it is biased where the
once-per-revolution flapping changes with the input within a revolution, so it is not the
default.

References
----------
Ljung, L. (1999), *System Identification*, 2nd ed., §17.4 (time-delay estimation by
cross-correlation and by prediction-error minimisation over a grid). Efron, B. & Stein, C.
(1981), The jackknife estimate of variance, *Ann. Statist.* 9, 586–596.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from samara_cli.input_delay_problem import CHUNK_S, MAX_ROWS, DelayProblem, _block_stats, _cost, delay_problem

__all__ = ["CHUNK_S", "MAX_ROWS", "ACTIVE_MARGIN_S", "MAX_FRAMES", "DelayProblem", "delay_frames", "delay_from_markers",
           "delay_problem", "estimate_input_delay"]

#: the delay is estimated from the frames within this of an input change, s (at most MAX_FRAMES of them)
ACTIVE_MARGIN_S = 5.0
MAX_FRAMES = 250_000


def _parabola_min(d: np.ndarray, j: np.ndarray) -> tuple[float, float, bool]:
    """(minimiser, curvature J'' at it, interior) of a cost sampled on an even grid."""
    i = int(np.argmin(j))
    if i == 0 or i == j.size - 1:
        return float(d[i]), math.nan, False
    h = float(d[i + 1] - d[i])
    jm, j0, jp = j[i - 1], j[i], j[i + 1]
    curv = (jp - 2 * j0 + jm) / (h * h)
    if not curv > 0:
        return float(d[i]), math.nan, False
    return float(d[i] - 0.5 * h * (jp - jm) / (jp - 2 * j0 + jm)), float(curv), True


def estimate_input_delay(kin: Mapping[str, Any], t_in: np.ndarray, inputs: Mapping[str, np.ndarray],
                         applied_delay_s: float = 0.0, max_delay_s: float = 0.25, blocks: int = 10,
                         response: str | None = None, scan_step: int | None = None) -> dict[str, Any]:
    """Delay of an input log relative to the flight (module docstring).

    Parameters
    ----------
    kin : mapping of str to ndarray
        Kinematics columns: ``t`` (s), ``beta`` (rad), ``omega`` (rad/s), ``psi_w`` (rad,
        unwrapped; without it ψ is the integral of ``omega``); ``valid``, ``segment`` optional.
    t_in : ndarray, shape (k,)
        The input log's sample times on the kinematics' time base, s, before any delay.
    inputs : mapping of str to ndarray, shape (k,)
        The channels' samples (those that never vary are left out of the model).
    applied_delay_s : float
        The delay ingest applied, s: the search is centred on it (the estimate is the log's
        whole delay, from its own samples, whatever was applied).
    max_delay_s : float
        Delays searched: ``applied_delay_s ± max_delay_s``, s.
    blocks : int
        Jackknife blocks.
    response : {"omega", "beta"} or None
        The response the delay is read from (None: Ω; module docstring).
    scan_step : int or None
        Frames between the points of the coarse scan (then every frame around its minimum);
        None: at most 1/20 revolution; 1: every frame.

    Returns
    -------
    dict
        ``estimate_s`` and ``se_s`` (jackknife), ``se_curvature_s``, ``response`` (omega or
        beta), ``inputs`` used, ``cross_correlation_peak_s``, ``cost_reduction``,
        ``window_s``, ``rows``, ``identified`` (False with a ``reason`` when there is no
        interior minimum or no varying input), ``applied_s``.
    """
    prob, out = delay_problem(kin, t_in, inputs, applied_delay_s, max_delay_s, blocks, response)
    if prob is None:
        return out
    h, w, resp, d_a = prob.h, prob.window_s, prob.response, float(applied_delay_s)
    bounds = prob.bounds

    # the cost is smooth on the scale of a revolution (the regressors are one-revolution means):
    # a coarse scan every ``step`` frames (at most 1/20 revolution), then every frame around its
    # minimum -- at a third of the cost at 500 Hz; the minimum of a scan of every frame
    # (``scan_step=1``) wherever J has no dip narrower than the coarse step (the tests compare
    # the two, and with a brute-force loop, on independent signals; not a proof)
    step = max(1, int(w / (20 * h))) if scan_step is None else max(1, int(scan_step))
    n_coarse = int(math.ceil(max_delay_s / (step * h)))
    coarse = d_a + np.arange(-n_coarse, n_coarse + 1) * (step * h)
    j0 = _cost(*(a.sum(axis=0) for a in _block_stats(prob.base, prob.y, bounds)))
    jc = prob.costs(coarse)
    gain = 1.0 - float(jc.min()) / j0 if j0 > 0 else 0.0
    i0 = int(np.argmin(jc))
    d0 = float(coarse[i0])
    if step > 1 and i0 not in (0, coarse.size - 1):
        local = d0 + np.arange(-step + 1, step) * h
        jl = prob.costs(local)
        d0 = float(local[int(np.argmin(jl))])
        gain = 1.0 - float(jl.min()) / j0 if j0 > 0 else 0.0
    out.update({"response": resp, "inputs": list(prob.holds), "window_s": w, "rows": int(prob.te.size),
                "cross_correlation_peak_s": d0, "cost_reduction": {resp: gain}})
    if i0 in (0, coarse.size - 1):
        return {**out, "identified": False, "reason": f"no minimum inside {d_a:g} ± {max_delay_s:g} s"}
    fine = d0 + np.arange(-20, 21) * (h / 10)
    xtx, xty, yk = prob.block_stats(fine)           # (grid, K, p, p), (grid, K, p), (K,)
    jf = np.array([_cost(xtx[g].sum(0), xty[g].sum(0), float(yk.sum())) for g in range(fine.size)])
    d_hat, curv, interior = _parabola_min(fine, jf)
    jk = []
    for k in range(blocks):
        keep = np.arange(blocks) != k
        jkk = np.array([_cost(xtx[g][keep].sum(0), xty[g][keep].sum(0), float(yk[keep].sum()))
                        for g in range(fine.size)])
        jk.append(_parabola_min(fine, jkk)[0])
    jka = np.asarray(jk)
    se_jk = float(math.sqrt((blocks - 1) / blocks * float(np.sum((jka - jka.mean()) ** 2))))
    p = xtx.shape[-1]
    sigma2 = float(jf.min()) / max(prob.te.size - p - 1, 1)
    se_curv = math.sqrt(2 * sigma2 / curv) if interior else math.nan
    return {**out, "identified": bool(interior), "estimate_s": d_hat, "se_s": se_jk, "se_curvature_s": se_curv, "blocks": blocks,
            **({} if interior else {"reason": "cost has no interior minimum on the fine grid"})}


def delay_frames(markers: Any, control: Any, applied_delay_s: float) -> tuple[int, int]:
    """The frames ``[a, b)`` of a markers table :func:`delay_from_markers` reads: those within
    ``ACTIVE_MARGIN_S`` of an input change, at most ``MAX_FRAMES`` of them (the pose and
    velocity of a long log would cost as much as the stages); every frame when no input changes."""
    offset = float(markers.summary.get("input_time_offset_s", 0.0) or 0.0)
    t_in = np.asarray(control.t_s, dtype=np.float64) - offset
    changes = np.zeros(t_in.size, bool)
    for ch in control.named_channels():
        changes[1:] |= np.diff(np.asarray(ch.values, dtype=np.float64)) != 0
    t = np.asarray(markers["t"], dtype=np.float64)
    if not changes.any():
        return 0, int(t.size)
    when = t_in[changes] + applied_delay_s
    a = int(np.searchsorted(t, when[0] - ACTIVE_MARGIN_S))
    b = min(int(np.searchsorted(t, when[-1] + ACTIVE_MARGIN_S)), a + MAX_FRAMES)
    return (a, b) if b - a < t.size else (0, int(t.size))


def delay_from_markers(markers: Any, vehicle: Any, control: Any, applied_delay_s: float,
                       kinematics: Any = None) -> dict[str, Any]:
    """:func:`estimate_input_delay` on a markers table: the pose and velocity stages (default
    parameters) give the per-frame response; ``control`` (a
    :class:`~samara_cli.formats.inputs.ControlInput`) the input log's own samples.

    ``kinematics``, when given, is the kinematics table of the whole markers table by the
    default pose and velocity parameters (``PoseParams()``, ``VelocityParams()``; the spin
    sense expected changes only warnings), computed already (``samara run``): used instead of
    computing it again when the estimate reads every frame (:func:`delay_frames`), the same
    columns hence the same estimate.

    Raises
    ------
    samara_cli.errors.SamaraError
        The pose or velocity stage fails on this table.
    """
    from samara_cli.pose import PoseParams, pose_stage
    from samara_cli.table import Table
    from samara_cli.velocity import VelocityParams, velocity_stage

    offset = float(markers.summary.get("input_time_offset_s", 0.0) or 0.0)
    t_in = np.asarray(control.t_s, dtype=np.float64) - offset
    chans = {ch.name: ch.values for ch in control.named_channels()}
    a, b = delay_frames(markers, control, applied_delay_s)
    n = int(np.asarray(markers["t"]).size)
    kin = kinematics
    if b - a < n:
        markers = Table({k: np.asarray(v)[a:b] for k, v in markers.columns.items()}, markers.units, markers.meta)
        kin = None
    if kin is None:
        kin = velocity_stage(pose_stage(markers, vehicle, PoseParams()), VelocityParams())
    cols = {k: kin[k] for k in ("t", "beta", "omega", "psi_w", "valid", "segment") if k in kin}
    return estimate_input_delay(cols, t_in, chans, applied_delay_s)
