"""The per-revolution Ω of a wing that spins on a tilted cone, in a helical turn.

samara's simulator moves the span with a uniform *horizontal* azimuth ψ_w (DESIGN.md §4: Ω per
revolution is 2π over the time between two 2π crossings of ψ_w). A rigid body spinning at a
constant rate about a tip-path-plane normal tilted by b does not: on a cone of half-angle
90° − β0 about that normal the horizontal azimuth runs ahead and behind the in-plane angle by
about tan β0 · b at once per revolution and b²/4 at twice. Without a turn every crossing falls
at the same place on the cone and the periods are all equal. In a turn the tilt turns with the
heading, each crossing falls a turn angle further round the cone, and the periods wobble at the
turn frequency.

This measures it on ``tests/support/monocopter.py``'s steady helical turns
(``spin_reference="heading"``: the body's motion seen from the frame that turns with the heading
is one rotation repeated, so its true spin rate is constant), noiseless, through samara's
ingest, pose, velocity and flap stages. Per case:

- ``samara_sd``: the standard deviation of samara's per-revolution Ω (rad/s and % of Ω);
- ``exact_crossings_sd``: the same with the crossings timed exactly on the generator's
  analytic azimuth (20 kHz and interpolation): the geometry alone;
- ``exact_cone_sd``: those exact periods corrected with the cone's own azimuth offsets at the two
  crossings, Ω = (2π − s (d_end − d_start)) / T, d = ψ − α (the horizontal azimuth in the heading's
  frame minus the in-plane angle): what is left when the mechanism above is the whole story;
- ``samara_cone_sd``: samara's crossing times with the same correction: what samara's crossing
  timing (a local cubic over ±10 samples, ±95° of a 6.5 Hz spin at 250 Hz) adds;
- for scale, ``sim_noise_sd_rad_s``: the per-revolution Ω noise σ of the simulator's one-hour log,
  whose flight is the "sim condition" case (``samara simulate --duration 3600 --loop stabilised
  --input multisine --manoeuvre 6 --seed 7``: 0.014 rad/s by ``trim_steady.noise_scale``; the
  sample logs' are 0.029–0.033 rad/s), a constant here.

Writes ``benchmarks/results_cone_omega.json`` (stamped with the package source hash: ``make
bench-check``). Run: ``python benchmarks/bench_cone_omega.py``
(about 10 s) or ``make bench-cone``.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))          # the independent generator lives with the tests' support
sys.path.insert(0, str(HERE))

from bench_e2e import code_state  # noqa: E402

from support import monocopter as mc  # noqa: E402

OUT = HERE / "results_cone_omega.json"
#: the simulator's one-hour log (0.1 rad of heading a revolution, 8 rev/s): its Ω noise σ, rad/s
SIM_NOISE_SD = 0.014

CASES = {
    "wide turn (3 m, 8 Hz)": dict(R=3.0, spin_hz=8.0),
    "sim condition (1.44 m, 8 Hz: 0.1 rad a revolution)": dict(R=1.44, spin_hz=8.0),
    "tight turn (0.5 m, 6.5 Hz)": dict(R=0.5, spin_hz=6.5),
    "tight turn, cw spin, right turn": dict(R=0.5, spin_hz=6.5, spin=-1, turn=-1),
}


def cone_offset(psi: np.ndarray, beta0: float, n: np.ndarray) -> np.ndarray:
    """d = ψ − α on the cone of half-angle 90° − β0 about the unit normal ``n`` (heading frame):
    ψ the span's horizontal azimuth, α its angle in the plane normal to ``n`` from the heading's x
    axis projected on it (inverted on a fine grid of α)."""
    x = np.array([1.0, 0.0, 0.0])
    e1 = x - (n @ x) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a = np.linspace(-math.pi, math.pi, 400_001)
    e = math.cos(beta0) * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2) + math.sin(beta0) * n
    az = np.unwrap(np.arctan2(e[:, 1], e[:, 0]))
    p = az[0] + np.mod(psi - az[0], 2 * math.pi)     # into [az0, az0 + 2π), where az is one turn
    return np.angle(np.exp(1j * (psi - np.interp(p, az, a))))


def tip_path_normal(m: mc.Monocopter) -> np.ndarray:
    """The generator's tip-path-plane normal in the heading's frame (x forward, y left, z up)."""
    n = np.array([math.sin(m.tilt_fwd), m.turn * math.sin(m.bank), math.cos(m.bank) * math.cos(m.tilt_fwd)])
    return n / np.linalg.norm(n)


def corrected(m: mc.Monocopter, t_cross: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Ω from consecutive crossing times of the span azimuth 2π·level, corrected on the cone."""
    heading = m.polar0 + m.psi_dot * t_cross + m.turn * math.pi / 2
    d = cone_offset(2 * math.pi * level - heading, m.beta0, tip_path_normal(m))
    return (2 * math.pi - m.spin * np.diff(d)) / np.diff(t_cross)


