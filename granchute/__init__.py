"""granchute: a virtual granular chute and the signal-processing chain that measures it.

The public faces are re-exported here and loaded on first use (PEP 562), so that importing
granchute costs nothing and has no side effects: ``granchute analyze`` never loads the theory, and
no command loads the virtual chute unless it runs one. Modules: ``materials``, ``theory``,
``recording``, ``calibration``, ``optics``, ``signal``, ``dispersion``, ``threshold``, ``rheology``,
``chute``, ``scene``, ``campaign``, ``planner``, ``plots``, ``report``. The user's method reference is in ``docs/``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_FACES = {
    "DataQualityWarning": "granchute.errors",
    "GranchuteError": "granchute.errors",
    "OptionError": "granchute.errors",
    "PhysicsDomainError": "granchute.errors",
    "RecordingError": "granchute.errors",
    "ThresholdError": "granchute.errors",
    "GLASS_BEADS": "granchute.materials",
    "MATERIALS": "granchute.materials",
    "SAND": "granchute.materials",
    "Material": "granchute.materials",
    "get_material": "granchute.materials",
    "Recording": "granchute.recording",
    "read_recording": "granchute.recording",
    "write_recording": "granchute.recording",
    "critical_froude": "granchute.theory",
    "critical_thickness_m": "granchute.theory",
    "cutoff_frequency_hz": "granchute.theory",
    "flow_state": "granchute.theory",
}
_MODULES = ("materials", "theory", "recording", "calibration", "optics", "signal", "dispersion", "threshold",
            "rheology", "chute", "scene", "campaign", "planner", "plots", "report", "errors")

__all__ = [  # noqa: RUF022 - faces, then modules
    "GLASS_BEADS", "MATERIALS", "SAND", "DataQualityWarning", "GranchuteError", "Material", "OptionError",
    "PhysicsDomainError", "Recording", "RecordingError", "ThresholdError", "__version__", "critical_froude",
    "critical_thickness_m", "cutoff_frequency_hz", "flow_state", "get_material", "read_recording",
    "write_recording",
    "calibration", "campaign", "chute", "dispersion", "errors", "materials", "optics", "planner", "plots",
    "recording", "report", "rheology", "scene", "signal", "theory", "threshold",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from granchute.errors import DataQualityWarning as DataQualityWarning
    from granchute.errors import GranchuteError as GranchuteError
    from granchute.errors import OptionError as OptionError
    from granchute.errors import PhysicsDomainError as PhysicsDomainError
    from granchute.errors import RecordingError as RecordingError
    from granchute.errors import ThresholdError as ThresholdError
    from granchute.materials import GLASS_BEADS as GLASS_BEADS
    from granchute.materials import MATERIALS as MATERIALS
    from granchute.materials import SAND as SAND
    from granchute.materials import Material as Material
    from granchute.materials import get_material as get_material
    from granchute.recording import Recording as Recording
    from granchute.recording import read_recording as read_recording
    from granchute.recording import write_recording as write_recording
    from granchute.theory import critical_froude as critical_froude
    from granchute.theory import critical_thickness_m as critical_thickness_m
    from granchute.theory import cutoff_frequency_hz as cutoff_frequency_hz
    from granchute.theory import flow_state as flow_state


def __getattr__(name: str) -> Any:
    if name in _FACES:
        value = getattr(importlib.import_module(_FACES[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(f"granchute.{name}")
    else:
        raise AttributeError(f"module 'granchute' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
