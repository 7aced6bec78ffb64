"""`samara report`: the page renders from a run folder, every figure is drawn and not blank, the
HTML references only files that exist, missing artifacts give notes instead of crashes."""

from __future__ import annotations

import base64
import io
import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from samara_cli.report.html import FIGURES, ReportParameters, build_report
from samara_cli.runfolder import load_run

from support.synthetic_run import make_run

REPO = Path(__file__).resolve().parents[1]


class Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []
        self.ids: set[str] = set()
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for k, v in attrs:
            if k == "id":
                self.ids.add(v)
            if k in ("src", "href") and v is not None:
                self.refs.append((tag, k, v))


def parse(path: str) -> Refs:
    p = Refs()
    p.feed(Path(path).read_text(encoding="utf-8"))
    return p


def pixel_variance(png: bytes) -> tuple[float, float]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    gray = img.mean(axis=2)
    return float(img.var()), float(np.mean(gray < 0.9))


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    make_run(folder, seconds=8.0)
    res = build_report(load_run(folder), folder / "report.html", strict=True)
    return folder, res


def test_every_figure_is_drawn_and_not_blank(full):
    folder, res = full
    assert [f.key for f in res.figures] == [k for k, *_ in FIGURES]
    assert res.notes == []
    for f in res.figures:
        assert f.file == f"figures/{f.key}.png"
        data = (folder / f.file).read_bytes()
        assert data == f.png and data[:8] == b"\x89PNG\r\n\x1a\n"
        var, inked = pixel_variance(data)
        assert var > 1e-3 and inked > 0.02, (f.key, var, inked)


def test_html_references_only_existing_files(full):
    folder, _ = full
    page = parse(folder / "report.html")
    assert "script" not in page.tags and "iframe" not in page.tags
    assert page.refs
    imgs = 0
    for tag, _attr, ref in page.refs:
        assert "://" not in ref and not ref.startswith("//"), ref
        if ref.startswith("#"):
            assert ref[1:] in page.ids, ref
        else:
            assert (folder / ref).is_file(), ref
            imgs += tag == "img"
    assert imgs == len(FIGURES)


def test_page_content(full):
    folder, res = full
    text = (folder / "report.html").read_text(encoding="utf-8")
    for _src, msg in res.warnings:
        assert msg.replace(">", "&gt;") in text
    # the stages' own warnings, each once: three in the tables, and the sysid result's
    from samara_cli.sysid.result import IdentificationResult

    result = IdentificationResult.from_dict(load_run(folder).model)
    assert res.warnings[:3] == [("markers", "4 frames dropped at 1.3 s"), ("pose", "5 marker swaps repaired"),
                                ("trim", "coordinated-turn check: beta1s differs from atan(u psi_dot / g) by 0.4 deg")]
    assert res.warnings[3:] == [("sysid", w) for w in result.warnings]
    # Table 2: EE and OE side by side, estimate ± corrected s.e., as the result holds them
    assert "X<sub>u</sub>" in text and "Z<sub>β0</sub>" in text
    for method in (result.ee, result.oe):
        assert method is not None
        e = method.parameters["X_u"]
        assert e.se_corrected is not None
        assert f"{e.estimate:+.5g} ± {e.se_corrected:.5g}" in text
    nmp = [z for m in (result.ee, result.oe) if m is not None and m.zeros
           for ch in m.zeros.values() for c in ch.values() for z in c.zeros or () if z.non_minimum_phase]
    assert text.count('<span class="bad">RHP</span>') == len(nmp)
    for sec in ("warnings", "quality", "track", "turn", "states", "model", "provenance"):
        assert f'id="{sec}"' in text


def test_same_artifacts_same_bytes(full, tmp_path):
    folder, res = full
    other = tmp_path / "copy"
    shutil.copytree(folder, other)
    shutil.rmtree(other / "figures")
    os.remove(other / "report.html")
    os.rename(other, tmp_path / folder.name)            # same folder name: the title holds it
    res2 = build_report(load_run(tmp_path / folder.name), tmp_path / folder.name / "report.html", strict=True)
    assert (tmp_path / folder.name / "report.html").read_bytes() == (folder / "report.html").read_bytes()
    for a, b in zip(res.figures, res2.figures, strict=True):
        assert a.png == b.png, a.key


