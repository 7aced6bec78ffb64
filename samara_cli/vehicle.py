"""The vehicle file (``vehicle.toml``): marker model, CG, mass, wing, all in SI units.

Body frame (DESIGN.md §4): x = span root->tip, y = chordwise toward the leading edge,
z = x × y. Example::

    [vehicle]
    name = "samara-ii"
    mass = 0.038            # kg
    spin = "auto"           # "ccw", "cw" (seen from above) or "auto"
    [markers]               # body-frame coordinates, m
    root = [0.000, 0.000, 0.0]
    tip_le = [0.085, 0.012, 0.0]
    tip_te = [0.080, -0.020, 0.0]
    [cg]
    position = [0.010, 0.000, -0.004]
    [wing]                  # optional, for the Lock number (Eq. 10)
    radius = 0.18
    chord = 0.035
    lift_slope = 3.5
    flap_inertia = 23.3e-6
    [source_names]          # optional: vehicle marker -> name in the raw log
    root = "Samara:Root"

For rigid-body pose logs (DESIGN.md §3.1b) a ``[rigid_body]`` section replaces ``[markers]``
(and ``[cg]``)::

    [rigid_body]
    span_axis = "x"          # tracker axis along the span, root -> tip ("x", "-y", ...) or a vector
    leading_edge_axis = "y"  # tracker axis toward the leading edge, or a vector (orthonormalised)
    # rotation = [qw, qx, qy, qz]   # instead of the two axes: tracker frame -> body frame
    origin_to_cg = [0.010, 0.000, -0.004]   # m, tracker frame; or "estimate"
    # origin_to_cg_axial = 0.0     # with "estimate": the component along the mean spin axis, m
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from samara_cli.errors import ConfigError
from samara_cli.tomlfile import Section, load_toml

#: A marker further than this from the body origin means the file is not in metres.
MAX_MARKER_RADIUS_M = 2.0
AIR_DENSITY_KG_M3 = 1.225


@dataclass(frozen=True)
class Wing:
    """Wing properties for the Lock number (Eq. 10)."""

    radius_m: float
    chord_m: float
    lift_slope_per_rad: float
    flap_inertia_kg_m2: float

    def lock_number(self, air_density_kg_m3: float = AIR_DENSITY_KG_M3) -> float:
        """γ = ρ Clα c R⁴ / I_b (Eq. 10); 6.75 for the note's Table 1."""
        return air_density_kg_m3 * self.lift_slope_per_rad * self.chord_m * self.radius_m**4 / self.flap_inertia_kg_m2


_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class RigidBodyFrame:
    """How the tracker's rigid-body frame relates to the body frame (``[rigid_body]``).

    Attributes
    ----------
    rotation_tb : ndarray, shape (3, 3)
        Tracker-frame coordinates -> body-frame coordinates (rows: the body axes in tracker axes).
    origin_to_cg_m : ndarray, shape (3,), or None
        Tracker origin -> CG in tracker axes, m; None = estimate the two components normal to the
        mean spin axis (``axial_m`` along it).
    axial_m : float
        With the estimate: the (unobservable) component along the mean spin axis, m.
    """

    rotation_tb: np.ndarray
    origin_to_cg_m: np.ndarray | None
    axial_m: float = 0.0

    def to_dict(self) -> dict[str, object]:
        w, x, y, z = rotation_quaternion(self.rotation_tb)
        d: dict[str, object] = {"rotation": [w, x, y, z]}
        if self.origin_to_cg_m is None:
            d["origin_to_cg"] = "estimate"
            d["origin_to_cg_axial"] = self.axial_m
        else:
            d["origin_to_cg"] = [float(v) for v in self.origin_to_cg_m]
        return d


def rotation_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = float(np.trace(m))
    cands = [tr, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = [w, (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)]
    else:
        i, j, h = (k - 1, k % 3, (k + 1) % 3)
        v = 0.5 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[h, h])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[h, j] - m[j, h]) / (4 * v)
        q[1 + i] = v
        q[1 + j] = (m[j, i] + m[i, j]) / (4 * v)
        q[1 + h] = (m[h, i] + m[i, h]) / (4 * v)
    qa = np.array(q) * (1.0 if q[0] >= 0 else -1.0)
    qa /= np.linalg.norm(qa)
    return float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3])


