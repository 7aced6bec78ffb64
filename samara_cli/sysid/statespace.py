"""The linear state-space form of a model file and its exact discretisation.

A state model is affine in its parameters θ:

    ẋ = A(θ) x + B(θ) u + b,     y = C(θ) x + D(θ) u + c,
    A(θ) = A₀ + Σₖ θₖ Aₖ  (and likewise B, C, D),

with b (equation biases) and c (output biases) per record. The discretisation over a step dt is
exact for an input that is a polynomial between samples (:class:`Discrete`): held constant
(zero-order hold), linear between samples (first-order hold), or the cubic through the four
nearest samples. For the zero-order hold, e.g.,

    expm([[A, B, I], [0, 0, 0]] dt) = [[Φ, Γᵤ, Γ₁], [0, I, 0], [0, 0, I]],
    x(i+1) = Φ x(i) + Γᵤ u(i) + Γ₁ b,

and its exact parameter derivatives are the Fréchet derivatives of expm in the direction
[[Aₖ, Bₖ, 0], [0, 0, 0]] dt (Van Loan's block-triangular exponential, every direction, and with
:func:`discretize_steps` every step length, in one batched call of
:func:`~samara_cli.sysid.matrix_exponential.expm_frechet`, which uses the block structure):
the discrete form of the augmented sensitivity system
ẋ_θ = A x_θ + Aₖ x + Bₖ u.

A single long recursion x(i+1) = Φ x(i) + e(i+1) is evaluated by a parallel prefix scan
(:func:`affine_scan`): ⌈log₂ L⌉ vectorised steps, no loop over samples. Output error runs
many short segments at once instead (:mod:`.oe_problem`).

References
----------
Van Loan, C. F., "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §6.2 (output
error), §6.2.3 (sensitivities).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

# (re-exported: the exponentials are .matrix_exponential's)
from samara_cli.sysid.matrix_exponential import expm as expm
from samara_cli.sysid.matrix_exponential import expm_frechet as expm_frechet

if TYPE_CHECKING:
    from samara_cli.sysid.model_types import Model, Term

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Structure:
    """Affine parametrisation of A, B, C, D (see the module docstring).

    Attributes
    ----------
    names : tuple of str
        Structural (estimated) parameters, in ``model.parameters`` order.
    A0, B0, C0, D0 : ndarray
        Known parts (fixed terms), shapes (n, n), (n, m), (q, n), (q, m).
    dA, dB, dC, dD : ndarray
        Per-parameter parts, shapes (K, n, n), (K, n, m), (K, q, n), (K, q, m).
    bias_states : tuple of int
        State indices of the equations that carry a bias.
    bias_outputs : tuple of int
        Output indices that carry a bias.
    states, inputs, outputs : tuple of str
    """

    names: tuple[str, ...]
    A0: FloatArray
    B0: FloatArray
    C0: FloatArray
    D0: FloatArray
    dA: FloatArray
    dB: FloatArray
    dC: FloatArray
    dD: FloatArray
    bias_states: tuple[int, ...]
    bias_outputs: tuple[int, ...]
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def q(self) -> int:
        return len(self.outputs)

    def matrices(self, theta: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """A, B, C, D at the structural parameters ``theta`` (K,)."""
        th = np.asarray(theta, dtype=float)
        return (self.A0 + np.tensordot(th, self.dA, 1), self.B0 + np.tensordot(th, self.dB, 1),
                self.C0 + np.tensordot(th, self.dC, 1), self.D0 + np.tensordot(th, self.dD, 1))


def structure(model: Model) -> Structure:
    """The :class:`Structure` of a state model (every state has a derivative equation)."""
    st, inp = list(model.states), list(model.inputs)
    n, m, q = len(st), len(inp), len(model.outputs)
    names = list(model.parameters)
    K = len(names)
    A0, B0, C0, D0 = np.zeros((n, n)), np.zeros((n, m)), np.zeros((q, n)), np.zeros((q, m))
    dA, dB, dC, dD = np.zeros((K, n, n)), np.zeros((K, n, m)), np.zeros((K, q, n)), np.zeros((K, q, m))

    def put(terms: tuple[Term, ...], row: int, M0: FloatArray, Ms: FloatArray, N0: FloatArray,
            Ns: FloatArray) -> None:
        for t in terms:
            if t.regressor in st:
                j, fixed, var = st.index(t.regressor), M0, Ms
            else:
                j, fixed, var = inp.index(t.regressor), N0, Ns
            if t.value is None:
                var[names.index(t.name), row, j] += t.scale
            else:
                fixed[row, j] += t.value * t.scale

    for e in model.equations:
        if e.kind == "state":
            put(e.terms, st.index(e.lhs), A0, dA, B0, dB)
    for i, o in enumerate(model.outputs):
        put(o.terms, i, C0, dC, D0, dD)
    bias_states = tuple(st.index(e.lhs) for e in model.equations if e.kind == "state" and e.bias)
    bias_outputs = tuple(i for i, o in enumerate(model.outputs) if o.bias)
    return Structure(tuple(names), A0, B0, C0, D0, dA, dB, dC, dD, bias_states, bias_outputs,
                     tuple(st), tuple(inp), tuple(o.name for o in model.outputs))


@dataclass(frozen=True)
class Discrete:
    """x(i+1) = Φ x(i) + Σⱼ Gⱼ u(i + oⱼ) + G1 b, and derivatives along (dA, dB).

    The input between samples i and i+1 (over cell i, for averaged data) is the polynomial
    through the samples, or with the cell means, at the offsets oⱼ (:data:`HOLD_OFFSETS`):
    zero-order hold (0,): G = [Γ₀]; linear, the first-order "triangle" hold (0, 1):
    G = [Γ₀ − Γ₁, Γ₁]; cubic, the Lagrange cubic through four samples (−1, 0, 1, 2);
    parabolic, the parabola whose means over the cells −1, 0, 1 are the three cell means
    (cell averages). Γₖ = ∫₀^dt e^{A(dt−s)} B (s/dt)^k ds. With ``average`` the mean of the
    state over the step, x̄(i) = Φ̄ x(i) + Σⱼ Ḡⱼ u(i + oⱼ) + Ḡ1 b, comes with it (exact: the
    integral state ξ̇ = x in the same exponential). The d* fields are None without directions.

    Attributes
    ----------
    Phi : ndarray (n, n)
    G : ndarray (J, n, m)
        Input matrices, one per offset.
    offsets : tuple of int
    G1 : ndarray (n, n)
        ∫₀^dt e^{As} ds (the constant bias).
    dPhi, dG, dG1 : ndarray (K, n, n), (K, J, n, m), (K, n, n), optional
    Phib, Gb, G1b, dPhib, dGb, dG1b : optional
        The step means (``average``) and their derivatives.
    Phi_T, G_T, G1_T, Phib_T, Gb_T, G1b_T : optional
        Derivatives with respect to the step length (``step_derivative``).
    """

    Phi: FloatArray
    G: FloatArray
    offsets: tuple[int, ...]
    G1: FloatArray
    dPhi: FloatArray | None = None
    dG: FloatArray | None = None
    dG1: FloatArray | None = None
    Phib: FloatArray | None = None
    Gb: FloatArray | None = None
    G1b: FloatArray | None = None
    dPhib: FloatArray | None = None
    dGb: FloatArray | None = None
    dG1b: FloatArray | None = None
    Phi_T: FloatArray | None = None
    G_T: FloatArray | None = None
    G1_T: FloatArray | None = None
    Phib_T: FloatArray | None = None
    Gb_T: FloatArray | None = None
    G1b_T: FloatArray | None = None

    @property
    def Gu(self) -> FloatArray:
        """Input matrix of u(i) (offset 0)."""
        out: FloatArray = self.G[self.offsets.index(0)]
        return out

    @property
    def Gv(self) -> FloatArray:
        """Input matrix of u(i+1) (zero for the zero-order hold)."""
        out: FloatArray = self.G[self.offsets.index(1)] if 1 in self.offsets else np.zeros_like(self.G[0])
        return out


HOLDS = ("zoh", "linear", "cubic", "parabolic", "quartic", "legendre", "rk2")
#: samples (or cells) the input polynomial over step i passes through, offsets from i; the
#: "legendre" hold's three taps are all of cell i: its mean and shifted-Legendre coefficients
HOLD_OFFSETS: dict[str, tuple[int, ...]] = {"zoh": (0,), "linear": (0, 1), "cubic": (-1, 0, 1, 2), "parabolic": (-1, 0, 1),
                "quartic": (-2, -1, 0, 1, 2), "legendre": (0, 0, 0), "rk2": (0, 1)}
#: holds for point samples and for cell averages ("rk2" is not a hold but SIDPAC's integration
#: rule, :func:`rk2_discretize`)
POINT_HOLDS = ("zoh", "linear", "cubic", "rk2")
AVERAGE_HOLDS = ("zoh", "parabolic", "quartic", "legendre")
#: the "legendre" hold: u(σ) = a0 + a1 (2σ − 1) + a2 (6σ² − 6σ + 1) over each cell, σ ∈ [0, 1]
LEGENDRE = np.array([[1.0, 0.0, 0.0], [-1.0, 2.0, 0.0], [1.0, -6.0, 6.0]])


def hold_coefficients(hold: str) -> FloatArray:
    """Coefficients c[j, k] of the basis polynomials ℓⱼ(σ) = Σₖ c[j, k] σᵏ of a hold
    (σ = (t − tᵢ)/dt ∈ [0, 1] over step i): Lagrange polynomials through the nodes
    :data:`HOLD_OFFSETS` [hold], or for ``"parabolic"`` the polynomials whose means over the
    cells [o, o+1] are δ (histopolation: the reconstruction keeps every cell mean), or for
    ``"legendre"`` the shifted Legendre polynomials 1, 2σ − 1, 6σ² − 6σ + 1 (the cell's
    own mean and coefficients, given with the data)."""
    if hold == "legendre":
        return LEGENDRE.copy()
    nodes = np.asarray(HOLD_OFFSETS[hold], dtype=float)
    k = np.arange(len(nodes))[None, :]
    if hold in AVERAGE_HOLDS and hold != "zoh":
        V = ((nodes[:, None] + 1.0) ** (k + 1) - nodes[:, None] ** (k + 1)) / (k + 1)   # ∫_o^{o+1} σ^k
    else:
        V = nodes[:, None] ** k                                    # V[i, k] = node_i^k
    out: FloatArray = np.linalg.inv(V).T                           # ℓ_j(node_i) = δ_ij
    return out


def augmented_parts(A: FloatArray, B: FloatArray, P: int, average: bool) -> tuple[FloatArray, FloatArray, int, int]:
    """Mx (the part scaled by the step) and Mc (the input chain) of the augmented matrix of
    :func:`discretize` (it is T·Mx + Mc for a step T), and the first chain and bias columns."""
    n, m = B.shape
    ic = n + (n if average else 0)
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
    return Mx, Mc, ic, ib


def discretize(A: FloatArray, B: FloatArray, dt: float, dA: FloatArray | None = None,
               dB: FloatArray | None = None, hold: str = "zoh", average: bool = False,
               step_derivative: bool = False) -> Discrete:
    """Exact discretisation for a polynomial input over each step, and its parameter derivatives.

    Parameters
    ----------
    A : ndarray (n, n), B : ndarray (n, m)
    dt : float
        Step, s.
    dA : ndarray (K, n, n), dB : ndarray (K, n, m), optional
        Directions to differentiate along.
    hold : {"zoh", "linear", "cubic", "parabolic"}
        The input over a step (:class:`Discrete`).
    average : bool
        Also the mean of the state over the step (Φ̄, Ḡ, Ḡ1).
    step_derivative : bool
        Also the derivatives of every matrix with respect to the step length (``*_T``), for
        steps slightly longer or shorter than ``dt`` (the input polynomial stretched with
        the step).

    Returns
    -------
    Discrete

    Notes
    -----
    One matrix exponential of the augmented system ẋ = Ax + B c₀ + b, ċₖ = cₖ₊₁/dt (a chain of
    integrators that generates the input monomials (s/dt)ᵏ/k!), and with ``average`` the
    integral state ξ̇ = x (columns x, [ξ], c₀..c_p, bias) gives Φ, the moments Γₖ, the bias
    integral and the step integrals of x; Gⱼ = Σₖ c[j, k] k! Γₖ. The derivatives are its
    Fréchet derivatives (Van Loan's block-triangular exponential, every direction in one
    batched :func:`~samara_cli.sysid.matrix_exponential.expm_frechet` call; the same as
    :func:`discretize_steps` over the one step).
    """
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {HOLDS}")
    if hold == "rk2":
        if average or step_derivative:
            raise ValueError("the rk2 discretisation is for point samples (no interval means, no stretched steps)")
        return rk2_discretize(A, B, dt, dA, dB)
    d = discretize_steps(A, B, np.array([float(dt)]), dA, dB, hold, average, step_derivative)
    # (the one step of the batch: every matrix without its leading axis)
    one: dict[str, Any] = {}
    for f in fields(d):
        v = getattr(d, f.name)
        if f.name != "offsets":
            one[f.name] = None if v is None else v[0]
    return Discrete(offsets=d.offsets, **one)


def discretize_steps(A: FloatArray, B: FloatArray, steps: npt.ArrayLike, dA: FloatArray | None = None,
                     dB: FloatArray | None = None, hold: str = "zoh", average: bool = False,
                     step_derivative: bool = False) -> Discrete:
    """:func:`discretize` over each of U step lengths at once: every matrix of the returned
    :class:`Discrete` has a leading axis (U, ...) (Φ (U, n, n), dPhi (U, K, n, n), ...).

    All the exponentials (every step, every direction) are one batched :func:`expm` call, each
    step scaled by its own norm (``groups=1``), so step u is what ``discretize(A, B, steps[u],
    ...)`` gives (to rounding); the loop over steps is in the products, not in Python. Not for
    the ``"rk2"`` rule.
    """
    if hold not in HOLDS or hold == "rk2":
        raise ValueError(f"hold must be one of {HOLDS[:-1]}")
    from math import factorial

    T = np.asarray(steps, dtype=float).reshape(-1)
    U = len(T)
    n, m = B.shape
    offsets = HOLD_OFFSETS[hold]
    P = len(offsets)                       # polynomial degree + 1
    Mx, Mc, ic, ib = augmented_parts(A, B, P, average)
    M = T[:, None, None] * Mx[None] + Mc[None]                      # (U, s, s)
    s = M.shape[-1]
    coef = hold_coefficients(hold)                                  # (J, P)
    mom = np.array([float(factorial(k)) for k in range(P)])
    W = coef * mom[None, :]                                         # G_j = Σ_k W[j, k] E[x, c_k]

    def per_step(x: FloatArray) -> FloatArray:
        """x / T with T on the leading axis."""
        out: FloatArray = x / T.reshape((U,) + (1,) * (x.ndim - 1))
        return out

    def parts(E: FloatArray, rows: slice) -> tuple[FloatArray, FloatArray, FloatArray]:
        Ec = E[..., rows, ic:ib].reshape(*E.shape[:-2], rows.stop - rows.start, P, m)
        return E[..., rows, :n], np.einsum("jk,...nkm->...jnm", W, Ec), E[..., rows, ib:]

    def assemble(E: FloatArray, dE: FloatArray | None = None, ET: FloatArray | None = None) -> Discrete:
        out: dict[str, FloatArray] = dict(zip(("Phi", "G", "G1"), parts(E, slice(0, n)), strict=True))
        if average:
            out.update(zip(("Phib", "Gb", "G1b"), (per_step(x) for x in parts(E, slice(n, 2 * n))), strict=True))
        if dE is not None:
            out.update(zip(("dPhi", "dG", "dG1"), parts(dE, slice(0, n)), strict=True))
            if average:
                out.update(zip(("dPhib", "dGb", "dG1b"), (per_step(x) for x in parts(dE, slice(n, 2 * n))),
                               strict=True))
        if ET is not None:         # d/d(step length): the interval mean is ξ/dt
            out.update(zip(("Phi_T", "G_T", "G1_T"), parts(ET, slice(0, n)), strict=True))
            if average:
                out.update(zip(("Phib_T", "Gb_T", "G1b_T"),
                               (per_step(a - per_step(b)) for a, b in zip(parts(ET, slice(n, 2 * n)),
                                                                         parts(E, slice(n, 2 * n)), strict=True)),
                               strict=True))
        return Discrete(offsets=offsets, **out)

    if (dA is None) != (dB is None):
        raise ValueError("give both directions dA and dB, or neither")
    K = len(dA) if dA is not None else 0
    active = [k for k in range(K) if np.any(dA[k]) or np.any(dB[k])] if dA is not None and dB is not None else []
    nd = len(active) + (1 if step_derivative else 0)
    if not nd:
        E = expm(M, groups=1)
        return assemble(E, np.zeros((U, K, s, s)) if dA is not None else None)
    # Van Loan: expm([[M, dM], [0, M]]) = [[e^M, L(M, dM)], [0, e^M]], every step and direction
    # at once, its block-triangular structure used (:func:`expm_frechet`)
    dirs = np.zeros((U, nd, ic, s))                                 # (their rows below ic are zero)
    if active:
        assert dA is not None and dB is not None
        dirs[:, :len(active), :n, :n] = T[:, None, None, None] * dA[active][None]
        dirs[:, :len(active), :n, ic:ic + m] = T[:, None, None, None] * dB[active][None]
    if step_derivative:
        # M·dt scales the x and ξ rows with dt; the chain rows (I/dt)·dt do not depend on dt
        dirs[:, -1] = M[:, :ic] / T[:, None, None]
    if U == 1:
        # one step (:func:`discretize`, the equal-interval path): the full block exponential, the
        # same numbers as before the batched form, to the bit (at one step the structure saves
        # ~0.1-0.9 ms, nothing measurable per fit; and a design test compares two paths through
        # this discretisation of an ill-conditioned model at 1e-9)
        big = np.zeros((1, nd, 2 * s, 2 * s))
        big[:, :, :s, :s] = M[:, None]
        big[:, :, s:, s:] = M[:, None]
        big[:, :, :ic, s:] = dirs
        Eb = expm(big, groups=1)
        E, Ed = Eb[:, 0, :s, :s], Eb[:, :, :ic, s:]
    else:
        E, Ed = expm_frechet(M, dirs, rows=ic)
    dE = None
    if dA is not None:
        dE = np.zeros((U, K, ic, s))
        dE[:, active] = Ed[:, :len(active)]
    return assemble(E, dE, Ed[:, -1] if step_derivative else None)


def rk2_discretize(A: FloatArray, B: FloatArray, dt: float, dA: FloatArray | None = None,
                   dB: FloatArray | None = None) -> Discrete:
    """SIDPAC's second-order Runge–Kutta step as a discrete model, and its exact derivatives.

    The step of ẋ = Ax + Bu + b from sample i to i+1 (Klein & Morelli; SIDPAC ``oe``'s
    integration, the input averaged over the step at the midpoint)::

        k1 = A x + B uᵢ + b
        k2 = A (x + dt/2·k1) + B (uᵢ + uᵢ₊₁)/2 + b
        x⁺ = x + dt·k2

    is x⁺ = Φ x + G₀ uᵢ + G₁ uᵢ₊₁ + Γ₁ b with Φ = I + dt A + dt²/2 A², G₀ = dt/2 B + dt²/2 AB,
    G₁ = dt/2 B, Γ₁ = dt I + dt²/2 A (offsets (0, 1), like the first-order hold). The
    derivatives along (dA, dB) are those of these polynomials (exact: product rule).
    """
    n, m = B.shape
    eye = np.eye(n)
    h = float(dt)
    Phi = eye + h * A + 0.5 * h * h * (A @ A)
    G = np.stack([0.5 * h * B + 0.5 * h * h * (A @ B), 0.5 * h * B])
    G1 = h * eye + 0.5 * h * h * A
    if (dA is None) != (dB is None):
        raise ValueError("give both directions dA and dB, or neither")
    if dA is None or dB is None:
        return Discrete(Phi, G, HOLD_OFFSETS["rk2"], G1)
    dPhi = h * dA + 0.5 * h * h * (dA @ A + A @ dA)
    dG = np.stack([0.5 * h * dB + 0.5 * h * h * (dA @ B + A @ dB), 0.5 * h * dB], axis=1)
    dG1 = 0.5 * h * h * dA
    return Discrete(Phi, G, HOLD_OFFSETS["rk2"], G1, dPhi, dG, dG1)


def input_taps(u: npt.ArrayLike, offsets: tuple[int, ...], cells: bool = False, m: int | None = None) -> FloatArray:
    """Inputs at i + oⱼ for every step i → i+1 of a record, (N−1, J, m); with ``cells`` for
    every cell i of averaged data (the last sample is a cell too), (N, J, m).

    Beyond the record ends the inputs are extrapolated linearly from the two end samples (the
    outer nodes of the cubic and parabolic holds at the first and last steps). For the
    ``"legendre"`` hold (offsets (0, 0, 0)) ``u`` is (N, 3m): every cell's means, then its
    first and its second shifted-Legendre coefficients (``m`` inputs each).
    """
    ua = np.asarray(u, dtype=np.float64)
    if tuple(offsets) == HOLD_OFFSETS["legendre"]:
        k = ua.shape[1] // 3 if m is None else m
        taps = ua.reshape(len(ua), 3, k)
        return taps if cells else taps[:-1]
    u = ua.reshape(len(ua), -1)
    N = len(u)
    rows = N if cells else N - 1
    lo, hi = -min(0, min(offsets)), max(0, max(offsets) + rows - N)
    if N >= 2:
        head = u[0] + (u[0] - u[1]) * np.arange(lo, 0, -1)[:, None]
        tail = u[-1] + (u[-1] - u[-2]) * np.arange(1, hi + 1)[:, None]
    else:
        head, tail = np.repeat(u[:1], lo, 0), np.repeat(u[-1:], hi, 0)
    ue = np.concatenate([head, u, tail])
    return np.stack([ue[lo + o:lo + o + rows] for o in offsets], axis=1)


def affine_scan(Phi: FloatArray, e: FloatArray) -> FloatArray:
    """Solve x(0) = e(0), x(i) = Φ x(i−1) + e(i) along axis 1, by a parallel prefix scan.

    Parameters
    ----------
    Phi : ndarray (n, n)
    e : ndarray (S, L, n) or (S, L, n, K)
        Driving terms of S independent segments of L samples (axis 2 is the state).

    Returns
    -------
    ndarray, shape of ``e``: x(i) = Σ_{j≤i} Φ^{i−j} e(j).

    Notes
    -----
    Hillis–Steele scan: after the steps d = 1, 2, 4, ... each entry holds the sum over the
    last 2d driving terms; ⌈log₂ L⌉ steps, each a batched matrix product over all samples.
    """
    four = np.ndim(e) == 4
    # state axis last and contiguous, so that each step is one matrix product (GEMM)
    y = np.ascontiguousarray(np.moveaxis(np.asarray(e, dtype=float), 2, -1)) if four else \
        np.array(e, dtype=float, copy=True)
    L, n = y.shape[1], y.shape[-1]
    P = np.asarray(Phi, dtype=float)
    d = 1
    while d < L:
        head = y[:, :-d]
        y[:, d:] += (head.reshape(-1, n) @ P.T).reshape(head.shape)
        d *= 2
        if d < L:
            P = P @ P
    return np.moveaxis(y, -1, 2) if four else y


def simulate(A: npt.ArrayLike, B: npt.ArrayLike, C: npt.ArrayLike, D: npt.ArrayLike, dt: float, u: npt.ArrayLike,
             x0: npt.ArrayLike | None = None, bias: npt.ArrayLike | None = None,
             out_bias: npt.ArrayLike | None = None, hold: str = "zoh") -> tuple[FloatArray, FloatArray]:
    """Response of ẋ = Ax + Bu + b, y = Cx + Du + c on a uniform grid (exact for the hold).

    Parameters
    ----------
    u : ndarray (N, m)
        Inputs, held constant over each step (``hold="zoh"``), linear between samples
        (``hold="linear"``) or cubic through the four nearest samples (``hold="cubic"``).
    x0 : ndarray (n,), optional
    bias : ndarray (n,), optional
    out_bias : ndarray (q,), optional

    Returns
    -------
    x : ndarray (N, n), y : ndarray (N, q)
    """
    A2, B2, C2, D2 = (np.atleast_2d(np.asarray(M, dtype=np.float64)) for M in (A, B, C, D))
    n = A2.shape[0]
    ua = np.asarray(u, dtype=np.float64)
    uu = ua.reshape(len(ua), -1)
    d = discretize(A2, B2, dt, hold=hold)
    e = np.zeros((1, len(uu), n))
    e[0, 0] = 0.0 if x0 is None else x0
    taps = input_taps(uu, d.offsets)                          # (N-1, J, m)
    drive = np.einsum("ijm,jnm->in", taps, d.G)
    if bias is not None:
        drive = drive + d.G1 @ np.asarray(bias, dtype=float)
    e[0, 1:] = drive
    x = affine_scan(d.Phi, e)[0]
    y = x @ C2.T + uu @ D2.T
    if out_bias is not None:
        y = y + out_bias
    return x, y
