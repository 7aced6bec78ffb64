"""Numerics of the report: Fig. 9's series (the sysid stage's replay of model.json), the
autocorrelation, circle and line fits, envelopes, and model.json read through the typed result
(Table 2 and structure order, mode stability, zeros marked RHP), each checked against an
independent computation or the stage's own numbers."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.report import figures as F
from samara_cli.report import html as H
from samara_cli.report import model_view as M
from samara_cli.report import modelfit as MF
from samara_cli.report.run_view import Run
from samara_cli.runfolder import load_run
from samara_cli.sysid.result import IdentificationResult, validate
from samara_cli.table import Table

from support.synthetic_run import Run as SyntheticRun
from support.synthetic_run import make_run


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, SyntheticRun]:
    folder = tmp_path_factory.mktemp("m")
    info = make_run(folder, seconds=8.0, noise=0.0)
    r = load_run(folder)
    assert r.model is not None
    validate(r.model)
    return r, info


def _result(r: Run) -> IdentificationResult:
    return IdentificationResult.from_dict(r.model)


def _trim(r: Run) -> Table:
    t = r.get("trim")
    assert t is not None
    return t


# -- model outputs (Fig. 9) ---------------------------------------------------------------------

def test_fig9_series_are_the_stage_replay(run: tuple[Run, SyntheticRun]) -> None:
    """The report's series are sysid.replay's, record by record (nothing recomputed another way)."""
    from samara_cli.sysid.replay import model_time_histories

    r, _ = run
    fs = MF.model_fits(_trim(r), r.model)
    h = model_time_histories([_trim(r)], _result(r))
    assert fs.record_names == tuple(x.name for x in h.records) and fs.states == h.states
    assert fs.x_model is not None and fs.xdot_model is not None
    for i, rec in enumerate(h.records):
        mine = fs.record == i
        np.testing.assert_array_equal(fs.t[mine], rec.t)
        np.testing.assert_array_equal(fs.x[mine], rec.x)
        np.testing.assert_array_equal(fs.xdot_model[mine], rec.xdot_equation_error)
        assert rec.x_output_error is not None
        np.testing.assert_array_equal(fs.x_model[mine], rec.x_output_error)


@pytest.mark.damaged_model_json
def test_a_model_that_does_not_parse_is_the_figure_note(tmp_path: Path) -> None:
    """A hand-made model.json (the old fallback drew Fig. 9 from it another way) is an error whose
    reason names the key, shown as the figures' note; the typed result is never guessed at."""
    make_run(tmp_path, seconds=6.0)
    doc = json.loads((tmp_path / "model.json").read_text())
    doc["output_error"].pop("solver")
    doc["equation_error"]["parameters"]["X_u"]["value"] = doc["equation_error"]["parameters"]["X_u"].pop("estimate")
    (tmp_path / "model.json").write_text(json.dumps(doc))
    r = load_run(tmp_path)
    with pytest.raises(M.UnreadableModel, match=r"equation_error\.parameters\.X_u: unknown key 'value'"):
        MF.model_fits(_trim(r), r.model)
    assert "model.json" in (M.problem(r.model) or "")
    figs = {f.key: f for f in H.render_figures(r, H.ReportParameters(dpi=40), strict=True)}
    for key in ("fig9_equation_error", "fig9_output_error", "residual_acf", "pole_zero"):
        note = figs[key].note
        assert figs[key].png is None and note is not None and "model.json" in note, key
    assert "Model not shown: model.json" in H.table2_section(r)


def test_recomputed_fits_agree_with_the_sysid_stage(run: tuple[Run, SyntheticRun]) -> None:
    """The report draws Fig. 9 from model.json alone (the stage's replay, every option from the
    typed result); the sysid stage computed its own fits from its own simulation: the R² must agree."""
    r, _ = run
    result = _result(r)
    fs = MF.model_fits(_trim(r), r.model)
    assert fs.x_model is not None and fs.xdot_model is not None
    compared = 0
    for method, meas, mod, kind in (("output_error", fs.x, fs.x_model, "x"),
                                    ("equation_error", fs.xdot, fs.xdot_model, "xdot")):
        mine = MF.r_squared(meas, mod)
        block = result.method(method)
        assert block is not None
        theirs = getattr(block.fits, kind)
        assert theirs is not None
        for j, s in enumerate(fs.states):
            assert theirs[s].r2 is not None
            np.testing.assert_allclose(mine[j], theirs[s].r2, atol=1e-9, err_msg=f"{method} {s}")
            compared += 1
    assert compared == 2 * len(fs.states)


