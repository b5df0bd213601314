"""The scene schema: every key of a scene file, and the reading, defaults and checks it drives.

One table, :data:`SCENE_KEYS`, says for each key of a scene file (``docs/cli.md``, "Scene TOML") its
table, type, default, unit, validator and meaning, and which :class:`granchute.scene.Scene` attribute
it fills; :func:`granchute.scene.load_scene`, :meth:`granchute.scene.Scene.with_overrides` and
:meth:`granchute.scene.Scene.to_dict` all work from it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from granchute._fileio import load_toml
from granchute.chute import forcing as fz
from granchute.errors import GranchuteError, OptionError, SceneError
from granchute.materials import Material, get_material

__all__ = ["REQUIRED", "SCENE_KEYS", "SCENE_TABLES", "WAVEFORM_OPTIONS", "SceneKey", "Validator", "check_layout",
           "override_values", "read_document", "read_values", "scene_tables"]


Validator = Callable[[str, Any], Any]
"""``(label, raw value) -> value``: checks and converts one value of a scene file (label ``"[flow] froude"``)."""


def _number(*, positive: bool = False, nonneg: bool = False) -> Validator:
    def check(label: str, value: Any) -> float:
        if isinstance(value, bool):
            raise SceneError(f"{label}={value!r} is not a number")
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise SceneError(f"{label}={value!r} is not a number") from exc
        if not math.isfinite(v):
            raise SceneError(f"{label}={value!r} must be finite")
        if positive and not v > 0:
            raise SceneError(f"{label}={v!r} must be positive")
        if nonneg and v < 0:
            raise SceneError(f"{label}={v!r} must be >= 0")
        return v

    return check


def _choice(options: Callable[[], tuple[str, ...]]) -> Validator:
    def check(label: str, value: Any) -> str:
        if value not in options():
            raise SceneError(f"{label}={value!r} is unknown: use one of {list(options())}")
        return str(value)

    return check


def _integer(label: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SceneError(f"{label}={value!r} must be an integer")
    return value


def _seed(label: str, value: Any) -> int:
    v = _integer(label, value)
    if v < 0:
        raise SceneError(f"{label}={v!r} must be an integer >= 0 (numpy seeds are non-negative), e.g. {-v}")
    return v


def _boolean(label: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"{label} = {value!r} must be true or false (a TOML boolean, not a string)")
    return value


def _positions(label: str, value: Any) -> tuple[float, ...]:
    try:
        xs = tuple(float(x) for x in (value if isinstance(value, list | tuple) else [value]))
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{label}={value!r} must be a list of numbers") from exc
    if not xs:
        raise SceneError(f"{label} must list at least one position [m]")
    if any(x < 0 for x in xs):
        raise SceneError(f"{label}={list(xs)} must be >= 0 (downstream of the nozzle)")
    return xs


def _band(label: str, value: Any) -> tuple[float, float]:
    if not (isinstance(value, list | tuple) and len(value) == 2):
        raise SceneError(f"{label}={value!r} must be [low, high] in Hz")
    return _number(nonneg=True)(label, value[0]), _number(positive=True)(label, value[1])


def _material(label: str, value: Any) -> Material:
    try:
        return get_material(value)
    except GranchuteError as exc:
        raise SceneError(f"{label}: {exc}") from exc


def _as_is(label: str, value: Any) -> Any:
    return value  # checked by the waveform itself (granchute.chute.forcing.make_forcing)


def _waveforms() -> tuple[str, ...]:
    return tuple(sorted(k for k in fz.WAVEFORMS if k != "user"))


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""The default of a key that a scene file must give."""


@dataclass(frozen=True)
class SceneKey:
    """One key of a scene file (``docs/cli.md``, "Scene TOML").

    Attributes
    ----------
    table, key : str
        Its TOML table and key.
    type : str
        What the file holds (number, integer, boolean, string, list of numbers, material name or table).
    default : object
        Its value when absent: :data:`REQUIRED`, None (optional, no value), or a value in the file's unit.
    unit : str
        Unit in the file ("" for none); a key in ``mm`` is held by :class:`Scene` in metres.
    validator : callable
        ``(label, raw) -> value``, raising :class:`~granchute.errors.SceneError` naming the key.
    doc : str
        Meaning.
    attr : str
        The :class:`Scene` attribute it fills (``waveform_options`` for a waveform's own options).
    """

    table: str
    key: str
    type: str
    default: Any
    unit: str
    validator: Validator
    doc: str
    attr: str

    @property
    def scale(self) -> float:
        """File unit to the Scene's SI unit."""
        return 1e-3 if self.unit == "mm" else 1.0

    def read(self, value: Any) -> Any:
        """The Scene's value of a raw file value."""
        v = self.validator(f"[{self.table}] {self.key}", value)
        return v * self.scale if self.scale != 1.0 else v

    def write(self, value: Any) -> Any:
        """The file's value of a Scene value (divided, so that reading it back gives the same float)."""
        if isinstance(value, Material):
            return value.to_dict()
        if isinstance(value, tuple):
            return list(value)
        return value / self.scale if self.scale != 1.0 else value


