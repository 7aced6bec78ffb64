"""The report's figures and tables say what the data say (issue 15), each against the artifacts of
the five sample logs run through ``samara run`` (or a deliberately edited copy of them):

- the warning list is exactly the stages' own warnings (no "sysid: 0" from the summary's count);
- Fig. 7's turn-rate label states the sign convention of the data (counter-clockwise positive);
- no axis uses offset notation; a constant (500 Hz frame interval, θ0) reads as a flat line;
- the plan view draws the trim's turn circle, and no circle for a straight leg;
- the trim line gives each value its unit; weak Fig. 7 fits and poor model fits are named;
- lines break at missing revolutions; revolutions sysid did not use are shown;
- the residual correlation survives records shorter than the lag; legends are off the data;
- MATLAB-style additions: fit percentage (closed form), residual-input cross-correlation
  (brute-force sums), input panel, pole-zero map, the one-screen summary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from samara_cli.report import figures as F
from samara_cli.report import figures_fit as FT
from samara_cli.report import figures_flight as FF
from samara_cli.report import figures_quality as FQ
from samara_cli.report import html as H
from samara_cli.report import modelfit as MF
from samara_cli.runfolder import load_run

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_logs"
LOGS = ("doublet_left_ccw.csv", "step_right_cw.csv", "multisine_dropouts.c3d", "3211_right_ccw.trc",
        "impulse_left_cw.mcap")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Every sample log through ``samara run`` (the public command, this checkout's code)."""
    out = {}
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for log in LOGS:
        stem = log.rsplit(".", 1)[0]
        folder = tmp_path_factory.mktemp(stem) / stem
        args = [sys.executable, "-m", "samara_cli", "run", str(SAMPLES / log), "--inputs",
                str(SAMPLES / f"{stem}.inputs.csv"), "--vehicle", str(SAMPLES / "vehicle.toml"), "-o", str(folder),
                "--quiet"]
        extra = SAMPLES / f"{stem}.args"
        if extra.is_file():
            args += extra.read_text().split()
        subprocess.run(args, check=True, cwd=REPO, env=env, capture_output=True)
        out[stem] = folder
    return out


def draw(builder: Any, run: Any) -> Any:
    """Render ``builder`` as the report does and return the drawn figure."""
    got: list[Any] = []
    F.render(builder, run, F.FigureParameters(), dpi=60, inspect=got.append)
    return got[0]


def lines_labelled(fig: Any, text: str) -> list[Any]:
    return [ln for ax in fig.axes for ln in ax.get_lines() if text in str(ln.get_label())]


# -- 1. warnings ----------------------------------------------------------------------------------

@pytest.mark.parametrize("stem", [s.rsplit(".", 1)[0] for s in LOGS])
def test_report_warnings_are_the_stages_own(runs: dict[str, Path], stem: str) -> None:
    run = load_run(runs[stem])
    expected: list[tuple[str, str]] = []
    for name in run.table_names():
        t = run.get(name)
        if t is not None:
            expected += [(name, str(w)) for w in t.summary.get("warnings") or []]
    model = json.loads((runs[stem] / "model.json").read_text())
    expected += [("sysid", str(w)) for w in model.get("warnings") or []]
    assert run.warnings() == expected
    assert not any(m.strip().isdigit() for _, m in run.warnings())
    card = H.summary_html(run, run.warnings())
    assert f"Warnings ({len(expected)})" in card


# -- 2. Fig. 7 sign ---------------------------------------------------------------------------------