# -- autocorrelation, fits, envelopes ------------------------------------------------------------

def test_autocorrelation_equals_statsmodels_acf():
    from statsmodels.tsa.stattools import acf  # type: ignore[import-untyped]

    rng = np.random.default_rng(0)
    e = np.cumsum(rng.normal(size=(200, 2)), axis=0) * 0.1 + rng.normal(size=(200, 2))
    r, n = MF.autocorrelation([e], 30)
    assert n == 200
    for j in range(2):
        np.testing.assert_allclose(r[:, j], acf(e[:, j], nlags=30, adjusted=False, fft=False), atol=1e-12)


def test_autocorrelation_pools_records_like_a_direct_sum():
    rng = np.random.default_rng(1)
    recs = [rng.normal(size=(n, 1)) for n in (50, 17, 80)]
    r, _ = MF.autocorrelation(recs, 20)
    num = np.zeros(21)
    for e in recs:
        e = e[:, 0] - e[:, 0].mean()
        num += [np.sum(e[: len(e) - k] * e[k:]) if k < len(e) else 0.0 for k in range(21)]
    np.testing.assert_allclose(r[:, 0], num / num[0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.2, 10), st.floats(0, 6.0), st.floats(0.8, 6.2))
def test_circle_fit_recovers_circles(xc, yc, r, start, arc):
    th = start + np.linspace(0, arc, 30)
    got = F.circle_fit(xc + r * np.cos(th), yc + r * np.sin(th))
    assert got is not None
    np.testing.assert_allclose(got, (xc, yc, r), atol=1e-6 * max(1.0, r, abs(xc), abs(yc)))


def test_circle_fit_with_noise_agrees_with_a_generic_least_squares():
    from scipy.optimize import least_squares

    rng = np.random.default_rng(5)
    th = np.linspace(0.3, 2.2, 40)
    x = 1.0 + 2.0 * np.cos(th) + rng.normal(0, 0.01, th.size)
    y = -0.5 + 2.0 * np.sin(th) + rng.normal(0, 0.01, th.size)
    ref = least_squares(lambda p: np.hypot(x - p[0], y - p[1]) - p[2], [0, 0, 1], xtol=1e-14, ftol=1e-14).x
    got = F.circle_fit(x, y)
    assert got is not None
    np.testing.assert_allclose(got, ref, atol=1e-8)
    assert F.circle_fit(np.array([0.0, 1.0]), np.array([0.0, 1.0])) is None


def test_line_fit_equals_linregress():
    from scipy.stats import linregress

    rng = np.random.default_rng(2)
    x = rng.uniform(0, 3, 50)
    y = 0.7 * x - 0.2 + rng.normal(0, 0.3, 50)
    y[4] = np.nan
    fit = F.line_fit(x, y)
    assert fit is not None
    a, b, r2 = fit
    ok = np.isfinite(y)
    ref = linregress(x[ok], y[ok])
    np.testing.assert_allclose([a, b, r2], [ref.slope, ref.intercept, ref.rvalue ** 2], rtol=1e-10)


def test_envelope_equals_a_loop():
    rng = np.random.default_rng(4)
    y = rng.normal(size=10001)
    y[rng.choice(10001, 300, replace=False)] = np.nan
    y[:40] = np.nan
    t = np.arange(10001) * 0.002
    tc, lo, hi, mean = F.envelope(t, y, 200)
    edges = np.linspace(0, 10001, 101).astype(int)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        seg = y[a:b][np.isfinite(y[a:b])]
        if len(seg):
            assert (lo[i], hi[i]) == (seg.min(), seg.max())
            np.testing.assert_allclose(mean[i], seg.mean())
        else:
            assert np.isnan(lo[i]) and np.isnan(hi[i])
    tt, a, b, c = F.envelope(t[:100], y[:100], 200)
    assert a is y[:100] or np.shares_memory(a, y)


