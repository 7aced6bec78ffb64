"""The records of a frequency-domain identification: band, frequencies and Fourier transforms.

Frequency-domain equation error and output error (:mod:`.fd_equation_error`,
:mod:`.fd_output_error`) work on the finite Fourier transforms (:mod:`.fourier`) of every
record at a set of frequencies inside one band.

**Band.** Per-revolution data are band-limited by the revolution: the flap fit's own errors
sit near the revolution rate, and the revolution means filter the signals (DESIGN.md §5). The
default band is ``f_min_hz`` = 0.1 Hz (below it a record of tens of seconds holds few cycles
and the transient terms dominate) to a sixth of the sample rate, which for one sample per
revolution is f_rev/6.

**Frequencies.** Each record's own DFT bins k/T (T = N·h, N samples of step h) inside the band,
every ``spacing``-th of them. On these bins (i) the transforms of white noise are uncorrelated
between frequencies, so the Cramér–Rao bound of the frequency-domain likelihood holds as
computed (a spacing finer than 1/T correlates neighbouring points and the bound would be too
small), (ii) a constant — the per-record biases of the state and output equations, a trim
offset, a regressor "1" — has a transform exactly zero, so no bias needs estimating, and
(iii) the end-point term of a record that is not periodic reduces to one vector per record,
x(0) − x(T), estimated with the parameters.

**Transforms.** For output error, the transform of each signal over the sample index,
``X(f) = h Σ_i x_i e^{−j2πf h i}`` (:func:`~.fourier.finite_fourier` on the record's uniform
grid, computed at the bins by the FFT), and of every input tap sequence of the model's input hold
(:func:`~.statespace.input_taps`), the same sequences the time-domain output error steps
with. For equation error (Morelli's continuous-time form), the transforms over the record's
real times with each sample's own width (each revolution's duration for averaged data) and
the transform of the state derivative with the end-point correction
(:func:`~.fourier.fourier_derivative`).

References
----------
Klein, V. and Morelli, E. A., *Aircraft System Identification*, AIAA, 2006, §7.2-7.4.
Pintelon, R. and Schoukens, J., *System Identification: A Frequency Domain Approach*, 2nd ed.,
Wiley-IEEE, 2012, §6.3 (the transient term of a finite record at the DFT bins).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.errors import IdentificationError
from samara_cli.sysid.fourier import finite_fourier, fourier_derivative, sample_widths
from samara_cli.sysid.model_types import Model
from samara_cli.sysid.prepare import Record, input_matrix
from samara_cli.sysid.statespace import HOLD_OFFSETS, input_taps

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

#: default lower band edge, Hz
F_MIN_HZ = 0.1
#: default upper band edge as a fraction of the sample rate (f_rev/6 for per-revolution data)
F_MAX_FRACTION = 1.0 / 6.0


@dataclass(frozen=True)
class FDOptions:
    """Options of a frequency-domain identification.

    Attributes
    ----------
    f_min_hz : float
        Lower band edge, Hz (default 0.1).
    f_max_hz : float or None
        Upper band edge, Hz (default a sixth of each record's sample rate: f_rev/6 for one
        sample per revolution).
    spacing : int
        Use every ``spacing``-th DFT bin k/T of each record (1: all, spacing 1/T).
    hold : str
        Input hold of the discrete model (:data:`~.statespace.HOLDS`), resolved as for
        time-domain output error.
    average : bool
        Samples are interval means.
    differenced : tuple of bool
        Outputs whose measurement noise is differenced (whitened by 1/(1 − z⁻¹)).
    ma_root : tuple of (tuple of float) or None
        Per record, each output's moving-average coefficient c of its differenced noise (with a
        white share, whitened by 1/(1 − c z⁻¹): :mod:`samara_cli.sysid.noise_model`); None: 1.
    noise : {"diagonal", "full"}
        Form of the residual spectral covariance.
    max_iterations : int
    tol : float
        Convergence: Gauss–Newton step below ``tol`` standard errors and relative cost change
        below 1e-9.
    """

    f_min_hz: float = F_MIN_HZ
    f_max_hz: float | None = None
    spacing: int = 1
    hold: str = "zoh"
    average: bool = False
    differenced: tuple[bool, ...] = ()
    ma_root: tuple[tuple[float, ...], ...] | None = None
    noise: str = "diagonal"
    max_iterations: int = 50
    tol: float = 1e-2

    def __post_init__(self) -> None:
        if not self.f_min_hz >= 0.0:
            raise ValueError("f_min_hz must be >= 0")
        if self.f_max_hz is not None and not self.f_max_hz > self.f_min_hz:
            raise ValueError("f_max_hz must exceed f_min_hz")
        if self.spacing < 1:
            raise ValueError("spacing must be >= 1 (a multiple of the bin spacing 1/T)")
        if self.noise not in ("diagonal", "full"):
            raise ValueError("noise must be 'diagonal' or 'full'")


@dataclass(frozen=True)
class FDRecord:
    """One record in the frequency domain.

    Attributes
    ----------
    name : str
    h : float
        Step of the discrete model, s (the mean interval of the record).
    n : int
        Samples.
    f_hz : ndarray (n_f,)
        Frequencies (DFT bins k/(n h)), Hz.
    z : ndarray complex (n_f,)
        e^{j2πf h}.
    Y : ndarray complex (n_f, q)
        Transforms of the measured outputs, output units × s.
    taps : ndarray complex (J, n_f, m)
        Transforms of the input tap sequences of the hold (inputs driving step i → i+1).
    U : ndarray complex (n_f, m)
        Transform of the inputs (interval means for averaged data), input units × s.
    whiten : ndarray complex (n_f, q)
        Factor applied to each output's residual (√c/(1 − c z⁻¹) for differenced noise, c its
        moving-average coefficient, 1 without a white share; else 1).
    Xc, dXc, Uc : ndarray complex (n_f, n), (n_f, n), (n_f, m)
        Continuous-time transforms over the record's times for equation error: the measured
        states, their derivative (end-point corrected), the inputs.
    """

    name: str
    h: float
    n: int
    f_hz: FloatArray
    z: ComplexArray
    Y: ComplexArray
    taps: ComplexArray
    U: ComplexArray
    whiten: ComplexArray
    Xc: ComplexArray
    dXc: ComplexArray
    Uc: ComplexArray

    @property
    def n_f(self) -> int:
        return int(self.f_hz.size)


def record_step(record: Record) -> float:
    """The record's mean interval, s (each interval's length for averaged data, else the grid)."""
    if record.durations is not None:
        return float(np.mean(record.durations))
    return float((record.t[-1] - record.t[0]) / (record.n - 1))


def band(records: Sequence[Record], opts: FDOptions) -> tuple[float, float]:
    """The band (Hz) used: ``f_min_hz`` to ``f_max_hz`` or a sixth of the slowest sample rate."""
    hi = opts.f_max_hz if opts.f_max_hz is not None else min(
        F_MAX_FRACTION / record_step(r) for r in records)
    if not hi > opts.f_min_hz:
        raise IdentificationError(f"frequency band {opts.f_min_hz:g}-{hi:g} Hz is empty")
    return float(opts.f_min_hz), float(hi)


def bin_indices(n: int, h: float, f_lo: float, f_hi: float, spacing: int) -> npt.NDArray[np.int64]:
    """Indices k >= 1 of the DFT bins k/(n h) inside [f_lo, f_hi], every ``spacing``-th."""
    T = n * h
    k0 = max(1, int(np.ceil(f_lo * T - 1e-9)))
    k1 = min(int(np.floor(f_hi * T + 1e-9)), n - 1)
    return np.arange(k0, k1 + 1, spacing, dtype=np.int64)


def bins(n: int, h: float, f_lo: float, f_hi: float, spacing: int) -> FloatArray:
    """DFT bins k/(n h) inside [f_lo, f_hi], every ``spacing``-th, k >= 1 (Hz)."""
    return np.asarray(bin_indices(n, h, f_lo, f_hi, spacing) / (n * h), dtype=np.float64)


def dft_at_bins(x: npt.ArrayLike, k: npt.NDArray[np.int64], h: float) -> ComplexArray:
    """``h Σ_i x_i e^{−j2π k i / n}`` at the bins ``k`` (rows of x: samples), by the FFT: what
    :func:`~.fourier.finite_fourier` gives on the grid t = h·i with widths h, in O(n log n)."""
    xa = np.asarray(x, dtype=np.float64)
    return np.asarray(h * np.fft.fft(xa, axis=0)[k], dtype=np.complex128)


def transform_at_bins(t_s: FloatArray, x: FloatArray, widths_s: FloatArray, k: npt.NDArray[np.int64],
                      h: float) -> ComplexArray:
    """:func:`~.fourier.finite_fourier` ``(t_s, x, k/(n h), widths_s)`` at the DFT bins of a
    nearly uniform grid, by FFTs of a Taylor series in the deviations δᵢ = tᵢ − (t₀ + i h).

    e^{−jω tᵢ} = e^{−jω t₀} e^{−j2π k i/n} Σ_p (−jω δᵢ)^p / p!, the series summed until its
    terms fall below 1e-15 (|ω δ| ≤ 0.3 here, at most ~15 FFTs); with larger deviations the
    direct sum. Per-revolution rows are within a few % of uniform, so an hour of them (28 800
    rows, 4 500 bins) costs a few FFTs instead of 10⁸ complex exponentials.
    """
    n = t_s.size
    f = np.asarray(k / (n * h), dtype=np.float64)
    omega = 2.0 * np.pi * f
    delta = t_s - (t_s[0] + h * np.arange(n))
    a = float(np.max(np.abs(delta)) * (omega[-1] if omega.size else 0.0))
    if a > 0.3:
        return finite_fourier(t_s, x, f, widths_s)
    xw = x * widths_s[:, None]
    acc = np.fft.fft(xw, axis=0)[k]
    term = xw
    coef = np.ones(omega.size, dtype=np.complex128)
    p, bound = 0, 1.0
    while bound > 1e-15 and p < 40:
        p += 1
        term = term * delta[:, None]
        coef = np.asarray(coef * (-1j * omega) / p, dtype=np.complex128)
        acc = acc + coef[:, None] * np.fft.fft(term, axis=0)[k]
        bound = bound * a / p
    return np.asarray(np.exp(-1j * omega * t_s[0])[:, None] * acc, dtype=np.complex128)


def fd_records(records: Sequence[Record], model: Model, opts: FDOptions,
               input_columns: Sequence[FloatArray] | None = None) -> list[FDRecord]:
    """Transform every record (see the module docstring).

    Parameters
    ----------
    records : list of Record
        Prepared records (:func:`~.prepare.prepare_records`).
    model : Model
        A state model.
    opts : FDOptions
    input_columns : list of ndarray, optional
        Each record's input matrix as output error takes it
        (:func:`~.prepare.input_matrix` for ``opts.hold``); computed when not given.

    Returns
    -------
    list of FDRecord
        Records with at least one frequency in the band (others are left out).
    """
    f_lo, f_hi = band(records, opts)
    offsets = HOLD_OFFSETS[opts.hold]
    m = len(model.inputs)
    out = []
    for k, r in enumerate(records):
        h = record_step(r)
        kb = bin_indices(r.n, h, f_lo, f_hi, opts.spacing)
        if kb.size == 0:
            continue
        f = np.asarray(kb / (r.n * h), dtype=np.float64)
        z = np.exp(2j * np.pi * f * h)
        Ymeas = np.column_stack([r.outputs[o.name] for o in model.outputs])
        uin = input_columns[k] if input_columns is not None else input_matrix(r, model, opts.hold)
        tp = input_taps(uin, offsets, cells=True, m=m)                 # (N, J, m)
        J = tp.shape[1]
        taps = dft_at_bins(tp.reshape(r.n, J * m), kb, h).reshape(f.size, J, m).transpose(1, 0, 2)
        U = dft_at_bins(uin[:, :m], kb, h) if m else np.zeros((f.size, 0), complex)
        diff = opts.differenced or tuple(False for _ in model.outputs)
        whiten = np.ones((f.size, len(model.outputs)), dtype=np.complex128)
        for j, d in enumerate(diff):
            if d:      # (the noise's spectrum |1 − c z⁻¹|², c = 1 without a white share)
                c = 1.0 if opts.ma_root is None else float(opts.ma_root[k][j])
                whiten[:, j] = np.sqrt(c) / (1.0 - c / z)     # (√c: as the time domain's, SegmentData.leaky_sum)
        tr = r.t
        wr = r.durations if r.durations is not None else sample_widths(tr)
        n = len(model.states)
        XU = np.column_stack([r.values[v] for v in (*model.states, *model.inputs)])
        XUc = transform_at_bins(tr, XU, np.asarray(wr, dtype=np.float64), kb, h)
        Xc, Uc = XUc[:, :n], XUc[:, n:]
        dXc = fourier_derivative(tr, XU[:, :n], f, Xc, wr)
        out.append(FDRecord(name=r.name, h=h, n=r.n, f_hz=f, z=z, Y=dft_at_bins(Ymeas, kb, h),
                            taps=np.asarray(taps), U=U, whiten=whiten, Xc=Xc, dXc=dXc, Uc=Uc))
    if not out:
        raise IdentificationError(f"no record is long enough for a frequency in the band {f_lo:g}-{f_hi:g} Hz "
                                  "(a record of T s has bins k/T)")
    return out
