"""Validation of an identified model on other flights: the textbook's prediction case (pure).

The identified model is held fixed and simulated over each record of the new tables from the
input alone, with the measurement model and the options the result stores (records rebuilt
by :func:`~samara_cli.sysid.prepare.prepare_records` with the result's grid, gap rule and
perturbation; the input hold ``result.simulation.input_hold``; interval means and interval
lengths for averaged data; the model file's constants re-evaluated over each new record, as
Klein & Morelli recompute them for the prediction record). Per record only these are
estimated:

- the **biases**: structural parameters whose every term multiplies the constant regressor
  ``"1"`` (the Twin Otter file's ``b_beta`` ... ``b_ay``) and the per-record equation and
  output biases of the model file (``bias = true``);
- the **initial state**, only where the model file says it is estimated
  (``initial_state = "estimate"``, over the shooting segments the result used: whole records
  when it used whole records); ``"zero"`` and ``"first"`` fix it as the identification did
  (the textbook's prediction case fixes it at zero).

The model outputs are affine in all of these (A and C held fixed), so the estimate is exact
linear least squares: the sensitivities are the differences of simulations with each
quantity set to one, and the maximum-likelihood estimate with the diagonal output-noise
covariance R re-estimated alternates weighted least squares and R = diag(mean v²)
(:func:`bias_fit`). Standard errors: the Cramér–Rao bound (JᵀR⁻¹J)⁻¹ and Morelli's
colored-residual correction with the residual autocorrelation over all lags (computed in the
frequency domain, :func:`colored_middle`).

Per output (:func:`output_metrics`): R², the fit percentage of MATLAB's ``compare``
(100·(1 − ‖z − ẑ‖/‖z − z̄‖), the normalised root-mean-square error), Theil's inequality
coefficient U = rms(z − ẑ)/(rms z + rms ẑ), and the residual autocorrelation at lags
0..``max_lag``. The verdict: the model **predicts** an output when fit ≥
``min_fit_percent`` (default 50 %: the prediction error's norm at most half the output's
variation about its mean, R² ≥ 0.75) and U ≤ ``max_theil`` (default 0.3, the upper end of the
0.25–0.3 that Jategaonkar gives for good agreement of model and flight data; U is
scale-free, 0 for a perfect match, 1 for no agreement). Both thresholds are options and are
stated in the result.

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §5.5 and §6.4
(prediction cases, colored residuals), §9.5 (model validation), Example 6.1.
Jategaonkar, R. V., *Flight Vehicle System Identification*, 2nd ed., AIAA, 2015, §12.4
(Theil's inequality coefficient).
Ljung, L., *System Identification Toolbox*, ``compare`` (NRMSE fit percentage).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.model_types import CONSTANT, Model
from samara_cli.sysid.result import IdentificationResult
from samara_cli.table import Table

__all__ = ["BiasValue", "OutputValidation", "RecordValidation", "ValidateOptions", "ValidationResult",
           "bias_fit", "bias_parameters", "colored_middle", "output_metrics", "validate",
           "with_parameters"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ValidateOptions:
    """Verdict thresholds and residual statistics of :func:`validate`.

    Attributes
    ----------
    min_fit_percent : float
        Smallest fit percentage (MATLAB ``compare``) of an output the model predicts, %.
    max_theil : float
        Largest Theil inequality coefficient of an output the model predicts.
    max_lag : int
        Residual autocorrelation at lags 0..max_lag, samples.
    iterations : int
        Alternations of weighted least squares and R re-estimation for the biases.
    """

    min_fit_percent: float = 50.0
    max_theil: float = 0.3
    max_lag: int = 20
    iterations: int = 20

    def __post_init__(self) -> None:
        if not 0 < self.max_theil <= 1:
            raise ValueError("max_theil must be in (0, 1]")
        if self.max_lag < 1:
            raise ValueError("max_lag must be >= 1")

    @property
    def criterion(self) -> str:
        return (f"predicts: fit >= {self.min_fit_percent:g} % (100 (1 - |z - zhat| / |z - mean z|), MATLAB compare) "
                f"and Theil U <= {self.max_theil:g}")


@dataclass(frozen=True)
class BiasValue:
    """An estimated bias (or initial state) of one record; ``identified`` is the model file's
    estimate on the identification data (None for a per-record bias or an initial state)."""

    name: str
    estimate: float
    se: float | None
    se_corrected: float | None
    identified: float | None = None


@dataclass(frozen=True)
class OutputValidation:
    """Prediction statistics of one output of one record (``rms_error`` in the output's unit;
    ``autocorrelation`` of the residual at lags 0..max_lag, normalised by lag 0;
    ``outside_band``: lags 1..max_lag outside ±1.96/√n)."""

    name: str
    n: int
    r2: float | None
    fit_percent: float | None
    theil: float | None
    rms_error: float | None
    rms_measured: float | None
    autocorrelation: tuple[float, ...]
    outside_band: int
    verdict: str
    reason: str


@dataclass(frozen=True)
class RecordValidation:
    """One predicted record."""

    name: str
    source: int
    t_start_s: float
    t_end_s: float
    n: int
    segments: int
    initial_state: str
    biases: tuple[BiasValue, ...]
    initial_states: tuple[BiasValue, ...]
    noise_std: dict[str, float]
    outputs: dict[str, OutputValidation]


@dataclass(frozen=True)
class ValidationResult:
    """What ``samara validate`` writes (``validation.json``)."""

    stage: str
    model: str
    method: str
    criterion: str
    options: ValidateOptions
    input_hold: str
    sampling: str
    estimated: str
    tables: tuple[str, ...]
    records: tuple[RecordValidation, ...]
    verdicts: dict[str, str]
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (non-finite numbers as None)."""
        out = _plain(asdict(self))
        assert isinstance(out, dict)
        return out


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    return x


