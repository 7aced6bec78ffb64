"""``samara pose MARKERS --vehicle V -o pose.parquet``: least-squares rigid fit per frame."""

from __future__ import annotations

import click

from samara_cli.commands._common import json_option, output_option


@click.command("pose")
@click.argument("markers", type=click.Path(dir_okay=False))
@click.option("--vehicle", required=True, type=click.Path(dir_okay=False), help="vehicle.toml (marker model, CG).")
@click.option("--residual-threshold-mm", type=float, default=None,
              help="Frames with an RMS marker residual above this are invalid, mm [default 2.0].")
@click.option("--max-gap-frames", type=int, default=None,
              help="Fill gaps of at most this many invalid frames (0: never) [default 3].")
@click.option("--swap-check-mm", type=float, default=None,
              help="Try permuted marker labels where the residual or a distance error exceeds this, mm [default 1.0].")
@click.option("--no-swap-repair", is_flag=True, help="Do not try to repair swapped marker labels.")
@click.option("--two-marker-max-gap-s", type=float, default=None,
              help="Solve frames with two markers when the full fits around them are at most this far apart, s "
                   "(0: never; docs/pose.md) [default 0.2].")
@output_option
@json_option
def cmd(markers, vehicle, residual_threshold_mm, max_gap_frames, swap_check_mm, no_swap_repair, two_marker_max_gap_s,
        output, as_json) -> None:
    """Fit the vehicle's marker model to every frame of MARKERS: CG position, orientation
    (quaternion body→inertial), residuals, swaps repaired, frames with two markers solved,
    short gaps filled."""
    import dataclasses
    from concurrent.futures import ThreadPoolExecutor

    from samara_cli.commands._common import check_output_path, emit_warnings, load_table, print_summary
    from samara_cli.errors import InputError
    from samara_cli.pose import PoseParams
    from samara_cli.steps import input_record, pose_step_begin, write_artifact_overlapped
    from samara_cli.vehicle import load_vehicle

    check_output_path(output, [markers, vehicle])
    changes = {k: v for k, v in (("residual_threshold_mm", residual_threshold_mm), ("max_gap_frames", max_gap_frames),
                                 ("swap_check_mm", swap_check_mm), ("two_marker_max_gap_s", two_marker_max_gap_s))
               if v is not None}
    if no_swap_repair:
        changes["repair_swaps"] = False
    params = dataclasses.replace(PoseParams(), **changes)
    try:
        params.validate()
    except InputError as e:
        raise click.BadParameter(e.message) from None
    veh = load_vehicle(vehicle)
    # the inputs' sha256 on a second thread while the markers are read and fitted; the pose
    # columns are written while the summary is computed (the same bytes as one after the other)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="samara-sha256") as pool:
        records = pool.submit(lambda: [input_record(markers), input_record(vehicle)])
        table = load_table(markers)
        columns, finish = pose_step_begin(table, veh, params, markers)
        del table
        result = write_artifact_overlapped(columns, finish, output, records.result)
    summary = result.summary
    emit_warnings(summary)
    print_summary("pose", summary, as_json, output)

