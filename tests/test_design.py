"""Input design (samara_cli/sysid/design*.py, `samara design`): each piece against an independent
computation -- closed forms for Schroeder's phases and peak factors, numerical quadrature for the
revolution moments, scipy.signal for the closed-loop flight and for the data of the model, a
finite-difference information matrix from a scipy.signal simulation for the predicted bounds."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from samara_cli.errors import ConfigError
from samara_cli.simulate import dynamics as M
from samara_cli.sysid.design import DesignOptions, design_input, schedule_points
from samara_cli.sysid.design_information import (
    closed_loop,
    model_view,
    predicted_bounds,
    revolution_inputs,
)
from samara_cli.sysid.design_limits import TrimInfo, parse_limit, resolve_limits
from samara_cli.sysid.design_multisine import (
    Multisine,
    harmonics_in_band,
    relative_peak_factor,
    schroeder_phases,
)

DT_REV = 0.125
#: relative step of the finite differences
FD_REL = 1e-6
TRIM = TrimInfo({"u": 1.2, "w": 0.0, "V": 1.2, "omega": 2 * math.pi / DT_REV, "beta0": 0.15, "beta1c": 0.03,
                 "theta0": 0.14, "r_turn": 1.5, "psi_cg_dot": 0.8},
                {"u": (0.25, "of trim"), "omega": (0.25, "of trim"), "beta0": (math.radians(5), "rad"),
                 "beta1c": (math.radians(5), "rad"), "theta0": (math.radians(5), "rad")}, "test", "test")


# -- multisine ---------------------------------------------------------------------------------

def test_schroeder_phases_flat_closed_form():
    K = 11
    k = np.arange(1, K + 1)
    np.testing.assert_allclose(schroeder_phases(np.ones(K)), -np.pi * k * (k - 1) / K, atol=1e-12)


def test_peak_factor_closed_forms():
    t = np.linspace(0, 1, 4000, endpoint=False)
    assert relative_peak_factor(np.cos(2 * np.pi * 3 * t + 0.4)) == pytest.approx(1.0, abs=1e-5)
    square = np.where(t < 0.5, 1.0, -1.0)
    assert relative_peak_factor(square) == pytest.approx(1 / math.sqrt(2), abs=1e-12)


@pytest.mark.parametrize("T, lo, hi, best", [(8.0, 0.125, 1.33, 1.0), (6.0, 0.17, 1.33, 1.12)])
def test_optimised_phases_beat_schroeder_and_keep_the_spectrum(T, lo, hi, best):
    """The optimum depends on the harmonics: ≈ 1.0 for 1..10 (Klein & Morelli's examples reach
    ≈ 1.01), ≈ 1.12 for 2..7 (no fundamental; the same from 16 random starts)."""
    ms = Multisine.design(T, lo, hi)
    assert ms.rpf < ms.rpf_schroeder - 0.1
    assert ms.rpf < best + 0.02
    # independent check of the peak factor and of the spectrum: the signal on a fine grid, FFT
    n = 8192
    t = np.arange(n) / n * T
    u = ms.at(t)
    assert relative_peak_factor(u) == pytest.approx(ms.rpf, abs=0.01)
    amp = 2 * np.abs(np.fft.rfft(u)) / n
    h = list(ms.harmonics)
    np.testing.assert_allclose(amp[h], amp[h[0]], rtol=1e-9)            # the flat power spectrum asked for
    assert amp[h[0]] == pytest.approx(math.sqrt(2.0 / len(h)) * np.sqrt(np.mean(u * u)), rel=1e-9)   # Parseval
    others = np.delete(amp, list(ms.harmonics))
    assert others.max() < 1e-9                          # power only at the harmonics asked for
    assert abs(u[0]) < 0.02 and np.max(np.abs(u)) == pytest.approx(1.0, abs=1e-3)   # starts at zero, peak 1
    assert np.all(ms.frequencies_hz <= hi + 1e-12) and np.all(ms.frequencies_hz >= lo - 1e-12)


def test_harmonics_in_band_errors():
    np.testing.assert_array_equal(harmonics_in_band(10.0, 0.1, 0.35), [1, 2, 3])
    with pytest.raises(ValueError, match="no harmonic"):
        harmonics_in_band(2.0, 0.6, 0.9)


# -- the flight and what the pipeline sees -------------------------------------------------------

def test_closed_loop_matches_scipy_dlsim():
    from scipy.signal import cont2discrete, dlsim

    A, B = np.asarray(M.TABLE2_OE_A), np.asarray(M.TABLE2_OE_B)
    dt = 0.01
    rng = np.random.default_rng(3)
    cmd = rng.normal(size=300) * 1e-3
    F, G, *_ = cont2discrete((A, B[:, None], np.eye(5), np.zeros((5, 1))), dt, method="zoh")
    K = M.lqr_gain(F, G[:, 0], (0.05, 0.1, 3.0, 0.01, 0.03), math.radians(0.5))
    # closed loop written out: x+ = (F − G K) x + G cmd
    _, _, xs = dlsim((F - G @ K[None], G, np.eye(5), np.zeros((5, 1)), dt), cmd[:, None])
    X, u = closed_loop(A, B, cmd, dt, K)
    np.testing.assert_allclose(X[:-1], xs, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(u, cmd - xs @ K, rtol=1e-9, atol=1e-15)


def test_revolution_inputs_match_quadrature():
    rng = np.random.default_rng(1)
    dtc, dtr, n = 0.01, 0.1234, 12
    u = rng.normal(size=200)
    got = revolution_inputs(u, dtc, dtr, n)
    for r in (0, 5, 11):
        s = (np.arange(200000) + 0.5) / 200000                     # midpoint rule in σ
        t = (r + s) * dtr
        v = u[np.minimum((t / dtc).astype(int), u.size - 1)]
        L = [np.ones_like(s), 2 * s - 1, 6 * s * s - 6 * s + 1]
        want = [(2 * k + 1) * np.mean(v * L[k]) for k in range(3)]
        np.testing.assert_allclose(got[r], want, atol=2e-4)


# -- a model identified from data written by scipy.signal ----------------------------------------

def _scipy_trim_table(seed: int = 0, n: int = 160, states: bool = False):
    """Revolution means of the Table-2 model (unstable) under a stabilising loop, written by
    scipy.signal (the state and its running integral, ZOH per revolution), with the pipeline's
    noise form: differenced on u, w, Ω, white on β0, β1c."""
    from scipy.signal import cont2discrete, dlsim

    from samara_cli.table import Table

    A, B = np.asarray(M.TABLE2_OE_A), np.asarray(M.TABLE2_OE_B)
    Aa = np.zeros((10, 10))
    Aa[:5, :5], Aa[5:, :5] = A, np.eye(5)
    Ba = np.zeros((10, 1))
    Ba[:5, 0] = B
    F, G, *_ = cont2discrete((Aa, Ba, np.eye(10), np.zeros((10, 1))), DT_REV, method="zoh")
    K = M.lqr_gain(F[:5, :5], G[:5, 0], (0.05, 0.1, 3.0, 0.01, 0.03), math.radians(0.5))
    rng = np.random.default_rng(seed)
    cmd = np.repeat(rng.choice([-1.0, 1.0], size=n // 4), 4)[:n] * math.radians(0.4)
    cmd[:20] = 0.0
    Kc = np.concatenate([K, np.zeros(5)])
    _, _, xs = dlsim((F - G @ Kc[None], G, np.eye(10), np.zeros((10, 1)), DT_REV), cmd[:, None])
    xs = np.vstack([xs, (F - G @ Kc[None]) @ xs[-1] + G[:, 0] * cmd[-1]])
    u = cmd - xs[:-1] @ Kc
    means = np.diff(xs[:, 5:], axis=0) / DT_REV
    sig = np.array([1.0e-3, 2.2e-3, 1.07e-2, 3.1e-4, 7.0e-4])
    e = rng.normal(size=(n + 1, 5)) * sig / np.sqrt(2.0)
    z = means + np.where([True, True, True, False, False], np.diff(e, axis=0), rng.normal(size=(n, 5)) * sig)
    cols = {"t": (np.arange(n) + 0.5) * DT_REV, "t_start": np.arange(n) * DT_REV,
            "t_end": np.arange(1, n + 1) * DT_REV, "d_theta0": u,
            "theta0_l1": np.zeros(n), "theta0_l2": np.zeros(n)}
    for i, s in enumerate(("u", "w", "omega", "beta0", "beta1c")):
        cols[f"d_{s}"] = z[:, i]
    return (Table(cols), xs[:-1, :5]) if states else Table(cols)


@pytest.fixture(scope="module")
def scipy_model():
    from samara_cli.sysid import identify

    res = identify([_scipy_trim_table()], names=["scipy.parquet"])
    assert res.oe is not None
    return res


def test_predicted_bounds_match_a_finite_difference_information_matrix(scipy_model):
    """Whole record, white outputs, held input: M = JᵀR⁻¹J with J by central differences of
    revolution means simulated by scipy.signal (bias and initial state as parameters). (Over a
    60-revolution record, where the unstable mode grows ×850, the weakest direction -- the β0
    group -- differs by 2.5 %: the conditioning of that record, not the sensitivities, which
    agree with finite differences of the engine's own simulation to 1e-9.)"""
    from scipy.signal import cont2discrete, dlsim

    view = dataclasses.replace(model_view(scipy_model), differenced=(False,) * 5, hold="zoh", average=True,
                               dt_s=DT_REV)
    rng = np.random.default_rng(5)
    N = 24      # 3 s: the unstable mode grows ×15 (the pipeline's shooting keeps segments near ×10)
    u = np.repeat(rng.normal(size=N // 3), 3) * 2e-3
    pb = predicted_bounds(view, u, segment_samples=None)
    st = view.st

    def means(g: np.ndarray) -> np.ndarray:
        K = len(st.names)
        A, B, _, _ = st.matrices(g[:K])
        b = np.zeros(5)
        b[list(st.bias_states)] = g[K:K + len(st.bias_states)]
        x0 = g[K + len(st.bias_states):]
        Aa = np.zeros((10, 10))
        Aa[:5, :5], Aa[5:, :5] = A, np.eye(5)
        Ba = np.zeros((10, 2))
        Ba[:5, 0], Ba[:5, 1] = B[:, 0], b
        F, G, *_ = cont2discrete((Aa, Ba, np.eye(10), np.zeros((10, 2))), DT_REV, method="zoh")
        _, _, xs = dlsim((F, G, np.eye(10), np.zeros((10, 2)), DT_REV), np.column_stack([u, np.ones(N)]),
                         x0=np.concatenate([x0, np.zeros(5)]))
        xs = np.vstack([xs, F @ xs[-1] + G @ np.array([u[-1], 1.0])])
        return (np.diff(xs[:, 5:], axis=0) / DT_REV).ravel()

    g0 = np.concatenate([view.theta, np.zeros(len(st.bias_states)), np.zeros(5)])
    J = np.empty((N * 5, g0.size))
    for k in range(g0.size):
        h = FD_REL * max(abs(g0[k]), 1e-3)
        gp, gm = g0.copy(), g0.copy()
        gp[k] += h
        gm[k] -= h
        J[:, k] = (means(gp) - means(gm)) / (2 * h)
    w = np.tile(1.0 / np.diag(view.R), N)
    Mfull = J.T @ (J * w[:, None])
    nk = g0.size - 5                                          # initial state: local, eliminated
    Sch = Mfull[:nk, :nk] - Mfull[:nk, nk:] @ np.linalg.solve(Mfull[nk:, nk:], Mfull[nk:, :nk])
    se_fd = np.sqrt(np.diag(np.linalg.inv(Sch)))[:len(st.names)]
    got = np.array([pb.se[k] for k in st.names])
    np.testing.assert_allclose(got, se_fd, rtol=1e-4)


def test_predicted_bounds_follow_today_for_todays_input(scipy_model):
    """Today's own input, replayed through the prediction: the bounds of the fit (the same
    record, segments and R, less the fit's degrees-of-freedom factor) come back."""
    tab, xs = _scipy_trim_table(states=True)
    u3 = np.column_stack([np.asarray(tab.columns["d_theta0"]), np.zeros(tab.n_rows), np.zeros(tab.n_rows)])
    view = model_view(scipy_model)
    oe = scipy_model.oe
    L = oe.solver.segment_samples if len(oe.solver.segments) > 1 else None
    assert L is not None and len(oe.solver.segments) == -(-tab.n_rows // L)
    pb = predicted_bounds(view, u3[:, :1] if view.hold != "legendre" else u3, segment_samples=L, states=xs)
    from samara_cli.sysid.design import _dof_factor

    dof = _dof_factor(view)
    for k in view.names:
        assert pb.se[k] * math.sqrt(dof) == pytest.approx(oe.parameters[k].se, rel=0.05), k


def test_design_on_the_scipy_model(scipy_model):
    from scipy.signal import cont2discrete, dlsim

    res = design_input(scipy_model, DesignOptions(duration_s=6.0, starts=2), TRIM)
    assert res.loop.open_loop_unstable and res.loop.gain is not None
    assert "LQR" in res.loop.source
    assert all(e.real < 0 for e in res.loop.eigenvalues)
    assert res.f_max_hz == pytest.approx(1 / DT_REV / 6)
    assert res.band_hz[1] <= res.f_max_hz + 1e-12
    assert res.multisine is not None and res.multisine.rpf < res.multisine.rpf_schroeder
    assert set(res.candidates) == {"doublet", "3211", "multisine"}
    assert res.best in res.candidates
    # amplitude inside the limits: the command flown by scipy.signal in the closed loop
    A, B = model_view(scipy_model).A, model_view(scipy_model).B
    dt = 1 / res.options.control_rate_hz
    F, G, *_ = cont2discrete((A, B, np.eye(5), np.zeros((5, 1))), dt, method="zoh")
    K = np.asarray(res.loop.gain)
    for c in res.candidates.values():
        J0 = int(round(res.lead_in_s / dt))
        cmd = np.concatenate([np.zeros(J0), c.command_rad])
        _, _, xs = dlsim((F - G @ K[None], G, np.eye(5), np.zeros((5, 1)), dt), cmd[:, None])
        for i, s in enumerate(("u", "w", "omega", "beta0", "beta1c")):
            assert np.max(np.abs(xs[:, i])) <= res.limits[s].value * (1 + 1e-6), (c.name, s)
        worst = max(np.max(np.abs(xs[:, i])) / res.limits[s].value
                    for i, s in enumerate(("u", "w", "omega", "beta0", "beta1c")))
        applied = np.max(np.abs(cmd - xs @ K)) / res.limits["theta0"].value
        assert max(worst, applied) == pytest.approx(1.0, rel=1e-6)          # and at it: the same peak
        assert all(math.isfinite(v) and v > 0 for v in c.se.values())
    t, d = schedule_points(res.planned, res.options.control_rate_hz)
    assert t[-1] == pytest.approx(6.0) and d[-1] == 0.0 and abs(d[0]) < 0.05 * res.planned.amplitude_rad
    doc = res.to_dict()
    json.dumps(doc, allow_nan=False)
    assert doc["limits"]["u"]["value"] == pytest.approx(0.125 * 1.2)


def test_open_loop_and_given_gain(scipy_model):
    res = design_input(scipy_model, DesignOptions(duration_s=4.0, loop="open", candidates=("multisine",), starts=1),
                       TRIM)
    assert res.loop.gain is None and "open loop" in res.loop.law
    K = (0.9, 3.6, 0.07, 92.0, -0.26)
    res2 = design_input(scipy_model, DesignOptions(duration_s=4.0, loop_gain=K, candidates=("doublet",)), TRIM)
    assert res2.loop.gain == K and "given" in res2.loop.source
    with pytest.raises(ConfigError, match="f_rev/6"):
        design_input(scipy_model, DesignOptions(band_hz=(0.2, 3.0)), TRIM)
    with pytest.raises(ConfigError, match="10"):
        design_input(scipy_model, DesignOptions(lead_in_revolutions=5), TRIM)


# -- limits -----------------------------------------------------------------------------------------

def test_limits():
    names = ("u", "w", "omega", "beta0", "beta1c", "theta0")
    assert parse_limit("du=0.05", names).value == 0.05
    assert parse_limit("beta0=2deg", names).value == pytest.approx(math.radians(2))
    assert parse_limit("d_beta1c=1.5°", names).value == pytest.approx(math.radians(1.5))
    assert parse_limit("omega=10%", names, TRIM).value == pytest.approx(0.1 * 2 * math.pi / DT_REV)
    for bad, msg in [("x=1", "no state"), ("u", "NAME=VALUE"), ("u=-1", "positive"), ("u=abc", "number"),
                     ("omega=10%", "trim")]:
        with pytest.raises(ConfigError, match=msg):
            parse_limit(bad, names, None if bad == "omega=10%" else TRIM)
    lim = resolve_limits(["u=0.02"], names, TRIM)
    assert lim["u"].value == 0.02 and lim["beta0"].value == pytest.approx(math.radians(2.5))
    assert lim["w"].value == pytest.approx(0.125 * 1.2)


# -- the command --------------------------------------------------------------------------------------

def test_cli_design_writes_a_schedule(tmp_path, scipy_model):
    from samara_cli.simulate.schedule import read_schedule_csv

    mj = tmp_path / "model.json"
    mj.write_text(scipy_model.to_json())
    out = tmp_path / "s.csv"
    args = [sys.executable, "-m", "samara_cli", "design", str(mj), "-o", str(out), "--json", "--duration", "4",
            "--compare", "multisine,doublet", "--theta0-trim-deg", "8", "--max", "u=0.1", "--max", "w=0.1",
            "--max", "omega=5", "--max", "beta0=2deg", "--max", "beta1c=2deg", "--max", "theta0=2deg"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["schedule"]["input"] == "multisine" and "--input-schedule" in doc["schedule"]["simulate"]
    s = read_schedule_csv(out)
    assert s.duration_s == pytest.approx(4.0)
    assert s.theta0_rad[-1] == pytest.approx(math.radians(8.0))
    assert abs(s.theta0_rad[0] - math.radians(8.0)) < 0.05 * doc["candidates"]["multisine"]["amplitude_rad"]
    # the printed line flies it (the simulator plays the schedule inside the designed loop)
    line = doc["schedule"]["simulate"].split()[2:]
    line[line.index("flight.csv")] = str(tmp_path / "f.csv")
    sim = subprocess.run([sys.executable, "-m", "samara_cli", "simulate", *line, "--json"], capture_output=True,
                         text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr
    truth = json.loads((tmp_path / "f.truth.json").read_text())
    assert truth["spec"]["input"] == "schedule" and truth["model"]["loop_gain"] == pytest.approx(doc["loop"]["gain"], rel=1e-9)
    assert truth["spec"]["duration_s"] == pytest.approx(doc["lead_in_s"] + 4.0)
    # the terminal form prints the same command whole, on a line of its own (a table would cut it)
    plain = subprocess.run([a for a in args if a != "--json"], capture_output=True, text=True, timeout=120)
    assert plain.returncode == 0, plain.stderr
    assert doc["schedule"]["simulate"] in plain.stdout.splitlines()
    bad = subprocess.run([sys.executable, "-m", "samara_cli", "design", str(mj), "-o", str(tmp_path / "t.csv")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "samara: error:" in bad.stderr
    assert not (tmp_path / "t.csv").exists()


# -- what sysid writes again of the simulator (it may not import it) -------------------------------

def test_loop_and_shapes_are_the_simulators():
    from samara_cli.simulate.inputs import input_shape
    from samara_cli.simulate.truth import FlightSpec
    from samara_cli.sysid.design import _unit_command
    from samara_cli.sysid.design_information import zoh_matrices
    from samara_cli.sysid.design_loop import SIM_INPUT_SCALE_RAD, SIM_STATE_SCALE, lqr_gain

    spec = FlightSpec()
    assert SIM_STATE_SCALE == tuple(spec.loop_state_scale)
    assert SIM_INPUT_SCALE_RAD == pytest.approx(spec.loop_input_scale_rad, rel=1e-15)
    F, G = zoh_matrices(M.TABLE2_OE_A, M.TABLE2_OE_B, 0.01)
    np.testing.assert_allclose(lqr_gain(F, G[:, 0], SIM_STATE_SCALE, SIM_INPUT_SCALE_RAD),
                               M.lqr_gain(F, G[:, 0], SIM_STATE_SCALE, SIM_INPUT_SCALE_RAD), rtol=1e-10)
    tau = np.arange(400) * 0.01
    for name, p in (("doublet", 0.37), ("3211", 0.23)):
        np.testing.assert_array_equal(_unit_command(name, tau, None, p), input_shape(tau, name, 1.0, 0.0, p))


def test_loop_and_prediction_over_the_models_uncertainty(scipy_model):
    from samara_cli.sysid.design_information import zoh_matrices
    from samara_cli.sysid.design_loop import SIM_INPUT_SCALE_RAD, SIM_STATE_SCALE, lqr_gain
    from samara_cli.sysid.design_robust import loop_spread, model_samples, prediction_band

    res = design_input(scipy_model, DesignOptions(duration_s=6.0, starts=1, candidates=("multisine",)), TRIM)
    view = dataclasses.replace(model_view(scipy_model), dt_s=res.dt_rev_s)
    samples = model_samples(view)
    f = np.linspace(res.f_max_hz / 25, res.f_max_hz, 25)
    F, G = zoh_matrices(view.A, view.B, 0.01)
    sim = lqr_gain(F, G[:, 0], SIM_STATE_SCALE, SIM_INPUT_SCALE_RAD)
    # the chosen loop's applied input varies no more over the model's uncertainty than the simulator's LQR's
    assert "relaxation" in res.loop.source
    assert loop_spread(view, res.loop.gain, samples, 0.01, f) <= loop_spread(view, sim, samples, 0.01, f) * 1.02 + 1e-12
    unc = res.uncertainty
    assert unc is not None and unc.samples == len(samples)
    for k in res.parameters:
        assert unc.se_q10[k] <= unc.se_q50[k] <= unc.se_q90[k]
    doc = res.to_dict()["prediction"]["over_model_uncertainty"]
    assert doc["candidate"] == "multisine" and set(doc["se_q50"]) == set(res.parameters)
    # every sample at the estimate: the band is the point prediction
    J0 = int(round(res.lead_in_s / 0.01))
    cmd = np.concatenate([np.zeros(J0), res.planned.command_rad])
    R = view.R * res.dof_factor
    point = prediction_band(view, cmd, 0.01, res.loop.gain, res.n_revolutions, R,
                            {k: v.value for k, v in res.limits.items()}, np.tile(view.theta, (2, 1)))
    # (the same numbers by two paths: they agree to 4e-10 -- 2e-9 depending on the order of the
    # identification's sums, the rounding of this weakly conditioned model, so 1e-8)
    for k in res.parameters:
        assert point.se_q10[k] == pytest.approx(res.planned.se[k], rel=1e-8)
        assert point.se_q90[k] == pytest.approx(res.planned.se[k], rel=1e-8)
    assert point.peak_q90 == pytest.approx(1.0, rel=1e-6)        # the amplitude puts the binding peak at its limit
