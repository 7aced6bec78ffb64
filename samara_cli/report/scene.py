"""Foxglove ``SceneUpdate`` pieces as JSON text: entities, line, triangle-list and sphere primitives
(the schema is :data:`samara_cli.artifacts.foxglove.SCENE_UPDATE`). Numbers as ``%.9g``; points that
are not finite are left out. Imports only numpy and json."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence

import numpy as np

from samara_cli.artifacts.foxglove import XYZ_FORMAT as _XYZ
from samara_cli.artifacts.foxglove import format_rows


def color_json(rgba: Sequence[float]) -> str:
    r, g, b, a = (float(v) for v in rgba)
    return f'{{"r":{r:.4g},"g":{g:.4g},"b":{b:.4g},"a":{a:.4g}}}'


_IDENTITY = '{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}}'
_EMPTY = {k: "[]" for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")}


def entity_json(ns: int, frame_id: str, entity_id: str, frame_locked: bool = False,
                metadata: dict[str, str] | None = None, **primitives: str) -> str:
    """One ``foxglove.SceneEntity`` as JSON text; ``primitives`` maps a key (``"lines"``...) to a JSON array."""
    unknown = set(primitives) - set(_EMPTY)
    if unknown:
        raise ValueError(f"unknown primitive kinds {sorted(unknown)}")
    sec, nsec = divmod(int(ns), 1_000_000_000)
    parts = dict(_EMPTY, **primitives)
    meta = ",".join(f'{{"key":{json.dumps(k)},"value":{json.dumps(v)}}}' for k, v in (metadata or {}).items())
    prims = ",".join(f'"{k}":{parts[k]}' for k in _EMPTY)
    return (f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},"frame_id":{json.dumps(frame_id)},'
            f'"id":{json.dumps(entity_id)},"lifetime":{{"sec":0,"nsec":0}},'
            f'"frame_locked":{"true" if frame_locked else "false"},"metadata":[{meta}],{prims}}}')


def scene_update(entities: Iterable[str]) -> bytes:
    """A ``foxglove.SceneUpdate`` message from entity JSON texts (no deletions)."""
    return ('{"deletions":[],"entities":[' + ",".join(entities) + "]}").encode()


def line_json(points: np.ndarray, rgba: Sequence[float], thickness: float, loop: bool = False,
              colors: np.ndarray | None = None, scale_invariant: bool = True) -> str:
    """One ``foxglove.LinePrimitive`` (LINE_STRIP, or LINE_LOOP) through finite ``points`` (n, 3)."""
    pts = np.asarray(points, dtype=np.float64)
    keep = np.isfinite(pts).all(axis=1)
    pts = pts[keep]
    ptext = b",".join(format_rows(_XYZ, list(pts.T), len(pts))).decode() if len(pts) else ""
    ctext = ""
    if colors is not None and len(pts):
        c = np.asarray(colors, dtype=np.float64)[keep]
        ctext = b",".join(format_rows('{"r":%.4g,"g":%.4g,"b":%.4g,"a":%.4g}', list(c.T), len(c))).decode()
    return (f'{{"type":{1 if loop else 0},"pose":{_IDENTITY},"thickness":{thickness:.6g},'
            f'"scale_invariant":{"true" if scale_invariant else "false"},"points":[{ptext}],'
            f'"color":{color_json(rgba)},"colors":[{ctext}],"indices":[]}}')


def triangles_json(points: np.ndarray, rgba: Sequence[float]) -> str:
    """One ``foxglove.TriangleListPrimitive`` (points (3k, 3), all finite)."""
    pts = np.asarray(points, dtype=np.float64)
    ptext = b",".join(format_rows(_XYZ, list(pts.T), len(pts))).decode() if len(pts) else ""
    return f'{{"pose":{_IDENTITY},"points":[{ptext}],"color":{color_json(rgba)},"colors":[],"indices":[]}}'


def sphere_lists(xyz: Sequence[np.ndarray], colors: Sequence[Sequence[float]], diameter: float) -> list[str]:
    """Per row, the JSON array body of sphere primitives: one sphere per marker with a finite position.

    ``xyz`` holds one (n, 3) array per marker; the result has n strings (possibly empty).
    """
    if not xyz:
        return []
    n = len(xyz[0])
    per_marker: list[list[str]] = []
    for pts, rgba in zip(xyz, colors, strict=True):
        pts = np.asarray(pts, dtype=np.float64)
        ok = np.isfinite(pts).all(axis=1)
        d = f"{diameter:.6g}"
        tpl = ('{"pose":{"position":' + _XYZ + ',"orientation":{"x":0,"y":0,"z":0,"w":1}},"size":{"x":' + d
               + ',"y":' + d + ',"z":' + d + '},"color":' + color_json(rgba) + "}")
        texts = [""] * n
        idx = np.flatnonzero(ok)
        if len(idx):
            for i, s in zip(idx.tolist(), format_rows(tpl, list(pts[idx].T), len(idx)), strict=True):
                texts[i] = s.decode()
        per_marker.append(texts)
    return [",".join(s for s in row if s) for row in zip(*per_marker, strict=True)]
