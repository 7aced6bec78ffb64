"""The frequency-domain step of the sysid stage (``samara sysid --method frequency``): records
transformed (:mod:`.fd_data`), equation error (:mod:`.fd_equation_error`), output error
(:mod:`.fd_output_error`), assembled into the result's ``frequency_domain`` block
(:class:`~.result.FrequencyDomain`) with the same parameter entries, covariances, modes, zeros
and responses as the time-domain methods.

Output error starts from the frequency-domain equation-error estimates and from the
time-domain equation-error start (:func:`~.identify.simulation_setup`), and goes on from the
more likely (lower log det S) of the two fits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.assemble import Measurement, analysis, covariances, parameter_entry
from samara_cli.sysid.estimates import Fit, Fits, FrequencyMethodResult, ParameterEstimate
from samara_cli.sysid.fd_data import FDOptions, FDRecord, band, fd_records
from samara_cli.sysid.fd_equation_error import FDEquationErrorFit, fd_equation_error
from samara_cli.sysid.fd_output_error import FDOutputErrorFit, fd_output_error
from samara_cli.sysid.model_types import Model, Term
from samara_cli.sysid.options import SysidParameters
from samara_cli.sysid.prepare import Record
from samara_cli.sysid.result import FrequencyDomain, FrequencyRecord, Skipped
from samara_cli.sysid.statespace import Structure

FloatArray = npt.NDArray[np.float64]

UNSTABLE_TEXT = ("the model's transfer function at z = e^{jωh} is finite for any A without an eigenvalue on the "
                 "imaginary axis at the analysis frequencies: an unstable open-loop model is fitted as it is, "
                 "with no simulation that diverges and no multiple shooting")
SANDWICH_TEXT = ("sandwich over per-frequency scores, each scaled by 1/sqrt(1 - its leverage) (HC2) (DFT bins of a "
                 "stationary residual are asymptotically independent but of unequal variance: the frequency-domain "
                 "colored-residual correction)")


def fd_options(params: SysidParameters, meas: Measurement) -> FDOptions:
    """The frequency-domain options of the stage's parameters and measurement model."""
    return FDOptions(f_min_hz=params.fd_f_min_hz, f_max_hz=params.fd_f_max_hz, spacing=params.fd_spacing,
                     hold=meas.hold, average=meas.average, differenced=tuple(meas.differenced),
                     ma_root=meas.ma_root, noise=params.noise_covariance, max_iterations=params.max_iterations, tol=params.tolerance)


def _terms(model: Model) -> dict[str, tuple[str, Term]]:
    out: dict[str, tuple[str, Term]] = {t.name: (e.name, t) for e in model.equations for t in e.estimated_terms}
    out.update({t.name: (f"output {o.name}", t) for o in model.outputs for t in o.terms if t.estimated})
    return out


def _parameters(st: Structure, model: Model, theta: FloatArray, cov: FloatArray, covc: FloatArray,
                poor_rel_se: float) -> dict[str, ParameterEstimate]:
    terms = _terms(model)
    se = np.sqrt(np.where(np.isfinite(np.diag(cov)), np.abs(np.diag(cov)), np.inf))
    sec = np.sqrt(np.where(np.isfinite(np.diag(covc)), np.abs(np.diag(covc)), np.inf))
    pars = {}
    for k, name in enumerate(st.names):
        eq_name, t = terms[name]
        pars[name] = parameter_entry(t, eq_name, float(theta[k]), float(se[k]), float(sec[k]), poor_rel_se)
    return pars


def _complex_fit(y: npt.NDArray[np.complex128], yh: npt.NDArray[np.complex128], note: str) -> Fit:
    """R² = 1 − Σ|y − ŷ|²/Σ|y|², Theil's coefficient and the rms error over the band."""
    e = y - yh
    ss = float(np.sum(np.abs(y) ** 2))
    rms = float(np.sqrt(np.mean(np.abs(e) ** 2)))
    den = float(np.sqrt(np.mean(np.abs(y) ** 2)) + np.sqrt(np.mean(np.abs(yh) ** 2)))
    return Fit(r2=1.0 - float(np.sum(np.abs(e) ** 2)) / ss if ss > 0 else None, nrmse=None,
               theil=rms / den if den > 0 else None, rms_error=rms, n=int(len(y)), note=note)


