"""`samara export`: the MCAP reads back with the mcap library; every channel is a Foxglove
well-known schema whose messages validate against the schema shipped, or a jsonschema its messages
validate against; counts and time ranges match the artifacts after the documented downsampling."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from samara_cli.artifacts import foxglove as fx
from samara_cli.report.export import ExportParameters, scene_stride, write_export
from samara_cli.runfolder import load_run
from samara_cli.table import canonical_json

from support.synthetic_run import CG_BODY, MARKERS_BODY, make_run


def strict_loads(b: bytes):
    def bad(c):
        raise ValueError(f"non-JSON constant {c}")
    return json.loads(b, parse_constant=bad)


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs: dict[str, list] = {}
        order = []
        schemas = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msgs.setdefault(channel.topic, []).append((message.log_time, message.data))
            order.append(message.log_time)
            schemas[channel.topic] = (schema, channel)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, msgs, schemas, meta, order


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("exp")
    make_run(folder, seconds=6.0, noise=0.0)
    run = load_run(folder)
    out = folder / "flight.mcap"
    summary = write_export(run, out)
    return run, out, summary, read_all(out)


def test_every_channel_validates(exported):
    _run, _out, _summary, (_s, msgs, schemas, _m, _o) = exported
    assert len(msgs) == 11
    for topic, (schema, channel) in schemas.items():
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        sch = json.loads(schema.data)
        if schema.name.startswith("foxglove."):
            assert sch == fx.SCHEMAS[schema.name], topic          # the schema shipped, unchanged
        else:
            assert schema.name.startswith("samara.")
        cls = jsonschema.validators.validator_for(sch)
        cls.check_schema(sch)
        v = cls(sch)
        for _t, data in msgs[topic]:
            v.validate(strict_loads(data))


def test_channels_and_counts_match_the_artifacts(exported):
    run, _out, summary, (s, msgs, schemas, _m, order) = exported
    names = {t: schemas[t][0].name for t in schemas}
    assert names["/tf"] == "foxglove.FrameTransform" and names["/samara/cg_pose"] == "foxglove.PoseInFrame"
    assert names["/samara/markers_3d"] == names["/samara/scene"] == "foxglove.SceneUpdate"
    for stage in ("markers", "pose", "kinematics", "revolutions", "trim"):
        t = run.get(stage)
        m = msgs[f"/samara/{stage}"]
        assert len(m) == t.n_rows
        ns = np.round(np.asarray(t["t"]) * 1e9).astype(np.int64)
        assert [x[0] for x in m] == ns.tolist()                  # every row, in the log's time base
    pose = run.get("pose")
    t = np.asarray(pose["t"])
    k = math.ceil(500.0 / 60.0)
    assert scene_stride(t, 60.0) == k == 9
    rows = np.arange(0, pose.n_rows, k)
    assert len(msgs["/samara/markers_3d"]) == len(rows)
    assert [x[0] for x in msgs["/samara/markers_3d"]] == np.round(t[rows] * 1e9).astype(np.int64).tolist()
    finite = np.isfinite(np.asarray(pose["qw"])[rows])
    assert len(msgs["/tf"]) == len(msgs["/samara/cg_pose"]) == finite.sum()
    rates = 1e9 / np.diff([x[0] for x in msgs["/tf"]])
    assert rates.max() <= 60.0 + 1e-9
    assert len(msgs["/samara/scene"]) == 1 and msgs["/samara/scene"][0][0] == 0
    assert order == sorted(order)                                 # merged in log-time order
    for topic, info in summary.items():
        assert s.statistics.channel_message_counts[[c for c, ch in s.channels.items() if ch.topic == topic][0]] \
            == info["messages"] == len(msgs[topic])
        assert (info["first_ns"], info["last_ns"]) == (msgs[topic][0][0], msgs[topic][-1][0])


def test_signal_values_round_trip(exported):
    run, _out, _summary, (_s, msgs, _sc, _m, _o) = exported
    trim = run.get("trim")
    rows = [strict_loads(d) for _, d in msgs["/samara/trim"]]
    for name in trim.names:
        col = np.asarray(trim[name])
        got = np.array([np.nan if r[name] is None else r[name] for r in rows], dtype=col.dtype
                       if col.dtype.kind != "f" else float)
        np.testing.assert_array_equal(got, col)                   # exact (repr), NaN -> null
    markers = run.get("markers")
    first = strict_loads(msgs["/samara/markers"][5][1])
    assert first["root"]["x"] == markers["root.x"][5]             # dotted names nested for plot paths
    assert set(first) == {"t", "frame", "segment", "root", "tip_le", "tip_te", "theta0"}


def test_model_channels(exported):
    run, _out, _summary, (_s, msgs, schemas, _m, _o) = exported
    from samara_cli.report.figures_model import fit_series

    fs = fit_series(run)
    for method, meas, mod in (("output_error", fs.x, fs.x_model), ("equation_error", fs.xdot, fs.xdot_model)):
        m = [strict_loads(d) for _, d in msgs[f"/samara/model/{method}"]]
        assert len(m) == len(fs.t)
        for j, s in enumerate(fs.states):
            got = np.array([np.nan if r["model"][s] is None else r["model"][s] for r in m])
            np.testing.assert_array_equal(got, mod[:, j])
            assert [r["measured"][s] for r in m] == meas[:, j].tolist()


def test_metadata_holds_every_provenance(exported):
    run, _out, _summary, (_s, _msgs, _sc, meta, _o) = exported
    for stage, t in run.tables.items():
        assert meta[f"samara.{stage}"]["provenance"] == canonical_json(t.meta)
    assert json.loads(meta["samara.model"]["model"]) == json.loads(canonical_json(run.model))
    exp = json.loads(meta["samara.export"]["parameters"])
    assert exp["scene_rate_hz"] == 60.0


def test_scene_wing_is_the_marker_geometry(exported):
    """The wing plate locked to the body frame has the markers' body coordinates about the CG."""
    _run, _out, _summary, (_s, msgs, _sc, _m, _o) = exported
    scene = strict_loads(msgs["/samara/scene"][0][1])
    ents = {e["id"]: e for e in scene["entities"]}
    assert {"cg_track", "wing", "steady_segment_0"} <= set(ents)
    wing = ents["wing"]
    assert wing["frame_id"] == "samara" and wing["frame_locked"] is True
    pts = np.array([[p[k] for k in "xyz"] for p in wing["triangles"][0]["points"]])
    np.testing.assert_allclose(pts, MARKERS_BODY - CG_BODY, atol=1e-7)
    circle = ents["steady_segment_0"]["lines"][1]
    assert circle["type"] == 1
    r = float(ents["steady_segment_0"]["metadata"][1]["value"])
    assert abs(r - 0.75) < 0.01                                   # the fixture's turn radius in segment 0


