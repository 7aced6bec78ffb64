"""A flight whose input log holds a motor command instead of θ0 (``samara simulate
--motor-command OFFSET GAIN``), through ``samara run`` as a user would: the identified B of the
motor input matches the simulator's truth (B_θ0 · dθ0/dmotor)."""
from __future__ import annotations

import json
import math
from pathlib import Path

from support.clihelp import run_cli
from support.sysid_cases import motor_model_text

REPO = Path(__file__).resolve().parents[1]


def test_motor_command_flight_identifies_the_motor_input(tmp_path: Path) -> None:
    log = tmp_path / "f.csv"
    code, _, err = run_cli(["simulate", "-o", log, "--format", "csv", "--motor-command", "40", "10", "--seed", "3"])
    assert code == 0, err
    header = (tmp_path / "f.inputs.csv").read_text().splitlines()[0]
    assert header == "t,motor_pct"
    truth = json.loads((tmp_path / "f.truth.json").read_text())
    motor = truth["motor_command"]
    assert motor["rad_per_pct"] == math.radians(1 / 10)
    (tmp_path / "motor.toml").write_text(motor_model_text("motor"))
    code, _, err = run_cli(["run", log, "--inputs", f"{tmp_path / 'f.inputs.csv'}:motor_pct",
                            "--vehicle", REPO / "sample_logs" / "vehicle.toml", "--model", tmp_path / "motor.toml",
                            "-o", tmp_path / "run", "--quiet"])
    assert code == 0, err
    model = json.loads((tmp_path / "run" / "model.json").read_text())
    oe = model["output_error"]["parameters"]
    checked = 0
    for name, want in motor["B_motor"].items():
        est = oe[name]
        if not est["identified"]:
            continue
        sd = est["se_corrected"]
        assert abs(est["estimate"] - want) <= 3 * sd + 0.02 * abs(want), (name, est, want)
        checked += 1
    assert checked >= 2
    # the same parameters in θ0 units are the truth's Table 2 values
    table2 = truth["model"]["parameters"]
    for name, b in motor["B_motor"].items():
        assert b == table2[name] * motor["rad_per_pct"]
