"""The sample flights of ``sample_logs/``: synthetic, with known truth, one per ingest format.

Regenerate with ``python -m samara_cli.simulate.samples sample_logs/`` (``make sample-logs``).
Output is deterministic: the same code gives the same bytes.

Each flight writes ``<name>.<ext>`` (the marker log), ``<name>.inputs.csv`` (θ0 as the flight
computer logged it, ``t,theta0_deg``) and ``<name>.truth.json``; the folder also gets
``vehicle.toml`` and ``README.md``.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field

from samara_cli.simulate.measure import Measurement
from samara_cli.simulate.truth import FlightSpec

TWO_PI = 2.0 * math.pi


def _trim_s(spin_hz: float, revs: float = 21.0) -> float:
    """Trim length giving at least ``revs`` complete revolutions, rounded up to 0.1 s."""
    return math.ceil(revs / spin_hz * 10.0 + 1e-9) / 10.0


@dataclass(frozen=True)
class Sample:
    name: str
    fmt: str
    ext: str
    spec: FlightSpec
    options: dict = field(default_factory=dict)
    description: str = ""


def _spec(spin_hz: float, **kw) -> FlightSpec:
    return FlightSpec(omega0_rad_s=TWO_PI * spin_hz, trim_s=_trim_s(spin_hz), **kw)


SAMPLES: tuple[Sample, ...] = (
    Sample("doublet_left_ccw", "motive", ".csv",
           _spec(8.0, turn="left", spin="ccw", input="doublet", amplitude_rad=math.radians(0.2), pulse_s=0.4,
                 manoeuvre_s=2.5, seed=1, measurement=Measurement(noise_m=2e-4, dropout_rate=0.002)),
           {"length_unit": "mm", "rigid_body_markers": True},
           "OptiTrack Motive CSV 1.23 (mm, y-up, CRLF, solved Rigid Body Marker columns to ignore); "
           "0.2 % random dropouts"),
    Sample("step_right_cw", "vicon", ".csv",
           _spec(6.0, turn="right", spin="cw", input="step", amplitude_rad=math.radians(0.04), manoeuvre_s=2.0,
                 climb_m_s=0.05, seed=2, measurement=Measurement(noise_m=2e-4, input_delay_s=0.02)),
           {"delimiter": ","},
           "Vicon Nexus CSV (mm, z-up, CRLF); climbing 5 cm/s; the θ0 log leads the applied θ0 by 20 ms"),
    Sample("multisine_dropouts", "c3d", ".c3d",
           _spec(10.0, turn="left", spin="ccw", input="multisine", amplitude_rad=math.radians(0.5), manoeuvre_s=6.0,
                 u0_m_s=1.0, r_turn_m=1.2, loop="stabilised", seed=3,
                 measurement=Measurement(noise_m=2e-4, dropout_rate=0.01, burst_rate_hz=0.3, burst_mean_s=0.05,
                                         swap_rate_hz=0.1, swap_mean_s=0.02)),
           {"analog_per_frame": 2},
           "C3D (float, mm, z-up) with θ0 as analog channel `theta0` (deg, 1000 Hz); stabilising LQR loop; "
           "1 % random dropouts, 50 ms burst dropouts, label swaps"),
    Sample("3211_right_ccw", "trc", ".trc",
           _spec(9.0, turn="right", spin="ccw", input="3211", amplitude_rad=math.radians(0.1), pulse_s=0.2,
                 manoeuvre_s=2.2, seed=4, measurement=Measurement(noise_m=2e-4, burst_rate_hz=0.2)),
           {},
           "OpenSim TRC (tab, mm, y-up); burst dropouts"),
    Sample("impulse_left_cw", "ros2", ".mcap",
           _spec(7.0, turn="left", spin="cw", input="impulse", amplitude_rad=math.radians(0.25), pulse_s=0.1,
                 manoeuvre_s=2.5, seed=5, measurement=Measurement(noise_m=2e-4, dropout_rate=0.002)),
           {},
           "ROS 2 mocap4r2_msgs/msg/Markers in MCAP (topic /markers, m, z-up, visible markers only)"),
)


def write_samples(folder: str) -> list[str]:
    """Write every sample flight, ``vehicle.toml`` and ``README.md`` into ``folder``; return the paths."""
    from samara_cli.atomic import write_text_atomic
    from samara_cli.simulate import writers as W
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

    os.makedirs(folder, exist_ok=True)
    written = []
    rows = []
    for s in SAMPLES:
        flight = simulate_flight(s.spec, DEFAULT_VEHICLE)
        log_path = os.path.join(folder, s.name + s.ext)
        inputs_path = os.path.join(folder, s.name + ".inputs.csv")
        truth_path = os.path.join(folder, s.name + ".truth.json")
        W.write_marker_log(flight.log, log_path, s.fmt, theta0=(flight.inputs_t_s, flight.theta0_rad), **s.options)
        W.write_inputs_csv(flight.inputs_t_s, flight.theta0_rad, inputs_path)
        W.write_truth_json(flight, truth_path)
        written += [log_path, inputs_path, truth_path]
        delay = s.spec.measurement.input_delay_s
        if delay:
            # extra `samara ingest` arguments for this flight, read by `make all` and `make smoke`
            args_path = os.path.join(folder, s.name + ".args")
            write_text_atomic(args_path, f"--input-delay {delay!r}\n")
            written.append(args_path)
        tr = flight.truth
        seg = tr["trim"]["segment"]
        sp = s.spec
        rows.append(f"| `{s.name}{s.ext}` | {s.fmt} | {sp.spin} | {sp.turn} | {sp.input} "
                    f"{math.degrees(sp.amplitude_rad):g}° ({sp.loop}) | {sp.omega0_rad_s / TWO_PI:g} | "
                    f"{sp.total_s:g} | {tr['n_revolutions']} | 0–{sp.trim_s:g} s (revs {seg['rev_first']}–"
                    f"{seg['rev_last']}) | {s.description} |")
    vpath = os.path.join(folder, "vehicle.toml")
    write_text_atomic(vpath, vehicle_toml(DEFAULT_VEHICLE))
    rpath = os.path.join(folder, "README.md")
    write_text_atomic(rpath, _README.format(rows="\n".join(rows)))
    return written + [vpath, rpath]


_README = """# Sample flights (synthetic)

