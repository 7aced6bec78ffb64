"""``samara design MODEL.json [-o schedule.csv]``: plan the next flight's excitation from the
current model (:func:`samara_cli.sysid.design.design_input`).

Prints the plan (loop, band, amplitude, peak factor, limits) and, per parameter, today's
corrected standard error, today's at the planned record's duration and the predicted Cramér–Rao
standard error of each candidate input; ``--json`` prints it all as JSON. With ``-o`` the
planned θ0 schedule is written as the CSV the flight computer plays (``t,theta0_deg``: time from
the end of the trim lead-in, absolute θ0), ready for ``samara simulate --input-schedule``.
Everything is computed before anything is written.
"""

from __future__ import annotations

import os

import click

from samara_cli.commands._common import json_option


def _floats(text: str | None, n: int | None, what: str) -> tuple[float, ...] | None:
    import math

    from samara_cli.errors import ConfigError

    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.replace(";", ",").split(","))
    except ValueError:
        raise ConfigError(f"{what} {text!r}: numbers separated by commas") from None
    if (n is not None and len(vals) != n) or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what} {text!r}: {n or 'some'} finite numbers separated by commas")
    return vals


def _trim_info(model_json: str, trim_path: str | None):  # -> TrimInfo | None
    from samara_cli.commands._common import load_table
    from samara_cli.sysid.design_limits import TrimInfo

    path = trim_path
    if path is None:
        beside = os.path.join(os.path.dirname(os.path.abspath(model_json)), "trim.parquet")
        path = beside if os.path.exists(beside) else None
    if path is None:
        return None
    return TrimInfo.from_summary(load_table(path).summary, path)


def _simulate_line(res, trim, schedule_path: str) -> str:  # (DesignResult, TrimInfo | None, str) -> str
    import math

    parts = ["samara simulate -o flight.csv", f"--input-schedule {schedule_path}", f"--trim {res.lead_in_s:g}",
             f"--spin-hz {res.f_rev_hz:.4g}", f"--input-rate {res.options.control_rate_hz:g}"]
    if trim is not None:
        v = trim.values
        if "u" in v:
            parts.append(f"--speed {v['u']:.4g}")
        if "r_turn" in v:
            parts.append(f"--radius {v['r_turn']:.4g}")
        if "psi_cg_dot" in v:
            parts.append(f"--turn {'left' if v['psi_cg_dot'] > 0 else 'right'}")
        if "w" in v:
            parts.append(f"--climb {-v['w']:.3g}")
        for k in ("beta0", "beta1c", "theta0"):
            if k in v:
                parts.append(f"--{k}-deg {math.degrees(v[k]):.4g}")
    if res.loop.gain is not None:
        parts.append("--loop stabilised --loop-gain " + ",".join(f"{k:.10g}" for k in res.loop.gain))
    return " ".join(parts)


@click.command("design", help="Plan the next flight's θ0 excitation from the current model: a phase-optimised "
                              "multisine (closed loop when the model is unstable), its predicted Cramér–Rao "
                              "standard errors next to today's and to a doublet and a 3-2-1-1; writes the schedule CSV.")
@click.argument("model_json", metavar="MODEL.json", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False), default=None,
              help="θ0 schedule CSV to write (t in s from the end of the lead-in, theta0 in deg, absolute).")
@click.option("--trim", "trim_path", type=click.Path(dir_okay=False), default=None,
              help="The flight's trim table (the trim values, and the default limits from its linear range) "
                   "[default: trim.parquet beside MODEL.json].")
@click.option("--max", "limits", multiple=True, metavar="NAME=VALUE",
              help="Largest predicted |perturbation| of a state or of the applied input: du=0.05 (SI), "
                   "beta0=2deg, omega=10% (of trim); repeatable [default: the trim's linear range].")
@click.option("--duration", type=float, default=8.0, show_default=True,
              help="Manoeuvre length, s (the multisine period; the steady lead-in comes before it).")