def _block(st: Structure, model: Model, params: SysidParameters, horizon: float, theta: FloatArray, cov: FloatArray,
           covc: FloatArray, est: npt.NDArray[np.bool_], method: str, fits: Fits, n_f: int,
           noise: FloatArray) -> FrequencyMethodResult:
    pars = _parameters(st, model, theta, cov, covc, params.poor_rel_se)
    A, B, C, D = st.matrices(theta)
    an = analysis(A, B, C, D, model, horizon, params.response_points)
    c, cc, corr = covariances(cov, covc)
    return FrequencyMethodResult(
        method=method, covariance_corrected_method=SANDWICH_TEXT, parameters=pars, covariance_names=tuple(st.names),
        covariance=c, covariance_corrected=cc, correlation=corr,
        poorly_identified=tuple(k for k, v in pars.items() if v.poorly_identified), fits=fits,
        A=an.A, B=an.B, C=an.C, D=an.D, eigenvalues=an.eigenvalues, zeros=an.zeros, responses=an.responses,
        n_frequencies=int(n_f), fixed=tuple(k for k, e in zip(st.names, est, strict=True) if not e),
        noise_covariance=noise)


def _ee_block(st: Structure, model: Model, params: SysidParameters, horizon: float, recs: Sequence[FDRecord],
              fit: FDEquationErrorFit) -> FrequencyMethodResult:
    A, B, _, _ = st.matrices(fit.theta)
    xdot: dict[str, Fit] = {}
    for i, s in enumerate(model.states):
        y = np.concatenate([r.dXc[:, i] for r in recs])
        yh = np.concatenate([r.Xc @ A[i] + r.Uc @ B[i] for r in recs])
        xdot[s] = _complex_fit(y, yh, "frequency domain: transforms of ẋ over the band")
    method = ("frequency-domain equation error (Morelli; SIDPAC fdee): complex least squares of the transformed "
              "state derivatives jωX + x(T)e^{-jωT} − x(0) on the transformed states and inputs at each record's "
              "DFT bins in the band, every state equation stacked, weighted by its residual variance; biases drop "
              "out (a constant's transform is zero on the bins). Its standard errors are not calibrated (noise on "
              "the regressors biases equation error; Monte Carlo coverage of +-2 s.e. 35-42 %, "
              "benchmarks/results_frequency.json): use the frequency-domain output error's")
    return _block(st, model, params, horizon, fit.theta, fit.cov, fit.cov_corrected, fit.estimated, method,
                  Fits(xdot=xdot), fit.n_frequencies, np.diag(np.nan_to_num(fit.s2)))


def _oe_block(st: Structure, model: Model, params: SysidParameters, horizon: float, recs: Sequence[FDRecord],
              fit: FDOutputErrorFit, start: str, opts: FDOptions) -> FrequencyMethodResult:
    x: dict[str, Fit] = {}
    for j, o in enumerate(model.outputs):
        y = np.concatenate([r.Y[:, j] for r in recs])
        yh = np.concatenate([f[:, j] for f in fit.fitted])
        x[o.name] = _complex_fit(y, yh, "frequency domain: transforms of the outputs over the band")
    diff = [o.name for o, d in zip(model.outputs, opts.differenced, strict=False) if d]
    shared = [o.name for j, o in enumerate(model.outputs) if opts.ma_root and any(row[j] < 1 for row in opts.ma_root)]
    method = ("frequency-domain output error (Morelli; SIDPAC fdoe): maximum likelihood on the transformed outputs "
              "at each record's DFT bins in the band, residual spectral covariance re-estimated each iteration, "
              "Levenberg-Marquardt with analytic sensitivities; model transfer function of the exact discretisation "
              f"with the input hold '{opts.hold}'" + (" (interval means)" if opts.average else "")
              + " plus one transient x(0) − x(T) per record"
              + ("; differenced noise of " + ", ".join(diff) + " whitened by 1/(1 − z⁻¹)" if diff else "")
              + ("; with a white share in " + ", ".join(shared) + " (whitened by 1/(1 − c z⁻¹), c its moving-average "
                 "coefficient)" if shared else ""))
    trans = {rec.name: {s: float(v) for s, v in zip(model.states, fit.transients[k], strict=True)}
             for k, rec in enumerate(recs)}
    blk = _block(st, model, params, horizon, fit.theta, fit.cov, fit.cov_corrected, fit.estimated, method,
                 Fits(x=x), fit.n_frequencies, np.asarray(fit.noise, dtype=np.float64))
    return replace(blk, iterations=int(fit.iterations), converged=bool(fit.converged), reason=fit.reason,
                   cost_history=tuple(float(c) for c in fit.cost_history), transients=trans, start=start)


