"""Intervals of unequal length in output error: the exact discretisation over each interval's
own length, and the nodes of interval length at which the parameter directions are computed
(:class:`samara_cli.sysid.oe_problem.SegmentProblem` uses both).

Every interval is discretised exactly over its own length Tᵢ (:func:`step_matrices`): the
augmented matrix of :func:`~samara_cli.sysid.statespace.discretize` is Tᵢ·[A-part] + [input
chain], the chain generating the input polynomial in σ = s/Tᵢ, so each interval's input (its
mean and shifted-Legendre coefficients, over that interval's own length) is stretched with it.
For the 28 800 nearly equal lengths of a one-hour log this costs one scaling-and-squaring
exponential per anchor length and one matrix product of a truncated power series for all
intervals (not one exponential per interval: 0.01 s instead of 1–2 s per evaluation).

References
----------
Van Loan, C. F., "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
F = TypeVar("F", bound=np.floating[Any])


#: intervals of unequal length: the parameter directions of the discretisation are computed at
#: every distinct length when there are at most this many, else at nodes of length
#: SENSITIVITY_NODE_RTOL apart (relative, geometric) and interpolated linearly in between (the
#: simulation itself always uses every length exactly)
SENSITIVITY_MAX_NODES = 48
SENSITIVITY_NODE_RTOL = 0.01


def flat_dirs(dM: FloatArray) -> FloatArray:
    """(K, a, b) -> (b, K·a): x (.., b) @ out gives (.., K, a)."""
    return np.transpose(dM, (2, 0, 1)).reshape(dM.shape[2], -1)


def flat_tap_dirs(dG: FloatArray) -> FloatArray:
    """(K, J, n, m) -> (J·m, K·n): taps (.., J·m) @ out gives (.., K, n)."""
    K, J, n, m = dG.shape
    return np.transpose(dG, (1, 3, 0, 2)).reshape(J * m, K * n)


def thin(A: npt.NDArray[F], M: npt.NDArray[F]) -> npt.NDArray[F]:
    """A (r, k) @ M (k, c); with a single inner term (one input, zero-order hold) as an
    einsum: a BLAS product with k = 1 is several times slower (measured: 2.6 ms against
    0.7 ms for 28 800 × 1 × 65)."""
    out: npt.NDArray[F] = np.einsum("rk,kc->rc", A, M) if A.shape[1] == 1 else A @ M
    return out


def sensitivity_nodes(values: FloatArray, index: npt.NDArray[np.intp]) -> tuple[FloatArray, npt.NDArray[np.intp], FloatArray]:
    """Nodes of interval length for the sensitivities: (node lengths, each interval's lower
    node, its fraction of the way to the next node), see :data:`SENSITIVITY_MAX_NODES`."""
    if len(values) <= SENSITIVITY_MAX_NODES:
        return values, index, np.zeros(index.shape)
    lo, hi = np.log(values[0]), np.log(values[-1])
    k = max(int(np.ceil((hi - lo) / SENSITIVITY_NODE_RTOL)), 1)
    nodes = np.exp(np.linspace(lo, hi, k + 1))
    j = np.clip(np.searchsorted(nodes, values, side="right") - 1, 0, k - 1)
    frac = np.clip((values - nodes[j]) / (nodes[j + 1] - nodes[j]), 0.0, 1.0)
    return nodes, j[index], frac[index]


def node_groups(index: npt.NDArray[np.intp], frac: FloatArray, n_nodes: int
                ) -> tuple[tuple[npt.NDArray[np.intp], FloatArray], ...]:
    """Per node of interval length, the flat positions (into ``index.ravel()``) whose
    interpolation uses it and their weights: 1 − frac at the lower node, frac at the upper
    (see :class:`SensitivityNodes`)."""
    j, f = index.ravel(), frac.ravel()
    out = []
    for b in range(n_nodes):       # over nodes (at most a few hundred)
        lo, hi = j == b, (j + 1 == b) & (f > 0)
        rows = np.flatnonzero(lo | hi)
        w = np.where(lo[rows], 1.0 - f[rows], 0.0) + np.where(hi[rows], f[rows], 0.0)
        out.append((rows, w))
    return tuple(out)


@dataclass(frozen=True)
class SensitivityNodes:
    """The parameter directions of the discretisation at B nodes of interval length, stacked
    for the products of :func:`samara_cli.sysid.oe_unequal.state_sensitivities`: ``drive``
    (B, n + J·m + n, K·n) the directions of Φ, G (per tap and input), G1 one above the other,
    so that [x, taps, b] @ drive gives the drive of the state sensitivities; ``mean`` the same
    for Φ̄, Ḡ, Ḡ1 (averaged data). Each interval's are interpolated linearly between the nodes
    ``index`` and ``index + 1`` (``frac``, (L, S)), or taken at its own node (``frac`` zero);
    ``groups`` (:func:`node_groups`) lists, per node, the positions that use it and their
    weights."""

    def contract(self, X: FloatArray, A: FloatArray) -> FloatArray:
        """Σⱼ X[l, s, j] A(l, s)[j, :] for X (L, S, a) with every position's interpolated
        matrix of a stacked (B, a, c): (L, S, c). The interpolation is linear in the node
        matrices, so it is applied to the products: one matrix product over all positions,
        with each position's inputs weighted into the blocks of the nodes it uses (never the
        (L, S, a, c) interpolated matrices)."""
        L, S, a = X.shape
        LS, B = L * S, len(self.groups)
        Xf = X.reshape(LS, a)
        used = [b for b, (rows, _) in enumerate(self.groups) if len(rows)]
        if len(used) <= 4:
            # few nodes: [w₀ x, w₁ x, ...] @ [A₀; A₁; ...], one product
            Xw = np.zeros((LS, len(used) * a))
            for i, b in enumerate(used):   # over nodes (at most 4)
                rows, w = self.groups[b]
                if len(rows) == LS:
                    np.multiply(Xf, w[:, None], out=Xw[:, i * a:(i + 1) * a])
                else:
                    Xw[rows, i * a:(i + 1) * a] = Xf[rows] * w[:, None]
            out: FloatArray = (Xw @ A[used].reshape(len(used) * a, -1)).reshape(L, S, -1)
            return out
        acc = np.zeros((LS, A.shape[-1]))
        for b in range(B):                 # over nodes (at most a few hundred)
            rows, w = self.groups[b]
            if len(rows):
                acc[rows] += (Xf[rows] * w[:, None]) @ A[b]
        out = acc.reshape(L, S, -1)
        return out

    index: npt.NDArray[np.intp]
    frac: FloatArray
    groups: tuple[tuple[npt.NDArray[np.intp], FloatArray], ...]
    drive: FloatArray
    mean: FloatArray | None


@dataclass(frozen=True)
class StepMatrices:
    """The exact discretisation over each of U interval lengths, and for averaged data the
    interval means: x(i+1) = Φᵤ x(i) + Gᵤ taps + G1ᵤ b, x̄(i) = Φ̄ᵤ x(i) + Ḡᵤ taps + Ḡ1ᵤ b with
    u the index of interval i's length. Stored side by side, ``F`` = [Φ | G | G1] and
    ``Fb`` = [Φ̄ | Ḡ | Ḡ1], (U, n, n + J·m + n) (G flattened over the taps, tap-major), so a
    step is one product with [x; taps; b]; the blocks are views."""

    F: FloatArray
    Fb: FloatArray | None
    n: int

    @property
    def Phi(self) -> FloatArray:
        return self.F[..., :self.n]

    @property
    def G(self) -> FloatArray:
        return self.F[..., self.n:-self.n]

    @property
    def G1(self) -> FloatArray:
        return self.F[..., -self.n:]

    @property
    def Phib(self) -> FloatArray | None:
        return None if self.Fb is None else self.Fb[..., :self.n]

    @property
    def Gb(self) -> FloatArray | None:
        return None if self.Fb is None else self.Fb[..., self.n:-self.n]

    @property
    def G1b(self) -> FloatArray | None:
        return None if self.Fb is None else self.Fb[..., -self.n:]

    # contiguous copies for the per-position recursions: a batched product over segments with
    # a strided (view) operand is 3-5x slower than with a contiguous one (measured, 1067 × 5 × 5)
    @cached_property
    def Phi_c(self) -> FloatArray:
        """Φ (U, n, n), contiguous."""
        return np.ascontiguousarray(self.Phi)

    @cached_property
    def PhiT(self) -> FloatArray:
        """Φᵀ (U, n, n), contiguous."""
        return np.ascontiguousarray(np.swapaxes(self.Phi, -1, -2))

    @cached_property
    def PhibT(self) -> FloatArray | None:
        """Φ̄ᵀ (U, n, n), contiguous (averaged data)."""
        return None if self.Fb is None else np.ascontiguousarray(np.swapaxes(self.Fb[..., :self.n], -1, -2))


#: the Taylor series of :func:`step_matrices` is cut where its remainder bound falls below
#: TAYLOR_TOL (well under one rounding); anchors are spaced so that |δ|·‖M₁‖₁ ≤ TAYLOR_THETA and
#: |δ|/Tₐ ≤ TAYLOR_RATIO about each
TAYLOR_THETA = 0.5
TAYLOR_RATIO = 0.2
TAYLOR_TOL = 1e-18
TAYLOR_MAX_DEGREE = 40


def step_matrices(A: FloatArray, B: FloatArray, steps: FloatArray, hold: str, average: bool) -> StepMatrices:
    """:func:`~samara_cli.sysid.statespace.discretize` (without parameter directions) for
    every step length in ``steps`` (U,).

    The augmented matrix of the discretisation is T·Mx + Mc: the chain of integrators Mc that
    generates the input polynomial in s/T (σ ∈ [0, 1] over each interval) does not scale with
    T, so each interval's polynomial is stretched with it (the Legendre moments of a revolution
    are over that revolution's own length).

    Notes
    -----
    With D(T) = diag(1, T⁻ᵏ on the k-th input-chain block, 1), D (T·Mx + Mc) D⁻¹ = T·M₁ with the
    one matrix M₁ = Mx + Mc, so exp(T·Mx + Mc) = D⁻¹ exp(T·M₁) D: the columns of chain block k
    are those of exp(T·M₁) times T⁻ᵏ (the rows used, states and their integrals, have D = 1).
    For the many nearly equal T of per-revolution intervals, T = Tₐ + h·v (|v| ≤ 1) about a
    few anchors Tₐ: exp(T·M₁) = exp(Tₐ·M₁) Σₖ (h v M₁)ᵏ/k! (one scaling-and-squaring
    :func:`~samara_cli.sysid.statespace.expm` per anchor) and T⁻ᵏ = Tₐ⁻ᵏ (1 + (h/Tₐ) v)⁻ᵏ are
    power series in v, so every entry of [Φ | G | G1] (and of the interval means, with their
    1/T) is a power series in v whose coefficient matrices are formed once: all intervals near
    an anchor are one matrix product of the powers of v with them, truncated where the
    remainder bound is below 1e-18 relative (under the rounding of the exponential itself).
    Steps too few, or spread too far for a few anchors (or a matrix not finite), are
    exponentiated one by one (batched).

    References
    ----------
    Moler, C. and Van Loan, C., "Nineteen dubious ways to compute the exponential of a matrix,
    twenty-five years later", SIAM Review 45(1), 2003 (§3 Taylor series; exp((s+t)A) =
    exp(sA) exp(tA)).
    """
    from math import comb, factorial

    from samara_cli.sysid.statespace import HOLD_OFFSETS, augmented_parts, expm, hold_coefficients

    n, m = B.shape
    P = len(HOLD_OFFSETS[hold])
    Jm = P * m
    Mx, Mc, ic, ib = augmented_parts(A, B, P, average)
    rows = 2 * n if average else n
    W = hold_coefficients(hold) * np.array([float(factorial(k)) for k in range(P)])[None, :]    # (J, P)
    st = np.asarray(steps, dtype=float)
    U = len(st)
    M1 = Mx + Mc
    norm = float(np.max(np.sum(np.abs(M1), axis=0))) if M1.size else 0.0
    lo, hi = (float(st.min()), float(st.max())) if U else (0.0, 0.0)
    ok = bool(np.isfinite(norm) and np.isfinite(lo) and np.isfinite(hi) and lo > 0)
    n_anchor = U + 1
    if ok:
        n_anchor = max(1, int(np.ceil((hi - lo) * max(norm / TAYLOR_THETA, 1.0 / (TAYLOR_RATIO * lo)) / 2.0)))
    width = 2 * n + Jm

    def combine(Ec: FloatArray) -> FloatArray:
        """(..., P·m) chain columns -> (..., J·m) taps: G_j = Σ_k W[j, k] E[c_k]."""
        sh = Ec.shape[:-1]
        out: FloatArray = np.swapaxes(np.swapaxes(Ec.reshape(*sh, P, m), -1, -2) @ W.T, -1, -2).reshape(*sh, Jm)
        return out

    if U < 8 or n_anchor > max(4, U // 16):
        E = expm(st[:, None, None] * Mx[None] + Mc[None])[:, :rows]
        Fall = np.concatenate([E[..., :n], combine(E[..., ic:ib]), E[..., ib:]], axis=-1)
    else:
        span = (hi - lo) / n_anchor
        anchors = lo + (np.arange(n_anchor) + 0.5) * span
        h = max(0.5 * span, 1e-300)
        x, r, e = h * norm, h / lo, P                     # e: the highest power of 1/T (P − 1, +1 for means)
        K = 0
        while K < TAYLOR_MAX_DEGREE and (x ** (K + 1) / factorial(K + 1) > TAYLOR_TOL
                                         or comb(K + e, e - 1) * r ** (K + 1) > TAYLOR_TOL):
            K += 1
        Fall = np.empty((U, rows, width))
        which = np.minimum(((st - lo) / span).astype(np.intp), n_anchor - 1) if hi > lo else np.zeros(U, np.intp)
        Ea = expm(anchors[:, None, None] * M1[None])[:, :rows]            # (anchors, rows, s)
        hM = h * M1
        for a in range(n_anchor):      # over anchors (a few)
            Q = np.empty((K + 1, rows, M1.shape[0]))                       # Q_k = Eₐ (h M₁)ᵏ / k!
            Q[0] = Ea[a]
            for k in range(1, K + 1):  # over the series' degree (≤ 40)
                Q[k] = (Q[k - 1] @ hM) / k
            ra = h / anchors[a]

            def recip(p: int, ra: float = ra) -> FloatArray:
                """Coefficients of Tₐᵖ T⁻ᵖ = (1 + ra v)⁻ᵖ in v up to degree K."""
                return np.array([(-ra) ** i * comb(i + p - 1, p - 1) if p else float(i == 0) for i in range(K + 1)])

            def times(Cf: FloatArray, c: FloatArray) -> FloatArray:
                """Series product (along axis 0) truncated at degree K."""
                out = np.zeros_like(Cf)
                for j in range(K + 1):  # over the degree (≤ 40)
                    if c[j] != 0.0:
                        out[j:] += c[j] * Cf[:K + 1 - j]
                return out

            Ech = Q[..., ic:ib].copy()
            for k in range(1, P):      # chain block k: times T⁻ᵏ
                blk = slice(k * m, (k + 1) * m)
                Ech[..., blk] = times(Ech[..., blk], recip(k)) * anchors[a] ** (-k)
            Cf = np.concatenate([Q[..., :n], combine(Ech), Q[..., ib:]], axis=-1)     # (K+1, rows, width)
            if average:                # the interval means: times 1/T
                Cf[:, n:] = times(Cf[:, n:], recip(1)) / anchors[a]
            sel: slice | npt.NDArray[np.intp] = slice(None) if n_anchor == 1 else np.flatnonzero(which == a)
            v = (st[sel] - anchors[a]) / h                                  # |v| ≤ 1
            Vk = np.empty((len(v), K + 1))
            Vk[:, 0] = 1.0
            for k in range(1, K + 1):  # powers of v
                np.multiply(Vk[:, k - 1], v, out=Vk[:, k])
            if n_anchor == 1:
                np.matmul(Vk, Cf.reshape(K + 1, -1), out=Fall.reshape(U, -1))
            else:
                Fall[sel] = (Vk @ Cf.reshape(K + 1, -1)).reshape(len(v), rows, width)
        if not average:
            return StepMatrices(Fall, None, n)
        return StepMatrices(Fall[:, :n], Fall[:, n:], n)
    if not average:
        return StepMatrices(np.ascontiguousarray(Fall), None, n)
    return StepMatrices(np.ascontiguousarray(Fall[:, :n]), Fall[:, n:] / st[:, None, None], n)