def exact_crossings(m: mc.Monocopter, rate_hz: float = 20_000.0) -> tuple[np.ndarray, np.ndarray]:
    """Crossing times of s·ψ_w = 2πk from the generator sampled at ``rate_hz`` (linear interpolation)."""
    fine = mc.fly(m, np.arange(int(m.duration_s * rate_hz)) / rate_hz)
    phi = m.spin * mc.span_azimuth(fine.R_wb)
    k = np.floor(phi / (2 * math.pi))
    i = np.flatnonzero(np.diff(k) != 0)
    t = fine.t[i] + (2 * math.pi * k[i + 1] - phi[i]) / (phi[i + 1] - phi[i]) * (fine.t[i + 1] - fine.t[i])
    return t, k[i + 1]


def samara_revolutions(m: mc.Monocopter, folder: Path) -> dict[str, np.ndarray]:
    """The revolutions table of samara's stages on the generator's noiseless pose log."""
    from samara_cli.pipeline import FlightOptions, run_flight

    track = mc.fly(m)
    mc.write_plain_csv(str(folder / "log.csv"), track.t, track.origin, mc.wxyz(track.R_wt))
    (folder / "v.toml").write_text(mc.vehicle_toml(m))
    res = run_flight(folder / "log.csv", folder / "v.toml", None, folder / "run", FlightOptions(sysid=None))
    flap = res.tables["flap"]
    return {k: np.asarray(flap[k], float) for k in ("t_start", "t_end", "omega")}


def measure(name: str, spec: dict, folder: Path) -> dict:
    m = mc.Monocopter(duration_s=30.0, spin_reference="heading", **spec)
    revs = samara_revolutions(m, folder)
    inner = slice(3, -3)
    om = revs["omega"][inner]
    t_ex, lev = exact_crossings(m)
    # samara's crossing times, with the crossing levels of the exact ones nearest them
    ts = np.append(revs["t_start"], revs["t_end"][-1])
    near = np.abs(ts[:, None] - t_ex[None, :]).argmin(1)
    sam_cone = corrected(m, ts, lev[near])[inner]
    ex = 2 * math.pi / np.diff(t_ex)[2:-2]
    ex_cone = corrected(m, t_ex, lev)[2:-2]
    turn_angle = abs(m.psi_dot) / m.spin_hz

    def sd(x: np.ndarray) -> dict:
        return {"rad_s": float(np.std(x)), "percent": float(100 * np.std(x) / m.omega)}

    return {
        "case": name, "R_m": m.R, "spin_hz": m.spin_hz, "spin": m.spin, "turn": m.turn,
        "turn_angle_rad": turn_angle, "bank_deg": math.degrees(m.bank), "beta0_deg": math.degrees(m.beta0),
        "revolutions": int(om.size),
        "samara_sd": sd(om), "samara_mean_minus_spin_rad_s": float(np.mean(om) - m.omega),
        "exact_crossings_sd": sd(ex), "exact_cone_sd": sd(ex_cone), "samara_cone_sd": sd(sam_cone),
        "rough_amplitude_rad_s": (math.tan(m.beta0) * m.bank + m.bank ** 2 / 2) * turn_angle / (2 * math.pi) * m.omega,
    }


def main() -> int:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, spec) in enumerate(CASES.items()):
            folder = Path(tmp) / str(i)
            folder.mkdir()
            rows.append(measure(name, spec, folder))
    doc = {"code": code_state(), "what": __doc__.split("\n\n")[0], "sim_noise_sd_rad_s": SIM_NOISE_SD, "cases": rows}
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{'case':52s} {'samara sd':>18s} {'exact crossings':>16s} {'exact, on cone':>15s} {'samara, on cone':>16s}")
    for r in rows:
        print(f"{r['case']:52s} {r['samara_sd']['rad_s']:9.5f} ({r['samara_sd']['percent']:.3f} %)"
              f" {r['exact_crossings_sd']['rad_s']:16.5f} {r['exact_cone_sd']['rad_s']:15.2e}"
              f" {r['samara_cone_sd']['rad_s']:16.5f}")
    print(f"(the simulator's one-hour log: Ω noise σ = {SIM_NOISE_SD} rad/s)  → {OUT.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