def frequency_step(records: list[Record], model: Model, params: SysidParameters, st: Structure,
                   theta_start: FloatArray, meas: Measurement, inputs: Sequence[FloatArray], horizon: float,
                   warnings: list[str]) -> FrequencyDomain:
    """Frequency-domain equation error and output error of a state model.

    Parameters
    ----------
    records : list of Record
    model : Model
        The state model estimated.
    params : SysidParameters
    st : Structure
        Its affine structure.
    theta_start : ndarray (K,)
        Time-domain equation-error start (every structural parameter).
    meas : Measurement
        Input hold, interval means, differenced outputs (as the time-domain output error).
    inputs : list of ndarray
        Each record's input matrix for the hold (:func:`~.prepare.input_matrix`).
    horizon : float
        Response length, s.
    warnings : list of str
        Appended to.
    """
    opts = fd_options(params, meas)
    f_lo, f_hi = band(records, opts)
    recs = fd_records(records, model, opts, inputs)
    if len(recs) < len(records):
        warnings.append(f"frequency domain: {len(records) - len(recs)} record(s) too short for a DFT bin in the band "
                        f"{f_lo:g}-{f_hi:g} Hz, not used")
    n_obs = 2 * sum(r.n_f for r in recs) * st.q
    n_par = len(st.names) + sum(st.n + sum(meas.differenced) for _ in recs)
    if n_obs < 4 * n_par:
        warnings.append(f"frequency domain: {sum(r.n_f for r in recs)} frequencies in the band "
                        f"{f_lo:g}-{f_hi:g} Hz ({n_obs} real residuals) for {n_par} parameters and transients: the "
                        "records are short for the frequency domain (a record of T s has DFT bins every 1/T Hz)")
    ee_block: FrequencyMethodResult | Skipped
    starts: list[tuple[str, FloatArray]] = []
    try:
        ee = fd_equation_error(st, recs, theta_start)
        ee_block = _ee_block(st, model, params, horizon, recs, ee)
        starts.append(("frequency-domain equation error", ee.theta))
    except IdentificationError as exc:
        warnings.append(exc.message)
        ee_block = Skipped(exc.message)
    starts.append(("time-domain equation error", np.asarray(theta_start, dtype=np.float64)))
    best: tuple[str, FDOutputErrorFit] | None = None
    errors: list[str] = []
    for label, th in starts:
        try:
            fit = fd_output_error(st, recs, th, opts)
        except (IdentificationError, np.linalg.LinAlgError) as exc:
            errors.append(f"from the {label}: {exc}")
            continue
        if best is None or fit.log_det_noise < best[1].log_det_noise:
            best = (label, fit)
    oe_block: FrequencyMethodResult | Skipped
    if best is None:
        msg = "frequency-domain output error failed: " + "; ".join(errors)
        warnings.append(msg)
        oe_block = Skipped(msg)
    else:
        label, fit = best
        if not fit.converged:
            warnings.append(f"frequency-domain output error did not converge ({fit.reason})")
        oe_block = _oe_block(st, model, params, horizon, recs, fit, label, opts)
    spacing = params.fd_spacing
    fr = tuple(FrequencyRecord(name=r.name, step_s=float(r.h), bin_spacing_hz=float(1.0 / (r.n * r.h)),
                               spacing_hz=float(spacing / (r.n * r.h)), n_frequencies=r.n_f) for r in recs)
    why = (f"{f_lo:g} Hz to {f_hi:g} Hz: " +
           ("as asked" if params.fd_f_max_hz is not None else
            "a sixth of the sample rate (one sample per revolution: f_rev/6, DESIGN.md §5: the per-revolution data "
            "are band-limited by the revolution and carry the flap fit's own errors near the revolution rate)"
            if meas.average else "a sixth of the sample rate"))
    return FrequencyDomain(
        f_min_hz=f_lo, f_max_hz=f_hi, band=why,
        frequencies=("each record's DFT bins k/T in the band" + (f", one bin in {spacing}" if spacing > 1 else "")
                     + ": transforms of white noise uncorrelated between frequencies, a constant's transform zero"),
        model_form=("discrete model of the input hold at z = e^{jωh} (h each record's mean step): "
                    "Ŷ = C X̄ + D U, X = (zI − Φ)⁻¹[Σ Gⱼ Uⱼ + z (x(0) − x(T))]"),
        unstable=UNSTABLE_TEXT, records=fr, equation_error=ee_block, output_error=oe_block)
