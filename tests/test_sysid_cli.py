"""`samara sysid` on the command line: files in, model.json out, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from samara_cli.sysid.result import validate

from support.clihelp import run_cli
from support.sysid_cases import trim_tables as _tables


def _write_csv(table, path):
    names = table.names
    data = np.column_stack([table[n].astype(float) for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


@pytest.fixture
def trims(tmp_path):
    paths = []
    for i, tab in enumerate(_tables(2, 150, seed=21)):
        p = tmp_path / f"trim{i}.csv"
        _write_csv(tab, p)
        paths.append(str(p))
    return paths


def test_end_to_end_csv_deterministic(trims, tmp_path):
    out1, out2 = tmp_path / "m1.json", tmp_path / "m2.json"
    code, stdout, stderr = run_cli(["sysid", *trims, "-o", str(out1)])
    assert code == 0, stderr
    for word in ("Equation error", "Output error", "X_theta0", "Model fits", "Stepwise", "Eigenvalues", "zeros"):
        assert word in stdout
    code, _, stderr = run_cli(["sysid", *trims, "-o", str(out2)])
    assert code == 0, stderr
    assert out1.read_bytes() == out2.read_bytes()             # no wall-clock time, sorted keys
    doc = json.loads(out1.read_text())
    validate(doc)
    assert [i["name"] for i in doc["inputs"]] == ["trim0.csv", "trim1.csv"]
    assert doc["model_file"]["default"] and doc["model_file"]["name"] == "default_model.toml"
    assert set(doc["versions"]) >= {"samara", "numpy", "scipy", "pyarrow"}
    assert doc["output_error"]["solver"]["converged"]
    assert not list(tmp_path.glob(".sysid-*"))                 # temporary file replaced


def test_parquet_input_and_json_stdout(tmp_path):
    from samara_cli.artifacts import write_table
    from samara_cli.table import stage_table

    tab = _tables(1, 150, seed=22)[0]
    p = tmp_path / "trim.parquet"
    write_table(stage_table("trim", tab.columns, {n: "" for n in tab.names}), p)
    out = tmp_path / "model.json"
    code, stdout, stderr = run_cli(["sysid", str(p), "-o", str(out), "--json", "--no-stepwise", "--f-enter", "4",
                                 "--f-remove", "4"])
    assert code == 0, stderr
    printed = json.loads(stdout)
    validate(printed)
    assert printed == json.loads(out.read_text())
    assert printed["structure"] is None
    assert printed["parameters"]["f_enter"] == 4.0


def test_textbook_stepwise_and_options(trims, tmp_path):
    out = tmp_path / "m.json"
    code, _, stderr = run_cli(["sysid", trims[0], "-o", str(out), "--f-enter", "4", "--f-remove", "4",
                            "--derivative", "fourier", "--no-output-error", "--segment", "0"])
    assert code == 0, stderr
    doc = json.loads(out.read_text())
    validate(doc)
    assert doc["structure"]["f_enter"] == 4.0
    assert doc["data"]["derivative"] == "fourier"
    assert doc["output_error"] == {"skipped": "disabled (--no-output-error)"}


def _one_line(err, *needles):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("samara: error: "), err
    for n in needles:
        assert n in lines[0], err


def test_errors_are_one_line(trims, tmp_path):
    code, _, err = run_cli(["sysid", trims[0], "-o", str(tmp_path / "m.parquet")])
    assert code == 1
    _one_line(err, "m.parquet", ".json")
    code, _, err = run_cli(["sysid", str(tmp_path / "none.csv"), "-o", str(tmp_path / "m.json")])
    assert code == 1
    _one_line(err, "none.csv", "not found")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,d_u\n0,1\n0.1,2\n")
    code, _, err = run_cli(["sysid", str(bad), "-o", str(tmp_path / "m.json")])
    assert code == 1
    _one_line(err, "bad.csv", "d_w")
    model = tmp_path / "m.toml"
    model.write_text('[model]\nstates = ["u"]\n[equations.u.terms]\nX = "q"\n')
    code, _, err = run_cli(["sysid", trims[0], "--model", str(model), "-o", str(tmp_path / "m.json")])
    assert code == 1
    _one_line(err, "m.toml", "key equations.u.terms.X")
    assert not (tmp_path / "m.json").exists()
    code, _, err = run_cli(["sysid", trims[0], "-o", str(tmp_path / "m.json"), "--f-enter", "4", "--f-remove", "20"])
    assert code == 2


def test_ill_posed_is_one_line(tmp_path):
    tab = _tables(1, 100, seed=23)[0]
    cols = dict(tab.columns)
    cols["d_theta0"] = np.zeros(100)
    from samara_cli.table import Table

    p = tmp_path / "flat.csv"
    _write_csv(Table(cols), p)
    code, _, err = run_cli(["sysid", str(p), "-o", str(tmp_path / "m.json")])
    assert code == 1
    _one_line(err, "flat.csv", "X_theta0", "no excitation")


def test_help_is_light():
    code = ("import sys; from samara_cli.cli import main\n"
            "try:\n    main(['sysid', '--help'])\nexcept SystemExit:\n    pass\n"
            "print('HEAVY', sorted(m for m in ('numpy', 'scipy', 'pyarrow', 'rich') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "--f-enter" in r.stdout and "--model" in r.stdout
    assert "HEAVY []" in r.stdout
