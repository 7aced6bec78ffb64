"""The one-screen summary at the top of ``report.html`` (as PX4 Flight Review opens with the flight
at a glance): the flight, revolutions used, trim, model quality and the warnings that matter.

Every number is read from the artifacts (the stages' own summaries and ``model.json``); nothing
is recomputed here except the fit percentage, which follows from R² over the same samples:
fit = 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖) = 100 (1 − √(1 − R²)).
"""

from __future__ import annotations

import html
import math
import os
from typing import Any

import numpy as np

from samara_cli.report import model_view as M
from samara_cli.report.figures import trim_values
from samara_cli.report.figures_fit import quality_word

SUMMARY_CSS = """
.summary{display:grid;grid-template-columns:repeat(4,minmax(0,1fr));gap:.5em;margin:.6em 0}
.card{border:1px solid #ddd;border-radius:6px;padding:.4em .7em;background:#fafafa;font-size:.86em}
.card h3{margin:.05em 0 .3em 0;font-size:1em;color:#444}.card table{margin:0;font-size:1em;width:100%}
.card td{border:none;padding:.02em .3em .02em 0}.card td:first-child{white-space:nowrap;color:#555}
.card td.num{text-align:right;font-family:inherit;overflow-wrap:anywhere}
.card.wide{grid-column:1/-1}.card ul{margin:.1em 0 .1em 1.1em;padding:0}.card li{white-space:nowrap;
overflow:hidden;text-overflow:ellipsis}
@media (max-width:800px){.summary{grid-template-columns:repeat(2,minmax(0,1fr))}}
"""


def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def fit_from_r2(r2: float) -> float:
    """MATLAB ``compare``'s fit percentage from R² over the same samples (NaN when R² > 1 or NaN)."""
    return 100.0 * (1.0 - math.sqrt(1.0 - r2)) if np.isfinite(r2) and r2 <= 1.0 else float("nan")


def _rows(pairs: list[tuple[str, str]]) -> str:
    return "<table>" + "".join(f"<tr><td>{k}</td><td class=\"num\">{v}</td></tr>" for k, v in pairs) + "</table>"


def flight_card(run: Any) -> str:
    pairs: list[tuple[str, str]] = []
    markers = run.get("markers")
    src = ""
    if markers is not None:
        ins = markers.meta.get("inputs") or []
        if ins and isinstance(ins[0], dict):
            src = str(ins[0].get("name", ""))
        s = markers.summary
        if s.get("format"):
            pairs.append(("source", _esc(f"{src} ({s.get('format')})" if src else s.get("format"))))
    base = run.get("pose") if run.get("pose") is not None else markers
    if base is not None and "t" in base and base.n_rows > 1:
        t = np.asarray(base["t"], dtype=np.float64)
        pairs.append(("duration", f"{t[-1] - t[0]:.2f} s"))
        pairs.append(("frames", f"{base.n_rows} at {1.0 / np.median(np.diff(t)):.1f} Hz"))
        if "frame" in base:
            gaps = np.diff(np.asarray(base["frame"], dtype=np.int64))
            pairs.append(("dropped frames", str(int(np.sum(np.maximum(gaps - 1, 0))))))
    pose = run.get("pose")
    if pose is not None and "valid" in pose:
        pairs.append(("valid pose", f"{100 * np.mean(np.asarray(pose['valid'], dtype=bool)):.1f} %"))
    trim = run.get("trim")
    if trim is not None and trim.summary.get("turn"):
        pairs.append(("turn", _esc(trim.summary.get("turn"))))
    return "<div class=\"card\"><h3>Flight</h3>" + _rows(pairs) + "</div>"


def revolutions_card(run: Any) -> str:
    pairs: list[tuple[str, str]] = []
    revs, trim = run.get("revolutions"), run.get("trim")
    if revs is not None:
        pairs.append(("revolutions fitted", str(revs.n_rows)))
        dropped = revs.summary.get("dropped")
        if isinstance(dropped, (int, list, dict)):
            pairs.append(("dropped by flap", str(dropped if isinstance(dropped, int) else len(dropped))))
    if trim is not None and "segment" in trim:
        seg = np.asarray(trim["segment"], dtype=np.int64)
        pairs.append(("steady (trim)", f"{int(np.sum(seg >= 0))} in {len(np.unique(seg[seg >= 0]))} segment(s)"))
    model = run.model
    if model is not None and not M.problem(model):
        recs = M.records_used(model)
        if recs:
            n_used = sum(r.n for r in recs)
            total = trim.n_rows if trim is not None else None
            pairs.append(("used by sysid", f"{n_used}" + (f" of {total}" if total else "")
                          + f" in {len(recs)} record(s)"))
        n_skipped = sum(1 for w in M.warnings(model) if "not used" in w)
        if n_skipped:
            pairs.append(("records not used", f"{n_skipped} (too short)"))
    return "<div class=\"card\"><h3>Revolutions</h3>" + _rows(pairs) + "</div>"