@pytest.mark.parametrize("stem", [s.rsplit(".", 1)[0] for s in LOGS])
def test_fig7_turn_rate_label_matches_the_sign_of_the_data(runs: dict[str, Path], stem: str) -> None:
    run = load_run(runs[stem])
    truth = json.loads((SAMPLES / f"{stem}.truth.json").read_text())
    turn = truth["spec"]["turn"]
    psid = np.asarray(run.get("trim")["psi_cg_dot"], dtype=np.float64)
    assert np.sign(np.nanmedian(psid)) == (1 if turn == "left" else -1)     # the data: ccw positive
    fig = draw(FF.fig_turn, run)
    ax = next(a for a in fig.axes if "psi" in a.get_ylabel() and a.get_xlabel() == "t [s]")
    title = ax.get_title(loc="left")
    assert "counter-clockwise positive" in title and "(clockwise positive)" not in title
    assert f"{turn} turn" in title and ("> 0" if turn == "left" else "< 0") in title


# -- 3. offset notation, constants -------------------------------------------------------------------

def test_no_axis_uses_offset_notation_and_perfect_timing_is_flat(runs: dict[str, Path]) -> None:
    from matplotlib.ticker import ScalarFormatter

    run = load_run(runs["doublet_left_ccw"])
    for _key, _sec, _title, builder, _cap in H.FIGURES:
        fig = draw(builder, run)
        for ax in fig.axes:
            for axis in (ax.xaxis, ax.yaxis):
                fm = axis.get_major_formatter()
                if isinstance(fm, ScalarFormatter):
                    assert fm.offset == 0 and fm.get_offset() == "", (_key, ax.get_title(), fm.get_offset())
    fig = draw(FQ.fig_quality, run)
    ax = next(a for a in fig.axes if a.get_ylabel() == "interval [ms]")
    y = ax.get_lines()[0].get_ydata()
    np.testing.assert_allclose(y, 2.0, atol=1e-9)            # 500 Hz, no frame lost
    lo, hi = ax.get_ylim()
    assert lo == 0.0 and hi >= 3.0                              # a flat line at 2.000 ms, not a block of noise


def test_a_constant_with_rounding_noise_is_drawn_flat() -> None:
    def builder(_: Any, __: Any) -> Any:
        fig = F.new_figure(4, 2)
        ax = fig.subplots()
        ax.plot(np.arange(50.0), 8.0214 + 1e-12 * np.sin(np.arange(50.0)))
        ax.set_ylabel(r"$\theta_0$ [deg]")
        return fig

    fig = draw(builder, None)
    lo, hi = fig.axes[0].get_ylim()
    assert hi - lo >= 1e-3 * 8.0214 * 0.999
    assert fig.axes[0].yaxis.get_major_formatter().get_offset() == ""


# -- 4. plan view: the trim circle ------------------------------------------------------------------

def _with_trim_r(run: Any, value: float | None) -> Any:
    trim = run.get("trim")
    meta = json.loads(json.dumps(trim.meta))
    meta["summary"]["segments"][0]["trim"]["r_turn"] = {"value": value, "se": None}
    run.tables["trim"] = trim.replace(meta=meta)
    return run


def test_plan_view_draws_the_trim_circle(runs: dict[str, Path]) -> None:
    from scipy.optimize import least_squares

    run = _with_trim_r(load_run(runs["doublet_left_ccw"]), 1.03)      # a forced trim of 1.03 m
    ((j, rows, (xc, yc, r), _z),) = F.steady_circles(run)
    assert r == 1.03
    revs = run.get("revolutions")
    x, y = (np.asarray(revs[c], dtype=np.float64)[rows] for c in "xy")
    def cost(c: np.ndarray) -> float:
        return float(np.sum((np.hypot(x - c[0], y - c[1]) - 1.03) ** 2))

    ref = least_squares(lambda c: np.hypot(x - c[0], y - c[1]) - 1.03, [xc + 0.01, yc - 0.01], xtol=1e-15,
                        ftol=1e-15, gtol=1e-15).x
    np.testing.assert_allclose((xc, yc), ref, atol=1e-5)          # a short arc: the centre is ill-conditioned
    assert cost(np.array([xc, yc])) <= cost(ref) * (1 + 1e-9) + 1e-18
    fig = draw(FF.fig_track, run)
    assert lines_labelled(fig, "trim circle 0: r = 1.03 m")


