"""Foxglove schemas and message builders (samara_cli.artifacts.foxglove)."""

from __future__ import annotations

import copy
import json

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from samara_cli.artifacts import foxglove as fx
from samara_cli.report import scene as sc

from support.synthetic_run import CG_BODY, MARKERS, MARKERS_BODY, make_run


def validator(name: str):
    schema = fx.SCHEMAS[name]
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def strict_loads(b: bytes):
    def bad(c):
        raise ValueError(f"non-JSON constant {c}")
    return json.loads(b, parse_constant=bad)


# -- schemas ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(fx.SCHEMAS))
def test_schemas_are_valid_jsonschema_named_foxglove(name):
    validator(name)
    assert name.startswith("foxglove.") and fx.SCHEMAS[name]["title"] == name
    assert json.loads(fx.schema_bytes(name)) == fx.SCHEMAS[name]


def test_schema_text_matches_the_published_files():
    # foxglove-sdk schemas/jsonschema/*.json (commit 3b892da for FrameTransform; 7250564 for SceneUpdate and
    # 51555f3 for PoseInFrame, which carry two optional lineage fields samara does not write): same text length.
    assert len(fx.schema_bytes("foxglove.FrameTransform").decode()) == 2759
    su = copy.deepcopy(fx.SCENE_UPDATE)
    su["properties"]["message_id"] = {"type": "string", "description": "Unique identifier for this message (e.g., "
                                      "UUID7, ULID, or custom format)"}
    su["properties"]["lineage"] = {"$ref": "LineageInfo.json", "description": "Lineage tracking information"}
    assert len(json.dumps(su, indent=2, ensure_ascii=False) + "\n") == 50535
    pf = copy.deepcopy(fx.POSE_IN_FRAME)
    pf["properties"]["uuid"] = {"type": "string", "description": "Unique identifier for this message"}
    pf["properties"]["lineage"] = {"$ref": "LineageInfo.json", "description": "Lineage tracking information"}
    assert len(json.dumps(pf, indent=2, ensure_ascii=False) + "\n") == 2571


def test_schemas_reject_wrong_messages():
    v = validator("foxglove.FrameTransform")
    good = {"timestamp": {"sec": 1, "nsec": 2}, "parent_frame_id": "world", "child_frame_id": "samara",
            "translation": {"x": 0, "y": 0, "z": 0}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}}
    v.validate(good)
    for bad in ({**good, "timestamp": {"sec": -1, "nsec": 0}}, {**good, "rotation": {"x": 0, "y": 0, "z": 0}},
                {k: v for k, v in good.items() if k != "child_frame_id"}):
        with pytest.raises(jsonschema.ValidationError):
            v.validate(bad)


# -- message builders ------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**13), finite, finite, finite, finite, finite, finite, finite),
                min_size=1, max_size=20))
def test_frame_transform_text_round_trips(rows):
    a = np.array(rows, dtype=object)
    ns = np.array([r[0] for r in rows], dtype=np.int64)
    xyz = np.array([r[1:4] for r in rows], dtype=float)
    q = np.array([r[4:8] for r in rows], dtype=float)
    msgs = fx.frame_transforms(ns, xyz, q)
    v = validator("foxglove.FrameTransform")
    assert len(msgs) == len(a)
    for i, m in enumerate(msgs):
        d = strict_loads(m)
        v.validate(d)
        assert d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == ns[i]
        got = [d["translation"][k] for k in "xyz"] + [d["rotation"][k] for k in "xyzw"]
        np.testing.assert_allclose(got, np.r_[xyz[i], q[i]], rtol=1e-8, atol=1e-9)  # 1e-9 resolution


def test_format_rows_blocks_and_newline(monkeypatch):
    monkeypatch.setattr(fx, "BLOCK_ROWS", 7)
    out = fx.format_rows('{"i":%d,"v":%.9g}', [np.arange(30), np.arange(30) * 0.5])
    assert [json.loads(m) for m in out] == [{"i": i, "v": i * 0.5} for i in range(30)]
    with pytest.raises(ValueError):
        fx.format_rows("a\n%d", [[1]])


def test_times_ns_rule_matches_the_artifact_writer():
    from samara_cli.artifacts.mcap_table import log_times_ns
    from samara_cli.table import Table

    t = np.array([0.0, 0.002, 1.0 / 3.0, 12.345678901, -0.5, np.nan, 2e9])
    assert fx.times_ns(t).tolist() == log_times_ns(Table({"t": t})).tolist()


