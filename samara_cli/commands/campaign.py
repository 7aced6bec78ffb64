"""``samara campaign LOGDIR -o BUILD``: every flight of LOGDIR into BUILD/<flight>/ on all cores,
incremental (:mod:`samara_cli.campaign`); the same files as ``samara run`` and ``make all``."""

from __future__ import annotations

import os

import click

from samara_cli.commands._common import json_option


@click.command("campaign")
@click.argument("logdir", type=click.Path(file_okay=False))
@click.option("-o", "--output", "build", required=True, type=click.Path(file_okay=False),
              help="Build folder: one run folder per flight (created if missing).")
@click.option("-j", "--jobs", type=click.IntRange(1), default=None, help="Worker processes [default: every core].")
@click.option("--force", is_flag=True, help="Rebuild flights that are up to date.")
@click.option("--check", "check", is_flag=True,
              help="Compare each flight that has <flight>.truth.json beside its log with it; exit 1 on a regression.")
@json_option
def cmd(logdir: str, build: str, jobs: int | None, force: bool, check: bool, as_json: bool) -> None:
    """Process every raw log in LOGDIR (with <flight>.inputs.csv, <flight>.args and vehicle.toml as
    `make all` finds them) into BUILD/<flight>/, skipping flights whose inputs, options and code did
    not change."""
    import dataclasses

    from samara_cli.campaign import FlightOutcome, campaign_profile, find_flights, run_campaign
    from samara_cli.commands._common import print_json, warn
    from samara_cli.commands.run import cmd as run_cmd
    from samara_cli.commands.run import flight_options
    from samara_cli.errors import InputError, StageError

    flights = find_flights(logdir)
    jobs_list = []
    for f in flights:                    # <flight>.args: samara run's own options, parsed by samara run
        try:
            ctx = run_cmd.make_context("samara run", [f.log, "--vehicle", f.vehicle, "-o", build, *f.args])
            options = flight_options(**ctx.params)
        except (click.ClickException, InputError) as e:
            said = e.format_message() if isinstance(e, click.ClickException) else e.message
            raise InputError(f"bad options in {os.path.basename(f.log)}'s .args: {said}",
                             os.path.splitext(f.log)[0] + ".args") from None
        jobs_list.append((f, options))

    def progress(o: FlightOutcome) -> None:
        if o.status == "failed":
            click.echo(f"samara: {o.name}: failed: {o.error}", err=True)
        else:
            for w in o.warnings:
                warn(f"{o.name}: {w}")
            what = "up to date" if o.status == "skipped" else f"{o.seconds:.2f} s"
            click.echo(f"samara: {o.name:<24} {what}", err=True)

    outcomes = run_campaign(jobs_list, build, workers=jobs, force=force, progress=progress)
    checks: dict[str, bool] = {}
    if check:
        from samara_cli.check import check_run, format_check

        for f, o in zip(flights, outcomes, strict=True):
            truth = os.path.splitext(f.log)[0] + ".truth.json"
            if o.status == "failed" or not os.path.isfile(truth):
                continue
            rows, ok = check_run(o.folder, truth)
            checks[o.name] = ok
            if not as_json:
                click.echo(f"check: {o.name}")
                click.echo(format_check(rows))
    failed = [o.name for o in outcomes if o.status == "failed"]
    moved = [n for n, ok in checks.items() if not ok]
    if as_json:
        print_json({"output": build, "flights": [dataclasses.asdict(o) for o in outcomes],
                    "profile": campaign_profile(outcomes), **({"check": checks} if check else {})})
    else:
        done = sum(o.status == "done" for o in outcomes)
        click.echo(f"campaign: {len(outcomes)} flights: {done} built, {len(outcomes) - done - len(failed)} up to date, "
                   f"{len(failed)} failed → {build}")
    if failed or moved:
        raise StageError(("failed: " + ", ".join(failed) if failed else "") + ("; " if failed and moved else "")
                         + ("moved beyond the stated tolerances: " + ", ".join(moved) if moved else ""), logdir)
