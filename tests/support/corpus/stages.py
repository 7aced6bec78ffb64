"""Bad-input corpus: the stage cases (pose, velocity, flap, trim, sysid) and damaged artifacts."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from samara_cli.artifacts import read_table, write_table
from samara_cli.simulate import writers as W
from samara_cli.table import Table
from samara_cli.vehicle import DEFAULT_VEHICLE, vehicle_toml

from support.corpus.common import OUT, OUT_JSON, Corpus, bytes_of
from support.corpus.ingest import _middle_of_chunk, _middle_of_column

# -- pose -----------------------------------------------------------------------------------------

def make_pose(c: Corpus, v: dict) -> None:
    markers = read_table(c.root.parent / v["markers"])
    n = markers.n_rows
    # all frames invalid: one marker of the three is never seen (two markers cannot give an orientation)
    cols = dict(markers.columns)
    for a in "xyz":
        cols[f"tip_te.{a}"] = np.full(n, np.nan)
    p = c.table("pose/markers_tip_te_never_seen.parquet", Table(cols, markers.units, markers.meta))
    c.case("pose/all_frames_invalid", "a markers table where tip_te is missing in every frame: no frame has a pose",
           ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p, "no frame could be fitted")
    cols = dict(markers.columns)
    cols = dict(markers.columns)
    for tip in ("tip_le", "tip_te"):           # the markers 30 % further from the root than the vehicle says
        for a in "xyz":
            cols[f"{tip}.{a}"] = cols[f"root.{a}"] + 1.3 * (cols[f"{tip}.{a}"] - cols[f"root.{a}"])
    p = c.table("pose/markers_wing_30pct_longer.parquet", Table(cols, markers.units, markers.meta).take(np.arange(100)))
    c.case("pose/all_frames_over_residual", "a markers table of a wing 30 % longer than the vehicle file's: every "
           "fit's RMS residual is above the threshold", ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p,
           "no frame could be fitted")

    base = vehicle_toml(DEFAULT_VEHICLE)
    m = v["markers"]

    def veh(name, what, text, phrase, rel=None):
        p = c.text(rel or f"pose/vehicle_{name}.toml", text)
        c.case(f"pose/vehicle_{name}", what, ["pose", m, "--vehicle", p, "-o", OUT], p, phrase)

    veh("missing_cg", "a vehicle file without its [cg] section", base.replace("[cg]\nposition", "[cgg]\nposition"),
        "key cg: missing")
    veh("missing_mass", "a vehicle file without vehicle.mass",
        "\n".join(ln for ln in base.splitlines() if not ln.startswith("mass")) + "\n", "key vehicle.mass: missing")
    veh("mass_string", "vehicle.mass is a string", base.replace("mass = 0.038", 'mass = "38 g"'),
        "must be a number")
    veh("marker_not_vector", "a marker position that is a number, not [x, y, z]",
        base.replace("root = [0.0, 0.0, 0.0]", "root = 0.0"), "must be a list of 3 numbers")
    lines = []
    for ln in base.splitlines():
        if ln.startswith(("root =", "tip_le =", "tip_te =", "position =")):
            k, val = ln.split("=", 1)
            nums = [float(x) * 1000.0 for x in val.split("#")[0].strip()[1:-1].split(",")]
            ln = f"{k}= [{', '.join(f'{x:g}' for x in nums)}]"
        lines.append(ln)
    veh("in_mm", "a vehicle file written in mm instead of m", "\n".join(lines) + "\n", "are these mm?")
    veh("not_toml", "a vehicle file that is not TOML (a JSON document)", json.dumps(DEFAULT_VEHICLE.to_dict()),
        "not valid TOML")
    veh("collinear", "a vehicle whose three markers lie on a line",
        base.replace("tip_te = [0.08, -0.02, 0.0]", "tip_te = [0.0425, 0.006, 0.0]"), "collinear")
    veh("marker_not_in_table", "a vehicle naming a marker 'nose' the markers table does not have",
        base.replace("tip_te =", "nose ="), "'nose.x'", rel="pose/vehicle_nose.toml")
    c.cases[-1]["file"] = m          # the markers table lacks the column: the error names it


# -- velocity and flap ----------------------------------------------------------------------------

def make_velocity_flap(c: Corpus, v: dict) -> None:
    pose = read_table(c.root.parent / v["pose"]).take(np.arange(120))   # edited copies: 120 frames are enough
    n = pose.n_rows
    cols = dict(pose.columns)
    cols["valid"] = np.zeros(n, bool)
    for k in ("x", "y", "z", "qw", "qx", "qy", "qz"):
        cols[k] = np.full(n, np.nan)
    p = c.table("velocity/pose_all_invalid.parquet", Table(cols, pose.units, pose.meta))
    c.case("velocity/pose_all_frames_invalid", "a pose table in which no frame is valid",
           ["velocity", p, "-o", OUT], p, "no run of 3 consecutive valid frames")
    p = c.table("velocity/pose_two_frames.parquet", pose.take(np.arange(2)))
    c.case("velocity/pose_two_frames", "a pose table of 2 frames: shorter than the difference stencil",
           ["velocity", p, "-o", OUT], p, "no run of 3 consecutive valid frames")
    cols = dict(pose.columns)
    t = np.array(cols["t"])
    t[100] = t[99]
    cols["t"] = t
    p = c.table("velocity/pose_repeated_time.parquet", Table(cols, pose.units, pose.meta))
    c.case("velocity/pose_time_repeated", "a pose table whose frame 100 has the time of frame 99",
           ["velocity", p, "-o", OUT], p, "frame 100: time is not increasing")

    kin = read_table(c.root.parent / v["kinematics"]).take(np.arange(150))
    rev_frames = int(round(500.0 / 8.0))
    p = c.table("flap/kinematics_under_one_rev.parquet", kin.take(np.arange(int(0.8 * rev_frames))))
    c.case("flap/shorter_than_one_revolution", "a kinematics table of 0.8 revolution (50 frames)",
           ["flap", p, "-o", OUT], p, "no complete revolution")
    cols = dict(kin.columns)
    cols["psi_w"] = np.full(kin.n_rows, 0.3)
    p = c.table("flap/kinematics_not_spinning.parquet", Table(cols, kin.units, kin.meta))
    c.case("flap/not_spinning", "a kinematics table whose wing azimuth never changes",
           ["flap", p, "-o", OUT], p, "no net rotation")


# -- trim and sysid -------------------------------------------------------------------------------

def make_trim_sysid(c: Corpus, v: dict) -> None:
    revs = read_table(c.root.parent / v["revolutions"])
    p = c.table("trim/revolutions_two.parquet", revs.take(np.arange(2)))
    c.case("trim/two_revolutions", "a revolutions table of 2 revolutions", ["trim", p, "-o", OUT], p,
           "only 2 revolutions")
    order = np.arange(revs.n_rows)
    order[[10, 11]] = order[[11, 10]]
    p = c.table("trim/revolutions_out_of_order.parquet", revs.take(order))
    c.case("trim/revolutions_out_of_order", "a revolutions table with two rows exchanged", ["trim", p, "-o", OUT], p,
           "not in time order")

    p = c.table("sysid/trim_no_steady_segment.parquet", read_table(v["unsteady_dir"] / "trim.parquet"))
    c.case("sysid/no_steady_segment", "the trim table of a flight with no steady segment (the doublet starts at "
           "once): every perturbation d_* is NaN", ["sysid", p, "-o", OUT_JSON], p, "no steady segment")
    p = c.table("sysid/trim_without_inputs_log.parquet", read_table(v["no_theta0_dir"] / "trim.parquet"))
    c.case("sysid/flight_without_theta0", "the trim table of a flight ingested without its θ0 log",
           ["sysid", p, "-o", OUT_JSON], p, "theta0")

    trim = read_table(c.root.parent / v["trim"])
    model = Path(c.path("valid/model.toml")).read_text(encoding="utf-8")
    mp = c.text("sysid/model_unknown_column.toml", model.replace('theta0 = "d_theta0"', 'theta0 = "d_collective"'))
    c.case("sysid/model_names_missing_column", "a model file mapping the input theta0 to a column 'd_collective' "
           "the trim table does not have", ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], v["trim"],
           "'d_collective'")
    mp = c.text("sysid/model_unknown_state.toml", model.replace('X_w = "w"', 'X_w = "v"'))
    c.case("sysid/model_term_not_a_state", "a model file whose term X_w names a regressor 'v' that is neither a "
           "state nor an input", ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], mp, "'v'")
    mp = c.text("sysid/model_not_toml.toml", model.replace("[equations.u]", "[equations.u"))
    c.case("sysid/model_not_toml", "a model file with an unclosed [table header", ["sysid", v["trim"], "--model", mp,
           "-o", OUT_JSON], mp, "not valid TOML")
    mp = c.text("sysid/model_empty_outputs.toml", model + "\n[outputs]\n")
    c.case("sysid/model_empty_outputs", "a model file with an empty [outputs] table (no output measured)",
           ["sysid", v["trim"], "--model", mp, "-o", OUT_JSON], mp, "outputs")

    cols = dict(trim.columns)
    d = np.array(cols["d_theta0"])
    cols["d_theta0"] = np.where(np.isfinite(d), 0.0, d)
    p = c.table("sysid/trim_theta0_constant.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/regressor_without_excitation", "a trim table whose input perturbation d_theta0 is exactly zero: "
           "a regressor with no excitation (singular regression)", ["sysid", p, "-o", OUT_JSON], p, "no excitation",
           subprocess=True)
    cols = dict(trim.columns)
    d = np.array(cols["d_beta1c"])
    cols["d_beta1c"] = np.where(np.isfinite(d), 0.0, d)
    p = c.table("sysid/trim_beta1c_constant.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/state_without_variation", "a trim table whose state perturbation d_beta1c is exactly zero "
           "(the output-error residual covariance is singular)", ["sysid", p, "-o", OUT_JSON], p, "beta1c")
    cols = dict(trim.columns)
    cols["d_w"] = 0.5 * np.asarray(cols["d_u"])
    p = c.table("sysid/trim_w_follows_u.parquet", Table(cols, trim.units, trim.meta))
    c.case("sysid/regressors_collinear", "a trim table in which d_w is exactly half of d_u: the regressors "
           "u and w of the u equation are linearly dependent", ["sysid", p, "-o", OUT_JSON], p, "linearly dependent")
    p = c.table("sysid/trim_unexcited_flight.parquet", read_table(v["unexcited_dir"] / "trim.parquet"))
    c.case("sysid/unexcited_flight", "the trim table of a flight whose θ0 never moves (d_theta0 is rounding noise, "
           "~1e-17 rad)", ["sysid", p, "-o", OUT_JSON], p, "excitation")


# -- artifacts ------------------------------------------------------------------------------------

def make_artifacts(c: Corpus, v: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pose = read_table(c.root.parent / v["pose"]).take(np.arange(60))    # 60 frames are enough to break
    with tempfile.TemporaryDirectory() as d:
        write_table(pose, os.path.join(d, "pose.parquet"))
        pose_bytes = Path(d, "pose.parquet").read_bytes()
        write_table(pose, os.path.join(d, "pose.mcap"))
        mc = Path(d, "pose.mcap").read_bytes()
    n = len(pose_bytes)
    # corrupt Parquet: the footer (schema and metadata, thrift) overwritten
    footer = int.from_bytes(pose_bytes[-8:-4], "little")
    bad = bytearray(pose_bytes)
    start = n - 8 - footer
    bad[start + 16:start + 80] = bytes((i * 53 + 7) % 256 for i in range(64))
    p = c.bytes("artifacts/pose_footer_garbled.parquet", bytes(bad))
    c.case("artifacts/corrupt_parquet_footer", "a pose Parquet whose footer is overwritten with noise",
           ["velocity", p, "-o", OUT], p, "not a readable Parquet")
    bad = bytearray(pose_bytes)
    bad[_middle_of_column(pose_bytes, 3)] ^= 0x10
    p = c.bytes("artifacts/pose_bit_flip.parquet", bytes(bad))
    c.case("artifacts/parquet_bit_flip", "a pose Parquet with one bit flipped in the data pages of column x (it "
           "would decompress to other numbers; the page CRC tells)", ["velocity", p, "-o", OUT], p,
           "not a readable Parquet")
    p = c.bytes("artifacts/pose_truncated.parquet", pose_bytes[: n // 2])
    c.case("artifacts/truncated_parquet", "a pose Parquet cut at half its length (copy interrupted)",
           ["velocity", p, "-o", OUT], p, "not a readable Parquet")
    p = c.bytes("artifacts/zeros.parquet", b"PAR1" + bytes(2000) + b"PAR1")
    c.case("artifacts/parquet_zeros", "a file with Parquet magic and 2000 zero bytes", ["flap", p, "-o", OUT], p,
           "not a readable Parquet")

    p = c.bytes("artifacts/pose_truncated.mcap", mc[: int(len(mc) * 0.7)])
    c.case("artifacts/truncated_mcap", "a pose MCAP cut at 70 % of its length", ["velocity", p, "-o", OUT], p,
           "corrupt or truncated MCAP", subprocess=True)
    bad = bytearray(mc)
    bad[len(mc) // 3: len(mc) // 3 + 200] = b"\x00" * 200
    p = c.bytes("artifacts/pose_garbled.mcap", bytes(bad))
    c.case("artifacts/garbled_mcap", "a pose MCAP with 200 bytes of a chunk zeroed", ["velocity", p, "-o", OUT], p,
           "MCAP")
    bad = bytearray(mc)
    bad[_middle_of_chunk(mc)] ^= 0x10
    p = c.bytes("artifacts/pose_bit_flip.mcap", bytes(bad))
    c.case("artifacts/mcap_bit_flip", "a pose MCAP with one bit flipped in its chunk (the chunk CRC tells)",
           ["velocity", p, "-o", OUT], p, "MCAP")

    # Parquet without the samara metadata (a table some other tool wrote): read with a warning
    # (DESIGN.md §3.1d, tests/test_own_tables.py); one without the pose columns is an error
    at = pa.table({k: pose[k] for k in pose.names})
    pq.write_table(at.drop(["qw", "qx", "qy", "qz"]), c.path("artifacts/pose_no_metadata.parquet"),
                   compression="zstd")
    p = c.rel("artifacts/pose_no_metadata.parquet")
    c.case("artifacts/parquet_without_metadata", "a Parquet without 'samara' metadata nor the quaternion columns",
           ["velocity", p, "-o", OUT], p, "no column 'qw'")
    at = at.replace_schema_metadata({b"samara": b"{not json"})
    pq.write_table(at, c.path("artifacts/pose_bad_metadata.parquet"), compression="zstd")
    p = c.rel("artifacts/pose_bad_metadata.parquet")
    c.case("artifacts/parquet_metadata_not_json", "a Parquet whose 'samara' metadata is not JSON",
           ["velocity", p, "-o", OUT], p, "not JSON")
    # a raw ROS 2 marker log given to a stage (an MCAP without samara metadata)
    p = c.bytes("artifacts/raw_markers.ros2.mcap", bytes_of(W.write_ros2_mcap, v["raw_log"], ".mcap"))
    c.case("artifacts/mcap_without_metadata", "a raw ROS 2 marker MCAP given to pose (not a samara artifact)",
           ["pose", p, "--vehicle", v["vehicle"], "-o", OUT], p, "not a samara artifact")
    c.case("artifacts/raw_log_to_stage", "a raw Vicon CSV given to pose", ["pose", v["raw"], "--vehicle",
           v["vehicle"], "-o", OUT], v["raw"], "not a samara artifact")
    # a table from the wrong stage
    wrong = [("pose", v["revolutions"], "revolutions", "pose reads a markers table", ["--vehicle", v["vehicle"]]),
             ("velocity", v["markers"], "markers", "velocity reads a pose table", []),
             ("velocity", v["kinematics"], "kinematics", "velocity reads a pose table", []),
             ("flap", v["trim"], "trim", "flap reads a kinematics table", []),
             ("trim", v["kinematics"], "kinematics", "trim reads a revolutions table", [])]
    for stage, src, kind, phrase, extra in wrong:
        c.case(f"artifacts/{kind}_table_to_{stage}", f"a {kind} table given to {stage}",
               [stage, src, *extra, "-o", OUT], src, phrase)
    c.case("artifacts/markers_table_to_sysid", "a markers table given to sysid", ["sysid", v["markers"], "-o",
           OUT_JSON], v["markers"], "no column")
