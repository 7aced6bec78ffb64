"""Sensitivities of a :class:`~samara_cli.sysid.oe_problem.SegmentProblem` to its parameters:
to the global ones (structural θ and biases, :func:`global_jacobian`), to each segment's local
ones (initial state and offsets, :func:`local_jacobian`), and the Gauss–Newton step in the
local parameters alone (:func:`refine_locals`, variable projection).

The state sensitivities of equal intervals run through the same batched recursion as the
states (the augmented system of the module docstring of :mod:`.oe_problem`); those of
intervals of unequal length are :mod:`.oe_unequal`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.oe_linalg import lm_step, noise_covariance
from samara_cli.sysid.oe_normal import segment_gram, whiten, whitening
from samara_cli.sysid.oe_steps import SensitivityNodes, StepMatrices, flat_dirs, flat_tap_dirs, thin
from samara_cli.sysid.oe_unequal import initial_state_sensitivities, state_sensitivities
from samara_cli.sysid.statespace import Discrete

if TYPE_CHECKING:
    from samara_cli.sysid.oe_problem import SegmentProblem

FloatArray = npt.NDArray[np.float64]
#: the global sensitivities are float64, or float32 while iterating
FloatingArray = npt.NDArray[np.floating[Any]]
F = TypeVar("F", bound=np.floating[Any])


def powers(P: SegmentProblem, Phi: FloatArray) -> FloatArray:
    """Φ^i, i = 0..L−1, (L, n, n) (:func:`matrix_powers`)."""
    return matrix_powers(Phi, P.L)


def matrix_powers(Phi: npt.NDArray[F], count: int) -> npt.NDArray[F]:
    """Φ^i, i = 0..count−1, (count, n, n), by doubling: the first k powers times Φ^k give the
    next k, one batched product per doubling (log₂ count products instead of count). The
    rounding is a few times that of the power-by-power products (measured against 80-bit ones,
    300 powers of 5 × 5: median 3x, at most 20x), harmless for the sensitivities that use them."""
    n = Phi.shape[0]
    Pw = np.empty((count, n, n), dtype=Phi.dtype)
    if count:
        Pw[0] = np.eye(n)
    k = 1
    while k < count:               # over doublings (log₂ count)
        step = Phi if k == 1 else Pw[k - 1] @ Phi                    # Φ^k
        m = min(k, count - k)
        np.matmul(step, Pw[:m], out=Pw[k:k + m])
        k += m
    return Pw


#: linear_scan: position by position for records at most this long, or with more than
#: SCAN_MAX_ROWS numbers per position (B·n: there one product per position is bound by the
#: arithmetic, not by the call, and the chunked scan's three copies of the drives cost more than
#: they save; measured: 200 × 65 × 5 drives 0.69 ms by position, 1.41 ms chunked; 200 × 5 × 5
#: 0.64 ms against 0.21 ms)
SCAN_SEQUENTIAL = 32
SCAN_MAX_ROWS = 100


def linear_scan(Phi: npt.NDArray[F], x0: npt.ArrayLike, drive: npt.NDArray[F]) -> npt.NDArray[F]:
    """x(0) = x0, x(i) = Φ x(i−1) + drive(i), i = 1..L−1, for drives (L, B, n) and one Φ (n, n):
    all B rows at once.

    Up to :data:`SCAN_SEQUENTIAL` positions, or more than :data:`SCAN_MAX_ROWS` numbers per
    position, one batched product per position. Longer records of few rows in chunks of c ≈ √L
    positions (Blelloch's scan of a linear recurrence, in two levels): every chunk's recursion
    from a zero state, all chunks at once (c products); the states at the chunk ends, chained
    (L/c products); then every chunk's start state carried in by Φ^(j+1), j the position in the
    chunk (c products). The same sums in another order: equal to the position-by-position
    recursion up to rounding (2√L instead of L products: the states of a 200-sample record's
    five segments 3x faster).

    References
    ----------
    Blelloch, G. E., "Prefix sums and their applications", CMU-CS-90-190, 1990 (§1.4,
    first-order linear recurrences).
    """
    L, B, n = drive.shape
    PT = np.ascontiguousarray(Phi.T)
    if L <= SCAN_SEQUENTIAL or B * n > SCAN_MAX_ROWS:
        X = np.empty(drive.shape, dtype=drive.dtype)
        X[0] = x0
        for i in range(1, L):      # over positions within a segment
            np.matmul(X[i - 1], PT, out=X[i])
            X[i] += drive[i]
        return X
    c = int(np.ceil(np.sqrt(L)))
    M = -(-L // c)
    # chunk-major copy: Y[j, m] is position m·c + j (every chunk's j-th position contiguous)
    Z = np.zeros((M * c, B, n), dtype=drive.dtype)
    Z[1:L] = drive[1:]
    Z[0] = x0                     # x(0) as the drive of position 0 from a zero state
    Y = np.ascontiguousarray(np.swapaxes(Z.reshape(M, c, B * n), 0, 1)).reshape(c, M * B, n)
    tmp = np.empty((M * B, n), dtype=drive.dtype)
    for j in range(1, c):          # within every chunk, all chunks at once
        np.matmul(Y[j - 1], PT, out=tmp)
        Y[j] += tmp
    PTj = np.swapaxes(matrix_powers(Phi, c + 1)[1:], 1, 2)         # (Φ^(j+1))ᵀ, j = 0..c−1
    end = Y[c - 1].reshape(M, B, n).copy()                          # x at each chunk's last position
    for m in range(1, M):          # over chunks: carry the previous chunk's end state
        end[m] += end[m - 1] @ PTj[c - 1]
    carry = end[:-1].reshape(-1, n)
    Yc = Y.reshape(c, M, B, n)
    for j in range(c):             # every chunk's start state into its positions
        Yc[j, 1:] += (carry @ PTj[j]).reshape(M - 1, B, n)
    out: npt.NDArray[F] = np.swapaxes(Yc, 0, 1).reshape(M * c, B, n)[:L]
    return out


def local_jacobian(P: SegmentProblem, d: Discrete, C: FloatArray, steps: StepMatrices | None) -> FloatArray:
    """Sensitivities of the (whitened-form) outputs to each segment's local parameters,
    (L, S, q, n_l) (:meth:`SegmentProblem.local_jacobian`, which keeps the last one)."""
    n = P.st.n
    if steps is not None:                # unequal intervals: C Φ̄(Tᵢ) Φ(Tᵢ₋₁)···Φ(T₀) per segment
        out = initial_state_sensitivities(P, steps, C)
    else:
        Jl = np.zeros((P.L, P.st.q, P.nl))
        if P.average:
            assert d.Phib is not None          # (discretised with average)
            C = C @ d.Phib
        if P.x0_fixed is None:            # (fixed initial states: no sensitivity)
            Jl[..., :n] = np.einsum("an,lnk->lak", C, P.phi_powers(d.Phi))
        out = np.repeat(Jl[:, None], P.S, axis=1)
    if P.nd:
        # running sums over each segment's observed samples (:meth:`_running`)
        blk = out[:, :, P.idiff, :n] * P.m[:, :, None, None]
        out[:, :, P.idiff, :n] = P.dt * (P.leaky_sum(blk) if P.leaky else np.cumsum(blk, axis=0))
        out[:, :, P.idiff, n + np.arange(P.nd)] = P.offset_column if P.leaky else 1.0
        P.restart_runs(out)            # (the first run's offset: zero after a gap)
    return out


def refine_locals(P: SegmentProblem, g: FloatArray, loc: FloatArray, V: FloatArray, N: int, concentrated: bool,
                  full: bool, floor: FloatArray) -> tuple[FloatArray, FloatArray]:
    """One Gauss–Newton step in the local parameters alone, for the likelihood
    concentrated in R (the same step as :func:`samara_cli.sysid.oe_linalg.lm_step` with
    the global parameters held, undamped), from the residuals V (S, L, q) at (g, loc). The
    residuals are linear in the local parameters, so the new residuals are exact without
    another simulation (a part of a split problem: R and the Woodbury correction of the
    concentrated likelihood are totals over the parts, ``P.parts``). Returns (loc, V)."""
    st = P.st
    d, _, _, C, _ = P._discrete(g, False)
    R = noise_covariance(V, N, full, floor, P.parts)
    Jl = P.local_jacobian(d, C, P.steps(g) if P.stretch else None)
    w = whitening(R)
    Jw = whiten(w, Jl)
    Vw = np.swapaxes(V, 0, 1).reshape(-1, st.q) @ w.T                   # (L·S, q)
    Mll = segment_gram(Jw, Jw, P.mf)
    glq = np.einsum("lsan,lsa->sna", Jw, Vw.reshape(P.L, P.S, st.q))
    _, dl = lm_step(np.zeros((0, 0)), np.zeros((P.S, 0, P.nl)), Mll, np.zeros((0, st.q)), glq, 0.0,
                    N, concentrated, parts=P.parts)
    return loc + dl, V - np.einsum("lsaj,sj->sla", Jl, dl) * P.mask[..., None]


def global_jacobian(P: SegmentProblem, d: Discrete, X: FloatArray, Xm: FloatArray, b: FloatArray, C: FloatArray,
                    dtype: type[np.floating[Any]] = np.float64,
                     bins: tuple[StepMatrices, SensitivityNodes] | None = None) -> FloatingArray:
    """Jg (L, S, q, Kg) in the whitened form from position-major states X, Xm (L, S, n),
    computed in ``dtype`` (float32 halves the memory traffic of these, the largest arrays:
    ample for a Gauss–Newton direction, see :meth:`simulate`); with ``bins``, every interval
    with the matrices of its bin of lengths (unequal intervals)."""
    st = P.st
    n, q, m, K, S, L = st.n, st.q, st.m, P.K, P.S, P.L
    J = len(d.offsets)
    LS = L * S

    def f(a: npt.ArrayLike) -> FloatingArray:
        return np.asarray(a, dtype=dtype)

    # discretised with the directions (and with average, their step means)
    assert d.dPhi is not None and d.dG is not None and d.dG1 is not None
    Xf = f(X)
    XSm: FloatingArray
    JS: FloatingArray
    if bins is not None:
        XSm64, XBm = state_sensitivities(P, bins[0], bins[1], X, b, with_bias=P.nb > 0)
        XSm = f(XSm64)
    else:
        # structural drives into sample i: dPhi_k x(i-1) + dG_k taps(i) + dG1_k b, (L, S, K·n)
        ES: FloatingArray = np.empty((L, S, K * n), dtype=dtype)
        ES[0] = 0.0
        ES[1:] = (Xf[:-1].reshape(-1, n) @ f(flat_dirs(d.dPhi))).reshape(L - 1, S, K * n)
        ES[1:] += thin(f(P.taps[1:].reshape(-1, J * m)), f(flat_tap_dirs(d.dG))).reshape(L - 1, S, K * n)
        ES[1:] += f(b @ flat_dirs(d.dG1))[P.rec][None]
        XS = P.recursion(f(d.Phi), np.zeros((S * K, n), dtype), ES.reshape(L, S * K, n))   # (L, S·K, n)
        if P.average:   # interval means: Phib XS + dPhib x + dGb ctaps + dG1b b
            assert d.Phib is not None and d.dPhib is not None and d.dGb is not None and d.dG1b is not None
            XSm = (XS.reshape(-1, n) @ f(d.Phib.T)).reshape(LS, K * n)
            XSm += Xf.reshape(LS, n) @ f(flat_dirs(d.dPhib))
            XSm += thin(f(P.ctaps.reshape(LS, J * m)), f(flat_tap_dirs(d.dGb)))
            XSm = XSm.reshape(L, S, K * n)
            XSm += f(b @ flat_dirs(d.dG1b))[P.rec][None]
        else:
            XSm = XS
    if P.identity_output:           # y = x: no product with C, no C or D parameters
        JS = XSm.reshape(LS, K * q)
    else:
        JS = (XSm.reshape(-1, n) @ f(C.T)).reshape(LS, K * q)             # (L·S, K·q)
        JS += f(Xm).reshape(LS, n) @ f(flat_dirs(st.dC))
        if m:
            JS += thin(f(P.U.reshape(LS, m)), f(flat_dirs(st.dD)))
    Jg: FloatingArray = np.empty((L, S, q, P.Kg), dtype=dtype)
    Jg[..., :K] = np.swapaxes(JS.reshape(L, S, K, q), 2, 3)
    Jg[..., K:] = 0.0
    # bias sensitivities: the response to a unit constant bias, the same in every segment
    if P.nb:
        if bins is not None:
            assert XBm is not None                                 # (L, S, nb, n): C x per bias
            Yb = np.swapaxes(np.matmul(XBm, C.T), 2, 3)               # (L, S, q, nb)
        else:
            ib = list(st.bias_states)
            XB = bias_response(P, d.Phi, d.G1[:, ib])                    # (L, n, nb)
            if P.average:
                assert d.Phib is not None and d.G1b is not None
                XB = np.einsum("an,lnk->lak", d.Phib, XB) + d.G1b[:, ib][None]
            Yb = np.broadcast_to(np.einsum("an,lnk->lak", C, XB)[:, None], (L, S, q, P.nb))
    for r in range(P.nrec):           # over records: place each record's bias columns
        idx = np.flatnonzero(P.rec == r)
        # (a record's segments are consecutive: a slice, a view instead of a gather and a scatter)
        segs: slice | npt.NDArray[np.intp] = (slice(int(idx[0]), int(idx[-1]) + 1)
                                              if len(idx) and idx[-1] - idx[0] + 1 == len(idx) else idx)
        if P.nb:
            o = K + r * P.nb
            Jg[:, segs, :, o:o + P.nb] = Yb[:, segs]
        for j, a in enumerate(st.bias_outputs):
            Jg[:, segs, a, K + P.nrec * P.nb + r * P.nc + j] = 1.0
    # running sums of the differenced outputs (padding follows the samples of a segment,
    # so it does not enter the sums of the samples), in place on contiguous output runs
    Jg[P._unobserved] = 0.0          # (before the running sums: no term, :meth:`_running`)
    for a0, a1 in P._diff_runs:
        blk = Jg[:, :, a0:a1]
        if P.leaky:                # (the leaky sum of a white share, :meth:`SegmentData.leaky_sum`)
            j0 = int(np.searchsorted(P.idiff, a0))
            P.leaky_sum(blk, P.c[:, j0:j0 + a1 - a0])
        else:
            # (the running sum as one add per position: the same sequential sums as np.cumsum,
            # which over this strided slice is ~3x slower, 10 ms on the one-hour log)
            for i in range(1, L):      # over positions within a segment
                blk[i] += blk[i - 1]
        blk *= P.dt
    Jg[P._unobserved] = 0.0
    P.restart_runs(Jg)
    return Jg


def bias_response(P: SegmentProblem, Phi: FloatArray, G1b: FloatArray) -> FloatArray:
    """Zero-state response to unit constant biases: (L, n, nb), xb(i) = Φ xb(i−1) + G1b, i.e.
    xb(i) = Σ_{j<i} Φʲ G1b: the running sum of the powers of Φ (:meth:`SegmentProblem.phi_powers`,
    shared with the initial-state sensitivities) applied to G1b, instead of a recursion of L
    small products."""
    L, n = P.L, Phi.shape[0]
    out = np.zeros((L, n, G1b.shape[1]))
    if L > 1:
        np.cumsum(np.matmul(P.phi_powers(Phi)[:-1], G1b), axis=0, out=out[1:])
    return out