def test_scene_rate_parameter_and_determinism(exported, tmp_path):
    run, out, _summary, _ = exported
    a = tmp_path / "a.mcap"
    write_export(run, a, ExportParameters(scene_rate_hz=10.0))
    _s, msgs, *_ = read_all(a)
    assert len(msgs["/samara/markers_3d"]) == len(range(0, run.get("markers").n_rows, 50))
    b = tmp_path / "b.mcap"
    write_export(load_run(run.folder), b)
    assert b.read_bytes() == out.read_bytes()


def test_partial_run_folder(tmp_path):
    make_run(tmp_path, seconds=4.0, omit=("markers", "pose", "kinematics", "revolutions"), model=False)
    summary = write_export(load_run(tmp_path), tmp_path / "x.mcap")
    assert set(summary) == {"/samara/trim"}


def _samara(*args):
    return subprocess.run([sys.executable, "-m", "samara_cli", *args], capture_output=True, text=True, timeout=120)


def test_cli(exported, tmp_path):
    run, *_ = exported
    out = tmp_path / "f.mcap"
    p = _samara("export", run.folder, "-o", str(out), "--scene-rate", "30", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["channels"]["/tf"]["messages"] == len(range(0, run.get("pose").n_rows, 17))
    assert info["bytes"] == out.stat().st_size
    for args, msg in (((run.folder, "-o", str(tmp_path / "f.parquet")), "must end in .mcap"),
                      ((str(tmp_path / "none"), "-o", str(out)), "run folder not found")):
        p = _samara("export", *args)
        assert p.returncode == 1 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
