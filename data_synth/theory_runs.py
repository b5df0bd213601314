"""A planted campaign run at the analysis level: theory sigma and v_phi plus calibrated Gaussian errors.

This stands in for "simulate + analyse" when a test exercises the campaign machinery (executors,
storage, resume, Dask) rather than the physics: each call returns the rows an analysis of the scene
would return, with the theory's values (viscous model) perturbed by the stated 1-sigma errors,
seeded by the scene's seed. ``GRANCHUTE_FAKE_RUN_S`` adds a delay per run (to interrupt campaigns).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from granchute import theory

SIGMA_ERR_PER_M = 0.05
"""1-sigma error of sigma for a 10 s record; it scales as (10 s / duration)^(1/2), as statistics do."""
VPHI_REL_ERR = 1e-3


def planted_run(scene: dict[str, Any], speed_guess_m_s: float | None,
                speed_guess_source: str | None) -> list[dict[str, Any]]:
    """Rows of one run: the fundamental's multi-probe fit, sigma and v_phi from theory plus noise."""
    delay = float(os.environ.get("GRANCHUTE_FAKE_RUN_S", "0"))
    if delay:
        time.sleep(delay)
    flow = scene["flow"]
    f = float(scene["forcing"]["frequency_hz"])
    st = theory.flow_state(flow.get("material", "glass-beads"), flow["theta_deg"], froude=flow.get("froude"),
                           h_m=None if flow.get("h_mm") is None else flow["h_mm"] * 1e-3,
                           alpha=flow.get("alpha", 1.0), model=flow.get("model", "viscous"))
    curve = theory.dispersion(st, [f])
    rng = np.random.default_rng(int(scene["record"]["seed"]))
    scale = (10.0 / float(scene["record"].get("duration_s", 10.0))) ** 0.5
    s_err, v_err = SIGMA_ERR_PER_M * scale, VPHI_REL_ERR * scale
    sigma = float(curve.sigma_per_m[0]) + rng.normal(0, s_err)
    v = float(curve.phase_velocity_m_s[0]) * (1 + rng.normal(0, v_err))
    return [{"recording": None, "harmonic": 1, "frequency_hz": f, "probe_indices": "0,1,2", "method": "fit",
             "extraction": "lsq", "sigma_per_m": sigma, "sigma_err_per_m": s_err,
             "phase_velocity_m_s": v, "phase_velocity_err_m_s": v_err * v,
             "cycle_resolution": speed_guess_source, "cycle_margin": None,
             "froude": st.froude, "h_m": st.h_m, "velocity_m_s": st.u_m_s,
             "speed_guess_m_s": speed_guess_m_s, "speed_guess_source": speed_guess_source}]
