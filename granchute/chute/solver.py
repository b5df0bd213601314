"""Nonlinear finite-volume solver of the depth-averaged granular flow equations.

Equations (Forterre & Pouliquen 2003, eq. 4.1-4.2, with K = 1, plus the viscous term of Gray & Edwards
2014, REFERENCE §2), for h(x, t) and q = h u:

    dh/dt + dq/dx = 0,
    dq/dt + d/dx(alpha q^2/h + g cos(theta) h^2 / 2) = g cos(theta) h (tan theta - mu(h, u) sgn u)
                                                     + d/dx(nu h^{3/2} du/dx).

Scheme (REFERENCE §4):

* MUSCL reconstruction of h and q: by default the third-order kappa = 1/3 upwind-biased reconstruction
  limited by Koren's limiter (``"koren"``), or the second-order slope limiters ``"mc"``, ``"minmod"``,
  ``"vanleer"``, or ``"none"`` (the unlimited central slope); HLL fluxes with the wave speeds of the alpha
  system, alpha u +/- sqrt(alpha (alpha - 1) u^2 + g cos(theta) h); second-order central viscous face
  fluxes; all advanced by the three-stage third-order SSP Runge-Kutta method of Shu & Osher (1988)
  (``"ssp-rk3"``, default) or Heun's two-stage method (``"ssp-rk2"``);
* friction and gravity as a pointwise source, Strang-split around the transport step: half steps
  solved implicitly per cell, by the trapezoidal rule (second order; a quadratic in closed form,
  :meth:`granchute.chute.friction.FrictionLaw.trapezoidal_speed`) on the flowing branch, and by
  backward Euler with the Coulomb static test where a cell is at rest, stops or is in the static
  interpolation region (:mod:`granchute.chute.friction`). A cell stays at rest while
  |u* + s g cos(theta) tan(theta)| <= s g cos(theta) mu_s(h) over a sub-step s (Bouchut / Mangeney);
* well-balanced: a uniform steady flow has identical face fluxes (their differences vanish exactly)
  and is a fixed point of the friction step, so it stays uniform to round-off;
* boundaries: periodic, or open with an inflow (:class:`ModeInflow`: the discharge of the forced
  downstream mode, or :class:`DischargeInflow`: any prescribed q(t)), the characteristic count chosen
  from the base state (subcritical: q imposed and h extrapolated; supercritical: h and q imposed), and a
  zero-gradient outflow behind a sponge layer that relaxes to the base state (non-reflecting);
* adaptive time step dt = min(cfl dx / max|lambda|, viscous_safety dx^2 / (2 max nu sqrt(h)));
* probes record h(x_p, t) only, linearly interpolated in space between cell centres (constant within
  the first and last half cells) and in time
  between steps, at the requested output rate; fields are kept only when asked (``store_final``);
* a mass-balance check: M(t) - M(0) - (inflow - outflow) - sponge source, relative to M(0).

Solvers are registered by name in :data:`SOLVERS`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.chute.forcing import InletSignal
from granchute.chute.friction import FrictionLaw
from granchute.chute.linear import discharge_ratio_m_s, transfer
from granchute.errors import NumericalError, PhysicsDomainError
from granchute.materials import GRAVITY_M_S2, Material
from granchute.theory import FlowState, gravity_wave_speeds

__all__ = [
    "INTEGRATORS",
    "LIMITERS",
    "SOLVERS",
    "DischargeInflow",
    "Inflow",
    "Limiter",
    "ModeInflow",
    "Problem",
    "Solution",
    "SolverConfig",
    "numba_available",
    "solve",
]

log = logging.getLogger("granchute.chute")

FloatArray = NDArray[np.float64]
Limiter = Literal["koren", "mc", "minmod", "vanleer", "none"]
LIMITERS: tuple[Limiter, ...] = ("koren", "mc", "minmod", "vanleer", "none")
Integrator = Literal["ssp-rk3", "ssp-rk2"]
INTEGRATORS: tuple[Integrator, ...] = ("ssp-rk3", "ssp-rk2")
NG = 2  # ghost cells per side


# =============================================================================== inflow
class Inflow(Protocol):
    """Gives the two inlet ghost cells at time t (outermost first, x = -3dx/2 and -dx/2)."""

    def ghost_values(self, t_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """(h, q, relative): ghost q [m^2/s], and ghost h [m], or, when ``relative``, the ghost h minus
        the first interior cell's h (the outgoing characteristic extrapolated: subcritical inflow)."""
        ...  # pragma: no cover