def test_a_straight_leg_is_not_drawn_as_a_circle(runs: dict[str, Path]) -> None:
    run = _with_trim_r(load_run(runs["doublet_left_ccw"]), None)     # trim: straight (r_turn null)
    assert F.steady_circles(run) == []
    (leg,) = F.steady_legs(run)
    assert leg.circle is None
    fig = draw(FF.fig_track, run)
    assert lines_labelled(fig, "straight leg") and not lines_labelled(fig, "trim circle")


# -- 5. trim line units ------------------------------------------------------------------------------

def test_trim_line_gives_every_value_its_unit(runs: dict[str, Path]) -> None:
    from samara_cli.commands.trim import _display

    summary = load_run(runs["doublet_left_ccw"]).get("trim").summary
    line = _display(summary)["segment 0"]
    assert "(angles deg)" not in line
    for part in ("omega=", "psi_cg_dot="):
        assert line.split(part)[1].split(",")[0].endswith("rad/s")
    for part in ("beta0=", "theta0="):
        assert line.split(part)[1].split(",")[0].endswith("deg")
    assert line.split("u=")[1].split(",")[0].endswith("m/s")


# -- 6. weak and poor fits are named -------------------------------------------------------------------

def test_weak_fig7_fits_are_marked_with_their_r2(runs: dict[str, Path]) -> None:
    run = load_run(runs["doublet_left_ccw"])
    trim = run.get("trim")
    r2 = F.line_fit(np.asarray(trim["r_turn"]), np.asarray(trim["psi_cg_dot"]))[2]
    assert r2 < FF.WEAK_R2                                           # the sample: no linear relation
    fig = draw(FF.fig_turn, run)
    (ln,) = [x for x in lines_labelled(fig, "R²") if "psi" in x.axes.get_ylabel()]
    assert "weak" in ln.get_label() and f"R² = {r2:.2f}" in ln.get_label() and ln.get_linestyle() == ":"
    assert "weak: no linear relation" in H.turn_table(run)


def test_a_negative_r2_is_called_a_poor_fit(runs: dict[str, Path]) -> None:
    assert "poor fit: worse than the mean" in H.fit_cell(-1096.7)
    assert "poor" not in H.fit_cell(0.98) and "(86 %)" in H.fit_cell(0.98)
    run = load_run(runs["multisine_dropouts"])
    text = H.table2_section(run)
    fits = json.loads((runs["multisine_dropouts"] / "model.json").read_text())
    if min(v["r2"] for v in fits["equation_error"]["fits"]["x"].values()) < 0:
        assert "poor fit: worse than the mean" in text


# -- 7. gaps and unused records ------------------------------------------------------------------------