def _opt(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# -- statistics ---------------------------------------------------------------------------------

def output_metrics(z: npt.ArrayLike, zhat: npt.ArrayLike, name: str = "",
                   options: ValidateOptions | None = None) -> OutputValidation:
    """R², fit percentage, Theil's U, residual autocorrelation and the verdict of one output.

    Parameters
    ----------
    z, zhat : ndarray (N,)
        Measured and predicted output (observed samples only).
    """
    o = options or ValidateOptions()
    z, zhat = np.asarray(z, float), np.asarray(zhat, float)
    n = len(z)
    if n == 0 or not np.all(np.isfinite(zhat)):
        return OutputValidation(name, n, None, None, None, None, None, (), 0, "does not",
                                "the model cannot be simulated over this record (overflow)")
    e = z - zhat
    ss = float(np.sum((z - z.mean()) ** 2))
    r2 = 1.0 - float(e @ e) / ss if ss > 0 else float("nan")
    fit = 100.0 * (1.0 - np.sqrt(float(e @ e) / ss)) if ss > 0 else float("nan")
    rms_e, rms_z, rms_h = (float(np.sqrt(np.mean(a ** 2))) for a in (e, z, zhat))
    theil = rms_e / (rms_z + rms_h) if rms_z + rms_h > 0 else float("nan")
    ec = e - e.mean()
    L = min(o.max_lag, n - 1)
    c0 = float(ec @ ec)
    acf = tuple(float(ec[:n - k] @ ec[k:]) / c0 if c0 > 0 else float("nan") for k in range(L + 1))
    band = 1.96 / np.sqrt(n)
    outside = int(np.sum(np.abs(np.asarray(acf[1:])) > band))
    good = np.isfinite(fit) and fit >= o.min_fit_percent and np.isfinite(theil) and theil <= o.max_theil
    reason = (f"fit {fit:.1f} % {'>=' if fit >= o.min_fit_percent else '<'} {o.min_fit_percent:g} %, "
              f"Theil U {theil:.3f} {'<=' if theil <= o.max_theil else '>'} {o.max_theil:g}"
              if np.isfinite(fit) and np.isfinite(theil) else "the measured output does not vary")
    return OutputValidation(name, n, _opt(r2), _opt(fit), _opt(theil), rms_e, rms_z, acf, outside,
                            "predicts" if good else "does not", reason)


def colored_middle(V: npt.ArrayLike, A: npt.ArrayLike) -> FloatArray:
    """Morelli's middle matrix Σᵢ Σⱼ a(i)ᵀ Γ(j − i) a(j) with the biased residual
    autocorrelation over all lags, Γ_jl(τ) = (1/N) Σₜ v_j(t) v_l(t+τ).

    Parameters
    ----------
    V : ndarray (N, q)
        Residuals (zero at unobserved samples).
    A : ndarray (N, q, p)
        Weighted sensitivities R⁻¹S.

    Notes
    -----
    By Parseval over a zero-padded DFT of length L ≥ 2N: the sum is
    (1/(N L)) Σ_f w(f) w(f)ᴴ with w_k(f) = Σ_j conj(V_j(f)) A_jk(f) — O(q p N log N) instead
    of the O(N²) double sum.
    """
    Va = np.asarray(V, float)
    Aa = np.asarray(A, float)
    N = len(Va)
    L = 2 * N
    Fv = np.fft.fft(Va, n=L, axis=0)                    # (L, q)
    Fa = np.fft.fft(Aa, n=L, axis=0)                    # (L, q, p)
    W = np.einsum("fj,fjk->fk", np.conj(Fv), Fa)
    M: FloatArray = np.real(W.T @ np.conj(W)) / (N * L)
    return 0.5 * (M + M.T)


@dataclass(frozen=True)
class BiasFit:
    """Result of :func:`bias_fit`: estimates, residuals (N, q), R (q,), covariances."""

    beta: FloatArray
    residuals: FloatArray
    R: FloatArray
    cov: FloatArray
    cov_colored: FloatArray


def bias_fit(r: npt.ArrayLike, J: npt.ArrayLike, mask: npt.ArrayLike, iterations: int = 20) -> BiasFit:
    """Maximum-likelihood estimate of β in r(i) = J(i) β + v(i), v ~ N(0, diag R), R unknown.

    Parameters
    ----------
    r : ndarray (N, q)
        Measured outputs minus the model's response with β = 0.
    J : ndarray (N, q, p)
        Sensitivities of the outputs to β.
    mask : ndarray of bool (N,)
        Observed samples.

    Returns
    -------
    BiasFit
        Weighted least squares alternated with R = diag(mean v²); Cramér–Rao covariance
        (JᵀR⁻¹J)⁻¹ and Morelli's colored-residual sandwich M⁻¹ (:func:`colored_middle`) M⁻¹.
    """
    ra = np.where(np.asarray(mask, bool)[:, None], np.asarray(r, float), 0.0)
    Ja = np.where(np.asarray(mask, bool)[:, None, None], np.asarray(J, float), 0.0)
    nobs = max(int(np.count_nonzero(mask)), 1)
    p = Ja.shape[2]
    R = np.maximum(np.sum(ra ** 2, axis=0) / nobs, 1e-300)
    beta = np.zeros(p)
    for _ in range(max(1, iterations)):
        w = 1.0 / R
        M = np.einsum("ijk,j,ijl->kl", Ja, w, Ja)
        g = np.einsum("ijk,j,ij->k", Ja, w, ra)
        new = np.linalg.lstsq(M, g, rcond=None)[0] if p else beta
        v = ra - np.einsum("ijk,k->ij", Ja, new)
        R = np.maximum(np.sum(v ** 2, axis=0) / nobs, 1e-300)
        done = np.allclose(new, beta, rtol=1e-12, atol=0.0)
        beta = new
        if done:
            break
    v = ra - np.einsum("ijk,k->ij", Ja, beta)
    w = 1.0 / R
    M = np.einsum("ijk,j,ijl->kl", Ja, w, Ja)
    Minv = np.linalg.pinv(M) if p else np.zeros((0, 0))
    dead = np.diag(M) <= 1e-300 * max(float(np.max(np.diag(M), initial=0.0)), 1e-300)
    if p:
        Minv[dead, :] = np.nan
        Minv[:, dead] = np.nan
    mid = colored_middle(v, Ja * w[None, :, None]) if p else np.zeros((0, 0))
    cov_c = Minv @ mid @ Minv if p else np.zeros((0, 0))
    return BiasFit(beta, v, R, Minv, cov_c)


# -- the prediction ---------------------------------------------------------------------------

def bias_parameters(model: Model) -> tuple[str, ...]:
    """Structural parameters that are biases: every term of that name multiplies ``"1"``."""
    terms = [t for e in model.equations for t in e.terms] + [t for o in model.outputs for t in o.terms]
    names = [t.name for t in terms if t.estimated and t.regressor == CONSTANT]
    return tuple(k for k in dict.fromkeys(names)
                 if all(t.regressor == CONSTANT for t in terms if t.name == k and t.estimated))


def _se(cov: FloatArray, k: int) -> float | None:
    v = float(cov[k, k]) if cov.size else float("nan")
    return float(np.sqrt(v)) if np.isfinite(v) and v >= 0 else None


def validate(result: IdentificationResult, tables: Sequence[Table], names: Sequence[str] | None = None,
             options: ValidateOptions | None = None) -> ValidationResult:
    """Predict ``tables`` with the identified model held fixed (see the module docstring).

    Parameters
    ----------
    result : IdentificationResult
        The model (``model.json``): output error's estimates, or equation error's when output
        error was skipped.
    tables : list of Table
        Other flights with the model's columns (trim tables, or any table the model file reads).
    names : list of str, optional
        Table names for records and messages.
    options : ValidateOptions, optional

    Raises
    ------
    IdentificationError
        The model has no states (nothing to simulate), or no usable record.
    """
    from samara_cli.sysid.blas import single_thread_blas

    with single_thread_blas():
        return _validate(result, list(tables), None if names is None else list(names), options or ValidateOptions())


def _validate(result: IdentificationResult, tables: list[Table], names: list[str] | None,
              o: ValidateOptions) -> ValidationResult:
    from samara_cli.sysid.oe_problem import split_segments
    from samara_cli.sysid.options import OEOptions
    from samara_cli.sysid.output_error import predict
    from samara_cli.sysid.prepare import bind_model, fixed_initial_states, input_matrix, prepare_records
    from samara_cli.sysid.statespace import structure

    sim = result.simulation
    if sim is None or not result.model.is_state_space:
        raise IdentificationError("validate needs a state model (the model has no states: nothing to simulate)")
    model, p = result.model, result.options
    prep = prepare_records(tables, model, p.dt_s, p.max_gap, p.min_record_samples, p.derivative,
                           p.fourier_cutoff_hz, names, bridge=p.bridge_revolutions)
    warnings = [w for w in prep.warnings if not w.startswith("the constants differ")]
    dt = prep.info.dt_s
    oe = result.oe
    method = result.ee if oe is None else oe
    if oe is None:
        warnings.append(f"output error was skipped ({result.oe_skipped}): equation error's estimates predict")
    biases = bias_parameters(model)
    estimates = {k: v.estimate for k, v in method.parameters.items()}
    average = model.sampling == "average"
    differenced = tuple(out.noise == "differenced" for out in model.outputs)
    whole = oe is None or len(oe.solver.segments) == len(result.data.records)
    seg_len = None if whole or model.initial_state != "estimate" else (oe.solver.segment_samples if oe else None)
    estimated_x0 = model.initial_state == "estimate"
    out_names = tuple(out.name for out in model.outputs)
    records = []
    for rec in prep.records:
        bound = bind_model(model, [rec])          # this record's constants (Klein & Morelli: from f1_014)
        st = structure(bound)
        missing = [k for k in st.names if k not in estimates and k not in biases]
        if missing:
            raise IdentificationError(f"the model file has no estimate of {', '.join(missing)}")
        th0 = np.array([0.0 if k in biases else estimates[k] for k in st.names])
        U = [input_matrix(rec, bound, sim.input_hold)]
        Z = np.column_stack([rec.outputs[k] for k in out_names])
        segs = split_segments([rec.n], seg_len)
        fixed = fixed_initial_states([rec], bound)
        opts = OEOptions(segment_samples=seg_len, hold=sim.input_hold, average=average, differenced=differenced,
                         initial_state=fixed)
        dur = [rec.durations] if average else None
        S, n, q = len(segs), st.n, st.q

        def run(th: FloatArray, b: FloatArray | None = None, c: FloatArray | None = None,
                x0: FloatArray | None = None, _U: list[FloatArray] = U, _Z: FloatArray = Z,
                _st: Any = st, _opts: OEOptions = opts, _dur: list[FloatArray | None] | None = dur,
                _S: int = S) -> FloatArray:
            y: FloatArray = predict(_st, dt, _U, [_Z], th, _opts, bias=b, out_bias=c,
                                    x0=np.zeros((_S, _st.n)) if x0 is None else x0, durations=_dur).outputs[0]
            return y

        Y0 = run(th0)
        cols: list[FloatArray] = []
        labels: list[tuple[str, str]] = []          # (kind, name)
        for k in biases:
            if k in st.names:
                th = th0.copy()
                th[st.names.index(k)] = 1.0
                cols.append(run(th) - Y0)
                labels.append(("bias", k))
        for i in st.bias_states:
            b = np.zeros((1, n))
            b[0, i] = 1.0
            cols.append(run(th0, b=b) - Y0)
            labels.append(("bias", f"bias_{st.states[i]}"))
        for j in st.bias_outputs:
            c = np.zeros((1, q))
            c[0, j] = 1.0
            cols.append(run(th0, c=c) - Y0)
            labels.append(("bias", f"bias_y_{st.outputs[j]}"))
        if estimated_x0:
            for i in range(n):
                x0 = np.zeros((S, n))
                x0[:, i] = 1.0
                resp = run(th0, x0=x0) - Y0
                for _, a, e in segs:
                    col = np.zeros_like(resp)
                    col[a:e] = resp[a:e]
                    cols.append(col)
                    labels.append(("x0", f"{st.states[i]}@{rec.t[a]:.6g}s" if S > 1 else st.states[i]))
        J = np.stack(cols, axis=2) if cols else np.zeros((rec.n, q, 0))
        mask = rec.observed & np.all(np.isfinite(Y0), axis=1) & np.all(np.isfinite(J), axis=(1, 2))
        if not np.all(np.isfinite(Y0)):
            warnings.append(f"{rec.name}: the model's simulation overflows over this record")
        fit = bias_fit(np.nan_to_num(Z - Y0), np.nan_to_num(J), mask, o.iterations)
        Yhat = Y0 + np.einsum("ijk,k->ij", np.nan_to_num(J), fit.beta)
        Yhat = np.where(np.isfinite(Y0), Yhat, np.nan)
        ok = rec.observed
        outs = {k: output_metrics(Z[ok, j], Yhat[ok, j], k, o) for j, k in enumerate(out_names)}
        bvals: list[BiasValue] = []
        xvals: list[BiasValue] = []
        for idx, (kind, name) in enumerate(labels):
            bv = BiasValue(name, float(fit.beta[idx]), _se(fit.cov, idx), _se(fit.cov_colored, idx),
                           estimates.get(name) if kind == "bias" else None)
            (bvals if kind == "bias" else xvals).append(bv)
        records.append(RecordValidation(
            name=rec.name, source=rec.source, t_start_s=float(rec.t[0]), t_end_s=float(rec.t[-1]), n=rec.n,
            segments=S, initial_state=model.initial_state, biases=tuple(bvals), initial_states=tuple(xvals),
            noise_std={k: float(np.sqrt(fit.R[j])) for j, k in enumerate(out_names)}, outputs=outs))
    verdicts = {k: ("predicts" if all(r.outputs[k].verdict == "predicts" for r in records) else "does not")
                for k in out_names}
    x0_text = ({"zero": "initial state fixed at zero", "first": "initial state fixed at the first sample"}
               .get(model.initial_state, f"initial state per {'record' if seg_len is None else f'segment of {seg_len} samples'}"))
    per_record = any(e.bias for e in model.equations) or any(x.bias for x in model.outputs)
    estimated = (f"per record: the biases ({', '.join(biases) or 'none'}"
                 f"{', and the per-record equation/output biases' if per_record else ''}); {x0_text}"
                 f"{' (estimated)' if estimated_x0 else ''}; every other parameter held at the model's")
    return ValidationResult(
        stage="validate", model=model.name, method="output error" if oe is not None else "equation error",
        criterion=o.criterion, options=o, input_hold=sim.input_hold, sampling=model.sampling, estimated=estimated,
        tables=prep.info.tables, records=tuple(records), verdicts=verdicts, warnings=tuple(warnings))


def with_parameters(result: IdentificationResult, values: dict[str, float]) -> IdentificationResult:
    """``result`` with some output-error (or, when skipped, equation-error) estimates replaced
    (e.g. the true parameters of a simulated flight, to compare fits)."""
    oe = result.oe
    if oe is not None:
        pars = {k: replace(v, estimate=float(values.get(k, v.estimate))) for k, v in oe.parameters.items()}
        return replace(result, output_error=replace(oe, parameters=pars))
    pars = {k: replace(v, estimate=float(values.get(k, v.estimate))) for k, v in result.ee.parameters.items()}
    return replace(result, equation_error=replace(result.ee, parameters=pars))