def test_bin_fraction():
    flag = np.zeros(1000, bool)
    flag[:100] = True
    tc, f = F.bin_fraction(np.arange(1000.0), flag, 10)
    np.testing.assert_allclose(f, [1.0] + [0.0] * 9)


# -- model.json through the typed result ---------------------------------------------------------

def test_table2_in_the_model_files_order(run: tuple[Run, SyntheticRun]) -> None:
    """Table 2's rows follow the model file (result.parameter_order), not the JSON's sorted keys."""
    r, _ = run
    result = _result(r)
    names = [row.name for row in M.table2(r.model)]
    assert names == list(result.parameter_order)
    assert names != sorted(names)                       # the file's keys are sorted: the old order
    html = H.table2_section(r)
    first = html[:html.index("</table>")]
    pos = [first.index(H.pretty_name(n)) for n in names]
    assert pos == sorted(pos)
    row = M.table2(r.model)[0]
    assert row.equation_error is not None and row.equation_error == result.ee.parameters[names[0]]


def test_structure_table_in_the_model_files_order(run: tuple[Run, SyntheticRun]) -> None:
    r, _ = run
    result = _result(r)
    assert result.structure is not None
    order = [e.name for e in result.model.equations]
    assert order != sorted(order)
    html = H.structure_table(r.model)
    rows = re.findall(r"<tr><td>([^<]+)</td>", html)
    assert rows == order


def _table_after(html: str, heading: str) -> list[list[str]]:
    part = html[html.index(heading):]
    part = part[:part.index("</table>")]
    return [re.findall(r"<td[^>]*>(.*?)</td>", row) for row in re.findall(r"<tr>(.*?)</tr>", part, re.S)
            if "<td" in row]


#: a designed output-error model: u̇ = -u - 3θ0, ẇ = u - 2w + θ0 (θ0 -> w has a zero at +2, no pole
#: there: non-minimum phase); Ω an integrator and β0 an unstable mode (+0.5), both uncontrollable,
#: so every channel has zeros at 0 and +0.5 that cancel those poles (+0.5: right half plane, cancelled)
A_DESIGN = np.array([[-1.0, 0, 0, 0, 0], [1.0, -2.0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0.5, 0],
                     [0, 0, 0, 0, -3.0]])
B_DESIGN = np.array([[-3.0], [1.0], [0.0], [0.0], [0.0]])


@pytest.fixture(scope="module")
def designed(run: tuple[Run, SyntheticRun]) -> Run:
    """The run with its output-error block's matrices, modes and zeros replaced by those of
    :data:`A_DESIGN` (computed by the sysid stage's own analysis), written and read as model.json."""
    import dataclasses

    from samara_cli.sysid.analysis import modes, zeros_per_output

    r, _ = run
    result = _result(r)
    assert result.oe is not None
    m = result.model
    C, D = np.eye(5), np.zeros((5, 1))
    oe = dataclasses.replace(result.oe, A=A_DESIGN, B=B_DESIGN, C=C, D=D, eigenvalues=modes(A_DESIGN),
                             zeros=zeros_per_output(A_DESIGN, B_DESIGN, C, D, [o.name for o in m.outputs],
                                                    list(m.inputs)))
    doc = json.loads(dataclasses.replace(result, output_error=oe).to_json())
    validate(doc)
    return dataclasses.replace(r, model=doc, cache={})


def test_zero_eigenvalues_are_neutral(designed: Run) -> None:
    """An eigenvalue at 0 (an integrator) is neither stable nor unstable: the table says neutral."""
    ev = np.linalg.eigvals(A_DESIGN)                                    # independent of the stored modes
    want = sorted("neutral" if abs(e.real) <= 1e-12 else "stable" if e.real < 0 else "unstable" for e in ev)
    assert "neutral" in want
    rows = [row for row in _table_after(H.table2_section(designed), "<h3>Eigenvalues</h3>")
            if row[0] == "output error"]
    got = sorted(re.sub(r"<[^>]+>", "", row[-1]) for row in rows)
    assert got == want
    assert [mode.stability for mode in M.modes(designed.model, "output_error") or ()] == \
        ["stable", "stable", "stable", "neutral", "unstable"]


