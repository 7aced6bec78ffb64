"""Issue 15, second pass: make's LOGS typo / dry run / quiet, sysid -o, info on export MCAP,
pose naming the marker pair a vehicle file gets wrong."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.executable).parents[1]
needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")


def _make(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "--no-print-directory", *args, f"VENV={VENV}"], cwd=REPO,
                          capture_output=True, text=True)


@needs_make
@pytest.mark.parametrize("goal", ["all", "demo", "smoke"])
def test_make_logs_typo_fails_in_one_line(goal: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    tmp_path = tmp_path_factory.mktemp("logs_typo")
    r = _make(goal, f"LOGS={tmp_path / 'sample_logz'}", f"BUILD={tmp_path / 'build'}")
    assert r.returncode != 0
    assert "Nothing to be done" not in r.stdout + r.stderr
    assert r.stderr.strip().count("\n") == 0 and "no such folder" in r.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not a log\n")
    r = _make(goal, f"LOGS={empty}", f"BUILD={tmp_path / 'build'}")
    assert r.returncode != 0 and "no raw logs" in r.stderr and r.stderr.strip().count("\n") == 0
    assert not (tmp_path / "build").exists()


@needs_make
def test_make_dry_run_writes_no_stamp(tmp_path: Path) -> None:
    build = tmp_path / "build"
    r = _make("-n", "all", f"BUILD={build}")
    assert r.returncode == 0, r.stderr
    assert not build.exists()                       # nothing written, not even .params
    params = build / ".params"
    params.mkdir(parents=True)
    for s in ("ingest", "pose", "velocity", "flap", "trim", "sysid"):
        (params / s).write_text("\n")
    r = _make("-n", "all", f"BUILD={build}", "FLAP_ARGS=--min-samples 21")
    assert r.returncode == 0, r.stderr
    assert (params / "flap").read_text() == "\n"    # the dry run did not rewrite it
    assert "--min-samples 21" in r.stdout           # ... but its plan shows the new arguments


@needs_make
def test_make_all_quiet_unless_verbose(tmp_path: Path) -> None:
    build = tmp_path / "build"
    stage_lines = [ln for ln in _make("-n", "all", f"BUILD={build}").stdout.splitlines()
                   if "samara pose " in ln]
    assert stage_lines and all(ln.lstrip().startswith(">/dev/null") for ln in stage_lines)
    stage_lines = [ln for ln in _make("-n", "all", f"BUILD={build}", "VERBOSE=1").stdout.splitlines()
                   if "samara pose " in ln]
    assert stage_lines and not any("/dev/null" in ln for ln in stage_lines)


# -- 2. sysid -o into a missing folder ------------------------------------------------------------

def test_sysid_output_creates_its_folder(tmp_path: Path) -> None:
    import numpy as np

    from support.clihelp import run_cli
    from support.sysid_cases import trim_tables

    tab = trim_tables(1, 150, seed=22)[0]
    src = tmp_path / "trim.csv"
    data = np.column_stack([tab[n].astype(float) for n in tab.names])
    np.savetxt(src, data, delimiter=",", header=",".join(tab.names), comments="", fmt="%.17g")
    out = tmp_path / "new" / "deeper" / "model.json"
    code, _, stderr = run_cli(["sysid", str(src), "-o", str(out), "--no-output-error"])
    assert code == 0, stderr
    assert out.is_file()
    (tmp_path / "afile").write_text("x")
    code, _, stderr = run_cli(["sysid", str(src), "-o", str(tmp_path / "afile" / "model.json")])
    assert code == 1 and "is a file" in stderr and stderr.strip().count("\n") == 0


# -- 3. info on samara's own export MCAP ----------------------------------------------------------

def test_info_describes_an_export_mcap(tmp_path: Path) -> None:
    import json

    from mcap.reader import make_reader

    from samara_cli.report.export import write_export
    from samara_cli.runfolder import load_run

    from support.clihelp import run_cli
    from support.synthetic_run import make_run

    make_run(tmp_path, seconds=6.0, noise=0.0)
    out = tmp_path / "flight.mcap"
    write_export(load_run(tmp_path), out)
    with open(out, "rb") as f:                       # the truth: the mcap library's own reading
        reader = make_reader(f)
        summ = reader.get_summary()
        assert summ is not None and summ.statistics is not None
        counts = {summ.channels[c].topic: n for c, n in summ.statistics.channel_message_counts.items()}
        names = {m.name for m in reader.iter_metadata()}
    code, stdout, stderr = run_cli(["info", str(out), "--json"])
    assert code == 0, stderr
    d = json.loads(stdout)
    assert {c["topic"]: c["messages"] for c in d["channels"]} == counts
    assert set(d["metadata"]) == names and "samara.export" in names
    assert d["metadata"]["samara.pose"]["provenance"]["stage"] == "pose"
    code, stdout, stderr = run_cli(["info", str(out)])
    assert code == 0, stderr
    assert "/samara/kinematics" in stdout and "samara.export" in stdout


# -- 4. a vehicle marker 5 mm off fails pose, naming the pair ---------------------------------------

@pytest.mark.parametrize("marker,sign,word", [(0, +1, "longer"), (1, +1, "shorter"), (2, -1, "longer")])
def test_pose_names_the_marker_pair_a_vehicle_file_gets_wrong(tmp_path_factory: pytest.TempPathFactory,
                                                              marker: int, sign: int, word: str) -> None:
    tmp_path = tmp_path_factory.mktemp("pose_wrong_vehicle")
    import numpy as np

    from samara_cli.artifacts import write_table
    from samara_cli.simulate.truth import FlightSpec, Measurement, simulate_flight
    from samara_cli.table import Table
    from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

    from support.clihelp import run_cli

    V = DEFAULT_VEHICLE
    log = simulate_flight(FlightSpec(measurement=Measurement(noise_m=2e-4), duration_s=1.0, seed=4), V).log
    cols = {"t": log.t_s, "frame": log.frame, "segment": np.zeros(log.n_frames, np.int64)}
    for i, name in enumerate(log.names):
        for c, ax in enumerate("xyz"):
            cols[f"{name}.{ax}"] = log.xyz_m[:, i, c]
    markers = tmp_path / "markers.parquet"
    write_table(Table(cols, {"t": "s"}, {"stage": "markers"}), markers)
    import dataclasses

    B = np.array(V.markers_body_m, dtype=float)
    B[marker, 0] += sign * 0.005                  # 5 mm along the span
    wrong = dataclasses.replace(V, markers_body_m=B)
    vehicle = tmp_path / "vehicle.toml"
    vehicle.write_text(vehicle_toml(wrong))
    # the truth: the pair whose model distance the move changes most, and by how much
    pairs = [(0, 1), (0, 2), (1, 2)]
    model = [np.linalg.norm(B[i] - B[j]) for i, j in pairs]
    truth = [np.linalg.norm(V.markers_body_m[i] - V.markers_body_m[j]) for i, j in pairs]
    k = int(np.argmax(np.abs(np.subtract(truth, model))))
    i, j = pairs[k]
    out = tmp_path / "pose.parquet"
    code, _, stderr = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(out)])
    assert code == 1, stderr
    assert stderr.strip().count("\n") == 0 and not out.exists()
    assert f"{V.marker_names[i]}-{V.marker_names[j]}" in stderr and word in stderr
    mm = float(stderr.split(" is measured ")[1].split(" mm")[0])
    assert abs(mm - 1e3 * abs(truth[k] - model[k])) < 0.5
    # the right vehicle file still passes
    vehicle.write_text(vehicle_toml(V))
    code, _, stderr = run_cli(["pose", str(markers), "--vehicle", str(vehicle), "-o", str(out)])
    assert code == 0, stderr