_K = SceneKey
_MODELS, _SOLVERS = ("inviscid", "viscous"), ("auto", "linear", "nonlinear")
SCENE_KEYS: tuple[SceneKey, ...] = (
    _K("flow", "material", "string or table", "glass-beads", "", _material,
       "material name, or a [flow.material] table", "material"),
    _K("flow", "theta_deg", "number", REQUIRED, "deg", _number(), "inclination", "theta_deg"),
    _K("flow", "froude", "number", None, "", _number(positive=True), "Froude number of the base state", "froude"),
    _K("flow", "h_mm", "number", None, "mm", _number(positive=True), "base thickness (instead of froude)", "h_m"),
    _K("flow", "velocity_m_s", "number", None, "m/s", _number(positive=True),
       "measured base velocity, with h_mm", "velocity_m_s"),
    _K("flow", "model", "string", "viscous", "", _choice(lambda: _MODELS), "flow model", "model"),
    _K("flow", "alpha", "number", 1.0, "", _number(), "shape factor", "alpha"),
    _K("flow", "solver", "string", "auto", "", _choice(lambda: _SOLVERS), "flow path choice", "solver"),
    _K("flow", "dx_mm", "number", None, "mm", _number(positive=True),
       "cell size of the nonlinear solver (chosen when absent)", "dx_m"),
    _K("flow", "static_branch", "boolean", True, "", _boolean,
       "static branch of the friction in the nonlinear solver", "static_branch"),
    _K("forcing", "frequency_hz", "number", None, "Hz", _number(positive=True),
       "forcing frequency (absent: natural noise only)", "frequency_hz"),
    _K("forcing", "amplitude_mm", "number", 0.0, "mm", _number(nonneg=True),
       "amplitude of the fundamental of dh at the nozzle", "amplitude_m"),
    _K("forcing", "waveform", "string", "air-jet", "", _choice(_waveforms), "forcing waveform", "waveform"),
    _K("forcing", "noise_mm", "number", 0.0, "mm", _number(nonneg=True),
       "RMS of the broadband natural noise at the nozzle", "noise_m"),
    _K("forcing", "noise_spectrum", "string", "pink", "", _choice(lambda: tuple(fz.NOISE_SPECTRA)),
       "noise spectrum shape", "noise_spectrum"),
    _K("forcing", "noise_band_hz", "[low, high]", [0.1, 30.0], "Hz", _band, "noise band", "noise_band_hz"),
    _K("forcing", "threshold", "number", None, "", _as_is, "air-jet option", "waveform_options"),
    _K("forcing", "response_hz", "number", None, "Hz", _as_is, "air-jet option", "waveform_options"),
    _K("forcing", "n_harmonics", "integer", None, "", _as_is, "air-jet option", "waveform_options"),
    _K("forcing", "phase_rad", "number", None, "rad", _as_is, "sine option", "waveform_options"),
    _K("probes", "x_m", "list of numbers", REQUIRED, "m", _positions,
       "probe positions downstream of the nozzle", "probe_x_m"),
    _K("record", "duration_s", "number", REQUIRED, "s", _number(positive=True), "record length", "duration_s"),
    _K("record", "fs_hz", "number", REQUIRED, "Hz", _number(positive=True), "acquisition rate", "fs_hz"),
    _K("record", "seed", "integer", None, "", _seed, "seed of the noise and the detector", "seed"),
    _K("record", "flow_fs_hz", "number", None, "Hz", _number(positive=True),
       "rate of the flow series handed to the detector (chosen when absent)", "flow_fs_hz"),
)
"""The scene schema: every key of a scene file, read, defaulted, checked and written from this table.

``[detector]`` holds :class:`granchute.optics.Detector` settings, checked against its fields.
"""

