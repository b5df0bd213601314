"""Beer–Lambert's law, its inverse, and the calibration of figure 4: what a lab needs to turn light into h.

The chute is lit from above by a parallel beam; photodetectors below the (transparent) plate see
the light transmitted through the layer (Forterre & Pouliquen 2003, §3.2 and figure 4):

    I = I0 exp(-h / L_a)                                                    (§3.2, figure 4)

with L_a = 7.40 d for glass beads and 1.82 d for sand (:attr:`granchute.materials.Material.la_m`).

This package holds

- the law, :func:`transmitted_intensity`, and its inverse :func:`thickness_from_intensity`;
- the calibration fit of figure 4, :func:`fit_calibration`: (I0, L_a) from (h, I) pairs of static
  and flowing layers, with their covariance (:class:`Calibration`);
- a bench's calibration, one fit per probe and their common L_a (:class:`CalibrationSet`), made
  from a table (:func:`calibrate_from_table`) or from one recording per layer
  (:func:`calibrate_from_recordings`, with :func:`mean_light`), written and read as
  CALIBRATION.toml (:meth:`CalibrationSet.write_toml`, :func:`load_calibration`), and the mean
  layer thickness it gives from a recording's mean light (:meth:`CalibrationSet.mean_thickness_m`).

The forward law lives here beside its inverse, not in the detector model: the calibration fits it
(:meth:`Calibration.predict`), and a lab checking its calibration needs it without the simulator.
The virtual detector (:mod:`granchute.optics`) re-exports these names.

It is on the analysis side: it imports only :mod:`granchute.recording` (when a file is read),
:mod:`granchute.errors` and the private numerical and file helpers, never the simulator (chute,
scene, optics).
"""

from __future__ import annotations

from granchute.calibration._bench import (
    CalibrationSet,
    ProbeCalibration,
    calibrate_from_recordings,
    calibrate_from_table,
    load_calibration,
)
from granchute.calibration._law import (
    CALIBRATION_METHODS,
    Calibration,
    CalibrationError,
    CalibrationMethod,
    _positive,  # noqa: F401  (the detector model's argument check, kept importable here)
    fit_calibration,
    thickness_from_intensity,
    transmitted_intensity,
)
from granchute.calibration._light import mean_light, mean_light_of_file

__all__ = [
    "CALIBRATION_METHODS",
    "Calibration",
    "CalibrationError",
    "CalibrationMethod",
    "CalibrationSet",
    "ProbeCalibration",
    "calibrate_from_recordings",
    "calibrate_from_table",
    "fit_calibration",
    "load_calibration",
    "mean_light",
    "mean_light_of_file",
    "thickness_from_intensity",
    "transmitted_intensity",
]

for _name in __all__:  # documented, and shown in reprs, under the public module
    _obj = globals()[_name]
    if getattr(_obj, "__module__", "").startswith("granchute.calibration."):
        _obj.__module__ = __name__
del _name, _obj
