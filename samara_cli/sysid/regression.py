"""Ordinary least squares with conventional and colored-residual covariances.

For z = Xθ + v (N samples, p regressors):

- θ̂ by the SVD pseudo-inverse of X (columns scaled to unit norm first, so the rank test is
  independent of units); the regressors must be linearly independent;
- conventional covariance s²(XᵀX)⁻¹, s² = SSE/(N − p) (fit error s);
- colored-residual covariance (Morelli)

      Cov = (XᵀX)⁻¹ [Σᵢ Σⱼ xᵢ R̂(i−j) xⱼᵀ] (XᵀX)⁻¹,   R̂(k) = (1/N) Σₙ v(n) v(n+k),

  with the biased autocorrelation of the (not demeaned) residuals over all lags. The double
  sum is computed by FFT without forming R̂ (:func:`colored_sandwich`: it equals the Gram
  matrix of the cross-correlation between the regressors and the residuals;
  :func:`residual_autocorrelation` and :func:`toeplitz_quadratic_form` form R̂ explicitly);
  over several records the sums run within each record and R̂ is pooled over records;
- R² = 1 − SSE/Σ(z − z̄)², PRESS = Σ (vᵢ/(1 − hᵢᵢ))², PSE = SSE/N + σ²_max p/N with
  σ²_max = Σ(z − z̄)²/N (Morelli's predicted square error).

Caveat (measured in ``benchmarks/bench_sysid.py``): summing the biased autocorrelation over
*all* lags, as SIDPAC does, makes the corrected variance noisy and biased low when a regressor
is narrow-band, because OLS residuals are orthogonal to the regressors; for the bias column it
nearly vanishes (Σₖ R̂(k) = (Σv)²/N = 0 with an intercept). With AR(1) residuals the truth fell
within ±2 corrected standard errors 86–91 % of the time for the slopes and 71 % for the
intercept (conventional: 51–60 %); with white residuals the conventional errors are the
better ones (95 %).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.2 (OLS, PRESS),
§5.4 (PSE), §5.5 and Eq. (5.79) (colored residuals), Example 6.3 (Twin Otter).
Morelli, E. A. and Klein, V., "Determining the accuracy of maximum likelihood parameter
estimates with colored residuals", NASA CR-194893, 1994.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class OLSResult:
    """Least-squares estimate with its statistics (see the module docstring).

    Attributes
    ----------
    names : tuple of str
    theta : ndarray (p,)
    cov : ndarray (p, p)
        Conventional covariance s²(XᵀX)⁻¹.
    cov_colored : ndarray (p, p)
        Colored-residual covariance.
    s2 : float
        SSE/(N − p).
    residuals, fitted : ndarray (N,)
    r2, press, pse : float
    n, p : int
    condition : float
        Condition number of the column-normalised regressor matrix.
    """

    names: tuple[str, ...]
    theta: FloatArray
    cov: FloatArray
    cov_colored: FloatArray
    s2: float
    residuals: FloatArray
    fitted: FloatArray
    r2: float
    press: float
    pse: float
    n: int
    p: int
    condition: float

    @property
    def se(self) -> FloatArray:
        return np.sqrt(np.diag(self.cov))

    @property
    def se_colored(self) -> FloatArray:
        return np.sqrt(np.diag(self.cov_colored))

    @property
    def fit_error(self) -> float:
        return float(np.sqrt(self.s2))

    @property
    def xtx_inv(self) -> FloatArray:
        return self.cov / self.s2 if self.s2 > 0 else self.cov


def fft_length(n: int) -> int:
    """Smallest 2^a 3^b 5^c ≥ n (a fast length for numpy's pocketfft)."""
    best = 1 << max(0, int(n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            v = p35
            while v < n:
                v *= 2
            best = min(best, v)
            p35 *= 3
        p5 *= 5
    return best


def residual_autocorrelation(v: FloatArray, bounds: list[tuple[int, int]] | None = None) -> FloatArray:
    """Biased auto/cross-correlation of residuals over all lags, by FFT.

    Parameters
    ----------
    v : ndarray (N,) or (N, m)
        Residuals (not demeaned).
    bounds : list of (start, stop), optional
        Records inside ``v``; sums run within records, the result is pooled (divided by the
        total sample count). Default: one record.

    Returns
    -------
    R : ndarray (K, m, m)
        ``R[k, a, b] = (1/N) Σₙ v_a(n+k) v_b(n)``, k = 0..K−1, K the longest record;
        R(−k) = R(k)ᵀ.
    """
    from numpy.fft import irfft, rfft

    V = np.asarray(v, dtype=float)
    V = V[:, None] if V.ndim == 1 else V
    bounds = bounds or [(0, len(V))]
    K = max(b - a for a, b in bounds)
    m = V.shape[1]
    R = np.zeros((K, m, m))
    for a, b in bounds:  # over records
        n = b - a
        L = fft_length(2 * n)
        F = rfft(V[a:b], L, axis=0)
        # cross-correlation c_ab(k) = sum_n v_a(n+k) v_b(n) = IFFT(F_a conj(F_b))
        C = irfft(F[:, :, None] * np.conj(F[:, None, :]), L, axis=0)[:n]
        R[:n] += C
    return R / len(V)


def toeplitz_quadratic_form(W: FloatArray, R: FloatArray) -> FloatArray:
    """Σᵢ Σⱼ W(i)ᵀ R(i−j) W(j) by FFT, for one record.

    Parameters
    ----------
    W : ndarray (N, p) or (N, m, p)
        Row i is the regressor vector xᵢ (m = 1), or the weighted sensitivity matrix
        R⁻¹S(i) of output error (m outputs).
    R : ndarray (K, m, m) or (K,)
        Correlation R(k) for lags k = 0..K−1 (K ≥ N uses lags up to N−1; missing lags are
        zero), with R(−k) = R(k)ᵀ.

    Returns
    -------
    ndarray (p, p)

    Notes
    -----
    With m = 1 the double sum equals Σₖ R(k) Σᵢ xᵢ₊ₖ xᵢᵀ + transposes (lagged cross-products
    of every column pair). It is evaluated as Wᵀ(T W) with T the block-Toeplitz matrix of R:
    T W is a linear convolution of the two-sided sequence R(−N+1..N−1) with the columns of
    W, one FFT per column and one frequency-domain product per output pair, O(m² p N log N),
    instead of the O(N² p²) double loop.
    """
    from numpy.fft import irfft, rfft

    W = np.asarray(W, dtype=float)
    if W.ndim == 2:
        W = W[:, None, :]
    R = np.asarray(R, dtype=float)
    if R.ndim == 1:
        R = R[:, None, None]
    n, m, p = W.shape
    K = min(len(R), n)
    # two-sided sequence r[j] = R(j - (n-1)), j = 0..2n-2; R(-k) = R(k)^T
    r = np.zeros((2 * n - 1, m, m))
    r[n - 1:n - 1 + K] = R[:K]
    r[n - K:n - 1] = np.transpose(R[1:K], (0, 2, 1))[::-1]
    L = fft_length(3 * n - 2)
    Fr = rfft(r, L, axis=0)                                   # (f, m, m)
    out = np.zeros((p, p))
    chunk = max(1, int(2**22 // max(L * m, 1)))               # bound the memory of long records
    Wf = W.reshape(n * m, p)
    for c0 in range(0, p, chunk):                             # over column chunks, not samples
        cols = slice(c0, min(p, c0 + chunk))
        Fw = rfft(W[..., cols], L, axis=0)                    # (f, m, c)
        TW = irfft(Fr @ Fw, L, axis=0)[n - 1:2 * n - 1]       # (n, m, c), batched m×m products
        out[:, cols] = Wf.T @ np.ascontiguousarray(TW).reshape(n * m, -1)
    return 0.5 * (out + out.T)


def colored_sandwich(W_list: Sequence[npt.ArrayLike], v_list: Sequence[npt.ArrayLike], n_total: int | None = None) -> FloatArray:
    """Σ_records Σᵢ Σⱼ W(i)ᵀ R̂(i−j) W(j) with R̂ the residuals' own biased auto/cross-
    correlation pooled over records (as :func:`residual_autocorrelation`, normalised by
    ``n_total``, default the total sample count), without forming R̂.

    Parameters
    ----------
    W_list : list of ndarray (N_r, p) or (N_r, m, p)
        Per record, the regressors (m = 1) or the weighted sensitivities R⁻¹S(i).
    v_list : list of ndarray (N_r,) or (N_r, m)
        Per record, the residuals.
    n_total : int, optional

    Returns
    -------
    ndarray (p, p)

    Notes
    -----
    Substituting R̂(k) = (1/N) Σₙ v(n+k) v(n)ᵀ, the double sum over one record is
    (1/N) Σ_μ c(μ) c(μ)ᵀ with c(μ) = Σᵢ W(i)ᵀ v(i+μ), μ = −(N−1)..N−1: the Gram matrix of the
    cross-correlation between the sensitivities and the residuals, one FFT of W, one of v and
    an inverse FFT of the p correlations (instead of convolving W with R̂, whose transform has
    m² channels over 3N points). With several records the pooled R̂ couples every pair of
    records (r, r'), c_{rr'}(μ) = Σᵢ W_r(i)ᵀ v_{r'}(i+μ). Exact, to rounding.
    """
    from numpy.fft import irfft, rfft

    Ws = [np.asarray(W, dtype=float) for W in W_list]
    Ws = [W[:, None, :] if W.ndim == 2 else W for W in Ws]
    vs = [np.asarray(v, dtype=float) for v in v_list]
    vs = [v[:, None] if v.ndim == 1 else v for v in vs]
    p = Ws[0].shape[-1]
    N = int(n_total) if n_total is not None else sum(len(v) for v in vs)
    out = np.zeros((p, p))
    if N == 0 or p == 0:
        return out
    lens = [len(v) for v in vs]
    L = fft_length(2 * max(lens))
    Fv = np.stack([rfft(v, L, axis=0) for v in vs])                           # (r', f, m)
    for W, nr in zip(Ws, lens, strict=True):
        FW = np.conj(rfft(W, L, axis=0))                                       # (f, m, p)
        # c(μ) against every record at once (one inverse transform), μ mod L; per frequency,
        # records × channels @ channels × p as batched complex BLAS products (9x faster than
        # an einsum on five records of 200 samples, 2x on one of 28 799)
        C_all = irfft(np.matmul(Fv.transpose(1, 0, 2), FW).transpose(1, 0, 2), L, axis=1)
        for c_r, nv in zip(C_all, lens, strict=True):
            keep = np.r_[0:nv, L - (nr - 1):L] if nr > 1 else np.arange(nv)
            c = c_r[keep]
            out += c.T @ c
    out /= N
    return 0.5 * (out + out.T)


def _scaled_svd(X: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    norms = np.linalg.norm(X, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    U, s, Vt = np.linalg.svd(X / safe, full_matrices=False)
    return norms, safe, U, s, Vt


def check_regressors(X: FloatArray, names: Iterable[str], where: str = "") -> None:
    """Raise :class:`IdentificationError` when X cannot give unique estimates.

    Names the parameters concerned: a regressor that is identically zero (no excitation), or
    the regressors of a near-linear dependence (from the right singular vector of the
    smallest singular value of the column-normalised X).
    """
    names = list(names)
    pre = f"{where}: " if where else ""
    n, p = X.shape
    if n <= p:
        raise IdentificationError(f"{pre}{n} samples for {p} parameters ({', '.join(names)}): too few samples")
    norms, safe, U, s, Vt = _scaled_svd(X)
    dead = [names[j] for j in range(p) if norms[j] == 0]
    if dead:
        raise IdentificationError(f"{pre}regressor of {', '.join(dead)} is identically zero (no excitation)")
    tol = max(n, p) * np.finfo(float).eps * s[0] * 1e3
    if s[-1] <= tol:
        v = np.abs(Vt[-1])
        involved = [names[j] for j in np.argsort(-v) if v[j] > 0.1 * v.max()]
        raise IdentificationError(f"{pre}regressors of {', '.join(involved)} are linearly dependent "
                                  "(no independent excitation): their parameters cannot be separated")


def ols(X: npt.ArrayLike, z: npt.ArrayLike, names: Iterable[str] | None = None, bounds: list[tuple[int, int]] | None = None,
        where: str = "") -> OLSResult:
    """Ordinary least squares z ≈ Xθ with conventional and colored-residual covariances.

    Parameters
    ----------
    X : ndarray (N, p)
        Regressors.
    z : ndarray (N,)
        Response.
    names : sequence of str, optional
        Parameter names (for messages and the result).
    bounds : list of (start, stop), optional
        Records stacked in X and z: the colored-residual double sum runs within records.
    where : str
        Context for error messages (the equation).

    Returns
    -------
    OLSResult

    Raises
    ------
    IdentificationError
        Too few samples, a regressor with no excitation, or linearly dependent regressors.
    """
    X = np.asarray(X, dtype=float)
    z = np.asarray(z, dtype=float)
    n, p = X.shape
    names = tuple(names) if names is not None else tuple(f"p{j}" for j in range(p))
    check_regressors(X, names, where)
    norms, safe, U, s, Vt = _scaled_svd(X)
    theta = (Vt.T @ ((U.T @ z) / s)) / safe
    xtx_inv = ((Vt.T / s**2) @ Vt) / np.outer(safe, safe)
    fitted = X @ theta
    v = z - fitted
    sse = float(v @ v)
    s2 = sse / (n - p)
    cov = s2 * xtx_inv
    bounds = bounds or [(0, n)]
    mid = colored_sandwich([X[a:b] for a, b in bounds], [v[a:b] for a, b in bounds], n)
    cov_c = xtx_inv @ mid @ xtx_inv
    cov_c = 0.5 * (cov_c + cov_c.T)
    zc = z - z.mean()
    sst = float(zc @ zc)
    h = np.einsum("ij,ij->i", U, U)
    press = float(np.sum((v / np.where(h < 1.0, 1.0 - h, np.inf)) ** 2))
    sig2max = sst / n
    return OLSResult(names=names, theta=theta, cov=cov, cov_colored=cov_c, s2=s2, residuals=v,
                     fitted=fitted, r2=1.0 - sse / sst if sst > 0 else float("nan"), press=press,
                     pse=sse / n + sig2max * p / n, n=n, p=p, condition=float(s[0] / s[-1]))