def _ramp(t: float, ramp_s: float) -> float:
    if ramp_s <= 0 or t >= ramp_s:
        return 1.0
    if t <= 0:
        return 0.0
    x = t / ramp_s
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True, eq=False)
class DischargeInflow:
    """A prescribed discharge q(t) [m^2/s] (and, for supercritical inflow, thickness h(t) [m]).

    Subcritical inflow (``h_m_of_t`` None) imposes q only and extrapolates h from the first cell (the
    outgoing characteristic); supercritical inflow imposes both (REFERENCE §4).
    """

    q_m2_s_of_t: Callable[[float], float]
    h_m_of_t: Callable[[float], float] | None = None

    def ghost_values(self, t_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """Ghost values at time ``t_s`` (see :class:`Inflow`)."""
        q = float(self.q_m2_s_of_t(t_s))
        if self.h_m_of_t is None:
            return np.zeros(2), np.array([q, q]), True
        h = float(self.h_m_of_t(t_s))
        return np.array([h, h]), np.array([q, q]), False


@dataclass(frozen=True, eq=False)
class ModeInflow:
    """The forced downstream mode of the linear theory, imposed in the inlet ghost cells.

    The ghosts at x_g = -dx/2, -3dx/2 receive h0 + dh(x_g, t) and q0 + dq(x_g, t) of the mode
    dh = sum Re[c exp(i(k x - w t))], dq = (w/k) dh (:mod:`granchute.chute.linear`), multiplied by a
    smooth switch-on ramp. Subcritical inflow keeps the first cell's thickness deviation from the mode
    (the outgoing characteristic is extrapolated) and imposes the discharge; supercritical inflow imposes
    both. At x = 0 this is the prescribed discharge q(t) = q0 + dq(0, t) of the forcing.
    """

    state: FlowState
    inlet: InletSignal
    dx_m: float
    ramp_s: float = 0.5
    supercritical: bool = field(init=False)
    _amp_h: NDArray[np.complex128] = field(init=False, repr=False)
    _amp_q: NDArray[np.complex128] = field(init=False, repr=False)
    _w: FloatArray = field(init=False, repr=False)
    _noise_h: FloatArray | None = field(init=False, repr=False)
    _noise_q: FloatArray | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        st = self.state
        cm = float(gravity_wave_speeds(st.froude, st.alpha)[1])
        object.__setattr__(self, "supercritical", cm > 0)
        x = np.array([-1.5 * self.dx_m, -0.5 * self.dx_m, 0.5 * self.dx_m])
        per = self.inlet.periodic
        if per is not None:
            tr = transfer(st, per.frequencies_hz)
            ratio = discharge_ratio_m_s(st, per.frequencies_hz)
            g = np.where(tr.kept[np.newaxis, :], np.exp(1j * np.multiply.outer(x, tr.k_per_m)), 0.0)
            amp_h = g * per.coefficients_m[np.newaxis, :]
            object.__setattr__(self, "_amp_h", amp_h)
            object.__setattr__(self, "_amp_q", amp_h * ratio[np.newaxis, :])
            object.__setattr__(self, "_w", 2.0 * math.pi * per.frequencies_hz)
        else:
            object.__setattr__(self, "_amp_h", np.zeros((3, 0), dtype=np.complex128))
            object.__setattr__(self, "_amp_q", np.zeros((3, 0), dtype=np.complex128))
            object.__setattr__(self, "_w", np.zeros(0))
        nz = self.inlet.noise
        if nz is not None:
            freqs, spec = nz.spectrum()
            tr = transfer(st, freqs)
            ratio = discharge_ratio_m_s(st, freqs)
            g = np.where(tr.kept[np.newaxis, :], np.exp(1j * np.multiply.outer(x, tr.k_per_m)), 0.0)
            n = nz.samples_m.size

            def series(c: NDArray[np.complex128]) -> FloatArray:
                full = np.conj(c) * (n / 2.0)
                full[:, 0] *= 2.0
                if n % 2 == 0:
                    full[:, -1] *= 2.0
                return np.fft.irfft(full, n, axis=1)

            object.__setattr__(self, "_noise_h", series(g * spec))
            object.__setattr__(self, "_noise_q", series(g * spec * ratio))
        else:
            object.__setattr__(self, "_noise_h", None)
            object.__setattr__(self, "_noise_q", None)

    def perturbation(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """dh, dq of the mode at x = -3dx/2, -dx/2, +dx/2 and time t (ramp included)."""
        r = _ramp(t_s, self.ramp_s)
        ph = np.exp(-1j * self._w * t_s)
        dh = np.real(self._amp_h @ ph)
        dq = np.real(self._amp_q @ ph)
        if self._noise_h is not None and self._noise_q is not None and self.inlet.noise is not None:
            nz = self.inlet.noise
            n = nz.samples_m.size
            pos = (t_s * nz.fs_hz) % n
            i0 = int(pos) % n
            wgt = pos - math.floor(pos)
            i1 = (i0 + 1) % n
            dh = dh + self._noise_h[:, i0] * (1 - wgt) + self._noise_h[:, i1] * wgt
            dq = dq + self._noise_q[:, i0] * (1 - wgt) + self._noise_q[:, i1] * wgt
        return r * dh, r * dq

    def ghost_values(self, t_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """Ghost values at time ``t_s`` (see :class:`Inflow`)."""
        st = self.state
        dh, dq = self.perturbation(t_s)
        q = st.h_m * st.u_m_s + dq[:2]
        if self.supercritical:
            return st.h_m + dh[:2], q, False
        return dh[:2] - dh[2], q, True


# =============================================================================== problem
@dataclass(frozen=True, eq=False)
class Problem:
    """A chute problem for :func:`solve`.

    Attributes
    ----------
    material : Material
        The granular material (friction law and static branch parameters).
    theta_deg : float
        Inclination [deg].
    base_h_m, base_u_m_s : float
        Base state [m], [m/s]: the initial uniform state, the sponge's target and the inflow's mean.
    alpha : float
        Shape factor <u^2>/<u>^2.
    nu_m32_s : float
        Viscosity nu [m^{3/2}/s] of the term d/dx(nu h^{3/2} du/dx); 0 switches it off (inviscid).
    static_branch : bool
        Use the static branch of the friction (material can stop).
    boundary : {"periodic", "open"}
        Periodic box, or inflow at x = 0 and outflow at x = L.
    inflow : Inflow or None
        Inlet condition for ``boundary="open"`` (default: the constant base discharge).
    sponge_length_m : float
        Length of the sponge layer at the outlet [m] (open boundaries only).
    sponge_rate_per_s : float
        Largest relaxation rate in the sponge [1/s]; it grows as ((x - x_s)/L_s)^2.
    """

    material: Material
    theta_deg: float
    base_h_m: float
    base_u_m_s: float
    alpha: float = 1.0
    nu_m32_s: float = 0.0
    static_branch: bool = True
    boundary: Literal["periodic", "open"] = "periodic"
    inflow: Inflow | None = None
    sponge_length_m: float = 0.0
    sponge_rate_per_s: float = 30.0

    @classmethod
    def from_state(cls, material: Material, state: FlowState, **options: object) -> Problem:
        """A problem on the base state of :func:`granchute.theory.flow_state` (nu from its model)."""
        return cls(material=material, theta_deg=state.theta_deg, base_h_m=state.h_m, base_u_m_s=state.u_m_s,
                   alpha=state.alpha, nu_m32_s=state.nu_m32_s, **options)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SolverConfig:
    """Numerical settings of :func:`solve`.

    Attributes
    ----------
    cfl : float
        Courant number of the transport step (<= 0.5 for the limited MUSCL / SSP-RK schemes).
    limiter : {"koren", "mc", "minmod", "vanleer", "none"}
        Reconstruction. ``"koren"`` (default): the third-order kappa = 1/3 upwind-biased reconstruction,
        limited by Koren's phi(r) = max(0, min(2r, (1 + 2r)/3, 2)); the others are second-order slope
        limiters; ``"none"`` is the unlimited central slope (smooth problems only).
    integrator : {"ssp-rk3", "ssp-rk2"}
        Shu-Osher three-stage third-order (default) or Heun two-stage second-order SSP Runge-Kutta.
    viscous_safety : float
        Fraction of the explicit viscous limit dx^2 / (2 nu sqrt(h)) used.
    friction_scheme : {"trapezoidal", "backward-euler"}
        Implicit rule of the friction half steps on the flowing branch (static cells always use
        backward Euler with the Coulomb test).
    max_steps : int
        Refuse runs that would need more steps (NumericalError names the limiting constraint).
    check_every : int
        Steps between NaN checks (h >= 0 is checked every step).
    h_dry_m : float
        Below this thickness a cell is treated as empty (u = 0).
    backend : {"auto", "numpy", "numba"}
        ``"numba"``: the fused compiled step of :mod:`granchute.chute._numba` (about 8x faster at 2000
        cells; needs ``pip install 'granchute[fast]'``); ``"numpy"``: the vectorised reference path;
        ``"auto"``: numba when installed, numpy otherwise. Both give the same results to round-off.
    """

    cfl: float = 0.45
    limiter: Limiter = "koren"
    integrator: Integrator = "ssp-rk3"
    viscous_safety: float = 0.5
    friction_scheme: Literal["trapezoidal", "backward-euler"] = "trapezoidal"
    max_steps: int = 5_000_000
    check_every: int = 25
    h_dry_m: float = 1e-9
    backend: Literal["auto", "numpy", "numba"] = "auto"

    def __post_init__(self) -> None:
        if not 0 < self.cfl <= 0.5:
            raise PhysicsDomainError(f"cfl={self.cfl!r} must lie in (0, 0.5] for the limited MUSCL / SSP-RK schemes")
        if self.limiter not in LIMITERS:
            raise PhysicsDomainError(f"limiter={self.limiter!r} is not one of {LIMITERS}")
        if self.integrator not in INTEGRATORS:
            raise PhysicsDomainError(f"integrator={self.integrator!r} is not one of {INTEGRATORS}")
        if not 0 < self.viscous_safety <= 1:
            raise PhysicsDomainError(f"viscous_safety={self.viscous_safety!r} must lie in (0, 1]")
        if self.friction_scheme not in ("trapezoidal", "backward-euler"):
            raise PhysicsDomainError(f"friction_scheme={self.friction_scheme!r} is not trapezoidal or backward-euler")


@dataclass(frozen=True, eq=False)
class Solution:
    """Probe traces and run statistics of :func:`solve`.

    Attributes
    ----------
    t_s : ndarray, shape (n_t,)
        Output times [s].
    probe_x_m : ndarray, shape (n_probes,)
        Probe positions [m].
    h_m : ndarray, shape (n_probes, n_t)
        Thickness at the probes [m].
    n_cells : int
        Cells of the grid.
    dx_m : float
        Cell size [m].
    n_steps : int
        Time steps taken.
    dt_min_s, dt_max_s : float
        Smallest and largest step [s].
    steps_limited_by : dict
        Steps whose dt was set by ``"cfl"``, ``"viscous"`` or ``"output"`` (the end time).
    mass_initial_m2, mass_final_m2, mass_inflow_m2, mass_outflow_m2, mass_sponge_m2 : float
        Mass budget per unit width [m^2].
    mass_balance_error : float
        |M(T) - M(0) - inflow + outflow - sponge| / M(0).
    min_h_m : float
        Smallest thickness met [m].
    wall_time_s : float
        Wall-clock time of the time loop [s].
    x_m, final_h_m, final_q_m2_s : ndarray or None
        Cell centres and final fields, only with ``store_final=True``.
    """

    t_s: FloatArray
    probe_x_m: FloatArray
    h_m: FloatArray
    n_cells: int
    dx_m: float
    n_steps: int
    dt_min_s: float
    dt_max_s: float
    steps_limited_by: dict[str, int]
    mass_initial_m2: float
    mass_final_m2: float
    mass_inflow_m2: float
    mass_outflow_m2: float
    mass_sponge_m2: float
    mass_balance_error: float
    min_h_m: float
    wall_time_s: float
    x_m: FloatArray | None = None
    final_h_m: FloatArray | None = None
    final_q_m2_s: FloatArray | None = None

    @property
    def cell_updates(self) -> int:
        """n_cells x n_steps."""
        return self.n_cells * self.n_steps

    @property
    def cell_updates_per_s(self) -> float:
        """Throughput [cell-updates/s]."""
        return self.cell_updates / max(self.wall_time_s, 1e-12)

    def to_dict(self) -> dict[str, object]:
        """Run statistics (no traces): grid, steps, dt limits, mass budget, throughput."""
        return {"n_cells": self.n_cells, "dx_m": self.dx_m, "n_steps": self.n_steps, "dt_min_s": self.dt_min_s,
                "dt_max_s": self.dt_max_s, "steps_limited_by": dict(self.steps_limited_by),
                "mass_balance_error": self.mass_balance_error, "min_h_m": self.min_h_m,
                "wall_time_s": self.wall_time_s, "cell_updates_per_s": self.cell_updates_per_s}


# =============================================================================== kernels
def _koren(a: FloatArray, b: FloatArray) -> FloatArray:
    """Slope toward the b side: kappa = 1/3 (third order) where smooth, limited by Koren's phi."""
    m = np.minimum(np.minimum(2.0 * np.abs(b), (np.abs(a) + 2.0 * np.abs(b)) / 3.0), 2.0 * np.abs(a))
    return np.where(a * b > 0, np.sign(a) * m, 0.0)


def _slopes(d_left: FloatArray, d_right: FloatArray, limiter: Limiter) -> tuple[FloatArray, FloatArray]:
    """Slopes (s, m) per cell: face values h + s/2 (right face) and h - m/2 (left face)."""
    if limiter == "koren":
        return _koren(d_left, d_right), _koren(d_right, d_left)
    s = _symmetric_slope(d_left, d_right, limiter)
    return s, s


def _symmetric_slope(d_left: FloatArray, d_right: FloatArray, limiter: Limiter) -> FloatArray:
    if limiter == "none":
        return 0.5 * (d_left + d_right)
    prod = d_left * d_right
    if limiter == "minmod":
        s = np.sign(d_left) * np.minimum(np.abs(d_left), np.abs(d_right))
    elif limiter == "vanleer":
        with np.errstate(divide="ignore", invalid="ignore"):
            s = 2.0 * prod / (d_left + d_right)
    else:  # mc
        c = 0.5 * (d_left + d_right)
        s = np.sign(c) * np.minimum(np.minimum(2.0 * np.abs(d_left), 2.0 * np.abs(d_right)), np.abs(c))
    return np.where(prod > 0, s, 0.0)


class _Kernel:
    """Preallocated transport operator on padded arrays of n + 4 cells."""

    def __init__(self, n: int, dx: float, gp: float, *, alpha: float, nu: float, limiter: Limiter, h_dry: float):
        self.n, self.dx, self.gp, self.alpha, self.nu = n, dx, gp, alpha, nu
        self.a2 = alpha * (alpha - 1.0)
        self.limiter = limiter
        self.h_dry = h_dry

    def velocity(self, H: FloatArray, Q: FloatArray) -> FloatArray:
        return np.where(H > self.h_dry, Q / np.maximum(H, self.h_dry), 0.0)

    def rhs(self, H: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
        """dh/dt, dq/dt of the interior, and the mass fluxes through the first and last faces."""
        n, dx, gp, al = self.n, self.dx, self.gp, self.alpha
        dH = np.diff(H)
        dQ = np.diff(Q)
        sH, mH = _slopes(dH[:-1], dH[1:], self.limiter)  # padded cells 1..n+2
        sQ, mQ = _slopes(dQ[:-1], dQ[1:], self.limiter)
        hL = H[1:n + 2] + 0.5 * sH[:n + 1]
        hR = H[2:n + 3] - 0.5 * mH[1:n + 2]
        qL = Q[1:n + 2] + 0.5 * sQ[:n + 1]
        qR = Q[2:n + 3] - 0.5 * mQ[1:n + 2]
        uL = self.velocity(hL, qL)
        uR = self.velocity(hR, qR)
        cL = np.sqrt(self.a2 * uL * uL + gp * hL)
        cR = np.sqrt(self.a2 * uR * uR + gp * hR)
        sl = np.minimum(np.minimum(al * uL - cL, al * uR - cR), 0.0)
        sr = np.maximum(np.maximum(al * uL + cL, al * uR + cR), 0.0)
        den = sr - sl
        den = np.where(den > 0, den, 1.0)
        FqL = al * qL * uL + 0.5 * gp * hL * hL
        FqR = al * qR * uR + 0.5 * gp * hR * hR
        ss = sl * sr
        Fh = (sr * qL - sl * qR + ss * (hR - hL)) / den
        Fq = (sr * FqL - sl * FqR + ss * (qR - qL)) / den
        dh = (Fh[:-1] - Fh[1:]) / dx
        dq = (Fq[:-1] - Fq[1:]) / dx
        if self.nu > 0:
            U = self.velocity(H[1:n + 3], Q[1:n + 3])
            hf = 0.5 * (H[1:n + 2] + H[2:n + 3])
            G = self.nu * hf * np.sqrt(hf) * np.diff(U) / dx
            dq += (G[1:] - G[:-1]) / dx
        return dh, dq, float(Fh[0]), float(Fh[-1])


def _friction_step(h: FloatArray, q: FloatArray, s: float, law: FrictionLaw, *, gp: float, tan_t: float,
                   scheme: str, h_dry: float) -> FloatArray:
    """New discharge after a friction+gravity sub-step of length s, solved implicitly per cell."""
    hs = np.maximum(h, h_dry)
    u = np.where(h > h_dry, q / hs, 0.0)
    tau = s * gp
    V = u + tau * tan_t
    rest = (np.abs(V) <= tau * law.mu_static(hs)) | (h <= h_dry)
    fj = law.froude_join
    cn_ok = (~rest) & (u > 0)
    if fj > 0:
        cn_ok &= u >= fj * np.sqrt(GRAVITY_M_S2 * hs)
    u_new = np.zeros_like(u)
    if scheme == "trapezoidal" and np.any(cn_ok):
        all_cn = bool(np.all(cn_ok))
        hc = hs if all_cn else hs[cn_ok]
        us = u if all_cn else u[cn_ok]
        w = law.trapezoidal_speed(hc, us, tau, tan_t)
        good = w > 0.0
        if all_cn and bool(np.all(good)):
            return h * w
        idx = np.flatnonzero(cn_ok)
        u_new[idx[good]] = w[good]
        be = (~rest).copy()
        be[idx[good]] = False
    else:
        be = ~rest
    if np.any(be):
        hb = hs[be]
        Vb = V[be]
        target = np.abs(Vb)
        lo = np.zeros_like(target)
        hi = target.copy()
        w = np.clip(np.abs(u[be]), 0.5 * target, target)
        for _ in range(80):
            mu, dmu = law.mu_and_slope(hb, np.maximum(w, 1e-300))
            G = w - target + tau * mu
            pos = G > 0
            hi = np.where(pos, w, hi)
            lo = np.where(pos, lo, w)
            wn = w - G / (1.0 + tau * dmu)
            bad = ~((wn > lo) & (wn < hi))
            wn = np.where(bad, 0.5 * (lo + hi), wn)
            done = np.abs(wn - w) <= 1e-15 * target
            w = wn
            if bool(np.all(done)):
                break
        u_new[be] = np.sign(Vb) * w
    return h * u_new


# =============================================================================== driver
def numba_available() -> bool:
    """Whether the optional compiled kernel can be used (numba importable)."""
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def _use_numba(backend: str) -> bool:
    if backend == "numpy":
        return False
    if backend == "numba":
        if not numba_available():
            from granchute.errors import MissingDependencyError

            raise MissingDependencyError(
                "backend='numba' needs the optional package 'numba': install it with "
                "`pip install 'granchute[fast]'`, or use backend='numpy'"
            )
        return True
    if backend == "auto":
        return numba_available()
    raise PhysicsDomainError(f"backend={backend!r} is not one of 'auto', 'numpy', 'numba'")


def solve(problem: Problem, *, n_cells: int, length_m: float, t_end_s: float, probe_x_m: ArrayLike,
          output_fs_hz: float, t_output_start_s: float = 0.0,
          initial: tuple[ArrayLike, ArrayLike] | None = None, config: SolverConfig = SolverConfig(),
          store_final: bool = False) -> Solution:
    """Integrate the depth-averaged equations on [0, L] and record h at the probes.

    Parameters
    ----------
    problem : Problem
        Material, slope, base state, viscosity, boundaries.
    n_cells : int, keyword-only
        Number of cells; dx = L / n_cells.
    length_m : float, keyword-only
        Domain length L [m] (the box period for ``boundary="periodic"``).
    t_end_s : float, keyword-only
        Final time [s] (the run starts at t = 0).
    probe_x_m : array_like, keyword-only
        Probe positions in [0, L] [m].
    output_fs_hz : float, keyword-only
        Output rate of the probe traces [Hz].
    t_output_start_s : float, keyword-only
        First output time [s]; outputs at t_output_start + j / output_fs <= t_end.
    initial : (h, q), keyword-only, optional
        Initial cell averages [m], [m^2/s] of shape (n_cells,); default: the uniform base state.
    config : SolverConfig, keyword-only
        Numerical settings.
    store_final : bool, keyword-only
        Also return the final fields (otherwise only the probe traces are kept).

    Returns
    -------
    Solution
        Probe traces, mass budget and step statistics.

    Raises
    ------
    NumericalError
        If the time step needed (CFL or viscous limit) would take more than ``config.max_steps`` steps
        (the message names the limit and the way out), if h < 0 or NaN appear, or if dt collapses.
    """
    mat = problem.material
    th = float(problem.theta_deg)
    if not (0.0 < th < 90.0):
        raise PhysicsDomainError(f"theta_deg={th!r} must lie in (0, 90)")
    if n_cells < 4:
        raise PhysicsDomainError(f"n_cells={n_cells!r} must be >= 4")
    if not (math.isfinite(length_m) and length_m > 0):
        raise PhysicsDomainError(f"length_m={length_m!r} must be a positive length")
    if not (math.isfinite(t_end_s) and t_end_s > 0):
        raise PhysicsDomainError(f"t_end_s={t_end_s!r} must be a positive duration")
    if problem.alpha < 1:
        raise PhysicsDomainError(f"alpha={problem.alpha!r} must be >= 1")
    if problem.nu_m32_s < 0:
        raise PhysicsDomainError(
            f"nu_m32_s={problem.nu_m32_s!r} < 0: the viscous equations are ill-posed (theta outside "
            f"(delta1, delta2)); use an angle inside the flowing range"
        )
    n = int(n_cells)
    dx = length_m / n
    gp = GRAVITY_M_S2 * math.cos(math.radians(th))
    tan_t = math.tan(math.radians(th))
    law = FrictionLaw.from_material(mat, static=problem.static_branch)
    law.check_base_flow(problem.base_h_m, problem.base_u_m_s, th, material_name=mat.name)
    periodic = problem.boundary == "periodic"
    if problem.boundary not in ("periodic", "open"):
        raise PhysicsDomainError(f"boundary={problem.boundary!r} is not 'periodic' or 'open'")
    xc = np.asarray((np.arange(n) + 0.5) * dx, dtype=np.float64)
    px = np.atleast_1d(np.asarray(probe_x_m, dtype=np.float64))
    if np.any(px < 0) or np.any(px > length_m):
        raise PhysicsDomainError(f"probe_x_m={px.tolist()} must lie in the domain [0, {length_m:g}] m")
    # probe interpolation between interior cell centres (x_i = (i + 1/2) dx); constant within the
    # first and last half cells
    pos = np.clip(px / dx - 0.5, 0.0, n - 1.0)
    pj = np.minimum(np.floor(pos).astype(np.int64), n - 2)
    pw = pos - pj

    hb, qb = problem.base_h_m, problem.base_h_m * problem.base_u_m_s
    if initial is None:
        h = np.full(n, hb)
        q = np.full(n, qb)
    else:
        h = np.array(initial[0], dtype=np.float64)
        q = np.array(initial[1], dtype=np.float64)
        if h.shape != (n,) or q.shape != (n,):
            raise PhysicsDomainError(f"initial fields must have shape ({n},), got {h.shape} and {q.shape}")
        if np.any(~np.isfinite(h)) or np.any(h < 0) or np.any(~np.isfinite(q)):
            raise PhysicsDomainError("initial h must be finite and >= 0, and q finite")
    inflow = problem.inflow
    if not periodic and inflow is None:
        inflow = DischargeInflow(lambda t: qb)

    sponge_idx = np.zeros(0, dtype=np.int64)
    sponge_rate = np.zeros(0)
    if not periodic and problem.sponge_length_m > 0:
        xs = length_m - problem.sponge_length_m
        sponge_idx = np.flatnonzero(xc > xs)
        sponge_rate = problem.sponge_rate_per_s * ((xc[sponge_idx] - xs) / problem.sponge_length_m) ** 2
        if px.size and np.any(px > xs):
            raise PhysicsDomainError(
                f"probe_x_m={px.tolist()} reaches into the sponge layer (x > {xs:g} m); lengthen the domain"
            )

    kern = _Kernel(n, dx, gp, alpha=problem.alpha, nu=problem.nu_m32_s, limiter=config.limiter, h_dry=config.h_dry_m)
    H = np.empty(n + 2 * NG)
    Q = np.empty(n + 2 * NG)

    def fill(hh: FloatArray, qq: FloatArray, t: float) -> None:
        H[NG:-NG] = hh
        Q[NG:-NG] = qq
        if periodic:
            H[:NG] = hh[-NG:]
            Q[:NG] = qq[-NG:]
            H[-NG:] = hh[:NG]
            Q[-NG:] = qq[:NG]
        else:
            assert inflow is not None
            gh, gq, rel = inflow.ghost_values(t)
            H[:NG] = gh + hh[0] if rel else gh
            Q[:NG] = gq
            H[-NG:] = hh[-1]
            Q[-NG:] = qq[-1]

    # outputs
    if not (math.isfinite(output_fs_hz) and output_fs_hz > 0):
        raise PhysicsDomainError(f"output_fs_hz={output_fs_hz!r} must be a positive rate")
    n_out = max(0, math.floor((t_end_s - t_output_start_s) * output_fs_hz + 1e-9) + 1)
    t_out = t_output_start_s + np.arange(n_out) / output_fs_hz
    rec = np.empty((px.size, n_out))
    k_out = 0

    nu = problem.nu_m32_s
    dx2 = dx * dx
    cnt = {"cfl": 0, "viscous": 0, "output": 0}
    mass0 = float(h.sum() * dx)
    m_in = m_out = m_sponge = 0.0
    t = 0.0
    steps = 0
    dt_min, dt_max = math.inf, 0.0
    hmin = float(h.min())
    prev_probe = h[pj] * (1 - pw) + h[pj + 1] * pw
    while k_out < n_out and t_out[k_out] <= t + 1e-12:
        rec[:, k_out] = prev_probe
        k_out += 1
    use_numba = _use_numba(config.backend)
    rk3 = config.integrator == "ssp-rk3"
    if use_numba:
        from granchute.chute import _numba as K

        if K.G != GRAVITY_M_S2:  # pragma: no cover - guards a copy of the constant
            raise NumericalError("the numba kernel's gravity differs from granchute.materials.GRAVITY_M_S2")
        prm = np.array([law.tan1, law.tan2, law.tan3, law.L_m, law.beta, law.gamma, law.kappa,
                        law.froude_join, 1.0 if law.static else 0.0])
        lim_code = {"mc": 0, "minmod": 1, "vanleer": 2, "none": 3, "koren": 4}[config.limiter]
        W = np.zeros((13, n + 4))
        G = np.zeros((3, 2, 2))
        fsc = np.array([0.0, dx, gp, tan_t, problem.alpha, nu, config.h_dry_m, hb, qb])
        isc = np.array([0, 0, 0, int(periodic), int(rk3), lim_code, int(config.friction_scheme == "trapezoidal")],
                       dtype=np.int64)
        h = np.ascontiguousarray(h)
        q = np.ascontiguousarray(q)
        sp_idx = sponge_idx.astype(np.int64)
    u0v = kern.velocity(h, q)
    smax = float(np.max(np.abs(problem.alpha * u0v) + np.sqrt(kern.a2 * u0v * u0v + gp * h)))
    hmax = float(h.max())
    wall0 = time.perf_counter()
    checked_budget = False
    while t < t_end_s - 1e-12 * max(1.0, t_end_s):
        if not smax > 0:
            raise NumericalError(f"no wave speed at t={t:g} s (h = 0 everywhere?)")
        dt_c = config.cfl * dx / smax
        dt = dt_c
        lim = "cfl"
        if nu > 0:
            dt_v = config.viscous_safety * dx2 / (2.0 * nu * math.sqrt(hmax))
            if dt_v < dt:
                dt, lim = dt_v, "viscous"
        if not checked_budget or steps % 1000 == 0:
            need = (t_end_s - t) / dt
            if steps + need > config.max_steps:
                which = ("viscous limit dt = viscous_safety dx^2/(2 nu sqrt(h))" if lim == "viscous"
                         else "CFL limit dt = cfl dx / max|lambda|")
                raise NumericalError(
                    f"the {which} = {dt:.3g} s (dx = {dx:.3g} m) needs about {steps + need:.3g} steps, more than "
                    f"max_steps={config.max_steps}; use a coarser grid (larger dx), a shorter run, or raise max_steps"
                )
            checked_budget = True
        if t + dt >= t_end_s:
            dt, lim = t_end_s - t, "output"
        if dt < 1e-14 * max(1.0, t_end_s):
            raise NumericalError(f"dt={dt:.3g} s collapsed at t={t:g} s; the solution is singular there")
        cnt[lim] += 1
        if use_numba:
            if not periodic:
                assert inflow is not None
                for j, ts in enumerate((t, t + dt, t + 0.5 * dt) if rk3 else (t, t + dt)):
                    gh_, gq_, rel_ = inflow.ghost_values(ts)
                    G[j, 0] = gh_
                    G[j, 1] = gq_
                    isc[j] = int(rel_)
            fsc[0] = dt
            dm_in, dm_out, msp, hm, hmax, smax = K.step_packed(h, q, G, fsc, isc, prm, sp_idx, sponge_rate, W)
            if not periodic:
                m_in += dm_in
                m_out += dm_out
                m_sponge += msp
        else:
            # friction half step
            q = _friction_step(h, q, 0.5 * dt, law, gp=gp, tan_t=tan_t, scheme=config.friction_scheme,
                               h_dry=config.h_dry_m)
            # SSP Runge-Kutta transport
            fill(h, q, t)
            dh1, dq1, fin1, fout1 = kern.rhs(H, Q)
            h1 = h + dt * dh1
            q1 = q + dt * dq1
            fill(h1, q1, t + dt)
            dh2, dq2, fin2, fout2 = kern.rhs(H, Q)
            if rk3:
                h2 = 0.75 * h + 0.25 * (h1 + dt * dh2)
                q2 = 0.75 * q + 0.25 * (q1 + dt * dq2)
                fill(h2, q2, t + 0.5 * dt)
                dh3, dq3, fin3, fout3 = kern.rhs(H, Q)
                h = h / 3.0 + (2.0 / 3.0) * (h2 + dt * dh3)
                q = q / 3.0 + (2.0 / 3.0) * (q2 + dt * dq3)
                dm_in = dt * (fin1 / 6.0 + fin2 / 6.0 + fin3 * (2.0 / 3.0))
                dm_out = dt * (fout1 / 6.0 + fout2 / 6.0 + fout3 * (2.0 / 3.0))
            else:
                h = 0.5 * (h + (h1 + dt * dh2))
                q = 0.5 * (q + (q1 + dt * dq2))
                dm_in = 0.5 * dt * (fin1 + fin2)
                dm_out = 0.5 * dt * (fout1 + fout2)
            if not periodic:
                m_in += dm_in
                m_out += dm_out
                if sponge_idx.size:
                    f = np.exp(-sponge_rate * dt)
                    hs_old = h[sponge_idx]
                    hs_new = hb + (hs_old - hb) * f
                    m_sponge += float((hs_new - hs_old).sum() * dx)
                    h[sponge_idx] = hs_new
                    q[sponge_idx] = qb + (q[sponge_idx] - qb) * f
            q = _friction_step(h, q, 0.5 * dt, law, gp=gp, tan_t=tan_t, scheme=config.friction_scheme,
                               h_dry=config.h_dry_m)
            hm = float(h.min())
            hmax = float(h.max())
            u = kern.velocity(h, q)
            smax = float(np.max(np.abs(problem.alpha * u) + np.sqrt(kern.a2 * u * u + gp * h)))
        t_new = t + dt
        steps += 1
        dt_min, dt_max = min(dt_min, dt), max(dt_max, dt)
        if hm < 0:
            i = int(np.argmin(h))
            raise NumericalError(
                f"h = {hm:.3g} m < 0 at x = {xc[i]:.4g} m, t = {t_new:.4g} s: the scheme lost positivity; "
                f"lower cfl (now {config.cfl})"
            )
        hmin = min(hmin, hm)
        if steps % config.check_every == 0 and not math.isfinite(float(h.sum() + q.sum())):
            raise NumericalError(f"NaN or infinity at t = {t_new:.4g} s; lower cfl or refine the grid")
        # probes: interpolate in time between the values before and after the step
        cur = h[pj] * (1 - pw) + h[pj + 1] * pw
        while k_out < n_out and t_out[k_out] <= t_new + 1e-12:
            a = (t_out[k_out] - t) / dt
            rec[:, k_out] = prev_probe + a * (cur - prev_probe)
            k_out += 1
        prev_probe = cur
        t = t_new
    wall = time.perf_counter() - wall0
    if not math.isfinite(float(h.sum() + q.sum())):
        raise NumericalError("NaN or infinity in the final state; lower cfl or refine the grid")
    mass1 = float(h.sum() * dx)
    err = abs(mass1 - mass0 - (m_in - m_out) - m_sponge) / mass0
    log.debug("solver: %d cells, %d steps, %.3g s wall, %.3g cell-updates/s, dt limits %s, mass error %.2e",
              n, steps, wall, n * steps / max(wall, 1e-12), cnt, err)
    return Solution(
        t_s=t_out[:k_out], probe_x_m=px, h_m=rec[:, :k_out], n_cells=n, dx_m=dx, n_steps=steps,
        dt_min_s=dt_min if steps else 0.0, dt_max_s=dt_max, steps_limited_by=cnt,
        mass_initial_m2=mass0, mass_final_m2=mass1, mass_inflow_m2=m_in, mass_outflow_m2=m_out,
        mass_sponge_m2=m_sponge, mass_balance_error=err, min_h_m=hmin, wall_time_s=wall,
        x_m=xc if store_final else None, final_h_m=h.copy() if store_final else None,
        final_q_m2_s=q.copy() if store_final else None,
    )


SOLVERS: dict[str, Callable[..., Solution]] = {"muscl-hll": solve}
"""Registered nonlinear solvers: name -> ``solve(problem, **options)``."""