def test_scene_update_text_validates():
    v = validator("foxglove.SceneUpdate")
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, np.nan], [0, 1, 1.5]])
    line = sc.line_json(pts, (1, 0, 0, 1), 2.0, colors=np.tile([0, 1, 0, 1.0], (4, 1)))
    loop = sc.line_json(pts, (1, 0, 0, 1), 2.0, loop=True)
    tri = sc.triangles_json(pts[[0, 1, 3]], (0.5, 0.5, 0.5, 1))
    spheres = sc.sphere_lists([pts, pts[::-1]], [(1, 0, 0, 1), (0, 0, 1, 1)], 0.01)
    ents = [sc.entity_json(5, "world", "a", metadata={"k": 'v "q"'}, lines=f"[{line},{loop}]", triangles=f"[{tri}]"),
            sc.entity_json(10**12 + 7, "samara", "b", frame_locked=True, spheres=f"[{spheres[2]}]")]
    msg = strict_loads(sc.scene_update(ents))
    v.validate(msg)
    assert len(msg["entities"][0]["lines"][0]["points"]) == 3          # the NaN point left out
    assert len(msg["entities"][0]["lines"][0]["colors"]) == 3
    assert msg["entities"][0]["lines"][1]["type"] == 1
    assert len(msg["entities"][1]["spheres"]) == 1                      # row 2: marker 0 missing
    assert msg["entities"][1]["timestamp"] == {"sec": 1000, "nsec": 7}
    assert msg["entities"][0]["metadata"] == [{"key": "k", "value": 'v "q"'}]
    with pytest.raises(ValueError):
        sc.entity_json(0, "world", "x", blobs="[]")


# -- extra_channels for a pose table --------------------------------------------------------

@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fox")
    make_run(folder, seconds=8.0, noise=0.0, model=False)
    from samara_cli.runfolder import load_run

    return load_run(folder)


def test_extra_channels_pose(clean_run):
    pose = clean_run.get("pose")
    chans = fx.extra_channels(pose)
    assert [(c[0], c[1]) for c in chans] == [("/tf", "foxglove.FrameTransform"),
                                             ("/samara/cg_pose", "foxglove.PoseInFrame")]
    ok = np.isfinite(np.column_stack([pose[c] for c in ("x", "y", "z", "qw", "qx", "qy", "qz")])).all(axis=1)
    t_ns = np.round(np.asarray(pose["t"])[ok] * 1e9).astype(np.int64)
    for _topic, name, schema_bytes, msgs in chans:
        assert json.loads(schema_bytes) == fx.SCHEMAS[name]
        v = validator(name)
        msgs = list(msgs)
        assert len(msgs) == ok.sum()
        assert [m[0] for m in msgs] == t_ns.tolist()
        for _, m in msgs[::50]:
            v.validate(strict_loads(m))


def test_frame_transform_maps_body_markers_to_world(clean_run):
    """Applying /tf (translation then rotation, Foxglove's rule) to the markers' body coordinates relative to
    the CG gives the measured world markers: checked with scipy's Rotation (x, y, z, w order)."""
    from scipy.spatial.transform import Rotation

    pose, markers = clean_run.get("pose"), clean_run.get("markers")
    tf = [strict_loads(m) for _, m in fx.extra_channels(pose)[0][3]]
    idx = np.flatnonzero(np.isfinite(np.asarray(pose["qw"])))
    assert len(tf) == len(idx)
    trans = np.array([[d["translation"][k] for k in "xyz"] for d in tf])
    rot = Rotation.from_quat([[d["rotation"][k] for k in "xyzw"] for d in tf])
    for j, name in enumerate(MARKERS):
        world = np.column_stack([np.asarray(markers[f"{name}.{a}"])[idx] for a in "xyz"])
        pred = trans + rot.apply(MARKERS_BODY[j] - CG_BODY)
        ok = np.isfinite(world).all(axis=1)
        np.testing.assert_allclose(pred[ok], world[ok], atol=1e-7)


def test_extra_channels_other_stages_and_gaps(clean_run):
    for s in ("markers", "revolutions", "trim"):
        assert fx.extra_channels(clean_run.get(s)) == []
    pose = clean_run.get("pose")
    x = np.array(pose["x"])
    x[[3, 10]] = np.nan
    gappy = pose.with_columns({"x": x})
    msgs = fx.extra_channels(gappy)[0][3]
    assert len(msgs) == pose.n_rows - 2


def test_pose_written_as_mcap_carries_the_body_frame(clean_run, tmp_path):
    from mcap.reader import make_reader

    from samara_cli.artifacts import read_table, write_table

    pose = clean_run.get("pose")
    path = tmp_path / "pose.mcap"
    write_table(pose, path)
    assert read_table(path).equals(pose)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic: summary.statistics.channel_message_counts[cid] for cid, c in summary.channels.items()}
    assert topics["/tf"] == topics["/samara/cg_pose"] == pose.n_rows == topics["/samara/pose"]
    names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransform", "foxglove.PoseInFrame"} <= names