def test_fig8_lines_break_at_missing_revolutions(runs: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    from samara_cli.artifacts import read_table, write_table
    from samara_cli.table import Table

    # the sample's burst dropouts no longer cost revolutions (the pose stage solves frames with
    # two markers): take two revolutions out of its trim table, as a longer dropout would
    folder = tmp_path / "3211"
    shutil.copytree(runs["3211_right_ccw"], folder)
    trim = read_table(folder / "trim.parquet")
    keep = np.ones(trim.n_rows, bool)
    keep[[10, 20]] = False
    write_table(Table({k: np.asarray(v)[keep] for k, v in trim.columns.items()}, trim.units, trim.meta),
                folder / "trim.parquet")
    run = load_run(folder)
    rev = np.asarray(run.get("trim")["rev"], dtype=np.int64)
    n_gaps = int(np.sum(np.diff(rev) > 1))
    assert n_gaps >= 2                                               # the revolutions taken out
    fig = draw(FF.fig_states, run)
    for ln in lines_labelled(fig, "per revolution"):
        assert int(np.sum(np.isnan(np.asarray(ln.get_ydata(), dtype=float)))) >= n_gaps


def test_fig9_shows_the_records_sysid_did_not_use(runs: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    from samara_cli.artifacts import read_table, write_table
    from samara_cli.table import Table

    # the sample's missing revolutions are bridged now (one record): cut a short record off its
    # end with one unusable row, as a tracker dropout the bridge cannot cross would
    folder = tmp_path / "3211"
    shutil.copytree(runs["3211_right_ccw"], folder)
    trim = read_table(folder / "trim.parquet")
    cols = {k: np.array(v, copy=True) for k, v in trim.columns.items()}
    t_all = cols["t"]
    cut = t_all.size - 5
    cols["d_u"][cut] = np.nan
    write_table(Table(cols, trim.units, trim.meta), folder / "trim.parquet")
    subprocess.run([sys.executable, "-m", "samara_cli", "sysid", str(folder / "trim.parquet"), "-o",
                    str(folder / "model.json")], check=True, cwd=REPO, capture_output=True)
    run = load_run(folder)
    skipped = [w for w in run.model["warnings"] if "not used" in w]
    assert skipped, run.model["warnings"]                            # the 4-row tail is too short
    fig = draw(FT.fig_output_error, run)
    (ln,) = lines_labelled(fig, "measured, not used")
    t = np.asarray(ln.get_xdata(), dtype=float)[np.isfinite(np.asarray(ln.get_ydata(), dtype=float))]
    tail = t_all[cut + 1:]
    assert ((t >= tail[0] - 1e-9) & (t <= tail[-1] + 1e-9)).sum() >= 4   # the record of 4 samples, drawn grey
    states, inputs = 5, 1
    assert len([a for a in fig.axes if a.get_ylabel()]) == states + inputs    # the input on its own panel
    assert "input" in fig.axes[-1].get_title(loc="right")


# -- 8. residual correlations ---------------------------------------------------------------------------

def test_autocorrelation_with_a_record_shorter_than_the_lag() -> None:
    rng = np.random.default_rng(1)
    recs = [rng.normal(size=(4, 2)), rng.normal(size=(100, 2))]
    r, n = MF.autocorrelation(recs, 30)                               # was a broadcast error
    ref = np.zeros((31, 2))
    for e in recs:
        e = e - e.mean(axis=0)
        for j in range(2):
            full = np.correlate(e[:, j], e[:, j], "full")[len(e) - 1:]
            ref[: min(31, len(e)), j] += full[:31]
    np.testing.assert_allclose(r, ref / ref[0], atol=1e-12)
    assert n == 104


def test_residual_input_cross_correlation_equals_brute_force_sums() -> None:
    rng = np.random.default_rng(3)
    es = [rng.normal(size=(40, 3)), rng.normal(size=(7, 3))]
    us = [rng.normal(size=40), rng.normal(size=7)]
    c = FT.correlations(es, us, 10)
    num = np.zeros((21, 3))
    ee, uu = np.zeros(3), 0.0
    for e, u in zip(es, us, strict=True):
        e, u = e - e.mean(axis=0), u - u.mean()
        ee += (e ** 2).sum(axis=0)
        uu += (u ** 2).sum()
        for i, tau in enumerate(range(-10, 11)):
            for k in range(len(u)):
                if 0 <= k + tau < len(u):
                    num[i] += e[k + tau] * u[k]
    np.testing.assert_allclose(c.xcf, num / np.sqrt(ee * uu), atol=1e-12)
    assert c.n == 47 and c.band_acf == pytest.approx(2.5758293 / np.sqrt(47))
    # independent white residual and input: the band is the white-noise band, ≈ z/√N
    big = FT.correlations([rng.normal(size=(20000, 1))], [rng.normal(size=20000)], 5)
    assert big.band_xcf[0] == pytest.approx(2.5758 / np.sqrt(20000), rel=0.05)
    assert np.all(np.abs(big.xcf) < 4 * big.band_xcf[0])


def test_fit_percent_is_matlab_compare() -> None:
    t = np.linspace(0, 10, 501)
    y = np.column_stack([np.sin(t), 3 + np.cos(t)])
    yh = np.column_stack([0.9 * np.sin(t), np.full_like(t, np.mean(3 + np.cos(t)))])
    fit = FT.fit_percent(y, yh)
    ref0 = 100 * (1 - np.linalg.norm(y[:, 0] - yh[:, 0]) / np.linalg.norm(y[:, 0] - y[:, 0].mean()))
    assert fit[0] == pytest.approx(ref0) and fit[1] == pytest.approx(0.0, abs=1e-9)
    r2 = MF.r_squared(y, yh)
    np.testing.assert_allclose([H.fit_from_r2(v) for v in r2], fit, atol=1e-9)


# -- 9. legends off the data, units, the additions -------------------------------------------------------

def test_no_legend_covers_data_and_every_axis_has_a_unit(runs: dict[str, Path]) -> None:
    for stem in ("multisine_dropouts", "3211_right_ccw"):
        run = load_run(runs[stem])
        for key, _sec, _title, builder, _cap in H.FIGURES:
            fig = draw(builder, run)
            renderer = fig.canvas.get_renderer()
            legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None] + list(fig.legends)
            boxes = [lg.get_window_extent(renderer) for lg in legends]
            for ax in fig.axes:
                if getattr(ax, "name", "") != "rectilinear":
                    continue
                for ln in ax.get_lines():
                    xy = np.column_stack([np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)])
                    xy = xy[np.isfinite(xy).all(axis=1)]
                    if not len(xy) or not ln.get_visible():
                        continue
                    pix = ax.transData.transform(xy)
                    for b in boxes:
                        inside = ((pix[:, 0] > b.x0) & (pix[:, 0] < b.x1) & (pix[:, 1] > b.y0) & (pix[:, 1] < b.y1))
                        assert not inside.any(), (stem, key, ln.get_label())
                text_ticks = any(not t.get_text().replace("−", "-").replace(".", "").replace("-", "").isdigit()
                                 for t in ax.get_yticklabels() if t.get_text())
                if ax.get_yticklabels() and not text_ticks and ax.get_ylabel() == "" and ax.get_visible():
                    # an axis without a label is only allowed for a colour bar
                    assert ax.get_label() == "<colorbar>", (stem, key, ax.get_title())
                if ax.get_ylabel():
                    assert "[" in ax.get_ylabel(), (stem, key, ax.get_ylabel())