@click.option("--band", type=str, default=None, metavar="F1,F2",
              help="Multisine band, Hz [default: from the model's poles and zeros, at most f_rev/6].")
@click.option("--compare", type=str, default="doublet,3211,multisine", show_default=True,
              help="Candidate inputs to compare (doublet, 3211, multisine).")
@click.option("--pick", type=click.Choice(["multisine", "best"]), default="multisine", show_default=True,
              help="Which input the schedule holds: the multisine, or the candidate of lowest predicted s.e.")
@click.option("--loop", type=click.Choice(["auto", "open", "stabilised"]), default="auto", show_default=True,
              help="Plan in closed loop (stabilised), open loop, or closed loop when the model is unstable.")
@click.option("--loop-gain", type=str, default=None, metavar="K1,...,Kn",
              help="The flight computer's state-feedback gain θ0 = θ0_trim + cmd − K·x, rad per state unit "
                   "[default: an LQR designed on the current model, as the simulator's].")
@click.option("--lead-in", "lead_in", type=int, default=20, show_default=True,
              help="Steady trim before the manoeuvre, revolutions (the trim stage needs >= 10).")
@click.option("--control-rate", type=float, default=100.0, show_default=True,
              help="Flight-computer rate: the schedule's sample rate and the loop's, Hz.")
@click.option("--theta0-trim-deg", type=float, default=None,
              help="Trim θ0 of the schedule, deg [default: the trim table's].")
@json_option
def cmd(model_json, output, trim_path, limits, duration, band, compare, pick, loop, loop_gain, lead_in,
        control_rate, theta0_trim_deg, as_json):
    import math

    from samara_cli.commands._common import print_json
    from samara_cli.errors import ConfigError, InputError, SamaraError
    from samara_cli.runfolder import read_identification
    from samara_cli.sysid.design import DesignOptions, design_input, schedule_points

    if output is not None:
        if os.path.splitext(output)[1].lower() != ".csv":
            raise InputError("the schedule is a .csv file", output)
        if os.path.abspath(output) == os.path.abspath(model_json):
            raise InputError("output would overwrite the model file", output)
        if not os.path.isdir(os.path.dirname(os.path.abspath(output))):
            raise InputError("output folder does not exist", output)
    result = read_identification(model_json)
    trim = _trim_info(model_json, trim_path)
    b = _floats(band, 2, "--band")
    opts = DesignOptions(duration_s=duration, band_hz=None if b is None else (b[0], b[1]), lead_in_revolutions=lead_in,
                         control_rate_hz=control_rate, loop=loop, loop_gain=_floats(loop_gain, None, "--loop-gain"),
                         limits=tuple(limits), candidates=tuple(c.strip() for c in compare.split(",") if c.strip()))
    try:
        res = design_input(result, opts, trim)
    except SamaraError as e:
        raise e.with_path(model_json) if e.path is None else e from None
    chosen = res.candidates[res.best] if pick == "best" or "multisine" not in res.candidates else res.planned
    theta0_trim = math.radians(theta0_trim_deg) if theta0_trim_deg is not None else res.theta0_trim_rad
    doc = res.to_dict()
    doc["schedule"] = {"input": chosen.name, "path": output, "theta0_trim_rad": theta0_trim}
    if output is not None:
        if theta0_trim is None:
            raise ConfigError("the schedule's absolute θ0 needs the trim θ0: give --trim or --theta0-trim-deg",
                              model_json)
        from samara_cli.simulate.schedule import InputSchedule, write_schedule_csv

        t, d = schedule_points(chosen, control_rate)
        sched = InputSchedule.from_perturbation(t, d, theta0_trim)
        doc["schedule"]["points"] = sched.n
        doc["schedule"]["duration_s"] = sched.duration_s
        doc["schedule"]["simulate"] = _simulate_line(res, trim, output)
        write_schedule_csv(output, sched)
    if as_json:
        print_json(doc)
        return
    _print(res, chosen.name, doc)


