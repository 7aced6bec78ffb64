"""The output-error problem on equal-length shooting segments, batched across segments.

Layout (:mod:`.oe_segments`, the data on the segments): the records are cut into S segments
of at most L samples (:func:`split_segments`). Arrays are stored position-major, (L, S, ...):
every segment has the same transition matrix, so the state recursion x(i) = Φ x(i−1) + e(i)
runs over the L sample positions with all segments in one contiguous matrix product per
position (a Python loop over i < L, never over the log), and every other product is a single
2-D matrix product over all samples with the parameter index innermost, without transposes. The sensitivities run
through the same recursion as the augmented system

    ∂x/∂θₖ (i) = Φ ∂x/∂θₖ (i−1) + Φₖ x(i−1) + Σⱼ Gⱼₖ u(i−1+oⱼ) + G1ₖ b,

with all K structural directions batched into the same products. The initial-state
sensitivities C Φⁱ and the bias sensitivities are the same for every segment and are computed
once per iteration, as (L, q, n) and (L, q, n_b) arrays.

Averaged data (``average``): each sample is the mean over its interval (a revolution), so the
recursion runs on the interval boundaries, x(i) the state at the start of interval i, and the
model output is the exact interval mean y(i) = C x̄(i) + D ū(i) + c with
x̄(i) = Φ̄ x(i) + Σⱼ Ḡⱼ ū(i+oⱼ) + Ḡ1 b (:func:`~samara_cli.sysid.statespace.discretize`), the
input reconstructed inside each interval from the interval means (its mean over every interval
is the measured one).

Differenced noise and the parameter vector: :mod:`.oe_segments`. The local parameters of each
segment (its initial state and the offsets of its differenced outputs) are eliminated by a
Schur complement in :mod:`.oe_solver`.

Intervals of unequal length (every revolution its own) are simulated and differentiated by
:mod:`.oe_unequal`; the sensitivities of equal intervals and the local-parameter step are
:mod:`.oe_sensitivity`; the normal equations built from them are :mod:`.oe_normal`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, overload

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.oe_normal import effective_sensitivities, normal_blocks, whitening
from samara_cli.sysid.oe_segments import SegmentData, SegmentSpan, split_segments
from samara_cli.sysid.oe_sensitivity import global_jacobian, linear_scan, local_jacobian, powers, refine_locals
from samara_cli.sysid.oe_steps import SensitivityNodes, StepMatrices, step_matrices, thin
from samara_cli.sysid.oe_unequal import direction_nodes, shifted_states, simulate_steps
from samara_cli.sysid.partsum import WHOLE, PartSum
from samara_cli.sysid.statespace import Discrete, Structure, discretize

__all__ = ["SegmentProblem", "Sensitivities", "effective_sensitivities", "normal_blocks", "split_segments", "whitening"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
#: the global sensitivities are float64, or float32 while iterating (:meth:`SegmentProblem.simulate`)
FloatingArray = npt.NDArray[np.floating[Any]]
F = TypeVar("F", bound=np.floating[Any])


@dataclass
class Sensitivities:
    """Output sensitivities at one parameter point (whitened form).

    Attributes
    ----------
    Jg : ndarray (L, S, q, Kg)
        To the global parameters, position-major, zero on masked samples.
    Jl : ndarray (L, S, q, n_l)
        To each segment's local parameters (initial state: C Φⁱ, or C Φ̄ Φⁱ for averaged data;
        then the offsets of the differenced outputs; apply the mask).
    """

    Jg: FloatingArray
    Jl: FloatArray


class SegmentProblem(SegmentData):
    """Output-error problem on S segments × L samples: the data of :class:`SegmentData` (the same
    parameters) with its simulation, sensitivities and the results kept between calls (see the
    module docstring)."""

    def __init__(self, st: Structure, dt: float, inputs: Sequence[FloatArray], outputs: Sequence[FloatArray],
                 segments: Sequence[SegmentSpan], hold: str = "zoh", observed: Sequence[BoolArray] | None = None,
                 average: bool = False, differenced: Sequence[bool] | BoolArray | None = None,
                 durations: Sequence[FloatArray | None] | None = None,
                 initial: Sequence[Sequence[float]] | None = None, positions: int = 0,
                 ma_root: Sequence[Sequence[float]] | None = None) -> None:
        super().__init__(st, dt, inputs, outputs, segments, hold, observed, average, differenced, durations, initial,
                         positions, ma_root)
        #: totals over the parts when this problem is one part of a split one (:meth:`part`)
        self.parts: PartSum = WHOLE
        self._steps_cache: tuple[bytes, StepMatrices] | None = None
        self._bins_cache: tuple[bytes, SensitivityNodes] | None = None
        self._jl_cache: tuple[StepMatrices, bytes, FloatArray] | None = None
        #: unequal intervals: the last simulated states (key, X, Xm), position-major, and the
        #: state transitions of :func:`~samara_cli.sysid.oe_unequal.transitions`
        self._states_cache: tuple[bytes, FloatArray, FloatArray] | None = None
        self.transition_cache: tuple[StepMatrices, FloatArray] | None = None
        #: the last normal equations (:func:`~samara_cli.sysid.oe_normal.normal_blocks`)
        self.blocks_cache: tuple[Sensitivities, FloatArray, bytes, tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                                                         FloatArray]] | None = None
        #: the last simulation with sensitivities (the final bounds ask for the converged point's again)
        self._jac_cache: tuple[bytes, tuple[FloatArray, FloatArray, FloatArray, Sensitivities]] | None = None
        #: the powers of the last Φ (:meth:`phi_powers`)
        self._powers_cache: tuple[FloatArray, FloatArray] | None = None
        #: the last discretisation without and with the parameter directions (:meth:`_discrete`)
        self._discrete_cache: dict[bool, tuple[bytes, tuple[Discrete, FloatArray, FloatArray, FloatArray,
                                                            FloatArray]]] = {}

    def part(self, index: slice, parts: PartSum) -> SegmentProblem:
        """The problem on the segments ``index`` as one part of this one, split by segments
        (:mod:`samara_cli.sysid.oe_split`): its own residuals, sensitivities and local
        parameters, every global quantity a total over the parts through ``parts``
        (:mod:`samara_cli.sysid.partsum`), and N the count of this whole problem's observed
        samples. Estimated initial states only (fixed ones need one segment per record)."""
        if self.x0_fixed is not None:
            raise ValueError("a problem with fixed initial states is not split")
        inputs, outputs, observed, differenced, durations = self._records
        out = SegmentProblem(self.st, self.dt, inputs, outputs, self.segments[index], self.hold, observed,
                             self.average, differenced, durations, positions=self.L, ma_root=self.ma_root)
        out.N, out.parts = self.N, parts
        return out

    # -- parameters -----------------------------------------------------------------------
    def initial_states(self, g: FloatArray) -> FloatArray:
        """Local parameters (S, n_l): x0 by least squares through C from each segment's first
        observed sample, then the best offsets of the differenced outputs."""
        th, _, c = self.unpack(g)
        _, _, C, D = self.st.matrices(th)
        if self.x0_fixed is not None:
            return self.with_offsets(g, self.x0_fixed[self.rec])
        first = np.argmax(self.m, axis=0)
        idx = np.arange(self.S)
        y0 = self.Z[first, idx] - self.U[first, idx] @ D.T - c[self.rec]
        return self.with_offsets(g, (np.linalg.pinv(C) @ y0.T).T)

    def with_offsets(self, g: FloatArray, x0: npt.ArrayLike) -> FloatArray:
        """Local parameters from initial states x0 (S, n): the offsets that minimise each
        segment's differenced-output residuals (their masked mean) appended."""
        loc = np.zeros((self.S, self.nl))
        loc[:, :self.st.n] = x0 if self.x0_fixed is None else self.x0_fixed[self.rec]
        if self.nd:
            V = self.simulate(g, loc)[2][..., self.idiff]                # (S, L, nd)
            if self.leaky:     # (least squares on the first run's offset column, :meth:`_decays`)
                col = np.swapaxes(self.offset_column * (self.m & (self.run == 0))[..., None], 0, 1)
                with np.errstate(invalid="ignore", over="ignore"):
                    loc[:, self.st.n:] = np.nan_to_num((col * V).sum(axis=1) / np.maximum((col * col).sum(axis=1),
                                                                                        1e-300))
                return loc
            cnt = np.maximum((self.m & (self.run == 0)).sum(axis=0), 1)[:, None]   # (the first run's offset)
            with np.errstate(invalid="ignore", over="ignore"):
                loc[:, self.st.n:] = np.nan_to_num(V.sum(axis=1) / cnt)
        return loc

    # -- simulation -----------------------------------------------------------------------
    def recursion(self, Phi: npt.NDArray[F], x0: npt.ArrayLike, drive: npt.NDArray[F]) -> npt.NDArray[F]:
        """x(0) = x0, x(i) = Φ x(i−1) + drive(i) for position-major drives (L, B, n)
        (B = S, or S·K flattened), all rows in one product per position."""
        return linear_scan(np.ascontiguousarray(Phi, dtype=drive.dtype), x0, drive)

    def _discrete(self, g: FloatArray, jac: bool) -> tuple[Discrete, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The discretisation at g (with the parameter directions when ``jac``), its biases and
        C, D; the last one of each kind is kept (a trial point is discretised for its
        simulation and again for the re-solve of its local parameters); read only."""
        key = np.ascontiguousarray(g, dtype=float).tobytes()
        kept = self._discrete_cache.get(jac)
        if kept is not None and kept[0] == key:
            return kept[1]
        th, b, c = self.unpack(g)
        A, B, C, D = self.st.matrices(th)
        with np.errstate(over="ignore", invalid="ignore"):   # a wild trial step: inf, rejected by its cost
            d = discretize(A, B, self.dt, self.st.dA if jac else None, self.st.dB if jac else None, hold=self.hold,
                           average=self.average)
        out = (d, b, c, C, D)
        self._discrete_cache[jac] = (key, out)
        return out

    @overload
    def simulate(self, g: FloatArray, loc: npt.ArrayLike, jac: Literal[False] = False, boundary: bool = False,
                 precise: bool = True) -> tuple[FloatArray, FloatArray, FloatArray]: ...

    @overload
    def simulate(self, g: FloatArray, loc: npt.ArrayLike, jac: Literal[True], boundary: bool = False,
                 precise: bool = True) -> tuple[FloatArray, FloatArray, FloatArray, Sensitivities]: ...

    def simulate(self, g: FloatArray, loc: npt.ArrayLike, jac: bool = False, boundary: bool = False,
                 precise: bool = True) -> (tuple[FloatArray, FloatArray, FloatArray]
                                           | tuple[FloatArray, FloatArray, FloatArray, Sensitivities]):
        """Model states X (S, L, n) at the samples (with averages: the interval means; with
        ``boundary`` the states at the interval starts), model outputs Y (S, L, q), masked
        residuals V (S, L, q) in the whitened form (views of position-major arrays), and with
        ``jac`` the :class:`Sensitivities`. ``loc`` (S, n_l), or initial states (S, n).
        Overflowing simulations give inf/NaN (not raised).

        Intervals of unequal length (``durations``): every interval is discretised exactly over
        its own length Tᵢ (one matrix exponential per distinct length, batched,
        :func:`step_matrices`; the input polynomial of the hold stretched with the interval),
        whatever the spread of the lengths. Their sensitivities propagate with the same Φ(Tᵢ);
        the parameter directions of the discretisation are computed at every distinct length
        when there are at most :data:`~samara_cli.sysid.oe_steps.SENSITIVITY_MAX_NODES`, else at nodes 1 % apart and
        interpolated linearly (relative error ~1e-5; the residuals, hence the optimum, are
        exact either way). With ``precise=False`` the sensitivities to the
        global parameters are computed in single precision (relative error ~1e-7: a step
        direction changed by far less than the 0.01 standard deviations of the convergence
        test; the final bounds use double precision)."""
        st = self.st
        n, m, S, L = st.n, st.m, self.S, self.L
        loc = np.asarray(loc, dtype=float)
        if loc.shape[1] < self.nl:
            loc = np.concatenate([loc, np.zeros((S, self.nl - loc.shape[1]))], axis=1)
        key = b""
        if jac:                          # (the last one is kept; its arrays are read only by the callers)
            key = self._jac_key(g, loc, precise, boundary)
            if self._jac_cache is not None and self._jac_cache[0] == key:
                return self._jac_cache[1]
        d, b, c, C, D = self._discrete(g, jac)
        J = len(d.offsets)
        with np.errstate(over="ignore", invalid="ignore"):
            x0 = loc[:, :n] if self.x0_fixed is None else self.x0_fixed[self.rec]
            if self.stretch:            # intervals of unequal length: each with its own matrices
                skey = np.ascontiguousarray(g, dtype=float).tobytes() + np.ascontiguousarray(x0).tobytes()
                if self._states_cache is not None and self._states_cache[0] == skey:
                    X, Xm = self._states_cache[1:]   # (read only; from :meth:`refine_locals`)
                else:
                    X, Xm = simulate_steps(self, g, b, x0)
                    self._states_cache = (skey, X, Xm)
            else:
                E = thin(self.taps.reshape(L * S, J * m), np.transpose(d.G, (0, 2, 1)).reshape(J * m, n)).reshape(L, S, n)
                E[1:] += (b @ d.G1.T)[self.rec][None]
                E *= self.v[..., None]
                X = self.recursion(d.Phi, x0, E)                              # (L, S, n)
                if self.average:
                    assert d.Phib is not None and d.Gb is not None and d.G1b is not None   # (discretised with average)
                    Gb = np.transpose(d.Gb, (0, 2, 1)).reshape(J * m, n)
                    Xm = (X.reshape(L * S, n) @ d.Phib.T + thin(self.ctaps.reshape(L * S, J * m), Gb)).reshape(L, S, n)
                    Xm += (b @ d.G1b.T)[self.rec][None]
                else:
                    Xm = X
            Y = (Xm.reshape(L * S, n) @ C.T + thin(self.U.reshape(L * S, m), D.T)).reshape(L, S, -1)
            Y += c[self.rec][None]
            Yt = self._running(Y)
            if self.nd:
                first = (self.run == 0)[..., None]                                   # (the first run's)
                Yt[:, :, self.idiff] += loc[None, :, n:] * (self.offset_column * first if self.leaky else first)
            V = np.where(self.m[..., None], self.Zt - Yt, 0.0)
        out = (np.swapaxes(X if boundary else Xm, 0, 1), np.swapaxes(Y, 0, 1), np.swapaxes(V, 0, 1))
        if not jac:
            return out
        with np.errstate(over="ignore", invalid="ignore"):
            sm = self.steps(g) if self.stretch else None
            bins = (sm, self.binned(g)) if sm is not None else None
            sens = Sensitivities(global_jacobian(self, d, X, Xm, b, C, np.float64 if precise else np.float32, bins),
                                 self.local_jacobian(d, C, sm))
        res = (*out, sens)
        self._jac_cache = (key, res)
        return res

    def _jac_key(self, g: FloatArray, loc: FloatArray, precise: bool, boundary: bool) -> bytes:
        """The key of a kept simulation with sensitivities (``loc`` padded to n_l columns)."""
        return (np.ascontiguousarray(g, dtype=float).tobytes() + np.ascontiguousarray(loc, dtype=float).tobytes()
                + bytes([precise, boundary]))

    def kept_simulation(self, g: FloatArray, loc: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                         Sensitivities] | None:
        """The kept simulation with (double-precision) sensitivities at (g, loc), as
        :meth:`simulate` returns it, or None when the last one was elsewhere."""
        loc = np.asarray(loc, dtype=float)
        if self._jac_cache is None or loc.shape != (self.S, self.nl):
            return None
        return self._jac_cache[1] if self._jac_cache[0] == self._jac_key(g, loc, True, False) else None

    def keep_simulation(self, g: FloatArray, loc: FloatArray,
                        parts: Sequence[tuple[FloatArray, FloatArray, FloatArray, Sensitivities]]) -> bool:
        """Keep, as the simulation with sensitivities at (g, loc), the parts' kept simulations
        (:meth:`kept_simulation` of the :meth:`part` problems in segment order) joined along
        the segments: the final bounds after a split fit then do not compute it again. Returns
        whether they fit (each part as long as this problem, all segments covered)."""
        if (sum(p[0].shape[0] for p in parts) != self.S or any(p[0].shape[1] != self.L for p in parts)
                or np.asarray(loc).shape != (self.S, self.nl)):
            return False

        def seg(arrays: Sequence[FloatArray]) -> FloatArray:
            # (S, L, ·) views of position-major arrays, as simulate returns them
            return np.swapaxes(np.concatenate([np.swapaxes(a, 0, 1) for a in arrays], axis=1), 0, 1)

        X, Y, V = seg([p[0] for p in parts]), seg([p[1] for p in parts]), seg([p[2] for p in parts])
        sens = Sensitivities(np.concatenate([p[3].Jg for p in parts], axis=1),
                             np.concatenate([p[3].Jl for p in parts], axis=1))
        self._jac_cache = (self._jac_key(g, np.asarray(loc, dtype=float), True, False), (X, Y, V, sens))
        return True

    def phi_powers(self, Phi: FloatArray) -> FloatArray:
        """Φ^i, i = 0..L−1, (L, n, n) (:func:`samara_cli.sysid.oe_sensitivity.powers`); the last
        one is kept, for the same Φ array (the bias responses and the initial-state
        sensitivities of one simulation ask for it); read only."""
        kept = self._powers_cache
        if kept is not None and kept[0] is Phi:
            return kept[1]
        out = powers(self, Phi)
        out.flags.writeable = False
        self._powers_cache = (Phi, out)
        return out

    def forget(self) -> None:
        """Drop every kept result (simulations, discretisations, sensitivities, normal
        equations): the next evaluations compute from scratch, as in a new problem. (A kept
        result is reused only at the exact same point, so this changes no result except in the
        last bits where a kept state was moved instead of simulated, :meth:`refine_locals`.)"""
        self._steps_cache = self._bins_cache = self._jl_cache = None
        self._states_cache = self.transition_cache = self.blocks_cache = self._jac_cache = None
        self._discrete_cache = {}
        self._powers_cache = None

    def steps(self, g: FloatArray) -> StepMatrices:
        """The discretisation over every distinct interval length at the structural
        parameters of g (:func:`step_matrices`; the last one is kept)."""
        th = g[:self.K]
        key = np.ascontiguousarray(th, dtype=float).tobytes()
        if self._steps_cache is not None and self._steps_cache[0] == key:
            return self._steps_cache[1]
        A, B, _, _ = self.st.matrices(th)
        sm = step_matrices(A, B, self.dur.ravel() if self.dense_steps else self.dur_values, self.hold, self.average)
        self._steps_cache = (key, sm)
        return sm

    def per_position(self, M: FloatArray) -> FloatArray:
        """Per-interval-length matrices (U, ...) of :meth:`steps` at every position, (L, S, ...)
        (a view when they are stored in position order)."""
        if self.dense_steps:
            return M.reshape(self.L, self.S, *M.shape[1:])
        out: FloatArray = M[self.dur_index]
        return out

    def binned(self, g: FloatArray) -> SensitivityNodes:
        """The parameter directions of the discretisation at nodes of interval length (every
        distinct length when there are few, else a geometric grid :data:`SENSITIVITY_NODE_RTOL`
        apart, interpolated linearly in between: relative error ~(rtol/2)²/2); the last one is
        kept."""
        th = g[:self.K]
        key = np.ascontiguousarray(th, dtype=float).tobytes()
        if self._bins_cache is not None and self._bins_cache[0] == key:
            return self._bins_cache[1]
        A, B, _, _ = self.st.matrices(th)
        out = direction_nodes(self, A, B)
        self._bins_cache = (key, out)
        return out

    def local_jacobian(self, d: Discrete, C: FloatArray, steps: StepMatrices | None = None) -> FloatArray:
        """Sensitivities of the (whitened-form) outputs to each segment's local parameters,
        (L, S, q, n_l): C Φⁱ (C Φ̄ Φⁱ for averages, Φ over the nominal dt), running sums over
        the segment's observed samples for the differenced outputs, then a unit column per
        differenced-output offset (:func:`samara_cli.sysid.oe_sensitivity.local_jacobian`). With
        ``steps`` the last result is kept (the solver asks for it at the same point in
        :meth:`refine_locals` and in the next :meth:`simulate`); it is read only."""
        key = C.tobytes()
        if steps is not None and self._jl_cache is not None and self._jl_cache[0] is steps and self._jl_cache[1] == key:
            return self._jl_cache[2]
        out = local_jacobian(self, d, C, steps)
        if steps is not None:
            out.flags.writeable = False
            self._jl_cache = (steps, key, out)
        return out

    def refine_locals(self, g: FloatArray, loc: FloatArray, V: FloatArray, N: int, concentrated: bool, full: bool,
                      floor: FloatArray) -> tuple[FloatArray, FloatArray]:
        """One Gauss–Newton step in the local parameters alone
        (:func:`samara_cli.sysid.oe_sensitivity.refine_locals`). Returns (loc, V). Unequal
        intervals: the states simulated at (g, loc) are moved to the new initial states
        (:func:`~samara_cli.sysid.oe_unequal.shifted_states`), so that the next simulation
        there (the next iteration's, with sensitivities) does not run the recursion again."""
        loc1, V1 = refine_locals(self, g, loc, V, N, concentrated, full, floor)
        n, kept = self.st.n, self._states_cache
        if self.stretch and self.x0_fixed is None and kept is not None:
            gb = np.ascontiguousarray(g, dtype=float).tobytes()
            if kept[0] == gb + np.ascontiguousarray(loc[:, :n], dtype=float).tobytes():
                X, Xm = shifted_states(self, self.steps(g), kept[1], kept[2], loc1[:, :n] - loc[:, :n])
                self._states_cache = (gb + np.ascontiguousarray(loc1[:, :n], dtype=float).tobytes(), X, Xm)
        return loc1, V1
