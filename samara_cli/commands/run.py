"""``samara run SRC -o DIR``: every stage in one process, the same artifacts as the chain of
stage commands (each stage is invoked through its own command, so the files are the same
bytes), a progress line per stage on stderr, and the identified model at the end."""

from __future__ import annotations

import contextlib
import io
import json
import os
import time

import click

from samara_cli.commands._common import stderr_is_tty

#: (stage command, output file name) in pipeline order
STAGES = (
    ("ingest", "markers.parquet"),
    ("pose", "pose.parquet"),
    ("velocity", "kinematics.parquet"),
    ("flap", "revolutions.parquet"),
    ("trim", "trim.parquet"),
    ("sysid", "model.json"),
)


def stage_arguments(src: str, out_dir: str, vehicle: str, inputs: str | None, fmt: str | None,
                    input_channel: str | None, input_delay: float | None, model: str | None, up: str | None = None) -> list[tuple[str, list[str], str]]:
    """The argument list of each stage command, exactly as a user would type them."""
    path = {name: os.path.join(out_dir, fname) for name, fname in STAGES}
    ingest = [src, "--vehicle", vehicle, "-o", path["ingest"]]
    if fmt:
        ingest += ["--format", fmt]
    if inputs:
        ingest += ["--inputs", inputs]
    if input_channel:
        ingest += ["--input-channel", input_channel]
    if input_delay is not None:
        ingest += ["--input-delay", repr(input_delay)]
    if up:
        ingest += ["--up", up]
    sysid = [path["trim"], "-o", path["sysid"]]
    if model:
        sysid += ["--model", model]
    return [
        ("ingest", ingest, path["ingest"]),
        ("pose", [path["ingest"], "--vehicle", vehicle, "-o", path["pose"]], path["pose"]),
        ("velocity", [path["pose"], "-o", path["velocity"]], path["velocity"]),
        ("flap", [path["velocity"], "-o", path["flap"]], path["flap"]),
        ("trim", [path["flap"], "-o", path["trim"]], path["trim"]),
        ("sysid", sysid, path["sysid"]),
    ]


def _headline(stage: str, summary: dict) -> str:
    """A few words per stage for the progress line."""
    s = summary.get("summary", summary) if isinstance(summary, dict) else {}
    keys = {
        "ingest": ("frames", "duration_s", "rate_hz"),
        "pose": ("frames", "valid"),
        "velocity": ("spin",),
        "flap": ("revolutions", "dropped"),
        "trim": ("segments", "n_segments"),
        "sysid": ("converged",),
    }[stage]
    parts = []
    for k in keys:
        if k in s and not isinstance(s[k], (dict, list)):
            v = s[k]
            parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    return " ".join(parts)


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
@click.option("--model", type=click.Path(dir_okay=False), help="model.toml for sysid (default: Eq. 25).")
@click.option("--check", "truth", type=click.Path(dir_okay=False),
              help="Compare the results with a simulator truth file; exit 1 on a regression.")
@click.option("--check-model/--no-check-model", default=True, show_default=True,
              help="With --check: fail when a parameter the identification calls well identified is beyond "
                   "its bound (off: report the model rows only).")
@click.option("--quiet", is_flag=True, help="No model table at the end (progress and check only).")
def cmd(src, out_dir, vehicle, inputs, input_channel, input_delay, fmt, up, model, truth, check_model, quiet) -> None:
    """Run every stage on the raw log SRC into the folder given by -o."""
    from samara_cli.cli import group
    from samara_cli.errors import InputError

    if not os.path.exists(src):
        raise InputError("file not found", src)
    os.makedirs(out_dir, exist_ok=True)
    plan = stage_arguments(src, out_dir, vehicle, inputs, fmt, input_channel, input_delay, model, up)
    tty = stderr_is_tty()
    ctx = click.get_current_context()
    t_all = time.perf_counter()
    for i, (stage, args, out) in enumerate(plan, 1):
        command = group.get_command(ctx, stage)
        if command is None:  # pragma: no cover - every stage is built
            raise InputError(f"stage {stage} is not available in this build", src)
        t0 = time.perf_counter()
        show_table = stage == "sysid" and not quiet
        buf = io.StringIO()
        if tty:
            click.echo(click.style(f"[{i}/{len(plan)}] {stage} …", dim=True), err=True, nl=False)
        with contextlib.redirect_stdout(buf) if not show_table else contextlib.nullcontext():
            command.main(args=args + ([] if show_table else ["--json"]), prog_name=f"samara {stage}",
                         standalone_mode=False)
        dt = time.perf_counter() - t0
        headline = ""
        if not show_table:
            with contextlib.suppress(ValueError):
                headline = _headline(stage, json.loads(buf.getvalue() or "{}"))
        line = f"[{i}/{len(plan)}] {stage:<8} {dt:6.2f} s  {os.path.basename(out)}  {headline}".rstrip()
        click.echo(("\r" if tty else "") + ("samara: " if not tty else "") + line, err=True)
    click.echo(f"samara: done in {time.perf_counter() - t_all:.2f} s → {out_dir}", err=True)
    if truth:
        from samara_cli.check import check_run, format_check

        rows, ok = check_run(out_dir, truth, enforce_model=check_model)
        click.echo(format_check(rows))
        if not ok:
            from samara_cli.errors import StageError

            raise StageError("results moved beyond the stated tolerances (table above)", truth)