**These logs are synthetic.** There are no public flight logs of a robotic samara, so every file
here was made by the project's simulator (`samara simulate`, module `samara_cli/simulate/`), with
the truth beside each log. Regenerate them with

    python -m samara_cli.simulate.samples sample_logs/      # or: make sample-logs

(deterministic: the same code gives the same bytes).

How they were made: a trimmed coordinated helical turn (1.2 m/s, 1.5 m radius unless stated,
β1s from the coordinated-turn relation), then a 2–6 s manoeuvre of the collective θ0 driving the
linear model of Eq. 25 with the note's Table 2 output-error A and B (open loop, or with a
stabilising LQR loop on the flight computer whose applied θ0 is logged). The turn radius follows
the lagged collective (r_turn = r0·θ0_trim/θ0 at constant speed); wing azimuth, flap
β = β0 + β1s sin ψ + β1c cos ψ and feathering give the wing's orientation, and the markers of
`vehicle.toml` are placed from it at 500 Hz with 0.2 mm Gaussian noise and the dropouts listed.
The model, conventions and per-revolution definitions are stated in each `*.truth.json`
(`turn_relation`, `definitions`).

Per flight: `<name>.<ext>` the marker log, `<name>.inputs.csv` θ0 as the flight computer logged it
(`t,theta0_deg`, its own clock: add `spec.measurement.input_delay_s` to align), `<name>.truth.json`
the truth (spec, A, B, trim, per-revolution true states and harmonics), and where the flight needs
them `<name>.args`: extra `samara ingest` arguments (here the input delay), which `make all` and
`make smoke` pass on.

| log | format | spin | turn | input | rev/s | s | revs | steady trim | notes |
|---|---|---|---|---|---|---|---|---|---|
{rows}

`vehicle.toml` is the marker model all flights use (spin = "auto": the flights spin both ways).
"""


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    folder = args[0] if args else "sample_logs"
    for p in write_samples(folder):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# -- the end-to-end Monte Carlo at realistic manoeuvre sizes (issue 14) ------------------------

#: 1 % of marker samples lost in bursts: per marker, 50 ms bursts at 0.2 /s (0.2 × 0.05 = 0.01)
BURST_1PCT = Measurement(noise_m=2e-4, burst_rate_hz=0.2, burst_mean_s=0.05)


def _realistic(name: str, spin_hz: float, input: str, amplitude_deg: float, manoeuvre_s: float,
               pulse_s: float | None, dropouts: bool) -> Sample:
    m = BURST_1PCT if dropouts else Measurement(noise_m=2e-4)
    spec = _spec(spin_hz, turn="left", spin="ccw", input=input, amplitude_rad=math.radians(amplitude_deg),
                 pulse_s=pulse_s, manoeuvre_s=manoeuvre_s, loop="stabilised", seed=1, measurement=m)
    what = f"{amplitude_deg:g}° {input}, stabilising loop logged, " + ("1 % burst dropouts" if dropouts
                                                                      else "marker noise only")
    return Sample(name + ("_dropouts" if dropouts else ""), "motive", ".csv", spec, {}, what)


#: Monte Carlo cases (not written as sample logs): 1–3° collective manoeuvres of a real flight
#: test with the logged stabilising LQR loop (``--loop stabilised``), each with marker noise only
#: and with 1 % burst dropouts. ``benchmarks/bench_e2e.py --cases realistic`` runs them.
REALISTIC: tuple[Sample, ...] = tuple(
    _realistic(name, hz, inp, amp, man, pulse, drop)
    for name, hz, inp, amp, man, pulse in (
        ("real_doublet_2deg", 8.0, "doublet", 2.0, 3.0, 0.5),
        ("real_3211_1.5deg", 9.0, "3211", 1.5, 3.0, 0.3),
        ("real_multisine_1deg", 10.0, "multisine", 1.0, 6.0, None),
        ("real_step_3deg", 7.0, "step", 3.0, 3.0, None),
    )
    for drop in (False, True))
