"""Round trip: every format ``samara simulate`` writes ingests back to the simulated marker
positions (z-up, metres) within that format's precision, and θ0 back to the logged input."""

from __future__ import annotations

import numpy as np
import pytest

from samara_cli.formats.detect import detect_format, read_inputs, read_marker_log
from samara_cli.formats.inputs import pick_channel
from samara_cli.ingest import IngestParameters, ingest
from samara_cli.simulate import writers
from samara_cli.vehicle import DEFAULT_VEHICLE

#: (writer format, options, detected format, position tolerance m, time tolerance s)
CASES = [
    ("motive", {}, "motive", 6e-10, 6e-7),
    ("motive", {"length_unit": "m", "parent_row": True, "rigid_body_markers": True}, "motive", 6e-10, 6e-7),
    ("vicon", {}, "vicon", 6e-9, 1e-12),
    ("vicon", {"delimiter": ";"}, "vicon", 6e-9, 1e-12),
    ("c3d", {}, "c3d", 3e-7, 1e-12),           # float32 in mm: ~1e-4 mm at 2 m
    ("trc", {}, "trc", 6e-10, 6e-7),
    ("mcap", {}, "mcap", 0.0, 1e-12),
    ("ros2", {}, "mcap", 0.0, 1e-9),
    ("csv", {}, "plain", 6e-10, 6e-7),
]


@pytest.fixture(scope="module")
def flight():
    from samara_cli.simulate.measure import Measurement
    from samara_cli.simulate.truth import FlightSpec, simulate_flight

    spec = FlightSpec(duration_s=1.0, trim_s=0.5, manoeuvre_s=0.5,
                      measurement=Measurement(noise_m=2e-4, dropout_rate=0.02, burst_rate_hz=1.0))
    return simulate_flight(spec)


def expected_theta(flight, t):
    from scipy.interpolate import interp1d

    f = interp1d(flight.inputs_t_s, flight.theta0_rad, kind="previous", bounds_error=False,
                 fill_value=(flight.theta0_rad[0], flight.theta0_rad[-1]))
    return f(t)


@pytest.mark.parametrize("fmt,options,detected,tol,ttol", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_round_trip(tmp_path, flight, fmt, options, detected, tol, ttol):
    log = flight.log
    path = tmp_path / f"flight{writers.EXTENSIONS[fmt]}"
    theta = (flight.inputs_t_s, flight.theta0_rad)
    writers.write_marker_log(log, path, fmt, theta0=theta if fmt in ("c3d", "mcap") else None, **options)
    assert detect_format(str(path)) == detected
    raw = read_marker_log(str(path))
    control = None
    if fmt == "c3d":
        control = pick_channel(raw, "theta0", str(path))
    elif fmt != "mcap":
        inputs = tmp_path / "flight.inputs.csv"
        writers.write_inputs_csv(flight.inputs_t_s, flight.theta0_rad, inputs)
        control = read_inputs(str(inputs))
    table = ingest(raw, IngestParameters(), DEFAULT_VEHICLE, control)

    t_true = log.t_s - log.t_s[0]
    np.testing.assert_allclose(table["t"], t_true, rtol=0, atol=ttol)
    assert table.n_rows == log.n_frames and (table["segment"] == 0).all()
    for j, name in enumerate(log.names):
        for a, axis in enumerate("xyz"):
            got, want = table[f"{name}.{axis}"], log.xyz_m[:, j, a]
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
            ok = ~np.isnan(want)
            np.testing.assert_allclose(got[ok], want[ok], rtol=0, atol=tol)
    s = table.summary
    assert s["rate_hz"] == pytest.approx(log.rate_hz)
    assert s["rate_measured_hz"] == pytest.approx(log.rate_hz, rel=1e-3)
    assert not [w for w in s["warnings"] if "states" in w]
    if fmt == "mcap":
        np.testing.assert_array_equal(raw.analog[0].values, writers.markers_table(log, theta)["theta0"])
        control = pick_channel(raw, "theta0", str(path))
        table = ingest(raw, IngestParameters(), DEFAULT_VEHICLE, control)
    np.testing.assert_allclose(table["theta0"], expected_theta(flight, t_true + log.t_s[0]), rtol=0,
                               atol=1e-7 if fmt == "c3d" else 1e-11)


def test_motive_up_override(tmp_path, flight):
    path = tmp_path / "f.csv"
    writers.write_motive_csv(flight.log, path)
    t = ingest(read_marker_log(str(path)), IngestParameters(up="z"))
    # read as z-up, the file's Y (the true z) stays where it is
    np.testing.assert_allclose(t["root.y"], flight.log.xyz_m[:, 0, 2], atol=1e-9, equal_nan=True)


def test_sample_logs(repo_dir):
    """The shipped sample logs ingest with their inputs (the step flight's input log leads by 20 ms)."""
    logs = repo_dir / "sample_logs"
    assert logs.is_dir(), "sample_logs/ is part of the repository (make sample-logs)"
    from samara_cli.vehicle import load_vehicle

    vehicle = load_vehicle(logs / "vehicle.toml")
    done = 0
    for src in sorted(logs.iterdir()):
        if src.suffix not in (".csv", ".c3d", ".trc", ".mcap") or src.name.endswith(".inputs.csv"):
            continue
        import json

        truth = json.loads(src.with_name(src.stem + ".truth.json").read_text())
        delay = truth["spec"]["measurement"]["input_delay_s"]
        control = read_inputs(str(src.with_name(src.stem + ".inputs.csv")))
        t = ingest(read_marker_log(str(src)), IngestParameters(input_delay_s=delay), vehicle, control)
        assert t.summary["rate_hz"] == pytest.approx(500) and "theta0" in t
        done += 1
    assert done >= 5
