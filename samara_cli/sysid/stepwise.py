"""Modified stepwise regression (Klein & Morelli §5.4): structure determination per equation.

Starting from the forced columns only (the per-record biases), repeat:

1. **Enter**: among the candidates not in the model, take the one with the largest absolute
   partial correlation with the response (correlation of the residuals of the response and of
   the candidate after regression on the current model). Its partial F ratio once entered,
   F = t² = (θ̂ⱼ/s(θ̂ⱼ))², must exceed ``f_enter``, and the predicted square error must
   decrease (PSE = SSE/N + σ²_max p/N, Morelli), else stop.
2. **Remove**: while the regressor with the smallest partial F in the model is below
   ``f_remove``, remove it.

SIDPAC's conservative default is F-to-enter = F-to-remove = 20; the textbook value is 4.
A structure already visited ends the search (no cycling).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.4.2.
Morelli, E. A., "Global nonlinear aerodynamic modeling using multivariate orthogonal
functions", J. Aircraft 32(2), 1995 (predicted square error).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

SIDPAC_F = 20.0
TEXTBOOK_F = 4.0


@dataclass(frozen=True)
class Step:
    """One step of the search: a regressor entered or removed, its partial F, and r² and the
    predicted square error of the model after the step."""

    action: str
    regressor: str
    F: float
    r2: float
    pse: float


@dataclass(frozen=True)
class StepwiseResult:
    """Outcome of :func:`stepwise`.

    Attributes
    ----------
    selected : tuple of str
        Chosen regressors, in candidate order.
    partial_f : dict
        Partial F of each selected regressor in the final model.
    r2, pse : float
        Of the final model.
    steps : tuple of Step
        In order.
    reason : str
        Why the search stopped.
    """

    selected: tuple[str, ...]
    partial_f: dict[str, float]
    r2: float
    pse: float
    steps: tuple[Step, ...]
    reason: str


def _fit(X: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """θ, residuals, partial F of each column (t²), SSE."""
    n, p = X.shape
    if p == 0:
        return np.zeros(0), z.copy(), np.zeros(0), float(z @ z)
    norms = np.linalg.norm(X, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    U, s, Vt = np.linalg.svd(X / safe, full_matrices=False)
    keep = s > s[0] * 1e-10
    theta = (Vt[keep].T @ ((U[:, keep].T @ z) / s[keep])) / safe
    v = z - X @ theta
    sse = float(v @ v)
    dof = max(n - p, 1)
    diag = np.einsum("ij,ij->j", Vt[keep] / s[keep, None], Vt[keep] / s[keep, None]) / safe**2
    f = theta**2 / (sse / dof * diag) if sse > 0 else np.full(p, np.inf)
    return theta, v, f, sse


def stepwise(z: npt.ArrayLike, candidates: npt.ArrayLike, names: Iterable[str], forced: npt.ArrayLike | None = None,
             f_enter: float = SIDPAC_F, f_remove: float = SIDPAC_F, max_steps: int | None = None) -> StepwiseResult:
    """Modified stepwise regression of ``z`` on ``candidates`` (see the module docstring).

    Parameters
    ----------
    z : ndarray (N,)
        Response (known fixed terms already subtracted).
    candidates : ndarray (N, c)
        Candidate regressors.
    names : sequence of str
        Candidate names (length c).
    forced : ndarray (N, f), optional
        Columns always in the model (biases).
    f_enter, f_remove : float
        Partial F thresholds.
    max_steps : int, optional
        Safety limit (default 4c + 4).

    Returns
    -------
    StepwiseResult
    """
    z = np.asarray(z, dtype=np.float64)
    Xc = np.asarray(candidates, dtype=np.float64)
    names = list(names)
    n, c = Xc.shape
    F0 = np.zeros((n, 0)) if forced is None else np.asarray(forced, dtype=float)
    zc = z - z.mean()
    sig2max = float(zc @ zc) / n
    sst = float(zc @ zc)
    nf = F0.shape[1]

    def evaluate(sel: list[int]) -> tuple[FloatArray, FloatArray, float, float, float]:
        X = np.column_stack([F0, Xc[:, sel]]) if sel else F0
        theta, v, f, sse = _fit(X, z)
        p = X.shape[1]
        return v, f[nf:], sse, sse / n + sig2max * p / n, (1 - sse / sst if sst > 0 else float("nan"))

    sel: list[int] = []
    v, fpart, sse, pse, r2 = evaluate(sel)
    steps: list[Step] = []
    seen = {tuple(sel)}
    reason = "no candidate left"
    max_steps = max_steps if max_steps is not None else 4 * c + 4
    for _ in range(max_steps):
        out = [j for j in range(c) if j not in sel]
        if not out:
            reason = "every candidate entered"
            break
        # partial correlations of the remaining candidates with the response
        Xin = np.column_stack([F0, Xc[:, sel]]) if (sel or nf) else np.zeros((n, 0))
        if Xin.shape[1]:
            Q, rr = np.linalg.qr(Xin)
            Q = Q[:, np.abs(np.diag(rr)) > 1e-12 * max(np.abs(np.diag(rr)).max(), 1e-300)]
            E = Xc[:, out] - Q @ (Q.T @ Xc[:, out])
        else:
            E = Xc[:, out]
        en = np.linalg.norm(E, axis=0)
        vn = np.linalg.norm(v)
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = np.where(en > 1e-12 * np.maximum(np.linalg.norm(Xc[:, out], axis=0), 1e-300),
                           (E.T @ v) / (en * vn if vn > 0 else 1.0), 0.0)
        if not np.any(np.abs(rho) > 0):
            reason = "no remaining candidate is correlated with the residual"
            break
        jb = out[int(np.argmax(np.abs(rho)))]
        trial = sorted(sel + [jb])
        if tuple(trial) in seen:
            reason = "structure already visited"
            break
        v2, f2, sse2, pse2, r22 = evaluate(trial)
        fj = float(f2[trial.index(jb)])
        if fj < f_enter:
            reason = f"best candidate {names[jb]} has partial F {fj:.3g} < F-to-enter {f_enter:g}"
            break
        if pse2 >= pse:
            reason = f"entering {names[jb]} would not decrease the predicted square error"
            break
        sel, v, fpart, sse, pse, r2 = trial, v2, f2, sse2, pse2, r22
        seen.add(tuple(sel))
        steps.append(Step("enter", names[jb], fj, r2, pse))
        while sel:
            k = int(np.argmin(fpart))
            if fpart[k] >= f_remove:
                break
            jr = sel[k]
            fr = float(fpart[k])
            sel = [j for j in sel if j != jr]
            v, fpart, sse, pse, r2 = evaluate(sel)
            seen.add(tuple(sel))
            steps.append(Step("remove", names[jr], fr, r2, pse))
    else:
        reason = "step limit reached"
    return StepwiseResult(selected=tuple(names[j] for j in sorted(sel)),
                          partial_f={names[j]: float(fpart[i]) for i, j in enumerate(sel)},
                          r2=float(r2), pse=float(pse), steps=tuple(steps), reason=reason)