def _print(res, chosen: str, doc: dict) -> None:  # (DesignResult, str, dict) -> None
    import math

    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table as RichTable

    from samara_cli.sysid.design import summary_rows

    con = Console(soft_wrap=False)
    ms = res.multisine

    class _Escaped(RichTable):
        def add_row(self, *cells: str, **kw: object) -> None:  # type: ignore[override]
            super().add_row(*(escape(c) for c in cells), **kw)  # type: ignore[arg-type]

    t = _Escaped(title="samara design", show_header=False, title_justify="left")
    t.add_column("key", style="bold")
    t.add_column("value")
    t.add_row("loop", res.loop.law)
    t.add_row("loop gain", "—" if res.loop.gain is None else ", ".join(f"{k:.4g}" for k in res.loop.gain)
              + f" ({res.loop.source})")
    t.add_row("revolutions", f"{res.f_rev_hz:.3g} rev/s; highest frequency f_rev/6 = {res.f_max_hz:.3g} Hz "
                             "(per-revolution averaging)")
    t.add_row("band", f"{res.band_hz[0]:.3g}–{res.band_hz[1]:.3g} Hz: {res.band_reason}")
    if ms is not None:
        t.add_row("multisine", f"{len(ms.harmonics)} harmonics of 1/{ms.period_s:g} s, relative peak factor "
                               f"{ms.rpf:.3f} (Schroeder's phases: {ms.rpf_schroeder:.3f})")
    t.add_row("record", f"{res.lead_in_s:.3g} s steady lead-in + {res.options.duration_s:g} s manoeuvre = "
                        f"{res.n_revolutions} revolutions ({res.record_s:.3g} s); today {res.duration_today_s:.3g} s")
    t.add_row("limits", "; ".join(f"{k} {v.value:.4g} ({v.source})" for k, v in res.limits.items()))
    for name, c in res.candidates.items():
        t.add_row(name, f"amplitude {math.degrees(c.amplitude_rad):.3g} deg"
                        + (f", time unit {c.pulse_s:.3g} s" if c.pulse_s else "")
                        + f"; limited by {c.binding}; median s.e./today's at equal duration "
                          f"{c.median_relative_se:.3g}")
    t.add_row("best", res.best)
    sch = doc.get("schedule", {})
    if sch.get("path"):
        t.add_row("schedule", f"{sch['path']}: {chosen}, {sch['points']} points over {sch['duration_s']:.3g} s")
        t.add_row("fly it", "the samara simulate line below the tables")
    con.print(t)
    tab = RichTable(title="Predicted Cramér–Rao standard errors (same peak perturbation)", title_justify="left")
    unc = res.uncertainty
    band_col = f"{res.planned.name} q10–q90" if unc is not None else None
    for col in ("parameter", "today", "today @ equal T", *res.candidates, *((band_col,) if band_col else ()), "gain"):
        tab.add_column(col, justify="left" if col == "parameter" else "right")
    for row in summary_rows(res):
        cells = [row["parameter"]] + [f"{row[k]:.3g}" if isinstance(row[k], float) and math.isfinite(row[k]) else "—"
                                      for k in ("today", "today_equal", *res.candidates)]
        if unc is not None:
            lo, hi = unc.se_q10.get(row["parameter"], math.nan), unc.se_q90.get(row["parameter"], math.nan)
            cells.append(f"{lo:.3g}–{hi:.3g}" if math.isfinite(lo) and math.isfinite(hi) else "—")
        cells.append(f"{row['gain']:.2g}×" if row["gain"] else "—")
        tab.add_row(*cells)
    con.print(tab)
    if unc is not None:
        click.echo(f"q10–q90: the {res.planned.name} flown on {unc.samples} parameter sets drawn from the model's "
                   "corrected covariance, each with residual levels drawn about today's (their degrees of freedom): "
                   "how far the prediction moves with the model's own uncertainty")
    if sch.get("path"):     # whole, on one line of its own: a command to copy is never cut by a table
        click.echo(sch["simulate"])
    for w in res.warnings:
        click.echo(f"samara: warning: {w}", err=True)
