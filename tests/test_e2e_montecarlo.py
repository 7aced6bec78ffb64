"""The end-to-end Monte Carlo harness (samara_cli.simulate.montecarlo, which
benchmarks/bench_e2e.py runs at scale) stays working.

The full benchmark (5 sample specs x 40+ noise seeds) is ``python benchmarks/bench_e2e.py``;
here a few flights of one spec go through every stage in process and the output-error
estimates are checked against the simulator's A and B in units of their corrected standard
errors (loosely: honest bounds give mean |z| ≈ 0.8), plus the harness's own assumptions: the
seed changes only the measurement, the truth parameters are the simulator's, and the stage
parameters it uses are the CLI's defaults.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from samara_cli.simulate import montecarlo as B
from samara_cli.simulate.samples import SAMPLES
from samara_cli.simulate.truth import simulate_flight


def test_seed_changes_only_the_measurement():
    s = B.sample_named("impulse_left_cw")
    f1 = simulate_flight(dataclasses.replace(s.spec, seed=11))
    f2 = simulate_flight(dataclasses.replace(s.spec, seed=12))
    for k in ("x", "y", "z", "theta0", "omega", "beta0", "u", "w"):
        np.testing.assert_array_equal(f1.frames[k], f2.frames[k])
    np.testing.assert_array_equal(f1.theta0_rad, f2.theta0_rad)
    np.testing.assert_array_equal(f1.inputs_t_s, f2.inputs_t_s)
    d = f1.log.xyz_m - f2.log.xyz_m
    assert np.nanstd(d) > 1e-4        # two independent 0.2 mm noise draws differ by ~0.28 mm
    # and the truth parameters the harness compares with are the simulator's
    assert B.truth_parameters(s) == pytest.approx(f1.truth["model"]["parameters"], rel=0, abs=0)
    assert set(B.truth_parameters(s)) == set(f1.truth["model"]["parameters"])


def test_input_delay_reaches_the_markers_table():
    s = B.sample_named("step_right_cw")
    assert s.spec.measurement.input_delay_s == pytest.approx(0.02)
    f = simulate_flight(s.spec)
    m = B.markers_from_flight(f, input_delay_s=s.spec.measurement.input_delay_s)
    # with the delay, the held θ0 is the applied one (the simulator's per-frame truth) at every frame
    np.testing.assert_allclose(m["theta0"], f.frames["theta0"], rtol=0, atol=1e-12)
    m1 = B.markers_from_flight(f, input_delay_s=0.01)      # a wrong delay: the step lands 10 ms early
    assert np.abs(m1["theta0"] - f.frames["theta0"]).max() > 0.5 * s.spec.amplitude_rad


def _click_defaults(command) -> dict:
    """Option name -> default (a flag without a stated default is off)."""
    return {p.name: (p.default is True) if getattr(p, "is_flag", False) and not isinstance(p.default, bool)
            else p.default for p in command.params}


def test_stage_parameters_are_the_cli_defaults():
    """The harness builds FlapParams(), TrimParams(), SysidParameters(): the commands' defaults."""
    from samara_cli.commands import flap as flap_cmd
    from samara_cli.commands import sysid as sysid_cmd
    from samara_cli.commands import trim as trim_cmd
    from samara_cli.flap import FlapParams
    from samara_cli.sysid import SysidParameters
    from samara_cli.trim import TrimParams

    fd, fp = _click_defaults(flap_cmd.cmd), FlapParams()
    for opt, field in (("min_samples", "min_samples"), ("min_coverage_deg", "min_coverage_deg"),
                       ("max_fit_rms_deg", "max_fit_rms_deg"), ("max_step_factor", "max_step_factor"),
                       ("spin", "spin")):
        assert fd[opt] == getattr(fp, field), opt
    assert fd["rate_correction"] is True and fp.drift_passes == FlapParams.drift_passes > 0
    td, tp = _click_defaults(trim_cmd.cmd), TrimParams()
    for opt, field in (("min_revs", "min_revs"), ("turn_window", "turn_window_revs"),
                       ("rate_window", "rate_window_revs"), ("n_sigma", "n_sigma"), ("scatter_sigma", "scatter_sigma")):
        assert td[opt] == getattr(tp, field), opt
    sd, sp = _click_defaults(sysid_cmd.cmd), SysidParameters()
    for opt, field in (("stepwise", "stepwise"), ("f_enter", "f_enter"), ("f_remove", "f_remove"),
                       ("use_stepwise_structure", "use_stepwise_structure"), ("run_oe", "output_error"),
                       ("derivative", "derivative"), ("fourier_cutoff", "fourier_cutoff_hz"),
                       ("ee_regressors", "ee_regressors"), ("dt_s", "dt_s"), ("max_gap", "max_gap"),
                       ("min_record", "min_record_samples"), ("input_hold", "input_hold"),
                       ("segment_s", "segment_s"), ("max_segment", "max_segment_samples"),
                       ("start_segment", "start_segment_samples"), ("iv_lags", "iv_lags"),
                       ("max_growth", "max_growth"), ("max_iterations", "max_iterations"),
                       ("noise", "noise_covariance"), ("horizon", "response_horizon_s")):
        assert sd[opt] == getattr(sp, field), opt


def test_monte_carlo_of_one_spec_is_near_the_truth():
    """4 noise seeds of the impulse flight through every stage: every run identifies, output
    error converges, and for the well-excited parameters the estimates lie within a few
    corrected standard errors of the simulator's A and B (loose: honest bounds give mean
    |z| ≈ 0.8; a sign or unit slip anywhere in the chain gives tens)."""
    name = "impulse_left_cw"
    res = B.monte_carlo_spec(name, 4, sample_index=[s.name for s in SAMPLES].index(name), keep_flights=True)
    assert res["ok"] == 4, res["failures"]
    assert res["oe_converged"] == 4
    oe = res["output_error"]
    well = {k: v for k, v in oe.items() if v["well_excited"]}
    assert len(well) >= 8, sorted(well)
    mean_abs_z = np.mean([v["mean_abs_z"] for v in well.values()])
    assert 0.2 < mean_abs_z < 2.5, {k: round(v["mean_abs_z"], 2) for k, v in well.items()}
    assert max(v["mean_abs_z"] for v in well.values()) < 6.0, {k: round(v["mean_abs_z"], 2) for k, v in well.items()}
    # and, independent of the standard errors: the best-determined parameters (s.e. < 10 % of
    # the value; the u and β1c equations and the input gains) have their mean within 10 % of
    # the truth (measured: at most 5 %; a 10 % error in B, or a unit slip, fails here)
    sharp = {k: v["bias_over_truth"] for k, v in oe.items() if v["median_rel_se"] < 0.10}
    assert {"X_u", "X_theta0", "beta1c_u"} <= set(sharp), sorted(sharp)
    assert max(abs(b) for b in sharp.values()) < 0.10, {k: round(b, 3) for k, b in sharp.items()}
    # the figures are what they say: recompute one from the raw records
    z = [(r["oe"]["X_u"][0] - oe["X_u"]["truth"]) / r["oe"]["X_u"][2] for r in res["flights_raw"]]
    assert oe["X_u"]["mean_abs_z"] == pytest.approx(np.mean(np.abs(z)))
    assert oe["X_u"]["within_2se_corrected"] == pytest.approx(np.mean(np.abs(z) <= 2))
    # equation error ran too
    assert all(np.isfinite(v["mean"]) for v in res["equation_error"].values())