def test_pole_zero_map_draws_the_eigenvalues(runs: dict[str, Path]) -> None:
    from samara_cli.report import model_view as M

    run = load_run(runs["doublet_left_ccw"])
    fig = draw(FT.fig_pole_zero, run)
    for ax, method in zip(fig.axes, M.METHODS, strict=True):
        (ln,) = [x for x in ax.get_lines() if x.get_label() == "eigenvalue"]
        got = np.sort_complex(np.asarray(ln.get_xdata()) + 1j * np.asarray(ln.get_ydata()))
        np.testing.assert_allclose(got, np.sort_complex(M.eigenvalues(run.model, method)), atol=1e-12)
        assert ax.get_xlabel() == "Re [1/s]"


def test_summary_at_the_top_of_the_page(runs: dict[str, Path]) -> None:
    folder = runs["3211_right_ccw"]
    res = H.build_report(load_run(folder), folder / "report.html", H.ReportParameters(dpi=50), strict=True)
    text = (folder / "report.html").read_text(encoding="utf-8")
    body = text[text.index("<body>"):]
    assert body.index('id="summary"') < body.index('id="quality"')
    for card in ("Flight", "Revolutions", "Trim", "Model (output error", "Warnings ("):
        assert f"<h3>{card}" in body
    assert "used by sysid" in body and "fit u" in body
    assert res.notes == []
