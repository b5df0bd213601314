"""granchute: a virtual granular chute and the signal-processing chain that measures it.

The public faces are re-exported here; importing granchute has no side effects and loads only
the foundation (materials, theory, recording). The signal chain and the virtual chute are imported
on use: ``from granchute import signal`` or ``from granchute.chute import solver``.
"""

from granchute import theory
from granchute.errors import (
    DataQualityWarning,
    GranchuteError,
    PhysicsDomainError,
    RecordingError,
)
from granchute.materials import GLASS_BEADS, MATERIALS, SAND, Material, get_material
from granchute.recording import Recording, read_recording, write_recording
from granchute.theory import (
    critical_froude,
    critical_thickness_m,
    cutoff_frequency_hz,
    flow_state,
)

__version__ = "0.1.0"

__all__ = [
    "GLASS_BEADS",
    "MATERIALS",
    "SAND",
    "DataQualityWarning",
    "GranchuteError",
    "Material",
    "PhysicsDomainError",
    "Recording",
    "RecordingError",
    "__version__",
    "critical_froude",
    "critical_thickness_m",
    "cutoff_frequency_hz",
    "flow_state",
    "get_material",
    "read_recording",
    "theory",
    "write_recording",
]
