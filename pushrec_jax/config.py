"""Configuration: frozen dataclasses per stage, `--set a.b=value` overrides, JSON round trip.

Every stage has its own dataclass; `Config` holds them all. Shapes (batch sizes, bins,
horizons) are static; numbers may be traced. `validate()` checks everything at config time,
before any compilation, and raises `ConfigError` with one line naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any


class ConfigError(ValueError):
    """A bad configuration value; the message names the field in one line."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Physics and control timing. The control period is a whole number of physics steps."""

    dt_s: float = 0.002        # physics step (MuJoCo timestep)
    control_hz: float = 50.0   # high-level + walk controller rate (paper: 50 Hz; robot: 60 Hz)

    @property
    def substeps(self) -> int:
        """Physics steps per control tick."""
        return int(round(1.0 / (self.control_hz * self.dt_s)))

    def validate(self) -> None:
        _positive(self, "dt_s", "control_hz")
        n = 1.0 / (self.control_hz * self.dt_s)
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ConfigError(
                f"sim: control period 1/{self.control_hz:g} s is not a whole number of "
                f"physics steps of {self.dt_s:g} s ({n:.4g})")


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration of a run."""

    sim: SimConfig = SimConfig()

    def validate(self) -> "Config":
        for f in dataclasses.fields(self):
            getattr(self, f.name).validate()
        return self


def _positive(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive number, got {v!r}")


def _field_type(cls, name: str):
    return typing.get_type_hints(cls)[name]


def _coerce(text: str, typ, key: str):
    """Parse `text` as a value of type `typ` (bool, int, float, str, tuple, or a union of them)."""
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for t in typing.get_args(typ):
            if t is type(None):
                if text.lower() in ("none", "null"):
                    return None
                continue
            try:
                return _coerce(text, t, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{key}: cannot parse {text!r}")
    if origin is tuple:
        try:
            items = json.loads(text if text.startswith("[") else f"[{text}]")
        except json.JSONDecodeError:
            raise ConfigError(f"{key}: expected a list like [1, 2], got {text!r}") from None
        args = typing.get_args(typ)
        inner = args[0] if args else str
        return tuple(_coerce(json.dumps(i) if not isinstance(i, str) else i, inner, key)
                     for i in items)
    if typ is bool:
        low = text.lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"{key}: expected true or false, got {text!r}")
    if typ is int:
        try:
            return int(text)
        except ValueError:
            raise ConfigError(f"{key}: expected an integer, got {text!r}") from None
    if typ is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"{key}: expected a number, got {text!r}") from None
    if typ is str:
        return text
    raise ConfigError(f"{key}: cannot set a field of type {typ}")


def override(cfg, key: str, text: str):
    """Return `cfg` with the dotted field `key` (e.g. 'sim.dt_s') set from the string `text`."""
    return _set(cfg, key.split("."), text, key)


def _set(cfg, path: list[str], text: str, key: str):
    head, rest = path[0], path[1:]
    names = {f.name for f in dataclasses.fields(cfg)}
    if head not in names:
        where = type(cfg).__name__
        raise ConfigError(f"unknown config key '{key}' ({where} has: {', '.join(sorted(names))})")
    value = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(value):
            raise ConfigError(f"unknown config key '{key}': '{head}' has no fields")
        return dataclasses.replace(cfg, **{head: _set(value, rest, text, key)})
    if dataclasses.is_dataclass(value):
        raise ConfigError(f"config key '{key}' is a section; set one of its fields")
    return dataclasses.replace(cfg, **{head: _coerce(text, _field_type(type(cfg), head), key)})


def apply_overrides(cfg, assignments: list[str]):
    """Apply `a.b=value` strings in order."""
    for a in assignments:
        key, sep, text = a.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {a!r} must look like section.field=value")
        cfg = override(cfg, key.strip(), text.strip())
    return cfg


def to_dict(cfg) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def to_json(cfg) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_dict(cls, data: dict[str, Any]):
    """Build dataclass `cls` from a dict like `to_dict`'s (unknown keys are an error)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kwargs[name] = from_dict(typ, value)
        elif typing.get_origin(typ) is tuple:
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def from_json(text: str) -> Config:
    return from_dict(Config, json.loads(text))