def test_embedded_report_is_one_file(full, tmp_path):
    folder, _ = full
    out = tmp_path / "one.html"
    res = build_report(load_run(folder), out, ReportParameters(embed=True, dpi=60), strict=True)
    assert not (tmp_path / "figures").exists()
    page = parse(out)
    srcs = [r for t, a, r in page.refs if t == "img"]
    assert len(srcs) == len(FIGURES) and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == res.figures[0].png


@pytest.mark.parametrize("omit,drawn", [
    (("trim", "model"), {"quality", "track"}),
    (("pose", "kinematics", "revolutions", "trim", "model"), {"quality"}),
    (("markers", "pose", "kinematics"), {"track", "fig7_turn", "fig8_states", "fig9_equation_error",
                                         "fig9_output_error", "residual_acf", "pole_zero"}),
])
def test_missing_artifacts_become_notes(tmp_path, omit, drawn):
    make_run(tmp_path, seconds=6.0, omit=omit)
    res = build_report(load_run(tmp_path), tmp_path / "report.html", strict=True)
    assert {f.key for f in res.figures if f.png is not None} == drawn
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    for f in res.figures:
        if f.png is None:
            assert f.note and "not drawn" in f.note
            assert f.note.replace("'", "&#x27;") in text
    for _tag, _attr, ref in parse(tmp_path / "report.html").refs:
        if not ref.startswith("#"):
            assert (tmp_path / ref).is_file()


def test_unreadable_artifact_is_named(tmp_path):
    make_run(tmp_path, seconds=6.0)
    build_report(load_run(tmp_path), tmp_path / "report.html", ReportParameters(dpi=40), strict=True)
    assert (tmp_path / "figures" / "fig7_turn.png").is_file()
    (tmp_path / "trim.parquet").write_bytes(b"PAR1 this is not parquet")
    run = load_run(tmp_path)
    assert "trim" in run.problems and "trim" not in run.tables
    res = build_report(run, tmp_path / "report.html", strict=True)
    notes = {f.key: f.note for f in res.figures}
    assert "trim.parquet" in (notes["fig7_turn"] or "")
    assert notes["quality"] is None
    assert not (tmp_path / "figures" / "fig7_turn.png").exists()      # the stale figure is not left behind


def test_model_that_is_not_an_identification_result(tmp_path):
    """A model.json without A and B is not the typed result: every model figure is a note naming
    the key (no figure drawn another way), Table 2 says why; a file that is not JSON is named too."""
    import json

    from samara_cli.errors import FormatError
    from samara_cli.sysid.result import validate

    make_run(tmp_path, seconds=6.0)
    m = json.loads((tmp_path / "model.json").read_text())
    validate(m)
    for k in ("equation_error", "output_error"):
        m[k].pop("A")
        m[k].pop("B")
    with pytest.raises(FormatError, match="schema model-1.json at (equation|output)_error"):
        validate(m)
    (tmp_path / "model.json").write_text(json.dumps(m))
    res = build_report(load_run(tmp_path), tmp_path / "report.html", strict=True)
    notes = {f.key: f.note for f in res.figures}
    for key in ("fig9_equation_error", "fig9_output_error", "residual_acf", "pole_zero"):
        assert "model.json: equation_error.A: missing" in (notes[key] or ""), (key, notes[key])
    assert "Model not shown: model.json: equation_error.A: missing" in (tmp_path / "report.html").read_text(
        encoding="utf-8")
    (tmp_path / "model.json").write_text("{not json")
    res = build_report(load_run(tmp_path), tmp_path / "report.html", strict=True)
    assert any("model.json" in n for n in res.notes)


