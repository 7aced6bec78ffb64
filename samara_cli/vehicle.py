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
"""

from __future__ import annotations

import os
from dataclasses import dataclass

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
    """

    name: str
    mass_kg: float
    spin: str
    marker_names: tuple[str, ...]
    markers_body_m: np.ndarray
    cg_body_m: np.ndarray
    source_names: dict
    wing: Wing | None = None
    path: str | None = None

    def to_dict(self) -> dict:
        """Canonical plain-data form (for provenance and for writing)."""
        d = {
            "vehicle": {"name": self.name, "mass": self.mass_kg, "spin": self.spin},
            "markers": {n: [float(x) for x in self.markers_body_m[i]] for i, n in enumerate(self.marker_names)},
            "cg": {"position": [float(x) for x in self.cg_body_m]},
        }
        if self.source_names:
            d["source_names"] = dict(self.source_names)
        if self.wing is not None:
            d["wing"] = {"radius": self.wing.radius_m, "chord": self.wing.chord_m,
                         "lift_slope": self.wing.lift_slope_per_rad, "flap_inertia": self.wing.flap_inertia_kg_m2}
        return d


def parse_vehicle(data: dict, path: str = "vehicle.toml") -> Vehicle:
    """Validate a parsed vehicle TOML document. Raises :class:`ConfigError` naming the key."""
    top = Section(data, path, "")
    v = top.section("vehicle")
    name = v.string("name", "samara")
    mass = v.number("mass", lo=1e-4, hi=10.0, unit="kg")
    spin = v.string("spin", "auto", choices=("auto", "ccw", "cw"))

    m = top.section("markers")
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

    cg = top.section("cg").vector3("position", max_abs=MAX_MARKER_RADIUS_M)

    src: dict[str, str] = {}
    if top.has("source_names"):
        s_sec = top.section("source_names")
        for k in s_sec.data:
            if k not in names:
                raise s_sec.fail(k, f"names no marker of [markers] ({', '.join(names)})")
            src[k] = s_sec.string(k)

    wing = None
    if top.has("wing"):
        w = top.section("wing")
        wing = Wing(
            radius_m=w.number("radius", lo=0.005, hi=5.0, unit="m"),
            chord_m=w.number("chord", lo=0.001, hi=2.0, unit="m"),
            lift_slope_per_rad=w.number("lift_slope", lo=0.1, hi=10.0, unit="1/rad"),
            flap_inertia_kg_m2=w.number("flap_inertia", lo=1e-10, hi=10.0, unit="kg m^2"),
        )
    unknown = set(data) - {"vehicle", "markers", "cg", "wing", "source_names"}
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(sorted(unknown))}", path, f"key {sorted(unknown)[0]}")
    return Vehicle(name, mass, spin, names, pts, np.array(cg), src, wing, path)


def load_vehicle(path: str | os.PathLike) -> Vehicle:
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
