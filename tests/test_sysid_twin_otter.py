"""Real flight data: `samara sysid` driven only by a model file reproduces NASA SIDPAC's
equation-error results for the Twin Otter (Klein & Morelli, Example 6.3) in
../shared/reference/twin-otter-lon/reference.json: estimates, conventional and
colored-residual-corrected standard errors and s², to at least 4 significant digits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from samara_cli.sysid.result import validate

from support.clihelp import run_cli

MODEL = Path(__file__).parent / "data" / "twin_otter_lon.toml"
NAMES = {"az": ["Z_alpha", "Z_de"], "qdot": ["M_alpha", "M_q", "M_de"]}


@pytest.fixture(scope="module")
def twin_otter(shared_dir, tmp_path_factory):
    ref_dir = shared_dir / "reference" / "twin-otter-lon"
    ref = json.loads((ref_dir / "reference.json").read_text())
    out = tmp_path_factory.mktemp("to") / "model.json"
    code, stdout, stderr = run_cli(["sysid", str(ref_dir / ref["data"]), "--model", str(MODEL), "-o", str(out),
                                 "--no-stepwise"])
    assert code == 0, stderr
    doc = json.loads(out.read_text())
    validate(doc)                          # the file the CLI wrote matches the shipped schema
    return ref, doc, stdout


def _sig_digits(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(-np.log10(np.max(np.abs(a / b - 1)) + 1e-17))


@pytest.mark.parametrize("eq", ["az", "qdot"])
def test_reproduces_sidpac(twin_otter, eq):
    ref, doc, _ = twin_otter
    r = ref["regressions"][eq]
    ee = doc["equation_error"]
    params = [ee["parameters"][k] for k in NAMES[eq]]
    bias = ee["equations"][eq]["biases"][0]
    theta = [p["estimate"] for p in params] + [bias["estimate"]]
    se = [p["se"] for p in params] + [bias["se"]]
    sec = [p["se_corrected"] for p in params] + [bias["se_corrected"]]
    assert [p["regressor"] for p in params] + ["1"] == r["regressors"]
    for got, want in ((theta, r["theta"]), (se, r["se_conventional"]), (sec, r["se_colored_residual_corrected"]),
                      ([ee["equations"][eq]["s2"]], [r["s2"]])):
        assert _sig_digits(got, want) >= 4.0, (got, want)
        np.testing.assert_allclose(got, want, rtol=1e-8)   # in practice ~12 digits


def test_table_and_provenance(twin_otter):
    ref, doc, stdout = twin_otter
    assert "Z_alpha" in stdout and "-1.5889" in stdout
    assert doc["inputs"][0]["name"] == "twin_otter_lon.csv" and len(doc["inputs"][0]["sha256"]) == 64
    assert doc["model_file"]["name"] == "twin_otter_lon.toml" and not doc["model_file"]["default"]
    assert doc["data"]["records"][0]["n"] == 1001 and not doc["data"]["records"][0]["resampled"]
    assert doc["output_error"]["skipped"]
    # a real manoeuvre record (20 s, excited throughout) is not taken for a quiet tail
    assert not any("inputs vary over a small part" in w for w in doc["warnings"])


def test_known_constant_scale_is_the_same_regression(shared_dir):
    """Z_alpha on alpha_Vg equals Z_alpha on alpha with the known constant mean(V)/g as scale."""
    import pyarrow.csv as pcsv

    from samara_cli.sysid import SysidParameters, identify, parse_model
    from samara_cli.table import Table

    ref_dir = shared_dir / "reference" / "twin-otter-lon"
    ref = json.loads((ref_dir / "reference.json").read_text())
    tab = pcsv.read_csv(ref_dir / ref["data"])
    table = Table({k: tab.column(k).to_numpy() for k in tab.column_names})
    m = parse_model({"model": {"time": "t"}, "equations": {"az": {"response": "az", "bias": True, "terms": {
        "Z_alpha": {"regressor": "alpha", "scale": ref["Vg_s"]}, "Z_de": {"regressor": "de", "scale": ref["Vg_s"]}}}}})
    res = identify([table], m, SysidParameters(stepwise=False))
    p = res.to_dict()["equation_error"]["parameters"]
    np.testing.assert_allclose([p["Z_alpha"]["estimate"], p["Z_de"]["estimate"]], ref["regressions"]["az"]["theta"][:2],
                               rtol=1e-6)
    np.testing.assert_allclose([p["Z_alpha"]["se_corrected"], p["Z_de"]["se_corrected"]],
                               ref["regressions"]["az"]["se_colored_residual_corrected"][:2], rtol=1e-6)
