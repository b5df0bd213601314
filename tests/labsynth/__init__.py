"""Lab-like photodetector recordings with a planted answer, and writers of the layouts lab DAQs produce.

Written from the physics and the DAQ conventions alone (no granchute code), so the tests that use it
check granchute against an independent description of a real bench.
"""

from tests.labsynth.generator import calibration_table, lab_dark_recording, lab_recording, lock_in
from tests.labsynth.layouts import (
    write_canonical_npz,
    write_euro_csv,
    write_hdf5,
    write_mat_v5,
    write_mat_v73,
    write_scope_csv,
    write_tdms,
    write_tdms_groups,
)

__all__ = [
    "calibration_table",
    "lab_dark_recording",
    "lab_recording",
    "lock_in",
    "write_canonical_npz",
    "write_euro_csv",
    "write_hdf5",
    "write_mat_v5",
    "write_mat_v73",
    "write_scope_csv",
    "write_tdms",
    "write_tdms_groups",
]
