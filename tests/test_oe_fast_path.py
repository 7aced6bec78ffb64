"""The output-error iteration's fast path (double-precision sensitivities throughout, every trial
step corrected by its geodesic acceleration, :class:`samara_cli.sysid.oe_solver.LMFit`) against
the previous full path (single-precision sensitivities until the first stop, plain damped
Levenberg–Marquardt steps) and against an independent optimiser.

- A long log as the trim stage gives it (revolution means of unequal length, ±1 %, differenced noise,
  Table 2's unstable model under a stabilising loop, a 6 s manoeuvre then quiet trim; simulated
  by the exact interval means of :mod:`samara_cli.simulate.averaged`, not by the engine): both
  paths reach the same optimum (estimates within 0.05 corrected standard errors, the same
  bounds to 1 %), the fast one in fewer iterations.
- Real flight data (the Twin Otter lateral output-error model of Klein & Morelli, Example 6.1,
  on ../shared/reference/twin-otter-lat/): the same.
- Point samples, two short records: scipy.optimize.least_squares (trust-region reflective) on
  the residuals weighted by the estimate's residual variances, over the structural parameters,
  biases and initial states, finds the same optimum (at a stationary point of the likelihood
  concentrated in a diagonal R the weighted least-squares gradient with R held at R̂ vanishes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from samara_cli.sysid import SysidParameters, default_model, identify
from samara_cli.sysid.oe_problem import SegmentProblem
from samara_cli.sysid.oe_solver import LMFit
from samara_cli.sysid.output_error import OEOptions, output_error
from samara_cli.sysid.statespace import structure

from support.sysid_cases import DT, STABLE, TABLE2_OE, quiet_tail_log
from support.sysid_cases import sim_record as _sim

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "twin-otter-lateral"


def _previous_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(LMFit, "precise", False)
    monkeypatch.setattr(LMFit, "accelerate", False)


def _compare(fast, full, se_tol: float = 0.05, bound_tol: float = 0.01) -> None:
    assert fast.solver.converged and full.solver.converged, (fast.solver.reason, full.solver.reason)
    assert fast.parameters.keys() == full.parameters.keys()
    for k, p in full.parameters.items():
        q = fast.parameters[k]
        se = p.se_corrected
        assert se is not None and np.isfinite(se) and se > 0, k
        assert abs(q.estimate - p.estimate) < se_tol * se, (k, q.estimate, p.estimate, se)
        assert q.se == pytest.approx(p.se, rel=bound_tol), k
        assert q.se_corrected == pytest.approx(se, rel=bound_tol), k


def test_fast_path_matches_the_full_path_on_a_long_log(monkeypatch):
    tab = quiet_tail_log(900.0)                     # 7 200 revolutions, multiple shooting
    params = SysidParameters(input_hold="zoh", stepwise=False)
    fast = identify([tab], params=params).output_error
    with monkeypatch.context() as mp:
        _previous_path(mp)
        full = identify([tab], params=params).output_error
    _compare(fast, full)
    assert len(fast.solver.segments) > 100                         # (the shooting case)
    assert fast.solver.iterations < full.solver.iterations, (fast.solver.iterations, full.solver.iterations)
    assert "Gauss–Newton step below" in fast.solver.reason        # the same stopping rule


def test_fast_path_matches_the_full_path_on_real_flight_data(shared_dir, monkeypatch):
    from samara_cli.artifacts import read_table
    from samara_cli.sysid.model_file import load_model

    csv = shared_dir / "reference" / "twin-otter-lat" / "twin_otter_lat_f1_017.csv"
    tab, model = read_table(csv), load_model(EXAMPLES / "oe.toml")
    fast = identify([tab], model).output_error
    with monkeypatch.context() as mp:
        _previous_path(mp)
        full = identify([tab], model).output_error
    _compare(fast, full)


def test_output_error_is_the_weighted_least_squares_optimum_of_scipy():
    from scipy.optimize import least_squares

    st = structure(default_model().with_measurement(sampling="sample", noise="white"))
    truth = np.array([STABLE[k] for k in st.names])
    A, B, _, _ = st.matrices(truth)
    rng = np.random.default_rng(11)
    recs = [_sim(A, B[:, 0], 150, rng, 0.03) for _ in range(2)]
    ins, outs = [r[0] for r in recs], [r[1] for r in recs]
    start = truth * (1 + 0.1 * rng.normal(size=len(truth)))
    res = output_error(st, DT, ins, outs, start)
    assert res.converged, res.reason
    P = SegmentProblem(st, DT, ins, outs, res.segments)
    w = 1.0 / np.sqrt(np.diag(res.R))
    Kg, n = len(res.theta), st.n

    def resid(p: np.ndarray) -> np.ndarray:
        V = P.simulate(p[:Kg], p[Kg:].reshape(P.S, n))[2]
        return (V[P.mask] * w).ravel()

    # started from the perturbed structural start, zero biases and the first samples as states
    p0 = np.concatenate([start, np.zeros(Kg - len(start)), np.concatenate([o[0] for o in outs])])
    ref = least_squares(resid, p0, method="trf", x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=400)
    # within the stopping rule: the undamped Gauss–Newton step left is below ``tol`` standard
    # deviations (its M-norm), so every parameter is within tol of its standard error
    tol = 0.01
    assert OEOptions().tol == tol          # (the default stopping rule, as documented)
    se = res.se
    assert np.all(np.abs(ref.x[:Kg] - res.theta) < tol * se), np.max(np.abs(ref.x[:Kg] - res.theta) / se)
    # and no better: the weighted sum of squares at the estimate is scipy's minimum, up to the
    # decrease that step would still give (½ of its squared M-norm: below ½ tol²)
    p_hat = np.concatenate([res.theta, res.x0_boundary.reshape(-1)])
    assert 0.5 * resid(p_hat) @ resid(p_hat) <= ref.cost * (1 + 1e-9) + 0.5 * tol ** 2


def test_fast_path_on_point_samples_agrees_with_the_full_path(monkeypatch):
    """The bench's five records × 13 parameters (whole records, white noise), the unstable
    Table 2 model with multiple shooting: the same optimum from both paths."""
    st = structure(default_model().with_measurement(sampling="sample", noise="white"))
    for truth_d, opts in ((STABLE, OEOptions()), (TABLE2_OE, OEOptions(segment_samples=26))):
        truth = np.array([truth_d[k] for k in st.names])
        A, B, _, _ = st.matrices(truth)
        rng = np.random.default_rng(3)
        recs = [_sim(A, B[:, 0], 200 if opts.segment_samples is None else 60, rng, 0.05) for _ in range(5)]
        ins, outs = [r[0] for r in recs], [r[1] for r in recs]
        start = truth * (1 + 0.1 * rng.normal(size=len(truth)))
        fast = output_error(st, DT, ins, outs, start, opts)
        with monkeypatch.context() as mp:
            _previous_path(mp)
            full = output_error(st, DT, ins, outs, start, opts)
        assert fast.converged and full.converged, (fast.reason, full.reason)
        np.testing.assert_array_less(np.abs(fast.theta - full.theta), 0.05 * full.se_colored + 1e-300)
        np.testing.assert_allclose(fast.se_colored, full.se_colored, rtol=0.01)
        np.testing.assert_allclose(fast.se, full.se, rtol=0.01)
