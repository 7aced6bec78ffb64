"""``samara run SRC -o DIR``: every stage in one process (:func:`samara_cli.pipeline.run_flight`),
the same artifacts as the chain of stage commands, a progress line per stage on stderr, and the
identified model at the end (or ``--json``)."""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any

import click

from samara_cli.commands._common import json_option, stderr_is_tty, trim_option_problem

if TYPE_CHECKING:  # pragma: no cover
    from samara_cli.pipeline import FlightOptions

#: per stage, the summary keys of its progress line
HEADLINE_KEYS = {
    "ingest": ("frames", "duration_s", "rate_hz"),
    "pose": ("frames", "valid"),
    "velocity": ("spin",),
    "flap": ("revolutions", "dropped"),
    "trim": ("segments", "n_segments"),
    "sysid": ("converged",),
}


def headline(stage: str, summary: Any) -> str:
    """A few words per stage for the progress line."""
    s = summary if isinstance(summary, dict) else {}
    parts = []
    for k in HEADLINE_KEYS.get(stage, ()):
        if k in s and not isinstance(s[k], (dict, list)):
            v = s[k]
            parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    return " ".join(parts)


def flight_options(*, input_channel: str | None = None, input_delay: float | None = None, fmt: str | None = None,
                   up: str | None = None, clock: str | None = None, max_gap_factor: float | None = None,
                   markers: str | None = None, rigid_body: str | None = None, model: str | None = None,
                   min_revs: int | None = None, n_sigma: float | None = None, scatter_sigma: float | None = None,
                   trim_from: float | None = None, trim_to: float | None = None, **_: Any) -> FlightOptions:
    """The :class:`~samara_cli.pipeline.FlightOptions` of ``samara run``'s options (the stage
    commands' defaults for every option not given). Extra keywords (the other options) are ignored."""
    import dataclasses
    import math

    from samara_cli.errors import InputError
    from samara_cli.pipeline import FlightOptions

    if input_delay is not None and not math.isfinite(input_delay):
        raise InputError("--input-delay must be a finite number of seconds")
    if max_gap_factor is not None and not (math.isfinite(max_gap_factor) and max_gap_factor > 1.0):
        raise InputError("--max-gap-factor must be a number above 1")
    problem = trim_option_problem(n_sigma, scatter_sigma, trim_from, trim_to)
    if problem:
        raise InputError(problem)
    base = FlightOptions()
    trim_changes: dict[str, Any] = {"min_revs": min_revs, "n_sigma": n_sigma, "scatter_sigma": scatter_sigma,
                                    "trim_t_start_s": trim_from, "trim_t_end_s": trim_to}
    trim_changes = {k: v for k, v in trim_changes.items() if v is not None}
    ingest_changes: dict[str, Any] = {"format": fmt, "up": up, "input_channel": input_channel}
    if input_delay is not None:
        ingest_changes["input_delay_s"] = float(input_delay)
    if clock is not None:
        ingest_changes["clock"] = clock
    if max_gap_factor is not None:
        ingest_changes["gap_factor"] = float(max_gap_factor)
    if rigid_body is not None:
        ingest_changes["rigid_body"] = rigid_body
    if markers:
        ingest_changes["markers"] = tuple(m.strip() for m in markers.split(",") if m.strip())
    return dataclasses.replace(
        base,
        ingest=dataclasses.replace(base.ingest, **ingest_changes),
        trim=dataclasses.replace(base.trim, **trim_changes) if trim_changes else base.trim,
        model=model)


