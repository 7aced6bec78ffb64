"""The data of the output-error problem laid out on shooting segments (:class:`SegmentData`),
the part of :class:`~samara_cli.sysid.oe_problem.SegmentProblem` that does not depend on the
parameters.

Layout: the records are cut into S segments of at most L samples (:func:`split_segments`);
sample i of segment s holds inputs, measurements and a mask that is False on padding and on
unobserved samples (a missing revolution, whose input is interpolated but whose outputs are
not data). Arrays are stored position-major, (L, S, ...) (why: the module docstring of
:mod:`.oe_problem`).

Differenced noise (outputs flagged in ``differenced``): the error of sample i is e(i+1) − e(i)
with e white (the mean over an interval from the values at its two ends). Its exact whitening
is the running sum: the residuals of such an output are compared as dt·Σ_{j≤i} (z(j) − y(j))
within each segment, minus a free offset per segment (the unknown e at the segment start),
which joins the initial state among the segment's local parameters. After a missing sample the
running sum has an offset of its own (nothing links e before and after the gap), profiled out
by a projection of the residuals and sensitivities (:meth:`SegmentData.restart_runs`).

Parameter vector g = [structural θ (K) | equation biases (R·n_b) | output biases (R·n_c)]
(:meth:`SegmentData.unpack`); the local parameters of each segment, its initial state x0 and
the offsets of its differenced outputs, (S, n + n_d), are kept separately.

Differenced noise with a white share (``ma_root`` c < 1 for an output of a record,
:mod:`samara_cli.sysid.noise_model`): the first-order moving average ε(i) − c ε(i−1), whitened by
the leaky running sum ε(i) = v(i) + c ε(i−1) scaled by √c (:meth:`SegmentData.leaky_sum`); the
free offset's column is cⁱ from the segment's start (after a gap, c to the power of the position
in the run), so every offset and projection below is by that column instead of a constant. With
c = 1 everywhere the arithmetic is that of plain running sums. (With ``noise = "full"`` and
outputs of different c, the offsets after a gap are projected out output by output, not in the
metric of the full R⁻¹: exact only for a diagonal R, the default.)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.oe_steps import node_groups, sensitivity_nodes
from samara_cli.sysid.statespace import HOLD_OFFSETS, Structure, input_taps

__all__ = ["SegmentData", "SegmentSpan", "split_segments"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
F = TypeVar("F", bound=np.floating[Any])
#: (record, start, stop) of a shooting segment
SegmentSpan = tuple[int, int, int]


def split_segments(lengths: Sequence[int], segment_samples: int | None) -> list[SegmentSpan]:
    """(record, start, stop) segments: each record cut into ⌈N/L⌉ near-equal parts of at most
    L samples (whole records when ``segment_samples`` is None or 0)."""
    segs: list[SegmentSpan] = []
    for r, n in enumerate(lengths):
        k = 1 if not segment_samples or segment_samples >= n else -(-n // int(segment_samples))
        edges = np.round(np.linspace(0, n, k + 1)).astype(int)
        segs += [(r, int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return segs


class SegmentData:
    """Output-error data on S segments × L samples (see the module docstring).

    Parameters
    ----------
    st : Structure
    dt : float
        Sample interval, s.
    inputs, outputs : list of ndarray (N_r, m), (N_r, q)
    segments : list of (record, start, stop)
    hold : {"zoh", "linear", "cubic", "parabolic", "quartic", "legendre"}
    observed : list of ndarray of bool (N_r,), optional
        Samples whose outputs are measurements (default all).
    average : bool
        Samples are interval means (see the module docstring).
    differenced : sequence of bool (q,), optional
        Outputs with differenced noise.
    durations : list of ndarray (N_r,), optional
        Averaged data: every interval's true length, s (see :meth:`SegmentProblem.simulate
        <samara_cli.sysid.oe_problem.SegmentProblem.simulate>`).
    ma_root : sequence of (q,) per record, optional
        Moving-average coefficient c of each output's differenced noise per record (1: purely
        differenced, the default; :func:`samara_cli.sysid.noise_model.ma_root`).
    initial : sequence of (n,) per record, optional
        Fixed initial states (model ``initial_state = "zero"`` or ``"first"``): each record is
        one segment started from its own, not estimated (the initial-state sensitivities are
        zero, so the local step leaves them where they are).
    positions : int, optional
        At least this many sample positions L (default: the longest segment; a :meth:`SegmentProblem.part
        <samara_cli.sysid.oe_problem.SegmentProblem.part>` has the whole problem's, so that its
        arrays join with the other part's).
    """

    def __init__(self, st: Structure, dt: float, inputs: Sequence[FloatArray], outputs: Sequence[FloatArray],
                 segments: Sequence[SegmentSpan], hold: str = "zoh", observed: Sequence[BoolArray] | None = None,
                 average: bool = False, differenced: Sequence[bool] | BoolArray | None = None,
                 durations: Sequence[FloatArray | None] | None = None,
                 initial: Sequence[Sequence[float]] | None = None, positions: int = 0,
                 ma_root: Sequence[Sequence[float]] | None = None) -> None:
        self.st, self.dt, self.hold, self.average = st, float(dt), hold, bool(average)
        #: the records and measurement model (:meth:`SegmentProblem.part <samara_cli.sysid.oe_problem.SegmentProblem.part>`)
        self._records = (inputs, outputs, observed, differenced, durations)
        self.ma_root = ma_root
        #: fixed initial states per record (R, n), or None (estimated per segment)
        self.x0_fixed: FloatArray | None = None
        if initial is not None:
            self.x0_fixed = np.asarray(initial, dtype=float).reshape(len(inputs), st.n)
            if len(segments) != len(inputs) or any(a != 0 or b != len(outputs[r]) for r, a, b in segments):
                raise ValueError("fixed initial states need whole records (one segment per record)")
        self.diff = np.zeros(st.q, dtype=bool) if differenced is None else np.asarray(differenced, dtype=bool)
        self.idiff = np.flatnonzero(self.diff)
        self.nd = len(self.idiff)
        self.nl = st.n + self.nd
        self.segments = list(segments)
        self.nrec = len(inputs)
        S = len(self.segments)
        L = max(max(b - a for _, a, b in self.segments), int(positions))
        m, q = st.m, st.q
        self.S, self.L = S, L
        offs = HOLD_OFFSETS[hold]
        J = len(offs)
        U = np.zeros((S, L, m))
        Z = np.zeros((S, L, q))
        mask = np.zeros((S, L), dtype=bool)
        dur = np.full((S, L), float(dt))
        # taps[i, s]: inputs driving the step i-1 -> i; with averages also ctaps[i, s], the
        # inputs of interval i (ctaps[i-1] = taps[i])
        taps = np.zeros((S, L, J * m))
        ctaps = np.zeros((S, L, J * m) if self.average else (0, 0, 0))
        rows = [input_taps(u, offs, cells=self.average, m=m).reshape(-1, J * m) for u in inputs]
        for s, (r, a, b) in enumerate(self.segments):  # over segments (a few per second of data)
            U[s, :b - a] = inputs[r][a:b, :m]            # ("legendre": the means, then the coefficients)
            Z[s, :b - a] = outputs[r][a:b]
            mask[s, :b - a] = True if observed is None else observed[r][a:b]
            taps[s, 1:b - a] = rows[r][a:b - 1]
            if self.average:
                ctaps[s, :b - a] = rows[r][a:b]
                dr = durations[r] if durations is not None else None
                if dr is not None:
                    dur[s, :b - a] = np.asarray(dr[a:b], dtype=float)
        tm: Callable[[npt.NDArray[Any]], npt.NDArray[Any]] = \
            lambda A: np.ascontiguousarray(np.swapaxes(A, 0, 1))   # noqa: E731 (position-major)
        self.U, self.Z, self.m, self.taps = tm(U), tm(Z), tm(mask), tm(taps)
        #: inputs of interval i, (L, S, J·m) (averaged data; empty otherwise)
        self.ctaps: FloatArray = tm(ctaps)
        #: every interval's own length, s (L, S) (averaged data; dt on padding)
        self.dur = tm(dur)
        self.stretch = self.average and bool(np.any(np.abs(dur / self.dt - 1.0) > 1e-12))
        #: the distinct interval lengths and each interval's index into them (``stretch``)
        self.dur_values, inv = np.unique(self.dur, return_inverse=True)
        self.dur_index = inv.reshape(self.dur.shape)
        #: every position's own matrices in position order (no gather) when most lengths are
        #: distinct (per-revolution intervals), else the distinct ones gathered by dur_index
        self.dense_steps = bool(self.stretch and len(self.dur_values) > 0.5 * self.dur.size)
        #: sensitivities of unequal intervals: nodes of interval length, each interval's lower
        #: node and its fraction of the way to the next (:meth:`SegmentProblem.binned`)
        self.node_values, self.node_index, self.node_frac = sensitivity_nodes(self.dur_values, self.dur_index)
        self.node_groups = node_groups(self.node_index, self.node_frac, len(self.node_values)) if self.stretch else ()
        self.length = np.array([b - a for _, a, b in self.segments])
        self.v = np.arange(L)[:, None] < self.length[None, :]           # (L, S) inside the segment
        self.mf = self.m.astype(float)
        self.rec = np.array([r for r, _, _ in self.segments], dtype=int)
        self._gap_runs()
        self._decays(ma_root)
        self.Zt = self._running(self.Z)                                   # measurements, whitened form
        self.K = len(st.names)
        self.nb, self.nc = len(st.bias_states), len(st.bias_outputs)
        self.Kg = self.K + self.nrec * (self.nb + self.nc)
        self.N = int(self.m.sum())
        self._unobserved = np.nonzero(~self.m)                             # (positions, segments)
        runs = np.split(self.idiff, np.flatnonzero(np.diff(self.idiff) > 1) + 1) if self.nd else []
        self._diff_runs = [(int(r[0]), int(r[-1]) + 1) for r in runs if len(r)]
        self.identity_output = (q == st.n and not np.any(st.dC) and not np.any(st.dD)
                                and np.array_equal(st.C0, np.eye(q)) and not np.any(st.D0))

    @property
    def mask(self) -> BoolArray:
        """Observed samples, (S, L)."""
        return self.m.T

    @property
    def fitted(self) -> int:
        """Parameters fitted, p: the global ones, every segment's local ones (initial state,
        offsets of the differenced outputs) and the free offset of each differenced output in
        every run of observed samples after a gap (profiled out by :meth:`restart_runs`)."""
        return int(self.Kg + self.S * self.nl + self.gap_runs * self.nd)

    @property
    def valid(self) -> BoolArray:
        """Samples inside their segment, (S, L)."""
        return self.v.T

    # -- parameters -----------------------------------------------------------------------
    def unpack(self, g: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Structural θ, equation biases b (R, n), output biases c (R, q) from g."""
        st = self.st
        b = np.zeros((self.nrec, st.n))
        c = np.zeros((self.nrec, st.q))
        o = self.K
        b[:, list(st.bias_states)] = g[o:o + self.nrec * self.nb].reshape(self.nrec, self.nb)
        o += self.nrec * self.nb
        c[:, list(st.bias_outputs)] = g[o:o + self.nrec * self.nc].reshape(self.nrec, self.nc)
        return g[:self.K], b, c

    def _decays(self, ma_root: Sequence[Sequence[float]] | None) -> None:
        """The moving-average coefficient of every segment's differenced outputs, ``c`` (S, n_d),
        and the free offsets' columns: ``offset_column`` (L, S, n_d), cⁱ from the segment's
        start, and ``decay`` (L, S, n_d), c to the power of each position within its run of
        observed samples (:meth:`restart_runs`). ``leaky`` is False (and these unused) when every
        c is 1."""
        self.c = np.ones((self.S, self.nd))
        if ma_root is not None and self.nd:
            roots = np.asarray(ma_root, dtype=float).reshape(self.nrec, self.st.q)
            if np.any(~np.isfinite(roots)) or np.any(roots <= 0) or np.any(roots > 1):
                raise ValueError("moving-average coefficients of differenced noise must be in (0, 1]")
            self.c = roots[self.rec][:, self.idiff]
        self.leaky = bool(self.nd and np.any(self.c < 1.0))
        if not self.leaky:
            return
        pos = np.arange(self.L)[:, None]
        # each position's distance from the start of its run (run 0 starts at the segment's start)
        start = np.zeros((self.L, self.S), dtype=np.intp)
        first = np.zeros_like(self.m)
        first[1:] = self.run[1:] != self.run[:-1]
        start[first] = np.broadcast_to(pos, first.shape)[first]
        start = np.maximum.accumulate(start, axis=0)
        with np.errstate(under="ignore"):
            self.offset_column = self.c[None] ** pos[..., None]
            self.decay = self.c[None] ** (pos - start)[..., None]

    def leaky_sum(self, A: npt.NDArray[F], c: FloatArray | None = None) -> npt.NDArray[F]:
        """In place, along the positions of a position-major array (L, S, n_d, ...) with c (S,
        n_d) (default :attr:`c`): the leaky running sum A(i) += c A(i−1) of the noise model
        (module docstring), scaled by √c, so that its innovations have the end-point error's
        variance whatever c (records of different shares then share one residual covariance R:
        ε(i) − c ε(i−1) has variance σ_e² (2 + r²) = σ_ε² (1 + c²), σ_ε² = σ_e² / c). One
        ``scipy.signal.lfilter`` per distinct c. Returns A."""
        from scipy.signal import lfilter

        cc = self.c if c is None else c
        for cv in np.unique(cc):
            sel = cc == cv
            scale = np.sqrt(cv).astype(A.dtype)
            if sel.all():
                A[...] = lfilter([scale], [1.0, -cv], A, axis=0)
            else:
                A[:, sel] = lfilter([scale], [1.0, -cv], A[:, sel], axis=0)
        return A

    def _running(self, Y: npt.NDArray[F]) -> npt.NDArray[F]:
        """Whitened form of position-major outputs (L, S, q, ...): the differenced outputs
        replaced by dt × their running sum over each segment's observed samples (padding and
        unobserved samples excluded: a missing revolution's output is not data, so it adds no
        term), leaky with a white share (:meth:`leaky_sum`), with a free offset per run of
        observed samples after a gap (:meth:`restart_runs`)."""
        if not self.nd:
            return Y
        out = Y.copy()
        m = self.m.reshape(self.m.shape + (1,) * (Y.ndim - 2))     # (unobserved samples: no term)
        with np.errstate(over="ignore", invalid="ignore"):
            if self.leaky:
                out[:, :, self.idiff] = self.dt * self.leaky_sum(np.where(m, Y[:, :, self.idiff], 0.0))
            else:
                out[:, :, self.idiff] = self.dt * np.cumsum(np.where(m, Y[:, :, self.idiff], 0.0), axis=0)
        return self.restart_runs(out)

    def _gap_runs(self) -> None:
        """The runs of observed samples that follow a gap inside a segment (see :meth:`restart_runs`):
        ``run`` (L, S), the index of each sample's run in its segment (0 up to the first gap), and the
        observed samples of the later runs in segment-major order with their run's group index."""
        m = self.m
        before = np.zeros_like(m)
        before[1:] = np.cumsum(m, axis=0)[:-1] > 0                        # an observed sample earlier
        prev = np.zeros_like(m)
        prev[1:] = m[:-1]
        #: index of every sample's run of observed samples in its segment (0 before the first gap)
        self.run = np.cumsum(m & ~prev & before, axis=0)
        seg, pos = np.nonzero((m & (self.run > 0)).T)                      # segment-major: runs contiguous
        key = seg * (self.L + 1) + self.run[pos, seg]
        self._gap_pos, self._gap_seg = pos, seg
        self._gap_starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, np.intp)
        self._gap_count = np.diff(np.r_[self._gap_starts, len(key)])
        #: runs of observed samples after a gap (each a free offset per differenced output)
        self.gap_runs = len(self._gap_starts) if self.nd else 0

    def restart_runs(self, A: npt.NDArray[F]) -> npt.NDArray[F]:
        """Remove, in place, the mean of the differenced outputs of A (L, S, q, ...) over each run of
        observed samples after a gap: the exact likelihood of differenced noise across a missing
        sample. The measurement of sample i is p(i+1) − p(i) of an end-point quantity p with white
        error e (displacement, crossing time); a missing sample k loses the only link between
        p(k) and p(k+1), so the running sum after it is the noise e(i+1) − e(k+1) about an unknown
        offset of its own, independent of the run before: a free parameter, profiled out by this
        projection of the residuals and of every sensitivity (without it, e(k) − e(k+1) would stay
        as a common shift of the rest of the segment, a low-frequency error the bounds ignore).
        Returns A."""
        if not self.gap_runs:
            return A
        idx = (self._gap_pos[:, None], self._gap_seg[:, None], self.idiff[None, :])
        vals = A[idx]                                                     # (n_sel, nd, ...)
        if self.leaky:    # (the projection on each run's offset column c^(position in the run))
            d = self.decay[self._gap_pos, self._gap_seg].astype(vals.dtype)
            d = d.reshape(d.shape + (1,) * (vals.ndim - 2))
            coef = np.add.reduceat(d * vals, self._gap_starts, axis=0) / np.add.reduceat(d * d, self._gap_starts, axis=0)
            A[idx] = vals - d * np.repeat(coef, self._gap_count, axis=0)
            return A
        cnt = self._gap_count.reshape((-1,) + (1,) * (vals.ndim - 1))
        mean = np.add.reduceat(vals, self._gap_starts, axis=0) / cnt.astype(vals.dtype)
        A[idx] = vals - np.repeat(mean, self._gap_count, axis=0)
        return A

    # -- per-record views -----------------------------------------------------------------
    def per_record(self, A3: npt.NDArray[F], mask: BoolArray | None = None) -> list[npt.NDArray[F]]:
        """Concatenate a per-segment array (S, L, ...) into per-record arrays, in time order,
        keeping the samples inside segments (or those of ``mask``, (S, L))."""
        keep = self.valid if mask is None else mask
        out = []
        for r in range(self.nrec):         # over records
            idx = np.flatnonzero(self.rec == r)
            # (one record: every segment in order, no gathered copy before the mask)
            out.append(A3[keep] if len(idx) == self.S else A3[idx][keep[idx]])
        return out
