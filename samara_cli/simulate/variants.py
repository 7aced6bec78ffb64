"""The real-world variants of a simulated flight's raw log (issue 13): host-clock stamps for any
writer, rigid-body pose logs in every rigid-body format (tracker frame rotated off the body
frame, origin off the CG, decoy bodies), an input log on its own clock. Each variant records
what was simulated in the truth document (``host_clock``, ``rigid_body``, ``input_clock``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.simulate.hostclock import HostClock, apply_host_clock
from samara_cli.simulate.truth import Flight


@dataclass(frozen=True)
class Variant:
    """What to do to the log.

    Attributes
    ----------
    host_clock : HostClock or None
        Stamp the frames as a host PC would (None: the tracker's own times).
    tracker_rotation_deg : (float, float, float)
        Rigid-body formats: the tracker frame relative to the body frame, rotations about body x,
        y, z (deg, x first).
    origin_to_cg_m : (float, float, float)
        Rigid-body formats: tracker origin -> CG in tracker axes, m.
    decoys : int
        Rigid-body formats: extra bodies in the file (``wand1``...).
    input_clock_offset_s : float
        The input log's clock reads this much more than the tracker's (added to its stamps), s.
    """

    host_clock: HostClock | None = None
    tracker_rotation_deg: tuple[float, float, float] = (3.0, -2.0, 20.0)
    origin_to_cg_m: tuple[float, float, float] = (0.012, -0.006, 0.004)
    decoys: int = 0
    input_clock_offset_s: float = 0.0


def rigid_body_vehicle_toml(name: str, q_tb: np.ndarray, c_t: np.ndarray) -> str:
    """A vehicle file with the ``[rigid_body]`` section of a simulated rigid-body log."""
    q = ", ".join(repr(float(v)) for v in q_tb)
    c = ", ".join(repr(float(v)) for v in c_t)
    return (f'[vehicle]\nname = "{name}"\nmass = 0.038\nspin = "auto"\n\n[rigid_body]\n'
            f"rotation = [{q}]  # tracker frame -> body frame\norigin_to_cg = [{c}]  # m, tracker frame\n")


def write_variant(flight: Flight, output: str | os.PathLike[str], fmt: str, variant: Variant, seed: int,
                  options: dict[str, Any] | None = None, vehicle_out: str | None = None) -> Flight:
    """Write ``flight``'s raw log as ``variant`` says; return the flight with its truth updated."""
    from samara_cli.simulate import writers as W

    truth = dict(flight.truth)
    ss = np.random.SeedSequence([seed, 0x40C])
    if fmt.startswith("rb-"):
        from samara_cli.atomic import write_text_atomic
        from samara_cli.simulate.rigid import (
            decoy,
            rigid_body_log,
            tracker_rotation,
            with_host_clock,
            write_rigid_body_log,
        )

        q_tb = tracker_rotation(variant.tracker_rotation_deg)
        c_t = np.asarray(variant.origin_to_cg_m, dtype=np.float64)
        rb = rigid_body_log(flight.frames, q_tb, c_t, rate_hz=flight.spec.rate_hz)
        if variant.host_clock is not None:
            rb, truth["host_clock"] = with_host_clock(rb, variant.host_clock, ss)
        bodies = [rb] + [decoy(rb, f"wand{k + 1}", 0.5 * (k + 1)) for k in range(variant.decoys)]
        write_rigid_body_log(bodies, output, fmt, rate_hz=flight.spec.rate_hz)
        vtoml = rigid_body_vehicle_toml(flight.vehicle.name, q_tb, c_t)
        truth["rigid_body"] = {"format": fmt, "name": rb.name, "rotation_tb": [float(v) for v in q_tb],
                               "tracker_rotation_deg": list(variant.tracker_rotation_deg),
                               "origin_to_cg_m": c_t.tolist(), "decoys": [b.name for b in bodies[1:]],
                               "vehicle_toml": vtoml}
        if vehicle_out:
            write_text_atomic(vehicle_out, vtoml)
    else:
        log = flight.log
        if variant.host_clock is not None:
            log, truth["host_clock"] = apply_host_clock(log, variant.host_clock, ss)
        W.write_marker_log(log, output, fmt, theta0=(flight.inputs_t_s, flight.theta0_rad), **(options or {}))
    inputs_t = flight.inputs_t_s
    if variant.input_clock_offset_s:
        inputs_t = inputs_t + variant.input_clock_offset_s
        truth["input_clock"] = {"offset_s": variant.input_clock_offset_s,
                                "input_delay_to_give_s": flight.spec.measurement.input_delay_s
                                - variant.input_clock_offset_s,
                                "note": "the input log's stamps = tracker time of application - input_delay_s "
                                        "+ offset_s: ingest with --input-delay (input_delay_s - offset_s)"}
    if not math.isfinite(float(inputs_t[0])):
        raise ValueError("input clock offset must be finite")
    return dataclasses.replace(flight, truth=truth, inputs_t_s=inputs_t)
