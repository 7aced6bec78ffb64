"""Output error on intervals of unequal length (per-revolution means, each revolution its own
length): the simulation, the state and bias sensitivities and the initial-state sensitivities
of a :class:`~samara_cli.sysid.oe_problem.SegmentProblem` whose every interval has its own
discretisation (:func:`samara_cli.sysid.oe_steps.step_matrices`).

The per-interval matrices are stored side by side (``StepMatrices.F`` = [Φ | G | G1]) and, when
most lengths are distinct, in position order, so that a step is one batched product per sample
position over all segments with no gather; the parameter directions are taken at a few nodes of
interval length and applied to the products (:meth:`SensitivityNodes.contract`), never
interpolated into per-sample matrices.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.oe_steps import SensitivityNodes, StepMatrices
from samara_cli.sysid.statespace import discretize_steps

if TYPE_CHECKING:
    from samara_cli.sysid.oe_problem import SegmentProblem

FloatArray = npt.NDArray[np.float64]


def simulate_steps(P: SegmentProblem, g: FloatArray, b: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """States at the interval starts X and interval means Xm (L, S, n) with every interval
    discretised over its own length (exact: one matrix exponential per distinct length,
    batched, :meth:`SegmentProblem.steps`), x(i) = Φ(Tᵢ₋₁) x(i−1) + G(Tᵢ₋₁) taps(i) + G1(Tᵢ₋₁) b."""
    n, L, S = P.st.n, P.L, P.S
    sm = P.steps(g)
    F = P.per_position(sm.F)                                       # (L, S, n, n + J·m + n)
    Jm = P.taps.shape[-1]
    z = np.empty((L, S, 2 * n + Jm))                                  # [x; taps; b] per position
    z[..., n + Jm:] = b[P.rec][None]
    z[:-1, :, n:n + Jm] = P.taps[1:]
    z[-1, :, n:n + Jm] = 0.0
    # x(i) = [Φ | G | G1](Tᵢ₋₁) [x(i−1); taps(i); b]: one product per position over all segments
    # with the state written into z first (the drive is not formed apart)
    z[:-1][~P.v[1:], n:] = 0.0            # (no drive into padding: the state propagates freely)
    z[0, :, :n] = x0
    for i in range(1, L):      # over positions within a segment; all segments at once
        np.einsum("snk,sk->sn", F[i - 1], z[i - 1], out=z[i, :, :n])
    X = z[..., :n].copy()
    if not P.average:
        return X, X
    assert sm.Fb is not None
    z[..., n:n + Jm] = P.ctaps
    z[..., n + Jm:] = b[P.rec][None]
    Xm: FloatArray = np.einsum("lsnk,lsk->lsn", P.per_position(sm.Fb), z)
    return X, Xm


def state_sensitivities(P: SegmentProblem, sm: StepMatrices, bn: SensitivityNodes, X: FloatArray, b: FloatArray,
                        with_bias: bool = False) -> tuple[FloatArray, FloatArray | None]:
    """Intervals of unequal length: the sensitivities of the states (interval means for
    averaged data) to the structural parameters, (L, S, K·n): propagated with every
    interval's own Φ (:meth:`SegmentProblem.steps`), driven by the parameter directions of its
    bin of lengths (:meth:`SegmentProblem.binned`). With ``with_bias`` also the states'
    (means') response to unit constant equation biases, (L, S, n_b, n), through the same
    recursion."""
    n, K, S, L = P.st.n, P.K, P.S, P.L
    bb = b[P.rec]
    # the drive into position i uses interval i−1's directions: contracted at every
    # position with its own interval, then shifted by one
    # (the three drives in one product per node: inputs side by side, directions stacked)
    Jm = P.taps.shape[-1]
    drv = np.empty((L, S, 2 * n + Jm))
    drv[..., :n] = X
    drv[:-1, :, n:n + Jm] = P.taps[1:]
    drv[-1, :, n:n + Jm] = 0.0
    drv[..., n + Jm:] = bb[None]
    ib = _columns(P.st.bias_states if with_bias else (), n)
    nb = len(P.st.bias_states) if with_bias else 0
    # the structural drives C[i−1] into position i (zero on padding), used in place: no shifted copy
    Cd = bn.contract(drv, bn.drive).reshape(L, S, K, n)
    Cd[:-1][~P.v[1:]] = 0.0
    PhiT = P.per_position(sm.PhiT)                                   # (L, S, n, n), contiguous
    # the structural sensitivities (L, S, K, n) and the bias responses (L, S, n_b, n) as two
    # contiguous recursions (no strided copy of the K rows out of a joint array afterwards)
    XS = np.empty((L, S, K, n))
    XS[0] = 0.0
    XB = np.zeros((L, S, nb, n)) if nb else None
    G1T = np.swapaxes(P.per_position(sm.G1)[..., ib], 2, 3) if nb else None    # (L, S, n_b, n)
    for i in range(1, L):      # over positions within a segment
        np.matmul(XS[i - 1], PhiT[i - 1], out=XS[i])
        XS[i] += Cd[i - 1]
        if XB is not None and G1T is not None:     # driven by G1(Tᵢ₋₁) of each bias state
            np.matmul(XB[i - 1], PhiT[i - 1], out=XB[i])
            XB[i] += G1T[i - 1]
    if P.average:
        assert sm.G1b is not None and sm.PhibT is not None and bn.mean is not None
        PhibT = P.per_position(sm.PhibT)
        XS = np.matmul(XS, PhibT)
        drv[..., n:n + Jm] = P.ctaps
        XS += bn.contract(drv, bn.mean).reshape(L, S, K, n)
        if XB is not None:
            XB = np.matmul(XB, PhibT)
            XB += np.swapaxes(P.per_position(sm.G1b)[..., ib], 2, 3)
    out: FloatArray = XS.reshape(L, S, K * n)
    return out, XB


def _columns(idx: tuple[int, ...] | list[int], n: int) -> slice | list[int]:
    """An index of the last axis: a slice when it is every one of n in order (a view, not the
    gather of a list index)."""
    return slice(None) if list(idx) == list(range(n)) else list(idx)


def initial_state_sensitivities(P: SegmentProblem, steps: StepMatrices, C: FloatArray) -> FloatArray:
    """Unequal intervals: the outputs' sensitivities to each segment's initial state,
    C Φ̄(Tᵢ) Φ(Tᵢ₋₁)···Φ(T₀) (C Φ(Tᵢ₋₁)···Φ(T₀) for point samples), in the first n of the n_l
    columns of (L, S, q, n_l) (zero for fixed initial states; the caller adds the running sums
    and offsets of the differenced outputs)."""
    n = P.st.n
    out = np.zeros((P.L, P.S, P.st.q, P.nl))
    if P.x0_fixed is None:
        Pw = transitions(P, steps)
        if P.average:
            assert steps.Phib is not None
            out[..., :n] = np.matmul(np.matmul(C, P.per_position(steps.Phib)), Pw)
        else:
            out[..., :n] = np.matmul(C, Pw)
    return out


def transitions(P: SegmentProblem, steps: StepMatrices) -> FloatArray:
    """The state transitions Φ(Tᵢ₋₁)···Φ(T₀) from each segment's start, (L, S, n, n) (the
    identity at i = 0); the last one is kept (``P.transition_cache``, keyed by ``steps``: the
    initial-state sensitivities and :func:`shifted_states` at the same point share it)."""
    kept = P.transition_cache
    if kept is not None and kept[0] is steps:
        return kept[1]
    n = P.st.n
    PhiI = P.per_position(steps.Phi_c)
    Pw = np.empty((P.L, P.S, n, n))
    Pw[0] = np.eye(n)
    for i in range(1, P.L):   # over positions within a segment
        np.matmul(PhiI[i - 1], Pw[i - 1], out=Pw[i])
    Pw.flags.writeable = False
    P.transition_cache = (steps, Pw)
    return Pw


def shifted_states(P: SegmentProblem, steps: StepMatrices, X: FloatArray, Xm: FloatArray,
                   dx: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The states X and interval means Xm (L, S, n) of :func:`simulate_steps` with every
    segment's initial state moved by dx (S, n), without another simulation: the recursion is
    linear in x0, so X + Φ(Tᵢ₋₁)···Φ(T₀) dx, and Xm + Φ̄(Tᵢ) times that for averaged data
    (equal to a new simulation up to rounding)."""
    dX = np.einsum("lsij,sj->lsi", transitions(P, steps), dx)
    X1 = X + dX
    if not P.average:
        return X1, X1
    assert steps.Phib is not None
    Xm1: FloatArray = Xm + np.einsum("lsij,lsj->lsi", P.per_position(steps.Phib), dX)
    return X1, Xm1