SCENE_TABLES = ("flow", "forcing", "probes", "record", "detector")
"""Tables of a scene file; ``flow``, ``probes`` and ``record`` are required."""

_BY_KEY = {k.key: k for k in SCENE_KEYS}
WAVEFORM_OPTIONS = {"air-jet": {"threshold", "response_hz", "n_harmonics"}, "sine": {"phase_rad"}}
"""The ``[forcing]`` keys that apply to each waveform."""


def override_values(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Scene attribute values of file keys given as overrides (``froude`` and ``h_mm`` replace each other)."""
    unknown = sorted(set(overrides) - set(_BY_KEY))
    if unknown:
        raise OptionError(f"unknown scene keys {unknown}; known keys are {sorted(_BY_KEY)}")
    if "froude" in overrides and "h_mm" in overrides:
        raise SceneError("give froude or h_mm, not both")
    values: dict[str, Any] = {}
    if "froude" in overrides:
        values.update(h_m=None, velocity_m_s=None)
    if "h_mm" in overrides:
        values["froude"] = None
    for key, raw in overrides.items():
        spec = _BY_KEY[key]
        if spec.attr == "waveform_options":
            raise OptionError(f"{key!r} is a waveform option: set it in the scene's [forcing] table")
        values[spec.attr] = spec.read(raw)
    return values


def scene_tables(**keys: Any) -> dict[str, dict[str, Any]]:
    """Scene tables holding the given file keys, each in its table (a partial scene: a campaign's base)."""
    unknown = sorted(set(keys) - set(_BY_KEY))
    if unknown:
        raise OptionError(f"unknown scene keys {unknown}; known keys are {sorted(_BY_KEY)}")
    tables: dict[str, dict[str, Any]] = {}
    for key, value in keys.items():
        tables.setdefault(_BY_KEY[key].table, {})[key] = value
    return tables


def read_document(source: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The tables of a scene (a copy of a mapping, or a TOML file) and how to name it in messages."""
    if isinstance(source, Mapping):
        return copy.deepcopy(dict(source)), "scene"
    return load_toml(source, what="scene"), str(source)


def check_layout(doc: Mapping[str, Any], given: set[str]) -> None:
    """Known tables and keys, the required tables, and every required key present (in ``doc`` or ``given``)."""
    unknown = sorted(set(doc) - set(SCENE_TABLES))
    if unknown:
        raise SceneError(f"unknown tables {unknown}; a scene has {sorted(SCENE_TABLES)}")
    for name in ("flow", "probes", "record"):
        if name not in doc:
            raise SceneError(f"missing table [{name}]")
    for name in SCENE_TABLES:
        if not isinstance(doc.get(name, {}), Mapping):
            raise SceneError(f"[{name}] must be a table")
        known = sorted(k.key for k in SCENE_KEYS if k.table == name)
        if name == "detector" and doc.get(name):
            from granchute.optics import Detector

            known = sorted(f.name for f in fields(Detector))
        bad = sorted(set(doc.get(name, {})) - set(known))
        if bad:
            raise SceneError(f"unknown keys {bad} in [{name}]; known keys are {known}")
    for spec in SCENE_KEYS:
        if spec.default is REQUIRED and spec.key not in doc[spec.table] and spec.key not in given:
            unit = f" in {spec.unit}" if spec.unit else ""
            raise SceneError(f"[{spec.table}] needs {spec.key} ({spec.doc}{unit})")
    forcing = doc.get("forcing", {})
    if ("frequency_hz" in forcing or "frequency_hz" in given) and not ({"amplitude_mm"} & (set(forcing) | given)):
        raise SceneError("[forcing] frequency_hz needs amplitude_mm (amplitude of the fundamental at x = 0)")


def read_values(doc: Mapping[str, Any]) -> dict[str, Any]:
    """Every Scene attribute from the tables: each key through its validator, defaults filled in."""
    values: dict[str, Any] = {"waveform_options": {}, "detector": dict(doc.get("detector", {}))}
    for spec in SCENE_KEYS:
        table = doc.get(spec.table, {})
        if spec.attr == "waveform_options":
            if spec.key in table:
                values["waveform_options"][spec.key] = table[spec.key]
        elif spec.key in table:
            values[spec.attr] = spec.read(table[spec.key])
        elif spec.default is not REQUIRED:
            values[spec.attr] = None if spec.default is None else spec.read(spec.default)
    return values
