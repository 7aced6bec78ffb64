"""Predicted Cramér–Rao bounds of a planned manoeuvre, from the current model.

For a planned command (the perturbation dθ_cmd the flight computer plays, on its control grid)
this module predicts what output error will estimate from the flight, with the machinery the
estimate itself uses (:class:`samara_cli.sysid.oe_problem.SegmentProblem`):

1. **The flight** (:func:`closed_loop`): the current model ẋ = Ax + Bu flown with the command
   held over each control period (exact zero-order hold, one matrix exponential), with the
   stabilising loop u = dθ_cmd − K x when a gain is given (the flight computer's law, the
   simulator's ``loop="stabilised"``). The *applied* input is what the flight logs and what
   output error takes as its (known) input.
2. **What the pipeline sees** (:func:`revolution_inputs`): one sample per revolution of the
   model's grid interval Δ (``data.dt_s`` of the model file), the input of each revolution as
   its exact mean and shifted-Legendre coefficients (``flap``'s ``theta0_l1``, ``theta0_l2``,
   :func:`samara_cli.revsplit.held_input_moments`), the revolutions from the start of the trim
   lead-in to the end of the log.
3. **The information** (:func:`predicted_bounds`): the output sensitivities of that record at
   the current estimate θ̂ (biases zero, the states the flight starts from at each shooting
   segment's start), with the model's own measurement model (interval means, differenced
   noise of the outputs measured from the revolution ends, its input hold), the shooting
   segments the identification would use (:func:`samara_cli.sysid.identify.shooting_plan` on
   θ̂), the residual covariance R of the current fit, and the same normal equations, Schur
   complement of the segments' initial states and offsets, and Cramér–Rao inversion as
   :func:`samara_cli.sysid.oe_bounds.final_bounds`: Cov(θ̂) ≈ M⁻¹, M = Σ SᵀR⁻¹S.

The prediction is the Cramér–Rao bound for white residuals at today's levels R; the
colored-residual correction of a flown record multiplies it by the factor its residual
autocorrelation implies (1 when the residual model's order is 0, as for measurement noise).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §6.3 (Cramér–Rao
bound from output sensitivities), ch. 9 (input design from the information matrix).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.result import IdentificationResult
from samara_cli.sysid.statespace import Structure, expm
from samara_cli.sysid.statespace import structure as ss_structure

FloatArray = npt.NDArray[np.float64]

__all__ = ["ModelView", "PredictedBounds", "closed_loop", "model_view", "predicted_bounds", "revolution_inputs",
           "zoh_matrices"]


@dataclass(frozen=True)
class ModelView:
    """What input design needs of an identification result (output error).

    Attributes
    ----------
    st : Structure
    theta : ndarray (K,)
        Output-error estimates, in ``st.names`` order.
    A, B, C, D : ndarray
        The model at ``theta``.
    R : ndarray (q, q)
        Residual covariance of the fit (whitened form: running sums of differenced outputs).
    dt_s : float
        Grid interval (one revolution), s.
    hold : str
        Input hold of the identification.
    average : bool
        Interval means (``sampling = "average"``).
    differenced : tuple of bool
        Outputs with differenced noise.
    initial_state : str
        ``"estimate"``, ``"zero"`` or ``"first"``.
    ma_root : tuple of float or None
        Each output's moving-average coefficient of its differenced noise in the planned flight:
        from the white share of today's records, their mean (None: none;
        :mod:`samara_cli.sysid.noise_model`).
    se_today, se_today_raw : dict
        Today's corrected and conventional standard errors per parameter.
    duration_today_s : float
        Total length of the records identified today, s.
    ratio_colored : dict
        Today's corrected over conventional standard error per parameter.
    """

    result: IdentificationResult
    st: Structure
    theta: FloatArray
    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    R: FloatArray
    dt_s: float
    hold: str
    average: bool
    differenced: tuple[bool, ...]
    initial_state: str
    se_today: dict[str, float]
    se_today_raw: dict[str, float]
    duration_today_s: float
    ratio_colored: dict[str, float]
    ma_root: tuple[float, ...] | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return self.st.names

    @property
    def unstable(self) -> bool:
        return bool(np.max(np.linalg.eigvals(self.A).real) > 1e-9)


def _f(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def model_view(result: IdentificationResult) -> ModelView:
    """The :class:`ModelView` of a result.

    Raises
    ------
    IdentificationError
        No output-error estimate, or a model with other than one input.
    """
    oe = result.oe
    if oe is None:
        raise IdentificationError(f"input design needs an output-error model (output error was skipped: "
                                  f"{result.oe_skipped})")
    st = ss_structure(result.model)
    if st.m != 1:
        raise IdentificationError(f"input design plans one input; the model has {st.m} ({', '.join(st.inputs)})")
    theta = np.array([oe.parameters[k].estimate for k in st.names], dtype=np.float64)
    A, B, C, D = st.matrices(theta)
    R = np.asarray(oe.noise_covariance, dtype=np.float64)
    if R.shape != (st.q, st.q) or not np.all(np.isfinite(np.diag(R))) or np.any(np.diag(R) <= 0):
        raise IdentificationError("the model file's output-error residual covariance is not usable "
                                  "(not finite or not positive)")
    hold = result.simulation.input_hold if result.simulation is not None else oe.solver.input_hold
    se = {k: _f(p.se_corrected) for k, p in oe.parameters.items()}
    se_raw = {k: _f(p.se) for k, p in oe.parameters.items()}
    ratio = {k: se[k] / se_raw[k] if se_raw[k] > 0 else float("nan") for k in se}
    dur = float(sum(r.t_end_s - r.t_start_s + result.data.dt_s for r in result.data.records))
    return ModelView(result=result, st=st, theta=theta, A=A, B=B, C=C, D=D, R=R, dt_s=float(result.data.dt_s),
                     hold=hold, average=result.model.sampling == "average",
                     differenced=tuple(o.noise == "differenced" for o in result.model.outputs),
                     initial_state=result.model.initial_state, se_today=se, se_today_raw=se_raw,
                     duration_today_s=dur, ratio_colored=ratio, ma_root=_planned_roots(result))


def _planned_roots(result: IdentificationResult) -> tuple[float, ...] | None:
    """The moving-average coefficients of the planned flight's outputs: each output's mean white
    share over today's records (:attr:`ModelView.ma_root`)."""
    from samara_cli.sysid.noise_model import ma_root

    shares = result.oe.solver.white_share if result.oe is not None else None
    if not shares:
        return None
    return tuple(ma_root(float(np.mean(shares[o.name]))) if o.name in shares else 1.0 for o in result.model.outputs)


