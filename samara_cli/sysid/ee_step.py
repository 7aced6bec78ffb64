"""The result of the equation-error step of :func:`samara_cli.sysid.identify.identify`, shared by
the per-equation (:mod:`.identify`) and the stacked (:mod:`.ee_stacked`) estimators."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from samara_cli.sysid.equation_error import EquationEstimate
from samara_cli.sysid.result import EquationStats, Fit, ParameterEstimate

FloatArray = npt.NDArray[np.float64]


def finite_or_none(x: float | None) -> float | None:
    """``x`` as a float, or None when it is missing or not finite (JSON has no NaN)."""
    return None if x is None or not np.isfinite(x) else float(x)


@dataclass(frozen=True)
class EquationErrorStep:
    """Equation-error estimates: per equation, the entries of the result, the starting values
    for output error and the state-equation biases (R, n)."""

    estimates: list[EquationEstimate]
    parameters: dict[str, ParameterEstimate]
    equations: dict[str, EquationStats]
    start: dict[str, float]
    bias: FloatArray
    covariance_names: tuple[str, ...]
    covariance: FloatArray
    covariance_corrected: FloatArray
    response_fits: dict[str, Fit]
