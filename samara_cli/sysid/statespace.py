"""The linear state-space form of a model file and its exact discretisation.

A state model is affine in its parameters θ:

    ẋ = A(θ) x + B(θ) u + b,     y = C(θ) x + D(θ) u + c,
    A(θ) = A₀ + Σₖ θₖ Aₖ  (and likewise B, C, D),

with b (equation biases) and c (output biases) per record. The discretisation over a step dt is exact for an input held constant (zero-order hold) or
linear between samples (first-order hold, :class:`Discrete`), e.g. for the zero-order hold

    expm([[A, B, I], [0, 0, 0]] dt) = [[Φ, Γᵤ, Γ₁], [0, I, 0], [0, 0, I]],
    x(i+1) = Φ x(i) + Γᵤ u(i) + Γ₁ b,

and its exact parameter derivatives are the Fréchet derivatives of expm in the direction
[[Aₖ, Bₖ, 0], [0, 0, 0]] dt (Van Loan's block-triangular exponential, every direction in one
batched :func:`expm` call): the discrete form of the
augmented sensitivity system ẋ_θ = A x_θ + Aₖ x + Bₖ u.

The recursion x(i+1) = Φ x(i) + e(i+1) is evaluated by a parallel prefix scan
(:func:`affine_scan`): ⌈log₂ L⌉ vectorised steps over all segments and samples at once,
no loop over samples.

References
----------
Van Loan, C. F., "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978.
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §6.2 (output
error), §6.2.3 (sensitivities).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    names: tuple
    A0: np.ndarray
    B0: np.ndarray
    C0: np.ndarray
    D0: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    dC: np.ndarray
    dD: np.ndarray
    bias_states: tuple
    bias_outputs: tuple
    states: tuple
    inputs: tuple
    outputs: tuple

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def q(self) -> int:
        return len(self.outputs)

    def matrices(self, theta: np.ndarray):
        """A, B, C, D at the structural parameters ``theta`` (K,)."""
        th = np.asarray(theta, dtype=float)
        return (self.A0 + np.tensordot(th, self.dA, 1), self.B0 + np.tensordot(th, self.dB, 1),
                self.C0 + np.tensordot(th, self.dC, 1), self.D0 + np.tensordot(th, self.dD, 1))


def structure(model) -> Structure:
    """The :class:`Structure` of a state model (every state has a derivative equation)."""
    st, inp = list(model.states), list(model.inputs)
    n, m, q = len(st), len(inp), len(model.outputs)
    names = list(model.parameters)
    K = len(names)
    A0, B0, C0, D0 = np.zeros((n, n)), np.zeros((n, m)), np.zeros((q, n)), np.zeros((q, m))
    dA, dB, dC, dD = np.zeros((K, n, n)), np.zeros((K, n, m)), np.zeros((K, q, n)), np.zeros((K, q, m))

    def put(terms, row, M0, Ms, N0, Ns):
        for t in terms:
            if t.regressor in st:
                j, fixed, var = st.index(t.regressor), M0, Ms
            else:
                j, fixed, var = inp.index(t.regressor), N0, Ns
            if t.estimated:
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
    """x(i+1) = Φ x(i) + Gu u(i) + Gv u(i+1) + G1 b, and derivatives along (dA, dB).

    Zero-order hold: Gu = Γ₀, Gv = 0. Linear (first-order, "triangle") hold, the input linear
    between samples: Gu = Γ₀ − Γ₁, Gv = Γ₁, with Γ₀ = ∫₀^dt e^{As} ds B and
    Γ₁ = ∫₀^dt e^{A(dt−τ)} (τ/dt) dτ B. The d* fields are None without directions.
    """

    Phi: np.ndarray
    Gu: np.ndarray
    Gv: np.ndarray
    G1: np.ndarray
    dPhi: np.ndarray | None = None
    dGu: np.ndarray | None = None
    dGv: np.ndarray | None = None
    dG1: np.ndarray | None = None


HOLDS = ("zoh", "linear")

_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential of a matrix or a stack of matrices (..., s, s).

    Scaling and squaring with the degree-13 Padé approximant (Higham 2005, the algorithm of
    ``scipy.linalg.expm``), written with numpy products and one batched solve. The matrices
    here are small (s ≈ 12-24) and exponentiated at every iteration; this keeps the hot loop in
    numpy, whose small products do not suffer from BLAS thread contention on a loaded machine
    (scipy's Padé kernel was measured at 20 µs idle and 4-8 ms with the two cores busy).

    References
    ----------
    Higham, N. J., "The scaling and squaring method for the matrix exponential revisited",
    SIAM J. Matrix Anal. Appl. 26(4), 2005.
    """
    A = np.asarray(A, dtype=float)
    norm = np.max(np.sum(np.abs(A), axis=-2)) if A.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / _THETA13)))) if norm > _THETA13 else 0
    A = A / 2.0**s
    b = _PADE13
    ident = np.broadcast_to(np.eye(A.shape[-1]), A.shape)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * ident)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * ident
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


