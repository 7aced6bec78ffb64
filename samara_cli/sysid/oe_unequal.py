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

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.oe_steps import SensitivityNodes, StepMatrices, flat_dirs, flat_tap_dirs
from samara_cli.sysid.statespace import discretize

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
    # the drive into position i: G(Tᵢ₋₁) taps(i) + G1(Tᵢ₋₁) b
    E = np.zeros((L, S, n))
    E[1:] = np.matmul(F[:-1, :, :, n:], z[:-1, :, n:, None])[..., 0]
    E *= P.v[..., None]
    PhiI = F[..., :n]
    X = np.empty((L, S, n))
    X[0] = x0
    for i in range(1, L):      # over positions within a segment; all segments at once
        X[i] = np.einsum("snk,sk->sn", PhiI[i - 1], X[i - 1]) + E[i]
    if not P.average:
        return X, X
    assert sm.Fb is not None
    z[..., n:n + Jm] = P.ctaps
    z[..., :n] = X
    Xm: FloatArray = np.matmul(P.per_position(sm.Fb), z[..., None])[..., 0]
    return X, Xm


def state_sensitivities(P: SegmentProblem, sm: StepMatrices, bn: SensitivityNodes, X: FloatArray, b: FloatArray,
                        with_bias: bool = False) -> tuple[FloatArray, FloatArray | None]:
    """Intervals of unequal length: the sensitivities of the states (interval means for
    averaged data) to the structural parameters, (L, S, K·n): propagated with every
    interval's own Φ (:meth:`SegmentProblem.steps`), driven by the parameter directions of its
    bin of lengths (:meth:`SegmentProblem.binned`). With ``with_bias`` also the states'
    (means') response to unit constant equation biases, (L, S, n_b, n), through the same
    recursion, rows K.. of the one propagated array)."""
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
    # rows K.. of the recursion: the bias responses, driven by G1(Tᵢ₋₁) of each bias state
    ES4 = np.empty((L, S, K + nb, n))
    ES4[0] = 0.0
    ES4[1:, :, :K] = bn.contract(drv, bn.drive)[:-1].reshape(L - 1, S, K, n)
    ES4[:, :, :K] *= P.v[..., None, None]
    if nb:
        ES4[1:, :, K:] = np.swapaxes(P.per_position(sm.G1)[:-1][..., ib], 2, 3)
    PhiT = np.swapaxes(P.per_position(sm.Phi), 2, 3)                # (L, S, n, n)
    XS = np.zeros((L, S, K + nb, n))
    for i in range(1, L):      # over positions within a segment
        np.matmul(XS[i - 1], PhiT[i - 1], out=XS[i])
        XS[i] += ES4[i]
    if P.average:
        assert sm.Phib is not None and sm.G1b is not None
        XS = np.matmul(XS, np.swapaxes(P.per_position(sm.Phib), 2, 3))
        assert bn.mean is not None
        drv[..., n:n + Jm] = P.ctaps
        XS[:, :, :K] += bn.contract(drv, bn.mean).reshape(L, S, K, n)
        if nb:
            XS[:, :, K:] += np.swapaxes(P.per_position(sm.G1b)[..., ib], 2, 3)
    out: FloatArray = np.ascontiguousarray(XS[:, :, :K]).reshape(L, S, K * n)
    return out, (XS[:, :, K:] if nb else None)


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
        PhiI = P.per_position(steps.Phi)
        Pw = np.empty((P.L, P.S, n, n))
        Pw[0] = np.eye(n)
        for i in range(1, P.L):   # over positions within a segment
            np.matmul(PhiI[i - 1], Pw[i - 1], out=Pw[i])
        if P.average:
            assert steps.Phib is not None
            out[..., :n] = np.matmul(np.matmul(C, P.per_position(steps.Phib)), Pw)
        else:
            out[..., :n] = np.matmul(C, Pw)
    return out


def direction_nodes(P: SegmentProblem, A: FloatArray, B: FloatArray) -> SensitivityNodes:
    """The parameter directions of the discretisation at the problem's nodes of interval length
    (:meth:`SegmentProblem.binned`), stacked for :meth:`SensitivityNodes.contract`."""
    st = P.st
    ds = [discretize(A, B, float(T), st.dA, st.dB, hold=P.hold, average=P.average) for T in P.node_values]

    def stack(name: str, fn: Callable[[FloatArray], FloatArray]) -> FloatArray:
        return np.array([fn(getattr(d, name)) for d in ds])

    drive = np.concatenate([stack("dPhi", flat_dirs), stack("dG", flat_tap_dirs), stack("dG1", flat_dirs)], axis=1)
    mean = (np.concatenate([stack("dPhib", flat_dirs), stack("dGb", flat_tap_dirs), stack("dG1b", flat_dirs)], axis=1)
            if P.average else None)
    return SensitivityNodes(index=P.node_index, frac=P.node_frac, groups=P.node_groups, drive=drive, mean=mean)
