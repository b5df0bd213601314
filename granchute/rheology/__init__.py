"""Rheology from measured cutoffs: which nu, alpha (and beta) of the depth-averaged model the data prefer.

Forterre & Pouliquen (2003, §5-§7) test the depth-averaged model with the friction law against the
measured instability: the threshold, the cutoff frequency and the dispersion relation. This package
turns the measurement back into the model's parameters: a weighted fit of ``nu_factor`` (a multiplier
of Gray & Edwards' 2014 viscosity), the shape factor ``alpha`` and optionally the velocity law's
``beta`` to measured cutoffs f_c(theta, F), and optionally to sigma(f) and v_phi(f), with errors in
both variables, the parameter covariance, chi^2, a test of the defaults, and a chi^2 profile per
parameter (docs/rheology.md).

The package's parts:

- ``_data``: the observation table, its readers (a campaign OUTDIR, a CSV table) and the paper's own
  numbers at 29 deg (:data:`PAPER_29DEG`);
- ``_model``: the viscous theory evaluated at the observations, and the effective covariance;
- ``_fit``: the fit, its profiles and its result.

On the analysis side: it uses :mod:`granchute.theory` and :mod:`granchute.materials` only.
"""

from __future__ import annotations

from granchute.rheology._data import (
    CSV_COLUMNS,
    KINDS,
    PAPER_29DEG,
    Observations,
    paper_29deg,
    read_campaign_cutoffs,
    read_cutoff_table,
    read_sources,
)
from granchute.rheology._data import observations_from_frame as observations_from_frame
from granchute.rheology._fit import ParameterProfile, RheologyFit, fit_rheology
from granchute.rheology._model import DEFAULTS, PARAMETERS

__all__ = [
    "CSV_COLUMNS",
    "DEFAULTS",
    "KINDS",
    "PAPER_29DEG",
    "PARAMETERS",
    "Observations",
    "ParameterProfile",
    "RheologyFit",
    "fit_rheology",
    "paper_29deg",
    "read_campaign_cutoffs",
    "read_cutoff_table",
    "read_sources",
]
