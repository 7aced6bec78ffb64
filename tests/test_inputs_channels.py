"""Several named input channels (DESIGN.md §3.1d): ``--inputs FILE:COL,...`` carries each one
from ingest through pose, velocity, flap and trim (``d_<input>``), a model file can use any of
them, a short input log crops the flight, and implausible θ0 units warn.

The input logs are written here with the csv module from the simulated θ0 log; a motor
command ``motor_pct = 40 + 10 · (θ0 − θ0_trim)[deg]`` is an exact affine copy of θ0, so a
model driven by it must give the θ0 model's input derivatives times (π/180)/10 — a check
that does not depend on what either estimate is.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from samara_cli.errors import InputError
from samara_cli.formats.inputs import channel_name, channel_scale, split_inputs_spec

from support.clihelp import run_cli

MOTOR_OFFSET, MOTOR_GAIN = 40.0, 10.0     # % and %/deg


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("channels")
    from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

    (d / "vehicle.toml").write_text(vehicle_toml(DEFAULT_VEHICLE))
    code, _, err = run_cli(["simulate", "-o", d / "f.csv", "--inputs-out", d / "sim.inputs.csv", "--seed", "3"])
    assert code == 0, err
    with open(d / "sim.inputs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t"]) for r in rows])
    th = np.array([float(r["theta0_deg"]) for r in rows])
    motor = MOTOR_OFFSET + MOTOR_GAIN * (th - th[0])
    with open(d / "in.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "theta0_deg", "Motor cmd [%]", "throttle_counts", "spare"])
        for k in range(t.size):
            w.writerow([f"{t[k]:.6f}", f"{th[k]:.10f}", f"{motor[k]:.10f}", int(1000 + k % 7), "1.5"])
    return {"dir": d, "vehicle": d / "vehicle.toml", "log": d / "f.csv", "inputs": d / "in.csv",
            "t": t, "theta0_deg": th, "motor": motor}


def _chain(flight: dict[str, Path], spec: str, tag: str) -> dict[str, Path]:
    d = flight["dir"]
    out = {k: d / f"{tag}.{k}.parquet" for k in ("markers", "pose", "kin", "revs", "trim")}
    for args in (["ingest", flight["log"], "--vehicle", flight["vehicle"], "--inputs", spec, "--input-delay", "0.02",
                  "-o", out["markers"]],
                 ["pose", out["markers"], "--vehicle", flight["vehicle"], "-o", out["pose"]],
                 ["velocity", out["pose"], "-o", out["kin"]],
                 ["flap", out["kin"], "-o", out["revs"]],
                 ["trim", out["revs"], "-o", out["trim"]]):
        code, _, err = run_cli(args)
        assert code == 0, (args[0], err)
    return out


@pytest.fixture(scope="module")
def chain(flight: dict[str, Path]) -> dict[str, Path]:
    return _chain(flight, f"{flight['inputs']}:theta0_deg,motor_cmd,throttle_counts,spare", "all")


def test_spec_and_names() -> None:
    assert split_inputs_spec("a/b.csv:theta0_deg,motor") == ("a/b.csv", ("theta0_deg", "motor"))
    assert split_inputs_spec("a/b.csv") == ("a/b.csv", ())
    with pytest.raises(InputError):
        split_inputs_spec("a/b.csv:")
    assert channel_name("Motor cmd [%]") == "motor_cmd"
    assert channel_name("θ0 (deg)") == "theta0"
    assert channel_scale("Motor cmd [%]") == (1.0, "%")
    assert channel_scale("throttle_counts") == (1.0, "count")
    assert channel_scale("elevon_deg") == (math.pi / 180, "rad")
    assert channel_scale("spare") == (1.0, "")


def test_every_channel_reaches_trim(flight: dict[str, Path], chain: dict[str, Path]) -> None:
    from samara_cli.artifacts import read_table

    m = read_table(chain["markers"])
    assert set(m.summary["inputs"]) == {"theta0", "motor_cmd", "throttle", "spare"}
    assert {k: v["unit"] for k, v in m.summary["inputs"].items()} == \
        {"theta0": "rad", "motor_cmd": "%", "throttle": "count", "spare": ""}
    # zero-order hold with the 0.02 s delay, recomputed here from the file's own samples
    t_in = flight["t"] + 0.02
    k = np.searchsorted(t_in, np.asarray(m["t"]) + 1e-6, side="right") - 1
    np.testing.assert_allclose(np.asarray(m["motor_cmd"]), np.asarray(flight["motor"])[k], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(m["theta0"]), np.radians(np.asarray(flight["theta0_deg"])[k]), rtol=1e-15)
    for stage in ("pose", "kin"):
        tab = read_table(chain[stage])
        for name in ("theta0", "motor_cmd", "throttle", "spare"):
            np.testing.assert_array_equal(np.asarray(tab[name]), np.asarray(m[name])[:len(tab)])
        assert tab.units["motor_cmd"] == "%"
    revs = read_table(chain["revs"])
    trim = read_table(chain["trim"])
    for name in ("motor_cmd", "throttle", "spare"):
        for suffix in ("", "_l1", "_l2"):
            assert f"{name}{suffix}" in revs
        assert f"d_{name}" in trim and trim.units[f"d_{name}"] == m.units[name]
    # the motor command is an affine copy of θ0: so are its revolution means and perturbations
    np.testing.assert_allclose(np.asarray(revs["motor_cmd"]),
                               MOTOR_OFFSET + MOTOR_GAIN * np.degrees(np.asarray(revs["theta0"]) - math.radians(
                                   flight["theta0_deg"][0])), atol=1e-8)
    ok = np.isfinite(np.asarray(trim["d_theta0"]))
    assert ok.sum() > 20
    np.testing.assert_allclose(np.asarray(trim["d_motor_cmd"])[ok],
                               MOTOR_GAIN * np.degrees(np.asarray(trim["d_theta0"])[ok]), atol=1e-8)
    np.testing.assert_allclose(np.asarray(trim["d_spare"])[ok], 0.0, atol=1e-12)


def test_model_with_a_motor_command(flight: dict[str, Path], chain: dict[str, Path]) -> None:
    """The default model with θ0 replaced by the motor command: the same fit, B scaled."""
    from samara_cli.sysid.model_file import DEFAULT_MODEL_PATH

    from support.sysid_cases import motor_model_text

    motor = motor_model_text("motor_cmd")
    d = flight["dir"]
    (d / "motor.toml").write_text(motor)
    results = {}
    for tag, model in (("theta0", DEFAULT_MODEL_PATH), ("motor", d / "motor.toml")):
        code, _, err = run_cli(["sysid", chain["trim"], "--model", model, "--no-stepwise", "--no-output-error",
                                "-o", d / f"{tag}.model.json"])
        assert code == 0, err
        results[tag] = json.loads((d / f"{tag}.model.json").read_text())
    scale = math.pi / 180 / MOTOR_GAIN

    def estimates(res: dict) -> dict[str, float]:
        return {k: v["estimate"] for k, v in res["equation_error"]["parameters"].items()}

    a, b = estimates(results["theta0"]), estimates(results["motor"])
    assert set(a) == set(b)
    for name in a:
        want = a[name] * scale if name.endswith("_theta0") else a[name]
        assert b[name] == pytest.approx(want, rel=1e-6, abs=1e-12), name


def test_short_input_log_crops_the_flight(flight: dict[str, Path]) -> None:
    from samara_cli.artifacts import read_table

    d = flight["dir"]
    t, th = flight["t"], flight["theta0_deg"]
    keep = t <= 4.0
    with open(d / "short.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "theta0_deg"])
        w.writerows([f"{a:.6f}", f"{b:.10f}"] for a, b in zip(t[keep], th[keep], strict=True))
    code, _, err = run_cli(["ingest", flight["log"], "--inputs", d / "short.csv", "-o", d / "short.parquet"])
    assert code == 0, err
    assert "cropped to the overlap" in err
    m = read_table(d / "short.parquet")
    step = float(np.median(np.diff(t)))
    assert float(np.asarray(m["t"])[-1]) <= t[keep][-1] + step + 1e-6
    assert m.summary["cropped_to_inputs"]["frames_dropped"] > 0
    assert m.summary["frames"] == len(m)
    code, _, err = run_cli(["ingest", flight["log"], "--inputs", d / "short.csv", "--no-crop",
                            "-o", d / "short2.parquet"])
    assert code == 1 and "ends at" in err
    assert not (d / "short2.parquet").exists()


@pytest.mark.parametrize(("header", "values_in", "warned"), [
    ("theta0_rad", "deg", "over 45°"),                  # degrees under a rad header: 8 "rad" = 458°
    ("theta0_deg", "rad", "radians read as degrees"),   # radians under a deg header: 0.14 "deg"
    ("theta0_deg", "deg", None),
])
def test_theta0_units_warn(flight: dict[str, Path], header: str, values_in: str, warned: str | None) -> None:
    d = flight["dir"]
    deg = np.asarray(flight["theta0_deg"])
    vals = deg if values_in == "deg" else np.radians(deg)
    path = d / f"units_{header}_{values_in}.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", header])
        w.writerows([f"{a:.6f}", f"{b:.10f}"] for a, b in zip(flight["t"], vals, strict=True))
    code, _, err = run_cli(["ingest", flight["log"], "--inputs", path, "--input-delay", "0.02",
                            "-o", path.with_suffix(".parquet")])
    assert code == 0, err
    if warned:
        assert warned in err
    else:
        assert "θ0 (" not in err


def test_unknown_column_is_one_line(flight: dict[str, Path]) -> None:
    from support.clihelp import one_error_line

    d = flight["dir"]
    code, _, err = run_cli(["ingest", flight["log"], "--inputs", f"{flight['inputs']}:nope",
                            "-o", d / "nope.parquet"])
    assert code == 1
    assert "nope" in one_error_line(err, flight["inputs"])