@click.command("run")
@click.argument("src", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Folder for every artifact (created if missing).")
@click.option("--vehicle", required=True, type=click.Path(dir_okay=False), help="vehicle.toml")
@click.option("--inputs", type=click.Path(dir_okay=False), help="θ0 input log (CSV/Parquet/MCAP).")
@click.option("--input-channel", help="C3D analog channel carrying θ0.")
@click.option("--input-delay", type=float, help="Shift of the input log, s.")
@click.option("--format", "fmt", help="Force the raw log format (default: detected).")
@click.option("--up", type=click.Choice(["y", "z"]), help="Override the up axis of the raw log.")
@click.option("--clock", type=click.Choice(["auto", "frames", "fitted", "stamps"]), default=None,
              help="Sample times (as `samara ingest --clock`) [default auto].")
@click.option("--max-gap-factor", type=float, default=None,
              help="With --clock stamps: a step above this many median periods is a gap [default 1.5].")
@click.option("--markers", "markers", help="Select and rename markers without a vehicle's names (as `samara ingest "
              "--markers`).")
@click.option("--rigid-body", "rigid_body", help="Rigid-body pose logs: the body to read when the file holds several.")
@click.option("--model", type=click.Path(dir_okay=False), help="model.toml for sysid (default: Eq. 25).")
@click.option("--min-revs", type=click.IntRange(4), default=None,
              help="Shortest steady segment, revolutions (as `samara trim --min-revs`) [default 10].")
@click.option("--n-sigma", type=click.FloatRange(0, min_open=True), default=None,
              help="Steady: largest trend across a window, in multiples of what noise gives (as `samara trim "
                   "--n-sigma`) [default 4].")
@click.option("--scatter-sigma", type=click.FloatRange(0, min_open=True), default=None,
              help="Steady: largest scatter about the trend, in noise standard deviations (as `samara trim "
                   "--scatter-sigma`) [default 2.5].")
@click.option("--trim-from", "trim_from", type=float, default=None,
              help="Use this steady segment instead of finding one: start, s (with --trim-to; as `samara trim`).")
@click.option("--trim-to", "trim_to", type=float, default=None, help="Use this steady segment: end, s.")
@click.option("--check", "truth", type=click.Path(dir_okay=False),
              help="Compare the results with a simulator truth file; exit 1 on a regression.")
@click.option("--check-model/--no-check-model", default=True, show_default=True,
              help="With --check: fail when a parameter the identification calls well identified is beyond "
                   "its bound (off: report the model rows only).")
@click.option("--quiet", is_flag=True, help="No model table at the end (progress and check only).")
@json_option
def cmd(src: str, out_dir: str, vehicle: str, inputs: str | None, input_channel: str | None,
        input_delay: float | None, fmt: str | None, up: str | None, clock: str | None, max_gap_factor: float | None,
        markers: str | None, rigid_body: str | None, model: str | None, min_revs: int | None,
        n_sigma: float | None, scatter_sigma: float | None, trim_from: float | None, trim_to: float | None,
        truth: str | None, check_model: bool, quiet: bool, as_json: bool) -> None:
    """Run every stage on the raw log SRC into the folder given by -o."""
    import dataclasses

    from samara_cli.commands._common import print_json, warn
    from samara_cli.errors import InputError
    from samara_cli.pipeline import StageDone, run_flight
    from samara_cli.runfolder import PIPELINE_STAGES

    if not os.path.exists(src):
        raise InputError("file not found", src)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError("not a folder (the run folder -o must be a folder)", out_dir)
    opts = flight_options(input_channel=input_channel, input_delay=input_delay, fmt=fmt, up=up, clock=clock,
                          max_gap_factor=max_gap_factor, markers=markers, rigid_body=rigid_body, model=model,
                          min_revs=min_revs, n_sigma=n_sigma, scatter_sigma=scatter_sigma, trim_from=trim_from,
                          trim_to=trim_to)
    tty = stderr_is_tty()
    stages = PIPELINE_STAGES

    def starting(i: int) -> None:
        if tty and i <= len(stages):
            click.echo(click.style(f"[{i}/{len(stages)}] {stages[i - 1]} …", dim=True), err=True, nl=False)

    def progress(ev: StageDone) -> None:
        if tty:
            click.echo("\r\033[K", err=True, nl=False)
        for w in ev.warnings:
            warn(w)
        what = "skipped" if ev.skipped else f"{os.path.basename(ev.path)}  {headline(ev.stage, ev.summary)}"
        line = f"[{ev.index}/{ev.total}] {ev.stage:<8} {ev.seconds:6.2f} s  {what}".rstrip()
        click.echo(("" if tty else "samara: ") + line, err=True)
        starting(ev.index + 1)

    t_all = time.perf_counter()
    starting(1)
    res = run_flight(src, vehicle, inputs, out_dir, opts, progress=progress, keep_tables=False)
    click.echo(f"samara: done in {time.perf_counter() - t_all:.2f} s → {out_dir}", err=True)
    if res.model is not None and not quiet and not as_json:
        from samara_cli.commands.sysid import print_tables

        print_tables(res.model, res.paths["sysid"])
    ok = True
    check: dict[str, Any] | None = None
    if truth and "sysid" in res.skipped:
        from samara_cli.errors import StageError

        raise StageError(f"--check needs a model, and sysid was skipped: {res.skipped['sysid']}", src)
    if truth:
        from samara_cli.check import check_run, format_check

        rows, ok = check_run(out_dir, truth, enforce_model=check_model)
        if as_json:
            check = {"ok": ok, "rows": [dataclasses.asdict(r) for r in rows]}
        else:
            click.echo(format_check(rows))
    if as_json:
        print_json({"output": out_dir,
                    "stages": {s: {"file": res.paths.get(s), "seconds": round(res.seconds[s], 3),
                                   "warnings": list(res.warnings[s]),
                                   **({"skipped": res.skipped[s]} if s in res.skipped else {})}
                               for s in res.seconds},
                    "model": dataclasses.asdict(res.model.summary) if res.model is not None else None,
                    **({"check": check} if check is not None else {})})
    if not ok:
        from samara_cli.errors import StageError

        raise StageError("results moved beyond the stated tolerances (table above)", truth)
