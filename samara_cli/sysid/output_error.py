"""Maximum-likelihood output error for linear state models, with colored-residual bounds.

What it does
------------
- Model: x(i+1) = Φ x(i) + Σⱼ Gⱼ u(i+oⱼ) + Γ₁ b_r, y(i) = C x(i) + D u(i) + c_r, the exact
  discretisation of ẋ = Ax + Bu + b on the uniform grid (:mod:`.statespace`) for an input
  held over each step (zero-order hold), linear between samples (first-order hold) or cubic
  through the four nearest samples.
- Parameters: the structural θ (A, B, C, D entries), per record r the equation biases b_r and
  output biases c_r, and per *segment* an initial state x0.
- **Unstable models (multiple shooting without continuity constraints).** A record is cut
  into segments of at most L samples, each with its own free initial state, so that an
  unstable mode cannot grow without bound inside a segment (:func:`segment_length`: the
  fastest unstable mode may grow by at most a factor ``max_growth`` over a segment).
  Segments are not constrained to join: this is the "short records" form of multiple
  shooting; it gives up the information carried by the continuity between segments, in
  exchange for a well-posed problem whatever the instability. Residuals stay in time order per
  record, so the colored-residual correction spans segments. With ``max_growth`` the segment
  length follows the *estimate*, not only the start: when an iterate is more unstable than the
  segments allow they are cut shorter (this never increases the cost: the new initial states
  are the model's own states there).
- **Starts.** ``starts`` gives other starting points (the stage passes instrumental-variable
  estimates beside the equation-error ones): a few iterations run from each and the most
  likely one goes on (equation error is attenuated toward zero by noisy regressors, badly
  so when most of a long log is quiet trim; the shortest segment length any start asks for
  is used, and the final fit is repeated once on longer segments when the estimate allows
  ``REGROW`` times longer ones). With ``start_segment_samples`` the first fit uses short segments and doubles them
  up to the target (continuation in the shooting horizon; optional).
- **Measurement model** (:mod:`.oe_problem`): point samples, or interval means (the exact
  mean of the simulated output over each interval, inputs reconstructed from the interval
  means, every interval of unequal length discretised over its own length, missing samples
  propagated through without a residual); white or differenced noise
  (whitened exactly by running sums with a free offset per segment).
- **Closed-loop data.** An input computed by feedback of the states (a stabilising loop) is
  still a known, measured input: with measurement noise only (no process noise), the output
  residuals are independent of the input and the estimate is consistent. (Equation error is
  not: its regressors carry the measurement noise and the feedback makes them collinear.)
- Cost: the negative log-likelihood J = ½ Σᵢ v(i)ᵀR⁻¹v(i) + (N/2) ln det R, with the residual
  covariance R re-estimated from the residuals at every iteration (diagonal by default, as
  SIDPAC; ``noise="full"`` for the full matrix). Each iteration is a Levenberg–Marquardt step
  with analytic sensitivities (exact discrete sensitivities via the Fréchet derivative of
  expm, propagated through the same batched recursion as the states, :mod:`.oe_problem`);
  with a diagonal R the Hessian is that of the likelihood concentrated in R
  (M − (2/N)Σₐ gₐgₐᵀ, a rank-q correction of the Gauss–Newton M = Σ SᵀR⁻¹S), which converges
  quadratically where plain relaxation (R held during the step) converges linearly; a step is
  accepted when J decreases; after each step the local parameters are also re-solved by a
  Gauss–Newton step of their own (variable projection, kept when it lowers J). From the first
  rejected trial step on, every trial step is corrected by half its geodesic acceleration (the
  same damped normal equations solved for the second directional derivative of the residuals
  along the step, one extra simulation; Transtrum & Sethna 2012), so that it follows the
  curved valley of the shipped model's weakest direction instead of its tangent: on the
  one-hour log 19 iterations instead of 26, to the same optimum
  (:class:`~samara_cli.sysid.oe_solver.LMFit`). Near the optimum an undamped step whose
  decrease beat the model is lengthened along itself by quadratic interpolation
  (``LMFit._extend``), and the run continued after the race of starts keeps the race's
  damping: 15 iterations on the one-hour log (race included), the same optimum. A start's
  local parameters are first solved alone (``LMFit.settle``: its initial states from the
  first samples left the likelihood 460 000 short of them there), and λ falls a hundredfold
  after a step whose quadratic model held (``oe_solver.SURE``): 12 iterations instead of 14
  on the pipeline's one-hour table (the winning start's 11 → 9; long records only,
  :data:`SETTLE_SAMPLES`). The
  per-segment local parameters are eliminated by a Schur complement (block-diagonal), so an
  iteration costs O(N) whatever the number of segments; the sensitivities are double
  precision (``LMFit.precise = False``: single precision until the iteration stops, then
  double; the final bounds always double).
- Convergence: the *undamped* Gauss–Newton step is below ``tol`` standard deviations
  (√(δᵀMδ) < tol, the Newton decrement: zero at any stationary point whatever the curvature),
  or the cost changes by less than 1e-12 relative, or by less than 1e-3 over five steps
  (crawling along a flat valley of the likelihood: a gain of Δ is √(2Δ) standard deviations,
  so the estimate is within 0.05 of them of the optimum along it); otherwise the iteration
  limit, or a cost that cannot be decreased, is reported (``converged=False``). Not the
  damped step: the shipped model's weakest direction (β0_Ω with β0_θ0, Z_β0, Ω_β0, β1c_β0) has
  a curvature ~1e-8 relative to the diagonal of M, so the step along it is damped by
  ~1e-8/λ and a step-size test stopped there with the likelihood still up to several units
  short. For the same reason the step is solved Jacobi-scaled (unscaled, the condition is
  ~1e18 and a pseudo-inverse drops that direction), and with single-precision sensitivities
  (which resolve relative curvatures down to ~1e-7 only) every stop is confirmed, and the
  iteration finished, with double-precision ones.
- Bounds (:mod:`.oe_bounds`): Cramér–Rao M⁻¹, M = Σ SᵀR⁻¹S, scaled by Nq/(Nq − p) for the p
  parameters fitted (with many short segments the initial states take a noticeable share of
  the degrees of freedom, and R̂ = Σvvᵀ/N is low by that share); and the colored-residual
  correction M⁻¹[Σᵢ Σⱼ S̃(i)ᵀR⁻¹Γ(i−j)R⁻¹S̃(j)]M⁻¹ with S̃ the effective sensitivities (the
  initial-state directions projected out exactly, Schur complement), double sums within
  records, Γ the autocovariance of a vector autoregression fitted to the residual
  autocovariances after correcting them for the projection on the sensitivities (SIDPAC's raw
  all-lag autocorrelation is biased low here, 0.6–0.98 of the true variance with white noise:
  see :mod:`.oe_bounds`; it is kept as ``cov_colored_all_lags``). Reported for the structural
  parameters and biases.
- The Levenberg–Marquardt iteration itself is :class:`samara_cli.sysid.oe_solver.LMFit`; on
  long logs it runs on the two halves of the segments at once (:mod:`.oe_split`; the race of
  starts runs unsplit, each start on a core of its own).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, Ch. 6 (output
error, Gauss–Newton, relaxation for R), §6.4 (colored residuals).
Bock, H. G. and Plitt, K. J., "A multiple shooting algorithm for direct solution of optimal
control problems", IFAC 1984 (multiple shooting).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Concatenate, ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.forked import FORK_SAMPLES, both, will_fork
from samara_cli.sysid.heap import kept_heap
from samara_cli.sysid.oe_bounds import final_bounds
from samara_cli.sysid.oe_problem import SegmentProblem, split_segments
from samara_cli.sysid.oe_solver import LMFit, LMRun
from samara_cli.sysid.oe_split import run as split_run
from samara_cli.sysid.options import OEOptions
from samara_cli.sysid.result import ResidualModelInfo, SolverStage
from samara_cli.sysid.statespace import Structure

__all__ = ["OEOptions", "OEResult", "Prediction", "output_error", "predict", "segment_length", "split_segments"]

FloatArray = npt.NDArray[np.float64]
Params = ParamSpec("Params")
R = TypeVar("R")
BoolArray = npt.NDArray[np.bool_]

#: iterations from each starting point before the most likely one is continued (measured on the
#: one-hour log, issue 17: one iteration per start ranks them worse and costs 23 iterations in
#: all instead of 19; a race and first fit on every 8th shooting segment, continued on all of
#: them, let a start walk off along the weak direction, which the subset barely determines,
#: and did not converge in 50 iterations)
RACE_ITERATIONS = 3
#: records of at least this many samples race two starts at once, the second in a forked child
#: (:mod:`samara_cli.sysid.forked`)
RACE_FORK_SAMPLES = FORK_SAMPLES
#: the final fit is repeated on longer segments (once) when the estimate allows this factor more
REGROW = 1.25
#: problems of at least this many observed samples solve each start's local parameters alone
#: before its first step (``LMFit.settle``). Measured (issue 17): on the one-hour pipeline table
#: (1 067 segments) the start's initial states from the first samples leave the likelihood
#: 460 000 short, the first iterations (0.27 s each there) went to the locals' share with gain
#: ratios far from 1, and settling saved two iterations of the winning start (11 -> 9); on
#: one-minute flights the first iteration's own re-solve of the locals does that at no cost,
#: and settling first only moved the race's paths: +1 to +2 median iterations (30 flights of
#: 3211_right_ccw and step_right_cw, the same coverage)
SETTLE_SAMPLES = 20_000


@dataclass(frozen=True)
class OEResult:
    """Output-error estimate.

    Attributes
    ----------
    names : tuple of str
        Structural parameters then biases (``bias_<state>@<r>``, ``bias_y_<output>@<r>``).
    theta : ndarray
    cov, cov_colored : ndarray
        Cramér–Rao bound and its colored-residual correction, for ``names``.
    cov_colored_all_lags : ndarray
        The correction with SIDPAC's raw residual autocorrelation over all lags (biased low for
        short records; for comparison).
    noise_model : ResidualModelInfo
        The residual model of the correction (:meth:`samara_cli.sysid.oe_bounds.ResidualModel.summary`).
    n_structural : int
    segments : list of (record, start, stop)
    x0 : ndarray (S, n)
        Estimated initial state of each segment (for interval means: the mean state over the
        segment's first interval, the model state at its first sample).
    x0_boundary : ndarray (S, n)
        The state at the start of each segment (equal to ``x0`` for point samples).
    bias, out_bias : ndarray (R, n), (R, q)
    R : ndarray (q, q)
        Residual covariance at convergence.
    states, outputs, residuals : list of ndarray
        Per record: model states (N, n), model outputs (N, q), residuals (N, q) (zero at
        unobserved samples).
    iterations : int
        Over all stages.
    cost : float
        Negative log-likelihood (without the constant).
    cost_history : list of float
        Of the final stage.
    converged : bool
    reason : str
    segment_samples : int
        Segment length of the final stage (the longest record when whole records are used).
    stages : list of SolverStage
        Per stage of the continuation.
    shooting_notes : list of str
        Why the segments changed from the first target (a more unstable start, an estimate
        more unstable than the segments allow, or one that allows longer ones).
    warnings : list of str
    """

    names: tuple[str, ...]
    theta: FloatArray
    cov: FloatArray
    cov_colored: FloatArray
    n_structural: int
    segments: list[tuple[int, int, int]]
    x0: FloatArray
    bias: FloatArray
    out_bias: FloatArray
    R: FloatArray
    states: list[FloatArray]
    outputs: list[FloatArray]
    residuals: list[FloatArray]
    iterations: int
    cost: float
    cost_history: list[float]
    converged: bool
    reason: str
    segment_samples: int = 0
    stages: list[SolverStage] = field(default_factory=list)
    x0_boundary: FloatArray | None = None
    warnings: list[str] = field(default_factory=list)
    cov_colored_all_lags: FloatArray | None = None
    noise_model: ResidualModelInfo | None = None
    shooting_notes: list[str] = field(default_factory=list)

    @property
    def se(self) -> FloatArray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    @property
    def se_colored(self) -> FloatArray:
        return np.sqrt(np.maximum(np.diag(self.cov_colored), 0.0))


def segment_length(A: npt.ArrayLike, dt: float, max_growth: float = 10.0, min_samples: int = 10) -> int | None:
    """Longest segment (samples) over which the fastest unstable mode of A grows by at most
    ``max_growth``; None when A has no growing mode (whole records are used)."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=np.float64))
    sigma = float(np.max(lam.real)) if len(lam) else 0.0
    if not np.isfinite(sigma):
        return int(min_samples)
    if sigma <= 1e-12:
        return None
    return max(int(min_samples), int(np.floor(np.log(max_growth) / sigma / dt)) + 1)


def _names(st: Structure, nrec: int) -> tuple[str, ...]:
    out = list(st.names)
    out += [f"bias_{st.states[i]}@{r}" for r in range(nrec) for i in st.bias_states]
    out += [f"bias_y_{st.outputs[j]}@{r}" for r in range(nrec) for j in st.bias_outputs]
    return tuple(out)

def _problem(st: Structure, dt: float, inputs: list[FloatArray], outputs: list[FloatArray], L: int | None,
             opts: OEOptions, observed: list[BoolArray] | None,
             durations: Sequence[FloatArray | None] | None) -> SegmentProblem:
    segs = split_segments([len(z) for z in outputs], L)
    return SegmentProblem(st, dt, inputs, outputs, segs, opts.hold, observed, opts.average, opts.differenced,
                          durations, opts.initial_state, ma_root=opts.ma_root)


def _carry_states(P_old: SegmentProblem, X_old: FloatArray, P_new: SegmentProblem, g: FloatArray) -> FloatArray:
    """Local parameters of a new segmentation: the old fit's model states at its starts, and
    the best offsets of the differenced outputs."""
    per = P_old.per_record(X_old)
    return P_new.with_offsets(g, np.array([per[r][a] for r, a, _ in P_new.segments]))


def _first_fit(fit: LMFit, P: SegmentProblem, candidates: Sequence[FloatArray], x0a: FloatArray | None,
               budget: int, stol: float) -> tuple[LMRun, int, int]:
    """The first fit on P: from the one start, or a race of ``RACE_ITERATIONS`` from every
    start with the most likely one continued. Returns the run, the start chosen and the
    iterations spent (the race's included)."""
    settle = P.N >= SETTLE_SAMPLES
    if len(candidates) == 1:
        g = candidates[0]
        run = split_run(fit, g, P.initial_states(g) if x0a is None else P.with_offsets(g, x0a), budget, stol,
                        settle=settle)
        return run, 0, run.iterations
    # a few iterations from every starting point; the most likely one goes on
    def race(k: int) -> LMRun | None:
        gc = candidates[k]
        xc = P.initial_states(gc) if x0a is None else P.with_offsets(gc, x0a)
        try:
            return fit.run(gc, xc, min(budget, RACE_ITERATIONS), stol, settle=settle)
        except IdentificationError:
            return None

    if len(candidates) == 2:
        # (the second start in a forked child on long records: the same runs, at once)
        runs = list(both(lambda: race(0), lambda: race(1), fork=P.N >= RACE_FORK_SAMPLES))
    else:
        runs = [race(k) for k in range(len(candidates))]
    best: LMRun | None = None
    chosen, total = 0, 0
    for k, res in enumerate(runs):
        if res is None:
            continue
        total += res.iterations
        if best is None or res.cost < best.cost:
            best, chosen = res, k
    if best is None:
        raise IdentificationError("output error: every starting model diverges in simulation "
                                  "(unstable over the segments used); use shorter segments (--segment)")
    run = best
    if not best.converged and best.iterations < budget:
        # (with the race's damping: restarted at LAMBDA0 it took three iterations to come back
        # down to it before the weak directions moved, one-hour log)
        # (from scratch: the winner's last states were computed in a child when the race was
        # forked, and this way the sequential race continues from the same numbers)
        P.forget()
        more = split_run(fit, best.theta, best.local, budget - best.iterations, stol, best.damping)
        run = LMRun(more.theta, more.local, best.history + more.history[1:], more.converged, more.reason,
                    best.iterations + more.iterations, more.damping)
        total += more.iterations
    return run, chosen, total


def _heap_kept_unless_forking(
        fit: Callable[Concatenate[Structure, float, Sequence[npt.ArrayLike], Sequence[npt.ArrayLike], Params], R]
) -> Callable[Concatenate[Structure, float, Sequence[npt.ArrayLike], Sequence[npt.ArrayLike], Params], R]:
    """``fit`` run with freed memory kept in the process (:func:`samara_cli.sysid.heap.kept_heap`)
    unless its records (``outputs``: a count of samples at least the problem's P.N, on which its
    forks are decided) make it fork."""
    @functools.wraps(fit)
    def wrapped(st: Structure, dt: float, inputs: Sequence[npt.ArrayLike], outputs: Sequence[npt.ArrayLike], /,
                *args: Params.args, **kwargs: Params.kwargs) -> R:
        with kept_heap(not will_fork(sum(len(np.asarray(z)) for z in outputs))):
            return fit(st, dt, inputs, outputs, *args, **kwargs)
    return wrapped


@_heap_kept_unless_forking
def output_error(st: Structure, dt: float, inputs: Sequence[npt.ArrayLike], outputs: Sequence[npt.ArrayLike],
                 theta0: npt.ArrayLike, options: OEOptions | None = None, *,
                 bias0: npt.ArrayLike | None = None, out_bias0: npt.ArrayLike | None = None,
                 x0: npt.ArrayLike | None = None, observed: Sequence[npt.ArrayLike] | None = None,
                 durations: Sequence[FloatArray | None] | None = None,
                 starts: Sequence[tuple[FloatArray, FloatArray]] = ()) -> OEResult:
    """Maximum-likelihood output-error estimate (see the module docstring).

    Parameters
    ----------
    st : Structure
        From :func:`samara_cli.sysid.statespace.structure`.
    dt : float
        Sample interval, s.
    inputs : list of ndarray (N_r, m)
    outputs : list of ndarray (N_r, q)
        Measured outputs per record.
    theta0 : ndarray (K,)
        Starting structural parameters (the equation-error estimates).
    options : OEOptions, optional
        Segments, iteration limit and tolerance, noise form, input hold, measurement model.
    bias0 : ndarray (R, n), optional
        Starting equation biases per record (entries of equations without bias ignored).
    out_bias0 : ndarray (R, q), optional
    x0 : ndarray (S, n), optional
        Starting initial states of the first fit's segments (default: least squares from the
        first observed sample of each segment).
    observed : list of ndarray of bool (N_r,), optional
        Samples whose outputs are measurements (default: all). Unobserved samples (e.g. a
        missing revolution interpolated on the grid) are simulated but carry no residual.
    durations : list of ndarray (N_r,), optional
        Averaged data: the true length of every interval, s (each discretised over its own, see
        :meth:`samara_cli.sysid.oe_problem.SegmentProblem.simulate`).
    starts : list of (theta, bias), optional
        Other starting points: the first fit is run from each and from ``theta0``, and the one
        of highest likelihood is continued.

    Returns
    -------
    OEResult

    Raises
    ------
    IdentificationError
        Too few samples, or the starting model cannot be simulated (diverges).

    Notes
    -----
    Records too short to fork (:mod:`samara_cli.sysid.forked`) run with freed memory kept in
    the process (:func:`samara_cli.sysid.heap.kept_heap`: the iteration's temporaries reuse
    mapped pages, 15–20 % faster on 5 records of 200 samples).
    """
    opts = options or OEOptions()
    segment_samples, max_iterations, tol = opts.segment_samples, opts.max_iterations, opts.tol
    max_growth, start_segment_samples, min_segment_samples = (opts.max_growth, opts.start_segment_samples,
                                                               opts.min_segment_samples)
    nrec = len(inputs)
    ins = [np.asarray(u, float).reshape(len(np.asarray(u)), -1) for u in inputs]
    outs = [np.asarray(z, float).reshape(len(np.asarray(z)), -1) for z in outputs]
    obs = None if observed is None else [np.asarray(o, bool) for o in observed]
    n, q = st.n, st.q
    longest = max(len(z) for z in outs)

    def target(g: FloatArray) -> int:
        L = int(segment_samples) if segment_samples else longest
        if max_growth:
            A = st.matrices(g[:len(st.names)])[0]
            Lg = segment_length(A, dt, max_growth, min_segment_samples) if np.all(np.isfinite(A)) else None
            L = min(L, Lg) if Lg else L
        return max(1, min(L, longest))

    full = opts.noise == "full"
    Zall = np.concatenate(outs)
    floor = 1e-24 * np.maximum(np.mean(Zall ** 2, axis=0), 1e-300)
    # starting global parameters
    P0 = _problem(st, dt, ins, outs, longest, opts, obs, durations)
    c0 = np.zeros((nrec, q)) if out_bias0 is None else np.asarray(out_bias0, float)

    def pack(theta: npt.ArrayLike, bias: npt.ArrayLike | None) -> FloatArray:
        g = np.zeros(P0.Kg)
        g[:P0.K] = theta
        b0 = np.zeros((nrec, n)) if bias is None else np.asarray(bias, float)
        if P0.nb:
            g[P0.K:P0.K + nrec * P0.nb] = b0[:, list(st.bias_states)].ravel()
        if P0.nc:
            g[P0.K + nrec * P0.nb:] = c0[:, list(st.bias_outputs)].ravel()
        return g

    g = pack(theta0, bias0)
    candidates = [g] + [pack(t, b) for t, b in starts]

    L_final = min(target(gc) for gc in candidates)      # the most unstable start decides
    notes: list[str] = []
    if L_final < target(g):
        notes.append(f"another start is more unstable than the first: segments of at most {L_final} samples to begin")
    L = L_final if not start_segment_samples else min(int(start_segment_samples), L_final)
    P = P0 if L == longest else _problem(st, dt, ins, outs, L, opts, obs, durations)
    # the global parameters, every segment's local ones and the free offsets of the differenced
    # outputs after gaps (:attr:`SegmentProblem.fitted`)
    nparam = P.fitted
    if P.N * q <= nparam:
        raise IdentificationError(f"output error: {P.N * q} measurements for {nparam} parameters "
                                  f"({P.S} segments with their initial states and offsets): too few samples")
    stages: list[SolverStage] = []
    total_it, shrinks, regrows, chosen = 0, 0, 0, 0
    warnings: list[str] = []
    first = True
    x0a = None if x0 is None else np.asarray(x0, float)
    xs: FloatArray | None = None         # (the local parameters: set by the first fit)
    while True:
        final = L >= L_final
        fit = LMFit(P, full, floor)
        budget = max_iterations if final else max(5, max_iterations // 2)
        stol = tol if final else max(tol, 0.1)
        if first:
            run, chosen, it = _first_fit(fit, P, candidates, x0a, budget, stol)
            total_it += it
            first = False
        else:
            assert xs is not None
            run = split_run(fit, g, xs, budget, stol)
            total_it += run.iterations
        g, xs, history, converged, reason = run.theta, run.local, run.history, run.converged, run.reason
        stages.append(SolverStage(segment_samples=int(P.L), segments=int(P.S), iterations=int(run.iterations),
                                  converged=bool(converged), reason=reason, cost=float(history[-1]),
                                  start=int(chosen) if len(stages) == 0 else None))
        new_target = target(g)
        if final and new_target >= REGROW * L and regrows < 1 and shrinks == 0:
            # the estimate allows longer segments than a more unstable start did: refit on them
            # (segments cost the information of the continuity between them)
            regrows += 1
            notes.append(f"the estimate allows segments of {new_target} samples (the start {L}): refitted on them")
            L_final = L = new_target
        elif final and (new_target >= 0.8 * L or shrinks >= 2):
            break
        elif final:                      # the estimate is more unstable than these segments allow
            shrinks += 1
            notes.append(f"the estimate is more unstable than segments of {L} samples allow: cut to {new_target}")
            L_final = L = new_target
        else:
            L_final = new_target
            L = min(2 * L, L_final)
        X = P.simulate(g, xs, boundary=True)[0]
        P_new = _problem(st, dt, ins, outs, L, opts, obs, durations)
        xs = _carry_states(P, X, P_new, g)
        P = P_new
    # final statistics at the estimate
    names = _names(st, nrec)
    X, Y, V, R, cov, cov_c, cov_all, noise_model = final_bounds(P, g, xs, full, floor, names, warnings)
    res_list = P.per_record(V)
    if not converged:
        warnings.append(f"output error did not converge: {reason}")
    _, b, c = P.unpack(g)
    return OEResult(names=names, theta=g.copy(), cov=cov, cov_colored=cov_c, n_structural=P.K,
                    segments=P.segments, x0=X[:, 0].copy(), x0_boundary=xs[:, :n].copy(), bias=b, out_bias=c, R=R, states=P.per_record(X),
                    outputs=P.per_record(Y), residuals=res_list, iterations=total_it, cost=history[-1],
                    cost_history=history, converged=converged, reason=reason, segment_samples=int(P.L),
                    stages=stages, warnings=warnings, cov_colored_all_lags=cov_all, shooting_notes=notes,
                    noise_model=noise_model.summary())


@dataclass(frozen=True)
class Prediction:
    """Simulated model states (N_r, n) and outputs (N_r, q) per record (NaN where the
    simulation overflows)."""

    states: list[FloatArray]
    outputs: list[FloatArray]


def predict(st: Structure, dt: float, inputs: Sequence[npt.ArrayLike], outputs: Sequence[npt.ArrayLike],
            theta: npt.ArrayLike, options: OEOptions | None = None, *, bias: npt.ArrayLike | None = None,
            out_bias: npt.ArrayLike | None = None, x0: npt.ArrayLike | None = None,
            durations: Sequence[FloatArray | None] | None = None) -> Prediction:
    """Simulate a model over the records' segments (``options.segment_samples``, its hold and
    measurement model, as :func:`output_error`), each started from the state that best matches
    its first measured sample (least squares through C), or from ``x0`` (S, n)."""
    opts = options or OEOptions()
    nrec = len(inputs)
    ins = [np.asarray(u, float).reshape(len(np.asarray(u)), -1) for u in inputs]
    outs = [np.asarray(z, float).reshape(len(np.asarray(z)), -1) for z in outputs]
    P = _problem(st, dt, ins, outs, opts.segment_samples, opts, None, durations)
    b = np.zeros((nrec, st.n)) if bias is None else np.asarray(bias, float)
    c = np.zeros((nrec, st.q)) if out_bias is None else np.asarray(out_bias, float)
    g = np.concatenate([np.asarray(theta, float), b[:, list(st.bias_states)].ravel(),
                        c[:, list(st.bias_outputs)].ravel()])
    loc = P.initial_states(g) if x0 is None else np.asarray(x0, float)
    X, Y, _ = P.simulate(g, loc)
    X = np.where(np.isfinite(X), X, np.nan)
    Y = np.where(np.isfinite(Y), Y, np.nan)
    return Prediction(P.per_record(X), P.per_record(Y))
