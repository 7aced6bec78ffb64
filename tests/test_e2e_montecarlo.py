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


# -- issue 14: realistic manoeuvre sizes, binomial intervals, staleness, the EE flag -------------

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_binomial_interval_is_clopper_pearson():
    from scipy.stats import binomtest

    for k, n in ((95, 100), (40, 40), (0, 10), (7, 13)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        assert B.binomial_ci95(k, n) == pytest.approx([ci.low, ci.high], abs=1e-9)
    # closed forms at the ends: k = 0 -> upper 1 - 0.025^(1/n); k = n -> lower 0.025^(1/n)
    assert B.binomial_ci95(0, 10)[1] == pytest.approx(1 - 0.025 ** (1 / 10), rel=1e-9)
    assert B.binomial_ci95(40, 40)[0] == pytest.approx(0.025 ** (1 / 40), rel=1e-9)


def test_pooled_coverage_counts_runs_times_parameters():
    stats = {"a": {"n": 10, "within_2se_corrected": 0.9}, "b": {"n": 20, "within_2se_corrected": 1.0},
             "c": {"n": 2}}
    p = B.pooled_coverage(stats, ["a", "b", "c"])
    assert (p["parameters"], p["trials"], p["within"]) == (2, 30, 29)
    assert p["coverage"] == pytest.approx(29 / 30)


def test_realistic_cases_are_what_issue_14_asks():
    from samara_cli.simulate.samples import REALISTIC

    assert {s.spec.input for s in REALISTIC} == {"doublet", "3211", "multisine", "step"}
    assert len(REALISTIC) == 8 and len({s.name for s in REALISTIC}) == 8
    for s in REALISTIC:
        assert 1.0 - 1e-9 <= np.degrees(s.spec.amplitude_rad) <= 3.0 + 1e-9 and s.spec.loop == "stabilised"
        m = s.spec.measurement
        assert m.dropout_rate == 0 and m.swap_rate_hz == 0
        if s.name.endswith("_dropouts"):
            assert m.burst_rate_hz * m.burst_mean_s == pytest.approx(0.01)
        else:
            assert m.burst_rate_hz == 0
    # the seeds of a case do not depend on which selection runs it; the samples keep theirs
    assert [s.name for s in SAMPLES] == [s.name for s in (*SAMPLES, *REALISTIC)][:len(SAMPLES)]


def test_one_percent_burst_dropouts_lose_one_percent_of_the_samples():
    """Independent of the pipeline: the NaN fraction the dropout cases' measurement model gives
    on a long log (800 bursts expected: 1 % ± 0.05 %·√2 relative sd ≈ ±0.05 %)."""
    from samara_cli.simulate.measure import measure_markers
    from samara_cli.simulate.samples import BURST_1PCT

    xyz = np.zeros((100_000, 4, 3))                     # 1000 s at 100 Hz, 4 markers
    out, ev = measure_markers(xyz, BURST_1PCT, 100.0, np.random.SeedSequence(3))
    frac = float(np.mean(np.isnan(out[..., 0])))
    assert 0.0085 < frac < 0.0115, frac                 # 1 - exp(-0.01) ≈ 0.00995 (bursts overlap)
    assert ev["missing_fraction"] == pytest.approx(frac, rel=1e-6, abs=1e-9)


def test_realistic_flight_counts_revolutions_and_flags_equation_error():
    from samara_cli.simulate.samples import REALISTIC

    s = next(s for s in REALISTIC if s.name == "real_3211_1.5deg")
    rec = B.simulate_and_identify(s, 77)
    assert rec["ok"], rec.get("error")
    assert 0 < rec["revs_used"] <= rec["revs_trim"] <= rec["revs_available"]
    assert rec["revs_available"] >= 40
    use = B.revolution_use([rec])
    assert use["used_fraction_mean"] == pytest.approx(rec["revs_used"] / rec["revs_available"])


def test_equation_error_block_says_uncalibrated(capsys):
    """A state model's EE block carries calibrated = false and a reason; it survives model.json
    and the terminal table labels the column."""
    from samara_cli.commands.sysid import print_tables
    from samara_cli.sysid.result import IdentificationResult

    f = simulate_flight(B.sample_named("impulse_left_cw").spec)
    doc = B.identify_trim(B.stage_tables(f)["trim"])
    assert doc.ee.calibrated is False and "errors-in-variables" in (doc.ee.calibration or "")
    back = IdentificationResult.from_json(doc.to_json())
    assert back.ee.calibrated is False and back.ee.calibration == doc.ee.calibration
    print_tables(back, "model.json")
    out = capsys.readouterr().out
    assert "uncalibrated" in out
    # the report's Table 2 reads the flag (its label: report/html.py table2_section)
    from samara_cli.report import model_view

    assert model_view.ee_uncalibrated(back) == doc.ee.calibration
    assert model_view.ee_uncalibrated(back.to_dict()) == doc.ee.calibration


def _bench_e2e(*args: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_e2e.py"), *args],
                          capture_output=True, text=True, timeout=120)


def test_stale_results_are_named_and_refused(tmp_path):
    import json

    good = {"code": {"samara_cli_sha256": None, "measured_at_utc": "x"}, "flights_per_spec": 3, "specs": {}}
    stale = tmp_path / "stale.json"
    stale.write_text(json.dumps({**good, "code": {"samara_cli_sha256": "0" * 16, "measured_at_utc": "x"}}))
    r = _bench_e2e("--check", "-o", str(stale))
    assert r.returncode == 1 and r.stdout.startswith("STALE:"), r.stdout + r.stderr
    r = _bench_e2e("--table", "-o", str(stale))
    assert r.returncode == 1 and "STALE" in r.stderr and "| case |" not in r.stdout
    r = _bench_e2e("--table", "--allow-stale", "-o", str(stale))
    assert r.returncode == 0 and "| case |" in r.stdout


def test_bench_check_names_every_stale_or_unhashed_results_file(tmp_path):
    """``make bench-check``: one line per results_*.json, exit 1 when any was measured on
    another source or says nothing of its source; results.json (timings) is not read."""
    import json
    import subprocess
    import sys

    def run() -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench_check.py"), "--dir", str(tmp_path)],
                              capture_output=True, text=True, timeout=60)

    (tmp_path / "results.json").write_text("not json: never read")
    (tmp_path / "results_c.json").write_text(json.dumps({"code": {"samara_cli_sha256": "0" * 16}}))
    r = run()
    assert r.returncode == 1 and r.stdout.startswith("STALE"), r.stdout + r.stderr
    now = r.stdout.split("the source is ")[1].split()[0]          # (the working tree's hash, as it says)
    assert len(now) == 16 and now != "0" * 16
    (tmp_path / "results_a.json").write_text(json.dumps({"code": {"samara_cli_sha256": now}}))
    (tmp_path / "results_b.json").write_text(json.dumps({"samara_cli_sha256": now}))
    (tmp_path / "results_d.json").write_text(json.dumps({"flights": 3}))
    r = run()
    assert r.returncode == 1
    lines = r.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == ["ok", "ok", "STALE", "NO"], r.stdout
    assert "results_c.json" in lines[2] and "results_d.json" in lines[3]
    (tmp_path / "results_c.json").unlink()
    (tmp_path / "results_d.json").unlink()
    r = run()
    assert r.returncode == 0 and [ln.split()[0] for ln in r.stdout.splitlines()] == ["ok", "ok"], r.stdout