def direction_nodes(P: SegmentProblem, A: FloatArray, B: FloatArray) -> SensitivityNodes:
    """The parameter directions of the discretisation at the problem's nodes of interval length
    (:meth:`SegmentProblem.binned`), stacked for :meth:`SensitivityNodes.contract`."""
    st = P.st
    # every node in one batched exponential (each node scaled by its own norm: the same as a
    # discretisation per node, without a Python loop over them)
    d = discretize_steps(A, B, P.node_values, st.dA, st.dB, hold=P.hold, average=P.average)

    def flat(dM: FloatArray | None, taps: bool = False) -> FloatArray:
        """(U, K, a, b) -> (U, b, K·a) (:func:`flat_dirs`); tap directions (U, K, J, n, m) ->
        (U, J·m, K·n) (:func:`flat_tap_dirs`)."""
        assert dM is not None
        if taps:
            U, K, J, n, m = dM.shape
            return np.transpose(dM, (0, 2, 4, 1, 3)).reshape(U, J * m, K * n)
        return np.transpose(dM, (0, 3, 1, 2)).reshape(dM.shape[0], dM.shape[3], -1)

    drive = np.concatenate([flat(d.dPhi), flat(d.dG, True), flat(d.dG1)], axis=1)
    mean = np.concatenate([flat(d.dPhib), flat(d.dGb, True), flat(d.dG1b)], axis=1) if P.average else None
    return SensitivityNodes(index=P.node_index, frac=P.node_frac, groups=P.node_groups, drive=drive, mean=mean)