def test_rhp_marks_exactly_the_non_minimum_phase_zeros(designed: Run) -> None:
    """RHP: positive real part and no pole cancels it; a zero at a pole is "=pole", as the terminal says."""
    ev = np.linalg.eigvals(A_DESIGN)
    rows = {row[1]: row[2] for row in _table_after(H.table2_section(designed), "<h3>Transmission zeros")
            if row[0] == "output error"}
    assert set(rows) == {"u", "w", "omega", "beta0", "beta1c"}
    n_rhp_cancelled = n_nmp = 0
    for zr in M.zeros(designed.model, "output_error"):
        zs = zr.channel.zeros or ()
        parts = rows[zr.output].split(", ") if zs else []
        assert len(parts) == len(zs)
        for part, z in zip(parts, zs, strict=True):
            at_pole = float(np.min(np.abs(ev - z.value))) < 1e-6             # against A's eigenvalues
            assert ("=pole" in part) == at_pole, (zr.output, part)
            assert ("RHP" in part) == (z.re > 1e-9 and not at_pole), (zr.output, part)
            n_rhp_cancelled += z.re > 1e-9 and at_pole
            n_nmp += "RHP" in part
    assert n_rhp_cancelled == 2          # the +0.5 pole, cancelled in both channels that transmit (u, w)
    assert n_nmp == 1 and "RHP" in rows["w"] and "+2+0j" in rows["w"]
    tz = M.transmission_zeros(designed.model, "output_error")
    assert [nmp for _, nmp in tz["w"]].count(True) == 1 and not any(nmp for _, nmp in tz["u"])


def test_zero_flags_agree_with_the_poles(run: tuple[Run, SyntheticRun]) -> None:
    """On the identified model too: the flags the report reads agree with the eigenvalues."""
    r, _ = run
    for m in M.METHODS:
        ev = M.eigenvalues(r.model, m)
        assert ev is not None
        for row in M.zeros(r.model, m):
            for z in row.channel.zeros or ():
                near = float(np.min(np.abs(ev - z.value)))
                if z.cancels_pole:
                    assert near < 1e-4 * max(1.0, abs(z.value)), (m, row.output, z, near)
                assert z.non_minimum_phase == (z.rhp and not z.cancels_pole)


def test_reading_the_result(run: tuple[Run, SyntheticRun]) -> None:
    r, _ = run
    result = _result(r)
    assert M.structure(r.model) == (tuple(result.model.states), tuple(result.model.inputs))
    cols, tcol = M.column_names(r.model)
    assert cols == {v: result.model.column(v) for v in result.model.states + result.model.inputs}
    assert tcol == result.model.time
    assert result.oe is not None
    assert M.fits(r.model, "output_error") == {k: f.r2 for k, f in (result.oe.fits.x or {}).items()
                                              if f.r2 is not None}
    assert M.warnings(r.model) == result.warnings and M.unavailable(r.model, "output_error") is None
    np.testing.assert_array_equal(M.eigenvalues(r.model, "equation_error"),
                                  [complex(mode.re, mode.im) for mode in result.ee.eigenvalues or ()])
    assert M.result_of(r.model) is M.result_of(r.model)                # parsed once
    assert M.result_of(result) is result and M.result_of(None) is None and M.table2(None) == []


def test_skipped_output_error_is_its_reason(run: tuple[Run, SyntheticRun]) -> None:
    r, _ = run
    doc: dict[str, Any] = json.loads(json.dumps(r.model))
    doc["output_error"] = {"skipped": "no states"}
    validate(doc)
    assert M.unavailable(doc, "output_error") == "no states"
    assert M.eigenvalues(doc, "output_error") is None and M.fits(doc, "output_error") == {}
    assert all(row.output_error is None for row in M.table2(doc))
    fs = MF.model_fits(_trim(r), doc)
    assert fs.x_model is None and fs.xdot_model is not None


def test_angles_in_degrees() -> None:
    np.testing.assert_allclose(M.to_display("d_beta0", np.array([np.pi])), [180.0])
    np.testing.assert_allclose(M.to_display("theta0", np.array([np.pi / 2])), [90.0])
    np.testing.assert_allclose(M.to_display("omega", np.array([3.0])), [3.0])
