"""Two-marker frames on dropout flights (issue 14): revolutions flap keeps with and without
them, the β, ψ_w and CG errors of the two-marker frames against the simulator's truth per marker
pair, and the revolution-level errors (flap's β0, β1c, β1s) of the revolutions that contain
two-marker frames against those of the other revolutions.

Flights: the four ``*_dropouts`` cases of :data:`samara_cli.simulate.samples.REALISTIC` (1–3°
doublet, 3-2-1-1, multisine and step, stabilising loop, 0.2 mm noise and 1 % burst dropouts:
:data:`~samara_cli.simulate.samples.BURST_1PCT`) with the noise seeds the Monte Carlo gives them
(:func:`samara_cli.simulate.montecarlo.flight_seed`), and the five sample flights of
:data:`~samara_cli.simulate.samples.SAMPLES` (both spin senses, both turns, 6–10 rev/s) with
their measurement replaced by ``BURST_1PCT`` (seeds ``77000 + 100 i + k``), pushed through
ingest, pose, velocity and flap in process with the CLI's defaults.

Settings: ``off`` (``two_marker_max_gap_s = 0``: two-marker frames left invalid), ``bracket``
(every gap bridged between its two bracketing full fits only: the hidden marker's angle linear
in time, the CG cubic Hermite: the method before the window fit) and ``window`` (the default:
gaps longer than a tenth of a revolution fitted on the full fits within a revolution around
them, :mod:`samara_cli.posewindow`). The fraction kept is flap's revolutions over the complete
revolutions flown (the truth's count). Revolution errors: against the truth (``beta0``,
``beta1c``, ``beta1s``: the time averages over the revolution of the model's flap harmonics,
which is what flap estimates -- its harmonics are corrected for their change within the
revolution, :mod:`samara_cli.harmonics`; not ``eq11_*``, the plain least squares of the true β
over the revolution, which differs from the means by 5-12 mrad where θ0 moves within the
revolution), and against the same flight measured without bursts (same noise realisation: the
bridging alone), per group: ``normal`` (no two-marker frame), ``angle`` (two-marker frames of
root pairs only), ``cg`` (some of the tip pair).

Run: ``python benchmarks/bench_pose_dropouts.py [--flights 15] [--sample-flights 4] [-o results.json]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _span(q):
    import numpy as np

    qw, qx, qy, qz = q
    return np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)])


HARMONICS = ("beta0", "beta1c", "beta1s")


def _flap(fl, sample, params, bridge=None):
    """(pose table, revolutions table) of a simulated flight; ``bridge``: keyword overrides of
    :func:`samara_cli.posepair.solve_two_marker_frames` (the ``bracket`` setting)."""
    import functools

    import numpy as np

    import samara_cli.pose as pose_mod
    from samara_cli.flap import FlapParams, revolutions_table
    from samara_cli.posepair import solve_two_marker_frames
    from samara_cli.simulate.montecarlo import markers_from_flight
    from samara_cli.vehicle import DEFAULT_VEHICLE as V
    from samara_cli.velocity import VelocityParams, velocity_stage

    saved = pose_mod.solve_two_marker_frames
    if bridge:
        pose_mod.solve_two_marker_frames = functools.partial(solve_two_marker_frames, **bridge)
    try:
        with np.errstate(all="ignore"):
            m = markers_from_flight(fl, V, sample.spec.measurement.input_delay_s)
            p = pose_mod.pose_stage(m, V, params)
            kin = velocity_stage(p, VelocityParams(), expected_spin="auto")
            return p, revolutions_table(kin, FlapParams())
    finally:
        pose_mod.solve_two_marker_frames = saved


def _nearest(ref, ts, period):
    import numpy as np

    ref = np.asarray(ref)
    if ref.size == 0:
        return np.zeros(ts.size, np.int64), np.zeros(ts.size, bool)
    k = np.argmin(np.abs(ref[None, :] - ts[:, None]), axis=1)
    return k, np.abs(ref[k] - ts) < 0.2 * period


def _revolution_rows(fl, p, rv, rv_nodrop):
    """Per kept revolution: error vs truth (3,), vs the no-burst flight (3,), group."""
    import numpy as np

    tr = fl.revolutions
    ts = np.asarray(rv["t_start"])
    k, ok = _nearest(tr["t_start"], ts, np.median(tr["period"]))
    err = np.column_stack([np.asarray(rv[h]) - tr[h][k] for h in HARMONICS])   # the revolution means
    j, ok0 = _nearest(rv_nodrop["t_start"], ts, np.median(tr["period"]))
    d0 = np.column_stack([np.asarray(rv[h]) - np.asarray(rv_nodrop[h])[j] for h in HARMONICS])
    d0[~ok0] = np.nan
    t = np.asarray(p["t"])
    two = np.asarray(p["two_marker"])
    root_seen = np.isfinite(fl.log.xyz_m[:, 0, 0])
    a, b = np.searchsorted(t, ts), np.searchsorted(t, np.asarray(rv["t_end"]))

    def count(mask):
        c = np.concatenate([[0], np.cumsum(mask)])
        return c[b] - c[a]

    n_angle, n_cg = count(two & root_seen), count(two & ~root_seen)
    group = np.where(n_cg > 0, "cg", np.where(n_angle > 0, "angle", "normal"))
    return err[ok], d0[ok], group[ok]


def run(flights_per_case: int = 15, sample_flights: int = 4) -> dict:
    """The measurement (see the module docstring); a JSON-ready dict."""
    import math

    import numpy as np

    from samara_cli.pose import PoseParams
    from samara_cli.posequality import marker_pairs
    from samara_cli.simulate.montecarlo import flight_seed
    from samara_cli.simulate.samples import BURST_1PCT, REALISTIC, SAMPLES
    from samara_cli.simulate.truth import simulate_flight
    from samara_cli.vehicle import DEFAULT_VEHICLE as V

    everything = [*SAMPLES, *REALISTIC]
    flights = [(s, flight_seed(everything.index(s), k)) for s in REALISTIC if s.name.endswith("_dropouts")
               for k in range(flights_per_case)]
    for i, s in enumerate(SAMPLES):
        m = dataclasses.replace(BURST_1PCT, input_delay_s=s.spec.measurement.input_delay_s)
        bursty = dataclasses.replace(s, spec=dataclasses.replace(s.spec, measurement=m))
        flights += [(bursty, 77000 + 100 * i + k) for k in range(sample_flights)]
    settings = {"off": (PoseParams(two_marker_max_gap_s=0.0), None),
                "bracket": (PoseParams(), {"short_gap_revs": math.inf}),
                "window": (PoseParams(), None)}
    frac: dict[str, list[float]] = {k: [] for k in settings}
    rev: dict[str, list] = {k: [] for k in settings}
    errs: dict[str, dict[str, list]] = {}
    per_flight = []
    t0, c0 = time.perf_counter(), time.process_time()
    for s, seed in flights:
        fl = simulate_flight(dataclasses.replace(s.spec, seed=seed), V)
        quiet = dataclasses.replace(s.spec, seed=seed, measurement=dataclasses.replace(s.spec.measurement,
                                                                                        burst_rate_hz=0.0))
        _, rv0 = _flap(simulate_flight(quiet, V), s, PoseParams())
        n_rev = int(fl.truth["n_revolutions"])
        row: dict = {"case": s.name, "seed": seed, "revolutions": n_rev}
        for key, (params, bridge) in settings.items():
            p, rv = _flap(fl, s, params, bridge)
            frac[key].append(rv.n_rows / n_rev)
            row[key] = rv.n_rows
            rev[key].append(_revolution_rows(fl, p, rv, rv0))
        row["two_marker"] = p.summary["two_marker"]
        per_flight.append(row)
        two = np.asarray(p["two_marker"])
        es = _span([np.asarray(p[c]) for c in ("qw", "qx", "qy", "qz")])
        et = _span([np.asarray(fl.frames[c]) for c in ("qw", "qx", "qy", "qz")])
        db = np.degrees(np.arcsin(np.clip(es[2], -1, 1)) - np.arcsin(np.clip(et[2], -1, 1)))
        dpsi = np.degrees(np.angle(np.exp(1j * (np.arctan2(es[1], es[0]) - np.arctan2(et[1], et[0])))))
        dcg = np.sqrt(sum((np.asarray(p[c]) - fl.frames[c]) ** 2 for c in "xyz")) * 1e3
        vis = np.isfinite(fl.log.xyz_m[:, :, 0])
        groups = {"full fits": np.asarray(p["valid"]) & ~two & ~np.asarray(p["filled"]), "two-marker": two}
        for i, j in marker_pairs(3):
            groups[f"{V.marker_names[i]}-{V.marker_names[j]}"] = two & vis[:, i] & vis[:, j]
        for name, mask in groups.items():
            e = errs.setdefault(name, {"beta": [], "psi": [], "cg": []})
            e["beta"].append(db[mask])
            e["psi"].append(dpsi[mask])
            e["cg"].append(dcg[mask])

    def stats(x) -> dict:
        x = np.abs(np.concatenate(x))
        if x.size == 0:
            return {"n": 0}
        return {"n": int(x.size), "rms": float(np.sqrt(np.mean(x ** 2))), "p99": float(np.percentile(x, 99)),
                "max": float(x.max())}

    def revolution_stats(rows) -> dict:
        err = np.concatenate([r[0] for r in rows])
        d0 = np.concatenate([r[1] for r in rows])
        grp = np.concatenate([r[2] for r in rows])
        out: dict = {}
        for g in ("normal", "angle", "cg"):
            m = grp == g
            if not m.any():
                out[g] = {"revolutions": 0}
                continue
            out[g] = {"revolutions": int(m.sum()),
                      "truth_rms_rad": dict(zip(HARMONICS, np.sqrt(np.mean(err[m] ** 2, axis=0)).tolist(), strict=True)),
                      "truth_max_rad": dict(zip(HARMONICS, np.abs(err[m]).max(axis=0).tolist(), strict=True)),
                      "vs_no_bursts_rms_rad": dict(zip(HARMONICS, np.sqrt(np.nanmean(d0[m] ** 2, axis=0)).tolist(),
                                                       strict=True))}
        for g in ("angle", "cg"):
            if out[g]["revolutions"]:
                out[g]["truth_rms_over_normal"] = {h: out[g]["truth_rms_rad"][h] / out["normal"]["truth_rms_rad"][h]
                                                   for h in HARMONICS}
        return out

    out = {
        "flights": len(per_flight),
        "revolutions_kept_fraction": {k: {"mean": float(np.mean(v)), "min": float(np.min(v)),
                                          "below_90pct": int(np.sum(np.asarray(v) < 0.9))} for k, v in frac.items()},
        "revolution_errors": {k: revolution_stats(v) for k, v in rev.items() if k != "off"},
        "errors": {name: {"beta_deg": stats(e["beta"]), "psi_w_deg": stats(e["psi"]), "cg_mm": stats(e["cg"])}
                   for name, e in errs.items()},
        "per_flight": per_flight,
        "wall_s": round(time.perf_counter() - t0, 1),
        "cpu_s": round(time.process_time() - c0, 1),
    }
    try:
        out["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    try:
        from bench_e2e import source_hash  # the same staleness stamp as the e2e results

        out["samara_cli_sha256"] = source_hash()
    except ImportError:
        pass
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=15, help="flights per dropout case (4 cases)")
    ap.add_argument("--sample-flights", type=int, default=4, help="flights per sample flight (5) with 1 %% bursts")
    ap.add_argument("-o", "--output", help="write the JSON here")
    a = ap.parse_args(argv)
    res = run(a.flights, a.sample_flights)
    text = json.dumps(res, indent=1)
    if a.output:
        Path(a.output).write_text(text + "\n", encoding="utf-8")
    brief = {k: res[k] for k in ("flights", "revolutions_kept_fraction", "revolution_errors", "wall_s", "cpu_s")}
    print(json.dumps(brief, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
