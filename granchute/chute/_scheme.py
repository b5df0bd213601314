"""The scheme's parameters in one typed structure, shared by the numpy and the numba stepper.

:class:`SchemeParameters` is a NamedTuple of floats, flags, the sponge arrays and the nested
:class:`FrictionParameters`. The numpy stepper reads its fields; the numba stepper gets its scalars as
one record with the same field names (:func:`scheme_record`): numba reads a record's fields by name
in nopython mode, and a one-element structured array dispatches in under 1 us, where the nested
NamedTuple itself takes 3-8 us per call (against about 110 us for a whole step at 2000 cells).
The numerics are described in ``docs/solver.md``.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from granchute.chute._kernels import KOREN, MC, MINMOD, NONE, VANLEER, wave_speed
from granchute.chute.friction import FrictionLaw

__all__ = ["LIMITER_CODES", "NG", "FrictionParameters", "SchemeParameters", "StepResult", "Stepper",
           "friction_parameters", "max_wave_speed", "scheme_record", "stage_times"]

FloatArray = NDArray[np.float64]

NG = 2
"""Ghost cells per side."""

LIMITER_CODES: dict[str, int] = {"mc": MC, "minmod": MINMOD, "vanleer": VANLEER, "none": NONE, "koren": KOREN}
"""Limiter name -> integer code of the compiled kernel."""


class FrictionParameters(NamedTuple):
    """The coefficients of :class:`~granchute.chute.friction.FrictionLaw` as plain numbers.

    ``tan1, tan2, tan3``: tan d1, d2, d3; ``L_m`` [m]; ``beta, gamma, kappa``; ``froude_join``: Fr*;
    ``static``: whether the static branch is on.
    """

    tan1: float
    tan2: float
    tan3: float
    L_m: float
    beta: float
    gamma: float
    kappa: float
    froude_join: float
    static: bool


def friction_parameters(law: FrictionLaw) -> FrictionParameters:
    """The numbers of ``law`` for the compiled kernel."""
    return FrictionParameters(law.tan1, law.tan2, law.tan3, law.L_m, law.beta, law.gamma, law.kappa,
                              law.froude_join, bool(law.static))


class SchemeParameters(NamedTuple):
    """Everything a time step needs besides the fields, the time step and the inlet ghosts.

    Attributes
    ----------
    dx : float
        Cell size [m].
    gp : float
        g cos(theta) [m/s^2].
    tan_t : float
        tan(theta).
    alpha : float
        Shape factor.
    nu : float
        Viscosity [m^{3/2}/s] (0: inviscid).
    h_dry : float
        Thickness below which a cell is empty [m].
    base_h, base_q : float
        Base state [m], [m^2/s]: the sponge's target.
    limiter : int
        :data:`LIMITER_CODES` of the reconstruction.
    rk3 : bool
        SSP-RK3 (True) or SSP-RK2.
    trapezoidal : bool
        Trapezoidal rule on the flowing branch of the friction step (False: backward Euler).
    periodic : bool
        Periodic box (True) or inflow / outflow.
    friction : FrictionParameters
        The friction law.
    sponge_idx : ndarray of int64
        Cells of the sponge layer (empty without one).
    sponge_rate : ndarray
        Relaxation rate of each sponge cell [1/s].
    """

    dx: float
    gp: float
    tan_t: float
    alpha: float
    nu: float
    h_dry: float
    base_h: float
    base_q: float
    limiter: int
    rk3: bool
    trapezoidal: bool
    periodic: bool
    friction: FrictionParameters
    sponge_idx: NDArray[np.int64]
    sponge_rate: FloatArray


def scheme_record(p: SchemeParameters) -> NDArray[np.void]:
    """The scalar fields of ``p``, the friction's included, as a one-element structured array.

    Field names are those of :class:`SchemeParameters` and :class:`FrictionParameters` (floats as
    float64, ints as int64, flags as bool); the sponge arrays stay outside.
    """
    items = [(k, v) for k, v in p._asdict().items() if k not in ("friction", "sponge_idx", "sponge_rate")]
    items += list(p.friction._asdict().items())
    kinds = [(k, "?" if isinstance(v, bool | np.bool_) else "i8" if isinstance(v, int | np.integer) else "f8")
             for k, v in items]
    rec = np.zeros(1, dtype=np.dtype(kinds))
    for k, v in items:
        rec[k] = v
    return rec


class StepResult(NamedTuple):
    """What one time step returns: the new fields and the quantities the time loop needs.

    ``mass_in``, ``mass_out``: mass through the first and last faces over the step [m^2];
    ``mass_sponge``: mass the sponge added [m^2]; ``h_min``, ``h_max`` [m]; ``s_max``: largest wave
    speed |alpha u| + sqrt(alpha (alpha - 1) u^2 + g cos(theta) h) [m/s], for the next time step.
    """

    h: FloatArray
    q: FloatArray
    mass_in: float
    mass_out: float
    mass_sponge: float
    h_min: float
    h_max: float
    s_max: float


class Stepper(Protocol):
    """One Strang-split time step: friction half step, SSP Runge-Kutta transport, sponge, friction half step."""

    def step(self, h: FloatArray, q: FloatArray, t: float, dt: float) -> StepResult:
        """Advance (h, q) from t to t + dt (the arrays may be updated in place)."""
        ...  # pragma: no cover


def stage_times(t: float, dt: float, rk3: bool) -> tuple[float, ...]:
    """Times of the Runge-Kutta stages at which the inlet ghosts are taken [s]."""
    return (t, t + dt, t + 0.5 * dt) if rk3 else (t, t + dt)


def max_wave_speed(h: FloatArray, q: FloatArray, p: SchemeParameters) -> float:
    """Largest |alpha u| + sqrt(alpha (alpha - 1) u^2 + g cos(theta) h) over the cells [m/s]."""
    return float(np.max(wave_speed(h, q, p.alpha, p.gp, p.h_dry)))