def quaternion_rotation(q: tuple[float, float, float, float] | np.ndarray) -> np.ndarray:
    """The rotation matrix of a (normalised) wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _axis(sec: Section, key: str) -> np.ndarray:
    raw = sec.raw(key)
    if isinstance(raw, str):
        t = raw.strip().lower()
        sign = -1.0 if t.startswith("-") else 1.0
        name = t.lstrip("+-")
        if name not in _AXES:
            raise sec.fail(key, f"must be an axis (\"x\", \"-y\", ...) or a vector, not {raw!r}")
        return sign * np.array(_AXES[name])
    v = np.array(sec.vector3(key, unit=""), dtype=np.float64)
    if not np.linalg.norm(v) > 1e-9:
        raise sec.fail(key, "is a zero vector")
    return v / np.linalg.norm(v)


def parse_rigid_body(sec: Section) -> RigidBodyFrame:
    """The ``[rigid_body]`` section (see the module docstring)."""
    if sec.has("rotation"):
        if sec.has("span_axis") or sec.has("leading_edge_axis"):
            raise sec.fail("rotation", "give either rotation or span_axis/leading_edge_axis, not both")
        raw = sec.raw("rotation")
        if not (isinstance(raw, list) and len(raw) == 4 and all(isinstance(v, (int, float)) for v in raw)):
            raise sec.fail("rotation", "must be [qw, qx, qy, qz]")
        qn = float(np.linalg.norm(raw))
        if abs(qn - 1.0) > 1e-3:
            raise sec.fail("rotation", f"is not a unit quaternion (norm {qn:.6g})")
        R = quaternion_rotation(np.array(raw, dtype=np.float64))
    else:
        span = _axis(sec, "span_axis") if sec.has("span_axis") else np.array([1.0, 0.0, 0.0])
        le = _axis(sec, "leading_edge_axis") if sec.has("leading_edge_axis") else np.array([0.0, 1.0, 0.0])
        le = le - (le @ span) * span
        if np.linalg.norm(le) < 0.1:
            raise sec.fail("leading_edge_axis", "is (nearly) parallel to span_axis")
        le /= np.linalg.norm(le)
        R = np.stack([span, le, np.cross(span, le)])
    raw_cg = sec.raw("origin_to_cg", [0.0, 0.0, 0.0])
    axial = 0.0
    if isinstance(raw_cg, str):
        if raw_cg != "estimate":
            raise sec.fail("origin_to_cg", f"must be a vector or \"estimate\", not {raw_cg!r}")
        cg = None
        axial = sec.number("origin_to_cg_axial", 0.0, lo=-MAX_MARKER_RADIUS_M, hi=MAX_MARKER_RADIUS_M, unit="m")
    else:
        cg = np.array(sec.vector3("origin_to_cg", max_abs=MAX_MARKER_RADIUS_M), dtype=np.float64)
    return RigidBodyFrame(R, cg, float(axial))


@dataclass(frozen=True)
class Vehicle:
    """A samara's marker model and mass properties.

    Attributes
    ----------
    name : str
    mass_kg : float
    spin : {"auto", "ccw", "cw"}
        Expected spin sense seen from above; "auto" detects it from the data.
    marker_names : tuple of str
        Marker names in the order of ``markers_body_m`` rows.
    markers_body_m : ndarray, shape (m, 3)
        Marker positions in the body frame, m.
    cg_body_m : ndarray, shape (3,)
        CG in the body frame, m.
    source_names : dict
        Vehicle marker name -> name in the raw log (optional; default the same name).
    wing : Wing or None
    rigid_body : RigidBodyFrame or None
        The ``[rigid_body]`` section (rigid-body pose logs); a vehicle may have it instead of
        ``[markers]`` (then ``marker_names`` is empty).
    """

    name: str
    mass_kg: float
    spin: str
    marker_names: tuple[str, ...]
    markers_body_m: np.ndarray
    cg_body_m: np.ndarray
    source_names: dict[str, str]
    wing: Wing | None = None
    path: str | None = None
    rigid_body: RigidBodyFrame | None = None

    def to_dict(self) -> dict[str, Any]:
        """Canonical plain-data form (for provenance and for writing)."""
        d: dict[str, Any] = {
            "vehicle": {"name": self.name, "mass": self.mass_kg, "spin": self.spin},
            "markers": {n: [float(x) for x in self.markers_body_m[i]] for i, n in enumerate(self.marker_names)},
            "cg": {"position": [float(x) for x in self.cg_body_m]},
        }
        if self.rigid_body is not None:
            d["rigid_body"] = self.rigid_body.to_dict()
        if self.source_names:
            d["source_names"] = dict(self.source_names)
        if self.wing is not None:
            d["wing"] = {"radius": self.wing.radius_m, "chord": self.wing.chord_m,
                         "lift_slope": self.wing.lift_slope_per_rad, "flap_inertia": self.wing.flap_inertia_kg_m2}
        return d


def parse_vehicle(data: dict[str, object], path: str = "vehicle.toml") -> Vehicle:
    """Validate a parsed vehicle TOML document. Raises :class:`ConfigError` naming the key."""
    top = Section(data, path, "")
    v = top.section("vehicle")
    assert v is not None
    name = v.string("name", "samara")
    mass = v.number("mass", lo=1e-4, hi=10.0, unit="kg")
    spin = v.string("spin", "auto", choices=("auto", "ccw", "cw"))
    rigid = None
    if top.has("rigid_body"):
        rsec = top.section("rigid_body")
        assert rsec is not None
        rigid = parse_rigid_body(rsec)
        if not top.has("markers"):
            unknown = set(data) - {"vehicle", "rigid_body", "cg", "wing"}
            if unknown:
                raise ConfigError(f"unknown section(s) {', '.join(sorted(unknown))}", path,
                                  f"key {sorted(unknown)[0]}")
            cgv = np.zeros(3)
            if top.has("cg"):
                cs = top.section("cg")
                assert cs is not None
                cgv = np.array(cs.vector3("position", max_abs=MAX_MARKER_RADIUS_M))
            return Vehicle(name, mass, spin, (), np.zeros((0, 3)), cgv, {}, _wing(top), path, rigid)

    m = top.section("markers")
    assert m is not None
    if len(m.data) < 3:
        raise ConfigError(f"needs at least 3 markers, has {len(m.data)}", path, "key markers")
    names = tuple(m.data)
    pts = np.array([m.vector3(n, max_abs=MAX_MARKER_RADIUS_M) for n in names], dtype=np.float64)
    # non-collinear: the second singular value of the centred points must be well above zero
    centred = pts - pts.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[1] < 1e-4:
        raise ConfigError("markers are collinear: no orientation can be fitted", path, "key markers")
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(len(pts), 1)]
    if d.min() < 1e-3:
        raise ConfigError(f"two markers are {d.min()*1e3:.2f} mm apart (less than 1 mm)", path, "key markers")

    cgs = top.section("cg")
    assert cgs is not None
    cg = cgs.vector3("position", max_abs=MAX_MARKER_RADIUS_M)

    src: dict[str, str] = {}
    if top.has("source_names"):
        s_sec = top.section("source_names")
        assert s_sec is not None
        for k in s_sec.data:
            if k not in names:
                raise s_sec.fail(k, f"names no marker of [markers] ({', '.join(names)})")
            src[k] = s_sec.string(k)

    unknown = set(data) - {"vehicle", "markers", "cg", "wing", "source_names", "rigid_body"}
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(sorted(unknown))}", path, f"key {sorted(unknown)[0]}")
    return Vehicle(name, mass, spin, names, pts, np.array(cg), src, _wing(top), path, rigid)


def _wing(top: Section) -> Wing | None:
    if not top.has("wing"):
        return None
    w = top.section("wing")
    assert w is not None
    return Wing(
        radius_m=w.number("radius", lo=0.005, hi=5.0, unit="m"),
        chord_m=w.number("chord", lo=0.001, hi=2.0, unit="m"),
        lift_slope_per_rad=w.number("lift_slope", lo=0.1, hi=10.0, unit="1/rad"),
        flap_inertia_kg_m2=w.number("flap_inertia", lo=1e-10, hi=10.0, unit="kg m^2"),
    )


def load_vehicle(path: str | os.PathLike[str]) -> Vehicle:
    """Read and validate ``vehicle.toml``."""
    p = os.fspath(path)
    return parse_vehicle(load_toml(p), p)


def vehicle_toml(vehicle: Vehicle) -> str:
    """The vehicle as TOML text (for the simulator's sample logs)."""
    d = vehicle.to_dict()
    lines = ["[vehicle]", f'name = "{d["vehicle"]["name"]}"', f'mass = {d["vehicle"]["mass"]!r}  # kg',
             f'spin = "{d["vehicle"]["spin"]}"', "", "[markers]  # body frame, m: x = span root->tip, y = toward leading edge"]
    lines += [f"{k} = [{', '.join(repr(x) for x in v)}]" for k, v in d["markers"].items()]
    lines += ["", "[cg]", f"position = [{', '.join(repr(x) for x in d['cg']['position'])}]  # body frame, m"]
    if "source_names" in d:
        lines += ["", "[source_names]"] + [f'{k} = "{v}"' for k, v in d["source_names"].items()]
    if "wing" in d:
        lines += ["", "[wing]"] + [f"{k} = {v!r}" for k, v in d["wing"].items()]
    return "\n".join(lines) + "\n"


DEFAULT_VEHICLE = Vehicle(
    name="samara-ii",
    mass_kg=0.038,
    spin="auto",
    marker_names=("root", "tip_le", "tip_te"),
    markers_body_m=np.array([[0.0, 0.0, 0.0], [0.085, 0.012, 0.0], [0.080, -0.020, 0.0]]),
    cg_body_m=np.array([0.010, 0.0, -0.004]),
    source_names={},
    wing=Wing(0.18, 0.035, 3.5, 23.3e-6),
)
