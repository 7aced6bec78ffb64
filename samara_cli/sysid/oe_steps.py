"""Intervals of unequal length in output error: the exact discretisation over each interval's
own length, and the nodes of interval length at which the parameter directions are computed
(:class:`samara_cli.sysid.oe_problem.SegmentProblem` uses both).

Every interval is discretised over its own length Tᵢ, one matrix exponential per distinct
length, batched (:func:`step_matrices`): the augmented matrix of
:func:`~samara_cli.sysid.statespace.discretize` is Tᵢ·[A-part] + [input chain], the chain
generating the input polynomial in σ = s/Tᵢ, so each interval's input (its mean and
shifted-Legendre coefficients, over that interval's own length) is stretched with it.

References
----------
Van Loan, C. F., "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


#: intervals of unequal length: the parameter directions of the discretisation are computed at
#: every distinct length when there are at most this many, else at nodes of length
#: SENSITIVITY_NODE_RTOL apart (relative, geometric) and interpolated linearly in between (the
#: simulation itself always uses every length exactly)
SENSITIVITY_MAX_NODES = 48
SENSITIVITY_NODE_RTOL = 0.01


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


@dataclass(frozen=True)
class SensitivityNodes:
    """The parameter directions of the discretisation per bin of interval lengths, stacked and
    flattened for the products of :meth:`SegmentProblem._global_jacobian`: (B, n, K·n) for Φ,
    G1, Φ̄, Ḡ1 and (B, J·m, K·n) for G, Ḡ, at B nodes of interval length; each interval's
    are interpolated linearly between the nodes ``index`` and ``index + 1`` (``frac``, (L, S)),
    or taken at its own node (``frac`` zero)."""

    def at(self, A: FloatArray, rows: slice = slice(None)) -> FloatArray:
        """The interpolated (L', S, ...) of a stacked (B, ...) for the positions ``rows``."""
        j, f = self.index[rows], self.frac[rows]
        if not np.any(f):
            out: FloatArray = A[j]
            return out
        w = f.reshape(f.shape + (1,) * (A.ndim - 1))
        out = A[j] * (1.0 - w) + A[np.minimum(j + 1, len(A) - 1)] * w
        return out

    index: npt.NDArray[np.intp]
    frac: FloatArray
    dPhi: FloatArray
    dG: FloatArray
    dG1: FloatArray
    dPhib: FloatArray | None
    dGb: FloatArray | None
    dG1b: FloatArray | None


@dataclass(frozen=True)
class StepMatrices:
    """The exact discretisation over each distinct interval length (``U`` of them), and for
    averaged data the interval means: x(i+1) = Φᵤ x(i) + Gᵤ taps + G1ᵤ b,
    x̄(i) = Φ̄ᵤ x(i) + Ḡᵤ taps + Ḡ1ᵤ b with u the index of interval i's length. G, Gb are
    flattened over the taps, (U, n, J·m)."""

    Phi: FloatArray
    G: FloatArray
    G1: FloatArray
    Phib: FloatArray | None
    Gb: FloatArray | None
    G1b: FloatArray | None


def step_matrices(A: FloatArray, B: FloatArray, steps: FloatArray, hold: str, average: bool) -> StepMatrices:
    """:func:`~samara_cli.sysid.statespace.discretize` (without parameter directions) for
    every step length in ``steps`` (U,), in one batched matrix exponential.

    The augmented matrix of the discretisation is dt·[A-part] + [input chain]: the chain of
    integrators that generates the input polynomial in s/dt (σ ∈ [0, 1] over each interval)
    does not scale with dt, so each interval's polynomial is stretched with it (the Legendre
    moments of a revolution are over that revolution's own length).
    """
    from math import factorial

    from samara_cli.sysid.statespace import HOLD_OFFSETS, expm, hold_coefficients

    n, m = B.shape
    P = len(HOLD_OFFSETS[hold])
    na = n if average else 0
    ic = n + na
    ib = ic + P * m
    s = ib + n
    Mx = np.zeros((s, s))
    Mx[:n, :n] = A
    Mx[:n, ic:ic + m] = B
    Mx[:n, ib:] = np.eye(n)
    if average:
        Mx[n:2 * n, :n] = np.eye(n)
    Mc = np.zeros((s, s))
    for k in range(P - 1):
        Mc[ic + k * m:ic + (k + 1) * m, ic + (k + 1) * m:ic + (k + 2) * m] = np.eye(m)
    st = np.asarray(steps, dtype=float)
    E = expm(st[:, None, None] * Mx[None] + Mc[None])
    W = hold_coefficients(hold) * np.array([float(factorial(k)) for k in range(P)])[None, :]

    def parts(rows: slice, scale: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        Ec = E[:, rows, ic:ib].reshape(len(st), rows.stop - rows.start, P, m)
        G = np.einsum("jk,unkm->unjm", W, Ec).reshape(len(st), rows.stop - rows.start, -1)
        sc = np.asarray(scale, dtype=float).reshape(-1, 1, 1)
        return E[:, rows, :n] / sc, G / sc, E[:, rows, ib:] / sc

    Phi, G, G1 = parts(slice(0, n), 1.0)
    if not average:
        return StepMatrices(Phi, G, G1, None, None, None)
    Phib, Gb, G1b = parts(slice(n, 2 * n), st)
    return StepMatrices(Phi, G, G1, Phib, Gb, G1b)