# -- 1. the flight ------------------------------------------------------------------------------

def zoh_matrices(A: npt.ArrayLike, B: npt.ArrayLike, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation over dt: F = e^{AΔ}, G = ∫₀^Δ e^{As} ds B (Van Loan)."""
    Am = np.asarray(A, dtype=np.float64)
    Bm = np.asarray(B, dtype=np.float64).reshape(Am.shape[0], -1)
    n, m = Bm.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Am * dt_s, Bm * dt_s
    E = expm(M)
    return E[:n, :n].copy(), E[:n, n:].copy()


def closed_loop(A: npt.ArrayLike, B: npt.ArrayLike, command: npt.ArrayLike, dt_s: float,
                gain: npt.ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """States and applied input of ẋ = Ax + Bu from rest, u = cmd − K x held over each period.

    Parameters
    ----------
    A : (n, n), B : (n,) or (n, 1)
    command : (J,)
        Commanded perturbation per control period, rad.
    dt_s : float
        Control period, s.
    gain : (n,), optional
        State feedback K (None: open loop).

    Returns
    -------
    states : ndarray (J + 1, n)
        At the control instants.
    applied : ndarray (J,)
        Input applied over each period.
    """
    F, G = zoh_matrices(A, B, dt_s)
    g = G[:, 0]
    cmd = np.asarray(command, dtype=np.float64)
    n = F.shape[0]
    K = np.zeros(n) if gain is None else np.asarray(gain, dtype=np.float64)
    X = np.zeros((cmd.size + 1, n))
    u = np.empty(cmd.size)
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(cmd.size):          # a few thousand control periods
            u[j] = cmd[j] - K @ X[j]
            X[j + 1] = F @ X[j] + g * u[j]
    return X, u


# -- 2. revolution means -------------------------------------------------------------------------

def revolution_inputs(applied: npt.ArrayLike, dt_control_s: float, dt_rev_s: float, n_rev: int) -> FloatArray:
    """Mean and shifted-Legendre coefficients of a held input over revolutions [rΔ, (r+1)Δ].

    With σ = (t − rΔ)/Δ the coefficients are a_k = (2k + 1) ∫₀¹ u L_k dσ, L₀ = 1,
    L₁ = 2σ − 1, L₂ = 6σ² − 6σ + 1 (exact for the held input; the input holds its last value
    after the last period).

    Returns
    -------
    ndarray (n_rev, 3)
    """
    u = np.asarray(applied, dtype=np.float64)
    edges_c = np.arange(u.size + 1) * dt_control_s
    edges_r = np.arange(n_rev + 1) * dt_rev_s
    brk = np.union1d(edges_c, edges_r)
    brk = brk[brk <= edges_r[-1] + 1e-12]
    lo, hi = brk[:-1], brk[1:]
    mid = 0.5 * (lo + hi)
    val = u[np.clip(np.searchsorted(edges_c, mid, side="right") - 1, 0, u.size - 1)]
    rev = np.clip(np.searchsorted(edges_r, mid, side="right") - 1, 0, n_rev - 1)
    s0 = (lo - edges_r[rev]) / dt_rev_s
    s1 = (hi - edges_r[rev]) / dt_rev_s

    def F(s: FloatArray) -> FloatArray:   # antiderivatives of L0, L1, L2
        return np.stack([s, s * s - s, 2 * s**3 - 3 * s * s + s], -1)

    out = np.zeros((n_rev, 3))
    np.add.at(out, rev, val[:, None] * (F(s1) - F(s0)))
    out *= np.array([1.0, 3.0, 5.0])
    return out


# -- 3. the information ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PredictedBounds:
    """Predicted Cramér–Rao bounds of a record.

    Attributes
    ----------
    names : tuple of str
        Structural parameters then biases.
    cov : ndarray (Kg, Kg)
        M⁻¹ (inf where a parameter has no sensitivity).
    se : dict
        Standard error per structural parameter.
    segment_samples : int or None
        Shooting segments used (None: the whole record).
    n_samples : int
    warnings : tuple of str
    """

    names: tuple[str, ...]
    cov: FloatArray
    se: dict[str, float]
    segment_samples: int | None
    n_samples: int
    warnings: tuple[str, ...]


def _segment_samples(view: ModelView, n: int) -> int | None:
    from samara_cli.sysid.identify import shooting_plan

    if view.initial_state != "estimate":
        return None
    return shooting_plan(view.A, view.dt_s, view.result.options, view.st.n, n).segment_samples


def predicted_bounds(view: ModelView, u_rev: npt.ArrayLike, segment_samples: int | None | str = "auto",
                     R: npt.ArrayLike | None = None, states: npt.ArrayLike | None = None) -> PredictedBounds:
    """Cramér–Rao bounds of output error on one record of revolution inputs ``u_rev``.

    Parameters
    ----------
    view : ModelView
    u_rev : (N, 3) or (N,)
        Per revolution: mean, then (with the ``legendre`` hold) the two Legendre coefficients
        (:func:`revolution_inputs`), rad.
    segment_samples : int, None or "auto"
        Shooting segments: "auto" as the identification would cut this record, None whole.
    R : (q, q), optional
        Residual covariance (default the model's).
    states : (N, n), optional
        The flight's state at every revolution start (each shooting segment starts there).
        Default: the model's response to ``u_rev`` from rest -- the flight's when ``u_rev`` is
        the applied input of the model's own (closed-loop) flight; give the states when the input
        was recorded on another system (an unstable model replayed open loop diverges from them).

    Returns
    -------
    PredictedBounds
    """
    from samara_cli.sysid.oe_linalg import schur_solve
    from samara_cli.sysid.oe_problem import SegmentProblem, normal_blocks, split_segments
    from samara_cli.sysid.oe_solver import crb_bounds

    U3 = np.asarray(u_rev, dtype=np.float64)
    U3 = U3[:, None] if U3.ndim == 1 else U3
    N = U3.shape[0]
    st, n, q = view.st, view.st.n, view.st.q
    if N * q <= st.n + len(st.names):
        raise IdentificationError(f"input design: {N} revolutions are too few for {len(st.names)} parameters")
    U = U3 if view.hold == "legendre" else U3[:, :1]
    if view.hold == "legendre" and U.shape[1] != 3:
        raise IdentificationError("input design: the legendre hold needs the mean and two coefficients per revolution")
    Z = np.zeros((N, q))
    dur = [np.full(N, view.dt_s)] if view.average else None
    initial = None if view.initial_state == "estimate" else [tuple(0.0 for _ in range(n))]
    L = _segment_samples(view, N) if segment_samples == "auto" else segment_samples
    assert L is None or isinstance(L, int)
    nb, nc = len(st.bias_states), len(st.bias_outputs)
    g = np.concatenate([view.theta, np.zeros(nb + nc)])
    # the flight's states at every revolution start (one segment from rest)
    roots = None if view.ma_root is None else (view.ma_root,)
    P1 = SegmentProblem(st, view.dt_s, [U], [Z], [(0, 0, N)], view.hold, None, view.average, view.differenced, dur,
                        initial, ma_root=roots)
    X1 = (P1.simulate(g, np.zeros((1, P1.nl)), boundary=True)[0][0] if states is None    # (N, n)
          else np.asarray(states, dtype=np.float64).reshape(N, n))
    if not np.all(np.isfinite(X1)):
        raise IdentificationError("input design: the model's response to the planned input overflows")
    segs = split_segments([N], L)
    P = SegmentProblem(st, view.dt_s, [U], [Z], segs, view.hold, None, view.average, view.differenced, dur, initial,
                       ma_root=roots)
    loc = np.zeros((P.S, P.nl))
    loc[:, :n] = X1[[a for _, a, _ in segs]]
    _, _, V, sens = P.simulate(g, loc, jac=True)
    Rm = view.R if R is None else np.asarray(R, dtype=np.float64)
    Mgg, Mgl, Mll, ggq, glq = normal_blocks(P, sens, V, Rm)
    _, _, Sch, _ = schur_solve(Mgg, Mgl, Mll, ggq, glq, 0.0)
    names = tuple(st.names) + tuple(f"bias_{st.states[i]}@0" for i in st.bias_states) + \
        tuple(f"bias_y_{st.outputs[j]}@0" for j in st.bias_outputs)
    warnings: list[str] = []
    cov, _ = crb_bounds(Sch, g, names, warnings)
    se = {k: float(np.sqrt(cov[i, i])) if np.isfinite(cov[i, i]) and cov[i, i] >= 0 else float("inf")
          for i, k in enumerate(st.names)}
    return PredictedBounds(names, cov, se, L, N, tuple(warnings))


def median_ratio(a: dict[str, float], b: dict[str, float], names: Sequence[str] | None = None) -> float:
    """Median over parameters of a/b (finite pairs only)."""
    keys = list(names) if names is not None else [k for k in a if k in b]
    r = [a[k] / b[k] for k in keys if np.isfinite(a[k]) and np.isfinite(b[k]) and b[k] > 0]
    return float(np.median(r)) if r else float("nan")