def _samara(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "samara_cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_cli(full, tmp_path):
    folder, _ = full
    out = tmp_path / "r.html"
    p = _samara("report", str(folder), "-o", str(out), "--dpi", "50", "--json")
    assert p.returncode == 0, p.stderr
    import json

    info = json.loads(p.stdout)
    assert info["notes"] == [] and (tmp_path / "figures" / "fig9_output_error.png").is_file()
    for args, msg in (((str(tmp_path / "nope"),), "run folder not found"),
                      ((str(tmp_path / "figures"),), "no samara artifacts"),
                      ((str(folder), "-o", str(tmp_path / "r.txt")), "must end in .html")):
        p = _samara("report", *args)
        assert p.returncode == 1 and p.stderr.startswith("samara: error: ") and msg in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1


def test_report_and_export_of_a_real_pipeline_run(tmp_path):
    """`samara simulate` -> `samara run` -> report/export."""
    log = tmp_path / "flight.csv"
    p = _samara("simulate", "-o", str(log))
    assert p.returncode == 0, p.stderr
    from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

    cand = sorted(tmp_path.glob("*.inputs.*"))
    vehicle = tmp_path / "vehicle.toml"
    vehicle.write_text(vehicle_toml(DEFAULT_VEHICLE))
    args = ["run", str(log), "-o", str(tmp_path / "run"), "--vehicle", str(vehicle), "--quiet"]
    if cand:
        args += ["--inputs", str(cand[0])]
    p = _samara(*args)
    assert p.returncode == 0, p.stderr
    res = build_report(load_run(tmp_path / "run"), tmp_path / "run" / "report.html")
    drawn = {f.key for f in res.figures if f.png is not None}
    assert {"quality", "track", "fig7_turn", "fig8_states"} <= drawn, res.notes
    assert not [n for n in res.notes if "could not be drawn" in n], res.notes
    from samara_cli.report.export import write_export

    summary = write_export(load_run(tmp_path / "run"), tmp_path / "flight.mcap")
    assert {"/tf", "/samara/markers_3d", "/samara/pose", "/samara/trim"} <= set(summary)


def test_skipped_output_error_is_a_note(tmp_path):
    import json

    from samara_cli.sysid.result import validate

    make_run(tmp_path, seconds=6.0)
    m = json.loads((tmp_path / "model.json").read_text())
    m["output_error"] = {"skipped": "the model has no states (regression equations only)"}
    validate(m)
    (tmp_path / "model.json").write_text(json.dumps(m))
    res = build_report(load_run(tmp_path), tmp_path / "report.html", ReportParameters(dpi=50), strict=True)
    notes = {f.key: f.note for f in res.figures}
    assert "regression equations only" in (notes["fig9_output_error"] or "")
    assert notes["fig9_equation_error"] is None and notes["residual_acf"] is None
    assert "output error not available" in (tmp_path / "report.html").read_text(encoding="utf-8")


def test_report_with_the_sysid_stage_model(tmp_path):
    """The model.json the sysid stage really writes (identify(...).to_json()) renders every figure,
    and Table 2 lists every estimated parameter in the model file's order."""
    import json

    from samara_cli.report.html import pretty_name
    from samara_cli.sysid.identify import identify
    from samara_cli.sysid.result import validate

    make_run(tmp_path, seconds=8.0, model=False)
    trim = load_run(tmp_path).get("trim")
    assert trim is not None
    result = identify([trim], names=["trim.parquet"])
    validate(result.to_dict())
    (tmp_path / "model.json").write_text(result.to_json())
    assert json.loads((tmp_path / "model.json").read_text()) == result.to_dict()
    res = build_report(load_run(tmp_path), tmp_path / "report.html", ReportParameters(dpi=50), strict=True)
    assert res.notes == []
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert "Structure: model file and stepwise regression" in text
    assert result.parameter_order                          # the check below compares something
    table2 = text[text.index("parameter</th>"):]
    table2 = table2[:table2.index("</table>")]
    pos = [table2.index(f"<td>{pretty_name(n)}</td>") for n in result.parameter_order]
    assert pos == sorted(pos)
