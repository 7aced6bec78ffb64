"""Generate the bad-input corpus of issue 9: inputs that go wrong in practice, for every stage.

Usage::

    python -m support.corpus.make [DEST]      # with PYTHONPATH=.:tests; default DEST: tests/bad_inputs

writes ``DEST/corpus/`` (the files) and ``DEST/manifest.json`` (one entry per case). The files are
generated once and kept in the repository; ``tests/test_bad_inputs.py`` runs every case and also
regenerates the corpus into a temporary folder to check that this script still gives the same
manifest and the same file list. Output is deterministic (simulator seeds, no wall-clock time).

Every case is one ``samara`` command line (paths relative to DEST) that must end with exit status 1
and exactly one stderr line ``samara: error: FILE: ...`` naming ``file`` and containing ``phrase``,
no traceback, nothing on stdout and no file left behind. Manifest entry::

    {"name": "ingest/empty_trc", "stage": "ingest", "what": "an empty TRC file (0 bytes)",
     "argv": ["ingest", "corpus/ingest/empty.trc", "-o", "out.parquet"],
     "file": "corpus/ingest/empty.trc", "phrase": "empty",
     "subprocess": false,           # true: run only as a child process (a C library could crash)
     "known_failure": null}         # or "owner: what is wrong" (code this corpus may not fix)

How the inputs are made: raw logs of a few hundred frames come from the simulator
(:mod:`samara_cli.simulate`) through its writers, then edited as text or bytes (one defect
each); stage artifacts come from running the real stage commands on simulated flights
(``valid/``), then edited as tables (one defect each). Total size is kept well under 1 MB.
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
from pathlib import Path

from samara_cli.simulate import writers as W
from samara_cli.simulate.truth import simulate_flight
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

from support.corpus.common import RAW_FRAMES, SHORT_S, Corpus, cli, model_toml, spec
from support.corpus.ingest import make_ingest
from support.corpus.stages import make_artifacts, make_pose, make_trim_sysid, make_velocity_flap

#: where the corpus is kept: tests/bad_inputs/
BAD_INPUTS = Path(__file__).resolve().parents[2] / "bad_inputs"


# -- valid inputs (the bases) ---------------------------------------------------------------------

def make_valid(c: Corpus, work: Path) -> dict:
    """Valid files the cases start from (also the fuzzing bases of tests/test_artifacts_fuzz.py)."""
    v = {}
    v["vehicle"] = c.text("valid/vehicle.toml", vehicle_toml(DEFAULT_VEHICLE))
    v["model"] = c.text("valid/model.toml", model_toml())
    shutil.copy(c.path("valid/vehicle.toml"), work / "vehicle.toml")

    # raw log of RAW_FRAMES frames (Vicon CSV) with its θ0 log
    raw = simulate_flight(spec(duration_s=RAW_FRAMES / 500.0, trim_s=1.0, seed=11), DEFAULT_VEHICLE)
    v["raw_log"] = raw.log
    W.write_vicon_csv(raw.log, c.path("valid/flight.vicon.csv"))
    W.write_inputs_csv(raw.inputs_t_s, raw.theta0_rad, c.path("valid/flight.inputs.csv"))
    v["raw"], v["raw_inputs"] = c.rel("valid/flight.vicon.csv"), c.rel("valid/flight.inputs.csv")
    v["raw_theta0"] = (raw.inputs_t_s, raw.theta0_rad)

    # the short flight through ingest, pose, velocity: markers / pose / kinematics bases
    short = simulate_flight(spec(duration_s=SHORT_S, trim_s=1.0, seed=12), DEFAULT_VEHICLE)
    W.write_plain_csv(short.log, work / "short.csv")
    W.write_inputs_csv(short.inputs_t_s, short.theta0_rad, work / "short.inputs.csv")
    cli("ingest", "short.csv", "--inputs", "short.inputs.csv", "--vehicle", "vehicle.toml", "-o", "markers.parquet",
        cwd=work)
    cli("pose", "markers.parquet", "--vehicle", "vehicle.toml", "-o", "pose.parquet", cwd=work)
    cli("velocity", "pose.parquet", "-o", "kinematics.parquet", cwd=work)
    for stage in ("markers", "pose", "kinematics"):
        shutil.copy(work / f"{stage}.parquet", c.path(f"valid/{stage}.parquet"))
        v[stage] = c.rel(f"valid/{stage}.parquet")

    # a 5 s flight (steady trim, then a doublet) through to trim: revolutions / trim bases
    flights = {
        "flight": spec(trim_s=2.7, manoeuvre_s=2.5, input="doublet", amplitude_rad=math.radians(0.2), seed=13),
        # the doublet starts at once: the open-loop model never settles, no steady segment
        "unsteady": spec(trim_s=0.0, manoeuvre_s=3.0, input="doublet", amplitude_rad=math.radians(0.3), seed=14),
        # no manoeuvre at all: θ0 never moves
        "unexcited": spec(trim_s=2.7, manoeuvre_s=2.5, input="doublet", amplitude_rad=0.0, seed=15),
    }
    for name, sp in flights.items():
        f = simulate_flight(sp, DEFAULT_VEHICLE)
        W.write_plain_csv(f.log, work / f"{name}.csv")
        W.write_inputs_csv(f.inputs_t_s, f.theta0_rad, work / f"{name}.inputs.csv")
        runs = [(name, ["--inputs", f"{name}.inputs.csv"])]
        if name == "flight":
            runs.append(("no_theta0", []))     # the same flight ingested without its θ0 log
        for tag, extra in runs:
            (work / tag).mkdir()
            cli("ingest", f"{name}.csv", "--vehicle", "vehicle.toml", *extra, "-o", f"{tag}/markers.parquet", cwd=work)
            cli("pose", f"{tag}/markers.parquet", "--vehicle", "vehicle.toml", "-o", f"{tag}/pose.parquet", cwd=work)
            cli("velocity", f"{tag}/pose.parquet", "-o", f"{tag}/kinematics.parquet", cwd=work)
            cli("flap", f"{tag}/kinematics.parquet", "-o", f"{tag}/revolutions.parquet", cwd=work)
            cli("trim", f"{tag}/revolutions.parquet", "-o", f"{tag}/trim.parquet", cwd=work)
            v[f"{tag}_dir"] = work / tag
    for stage in ("revolutions", "trim"):
        shutil.copy(work / "flight" / f"{stage}.parquet", c.path(f"valid/{stage}.parquet"))
        v[stage] = c.rel(f"valid/{stage}.parquet")
    return v


def make(dest: Path) -> Corpus:
    dest = Path(dest)
    c = Corpus(dest)
    if c.root.exists():
        shutil.rmtree(c.root)
    c.root.mkdir(parents=True)
    with tempfile.TemporaryDirectory(prefix="samara-corpus-") as work:
        v = make_valid(c, Path(work))
        make_ingest(c, v)
        make_pose(c, v)
        make_velocity_flap(c, v)
        make_trim_sysid(c, v)
        make_artifacts(c, v)
    c.write_manifest()
    return c


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else BAD_INPUTS
    corpus = make(out)
    size = sum(p.stat().st_size for p in corpus.root.rglob("*") if p.is_file())
    print(f"{len(corpus.cases)} cases, {size / 1024:.0f} KiB in {corpus.root}")
