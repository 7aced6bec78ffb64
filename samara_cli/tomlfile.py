"""Shared helpers to load and validate the project's TOML files (vehicle, model).

Input files are data: parsed with :mod:`tomllib`, never executed. Every problem becomes a
:class:`~samara_cli.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import math
import os
import tomllib
from typing import Any

from samara_cli.errors import ConfigError


def load_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = os.fspath(path)
    try:
        with open(p, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("file not found", p) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, expected a TOML file", p) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", p) from None
    except UnicodeDecodeError:
        raise ConfigError("not valid TOML: not UTF-8 text", p) from None


class Section:
    """A view of one TOML table that reports errors by dotted key."""

    def __init__(self, data: Any, path: str, prefix: str):
        if not isinstance(data, dict):
            raise ConfigError(f"[{prefix}] must be a table", path, f"key {prefix}")
        self.data, self.path, self.prefix = data, path, prefix

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, msg: str) -> ConfigError:
        return ConfigError(msg, self.path, f"key {self.key(name)}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ...) -> Any:
        if name not in self.data:
            if default is ...:
                raise self.fail(name, "missing")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = ..., lo: float | None = None, hi: float | None = None,
               unit: str = "") -> float:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(name, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(name, "must be finite")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.fail(name, f"{v:g} {unit} is implausible (expected {lo:g} to {hi:g} {unit})".replace("  ", " "))
        return v

    def string(self, name: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise self.fail(name, f"must be a string, got {type(v).__name__}")
        if choices and v not in choices:
            raise self.fail(name, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def vector3(self, name: str, default: Any = ..., max_abs: float | None = None, unit: str = "m") -> tuple[float, float, float]:
        v = self.raw(name, default)
        if not isinstance(v, list) or len(v) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise self.fail(name, f"must be a list of 3 numbers, got {v!r}")
        out = tuple(float(x) for x in v)
        if any(not math.isfinite(x) for x in out):
            raise self.fail(name, "must be finite")
        if max_abs is not None and max(abs(x) for x in out) > max_abs:
            raise self.fail(name, f"{list(out)} is implausible for {unit} (|value| > {max_abs:g} {unit}; are these mm?)")
        return out  # type: ignore[return-value]

    def section(self, name: str, default: Any = ...) -> Section | None:
        v = self.raw(name, default)
        if v is None:
            return None
        return Section(v, self.path, self.key(name))