def trim_card(run: Any) -> str:
    trim = run.get("trim")
    if trim is None:
        return "<div class=\"card\"><h3>Trim</h3><p>no trim table</p></div>"
    segs = trim_values(trim, "t")
    if not segs:
        return "<div class=\"card\"><h3>Trim</h3><p class=\"bad\">no steady segment: no trim</p></div>"
    j = segs[0][0]
    pairs: list[tuple[str, str]] = [("segment", f"{j}: {segs[0][1]:.2f}–{segs[0][2]:.2f} s")]
    for name, lab, unit in (("u", "u", "m/s"), ("w", "w", "m/s"), ("omega", "Ω", "rad/s"), ("beta0", "β0", "deg"),
                            ("beta1c", "β1c", "deg"), ("theta0", "θ0", "deg"), ("r_turn", "r_turn", "m"),
                            ("psi_cg_dot", "ψ̇_cg (ccw +)", "rad/s")):
        vals = {k: v for k, _a, _b, v in trim_values(trim, name)}
        v = vals.get(j)
        if v is None:
            continue
        if not np.isfinite(v):
            txt = "straight" if name == "r_turn" else "—"
        else:
            d = float(M.to_display(name, np.array([v]))[0])
            txt = f"{d:.4g} {unit}" + (f" <small>({v / (2 * math.pi):.2f} Hz)</small>" if name == "omega" else "")
        pairs.append((lab, txt))
    more = f" (+{len(segs) - 1} more segment(s) in §4)" if len(segs) > 1 else ""
    return f"<div class=\"card\"><h3>Trim{more}</h3>" + _rows(pairs) + "</div>"


def model_card(run: Any) -> str:
    model = run.model
    if model is None:
        return "<div class=\"card\"><h3>Model</h3><p>no model.json</p></div>"
    if M.problem(model):
        return f"<div class=\"card\"><h3>Model</h3><p class=\"bad\">{_esc(M.problem(model) or '')}</p></div>"
    pairs: list[tuple[str, str]] = []
    res = M.result_of(model)
    if res is not None and res.summary.converged is not None:
        pairs.append(("output error converged", "yes" if res.summary.converged else '<span class="bad">no</span>'))
    method = "output_error" if M.fits(model, "output_error") else "equation_error"
    fits = M.fits(model, method)
    for s in M.structure(model)[0]:
        r2 = fits.get(s)
        if r2 is None:
            continue
        word = quality_word(float(r2))
        cell = f"{fit_from_r2(float(r2)):.0f} % <small>(R² {float(r2):.3f})</small>"
        pairs.append((f"fit {_esc(s)}",
                      cell + (f' <span class="bad">{_esc(word)}</span>' if word else "")))
    poor = M.poorly_identified(model, method)
    if poor is not None:
        pairs.append(("poorly identified parameters", str(len(poor)) if poor else '<span class="ok">none</span>'))
    modes = M.modes(model, method)
    if modes is not None:
        n_unst = sum(1 for m in modes if m.stability == "unstable")
        pairs.append(("unstable eigenvalues", str(n_unst)))
    title = f"Model ({method.replace('_', ' ')})"
    return f"<div class=\"card\"><h3>{_esc(title)}</h3>" + _rows(pairs) + "</div>"


def warnings_card(warnings: list[tuple[str, str]], limit: int = 5) -> str:
    if not warnings:
        return '<div class="card wide"><h3>Warnings (0)</h3><p class="ok">no stage raised a warning</p></div>'
    items = "".join(f"<li><b>{_esc(s)}</b>: {_esc(m if len(m) <= 140 else m[:137] + '…')}</li>"
                    for s, m in warnings[:limit])
    more = f'<p><a href="#warnings">all {len(warnings)} warnings</a></p>' if len(warnings) > limit else ""
    return f'<div class="card wide"><h3>Warnings ({len(warnings)})</h3><ul>{items}</ul>{more}</div>'


def summary_html(run: Any, warnings: list[tuple[str, str]]) -> str:
    """The summary cards: flight, revolutions, trim, model, warnings."""
    name = os.path.basename(os.path.normpath(os.path.abspath(run.folder)))
    return (f'<section id="summary"><h2>Summary: {_esc(name)}</h2><div class="summary">' + flight_card(run)
            + revolutions_card(run) + trim_card(run) + model_card(run) + warnings_card(warnings) + "</div></section>")
