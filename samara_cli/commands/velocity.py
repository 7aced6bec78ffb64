"""``samara velocity POSE -o kinematics.parquet``: CG velocity/acceleration, ψ_w, β, Ω."""

from __future__ import annotations

import click

from samara_cli.commands._common import json_option, output_option


@click.command("velocity")
@click.argument("pose", type=click.Path(dir_okay=False))
@click.option("--method", type=click.Choice(["central", "savgol"]), default="central", show_default=True,
              help="Derivatives: the note's central differences, or Savitzky–Golay smoothing.")
@click.option("--savgol-window", type=int, default=None, help="Savitzky–Golay window, samples (odd) [default 15].")
@click.option("--savgol-order", type=int, default=None, help="Savitzky–Golay polynomial order [default 3].")
@click.option("--spin", "spin", type=click.Choice(["auto", "ccw", "cw"]), default=None,
              help="Expected spin sense (default: the vehicle's, recorded by the pose stage).")
@output_option
@json_option
def cmd(pose, method, savgol_window, savgol_order, spin, output, as_json) -> None:
    """Differentiate the pose table POSE: inertial velocity and acceleration of the CG, wing
    azimuth ψ_w (unwrapped), flap angle β, rotation rate Ω, spin sense and noise figures."""
    import dataclasses

    from samara_cli.commands._common import check_output_path, emit_warnings, load_table, print_summary
    from samara_cli.errors import InputError
    from samara_cli.steps import velocity_step, write_artifact
    from samara_cli.velocity import VelocityParams

    check_output_path(output, [pose])
    changes = {"method": method}
    if savgol_window is not None:
        changes["savgol_window"] = savgol_window
    if savgol_order is not None:
        changes["savgol_order"] = savgol_order
    params = dataclasses.replace(VelocityParams(), **changes)
    try:
        params.validate()
    except InputError as e:
        raise click.BadParameter(e.message) from None
    table = load_table(pose)
    result = write_artifact(velocity_step(table, params, spin, pose), output, [pose])
    summary = result.summary
    emit_warnings(summary)
    print_summary("velocity", summary, as_json, output)