def discretize(A: np.ndarray, B: np.ndarray, dt: float, dA: np.ndarray | None = None,
               dB: np.ndarray | None = None, hold: str = "zoh") -> Discrete:
    """Exact discretisation for a held input, and its parameter derivatives.

    Parameters
    ----------
    A : ndarray (n, n), B : ndarray (n, m)
    dt : float
        Step, s.
    dA : ndarray (K, n, n), dB : ndarray (K, n, m), optional
        Directions to differentiate along.
    hold : {"zoh", "linear"}
        Input held constant over a step, or linear between samples.

    Returns
    -------
    Discrete

    Notes
    -----
    One matrix exponential of [[A, B, I, 0], [0, 0, 0, I/dt], 0, 0]·dt (columns x, u, bias,
    input slope) gives Φ, Γ₀, the bias integral and Γ₁; the derivatives are its Fréchet
    derivatives (Van Loan's block-triangular exponential, every direction in one batched
    :func:`expm` call).
    """
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {HOLDS}")
    n, m = B.shape
    s = 2 * n + 2 * m
    M = np.zeros((s, s))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[:n, n + m:2 * n + m] = np.eye(n)
    M[n:n + m, 2 * n + m:] = np.eye(m) / dt
    M *= dt
    iu, ib, iv = slice(n, n + m), slice(n + m, 2 * n + m), slice(2 * n + m, s)

    def parts(E):
        G0, G1v = E[..., :n, iu], E[..., :n, iv]
        if hold == "zoh":
            return E[..., :n, :n], G0, np.zeros_like(G1v), E[..., :n, ib]
        return E[..., :n, :n], G0 - G1v, G1v, E[..., :n, ib]

    if dA is None:
        return Discrete(*parts(expm(M)))
    K = len(dA)
    active = [k for k in range(K) if np.any(dA[k]) or np.any(dB[k])]
    d = [np.zeros((K, n, n)), np.zeros((K, n, m)), np.zeros((K, n, m)), np.zeros((K, n, n))]
    if not active:
        return Discrete(*parts(expm(M)), *d)
    # Van Loan: expm([[M, dM], [0, M]]) = [[e^M, L(M, dM)], [0, e^M]]
    big = np.zeros((len(active), 2 * s, 2 * s))
    big[:, :s, :s] = M
    big[:, s:, s:] = M
    big[:, :n, s:s + n] = dA[active] * dt
    big[:, :n, s + n:s + n + m] = dB[active] * dt
    Eb = expm(big)
    for arr, part in zip(d, parts(Eb[:, :s, s:]), strict=True):
        arr[active] = part
    return Discrete(*parts(Eb[0, :s, :s]), *d)


def affine_scan(Phi: np.ndarray, e: np.ndarray) -> np.ndarray:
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


def simulate(A, B, C, D, dt: float, u: np.ndarray, x0: np.ndarray | None = None,
             bias: np.ndarray | None = None, out_bias: np.ndarray | None = None, hold: str = "zoh"):
    """Response of ẋ = Ax + Bu + b, y = Cx + Du + c on a uniform grid (exact for the hold).

    Parameters
    ----------
    u : ndarray (N, m)
        Inputs, held constant over each step (``hold="zoh"``) or linear between samples
        (``hold="linear"``).
    x0 : ndarray (n,), optional
    bias : ndarray (n,), optional
    out_bias : ndarray (q,), optional

    Returns
    -------
    x : ndarray (N, n), y : ndarray (N, q)
    """
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    n = A.shape[0]
    u = np.asarray(u, dtype=float).reshape(len(u), -1)
    d = discretize(A, B, dt, hold=hold)
    e = np.zeros((1, len(u), n))
    e[0, 0] = 0.0 if x0 is None else x0
    drive = u[:-1] @ d.Gu.T + u[1:] @ d.Gv.T
    if bias is not None:
        drive = drive + d.G1 @ np.asarray(bias, dtype=float)
    e[0, 1:] = drive
    x = affine_scan(d.Phi, e)[0]
    y = x @ C.T + u @ D.T
    if out_bias is not None:
        y = y + out_bias
    return x, y
