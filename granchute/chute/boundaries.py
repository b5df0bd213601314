"""Boundary conditions of the nonlinear solver: the inlet ghost cells, and their fill for a time step.

An :class:`Inflow` gives the two inlet ghost cells at any time: :class:`DischargeInflow` any prescribed
discharge q(t), :class:`ModeInflow` the forced downstream mode of the linear theory. Subcritical inflow
imposes q and extrapolates h from the first cell (the outgoing characteristic), supercritical inflow
imposes both; the outlet is a zero-gradient outflow behind a sponge layer (``docs/solver.md``,
"Boundaries"). :func:`fill_ghosts` pads a field with its two ghost cells per side, periodic or open.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from granchute.chute._scheme import NG
from granchute.chute.forcing import InletSignal
from granchute.chute.linear import discharge_ratio_m_s, transfer
from granchute.theory import FlowState, gravity_wave_speeds

__all__ = ["DischargeInflow", "Inflow", "ModeInflow", "fill_ghosts"]

FloatArray = NDArray[np.float64]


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
    outgoing characteristic); supercritical inflow imposes both (``docs/solver.md``, "Boundaries").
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


def fill_ghosts(H: FloatArray, Q: FloatArray, h: FloatArray, q: FloatArray, *, t_s: float,
                inflow: Inflow | None) -> None:
    """Copy (h, q) into the padded (H, Q) and fill the ghost cells: periodic when ``inflow`` is None,
    else the inflow's ghosts at time ``t_s`` and a zero-gradient outflow."""
    H[NG:-NG] = h
    Q[NG:-NG] = q
    if inflow is None:
        H[:NG] = h[-NG:]
        Q[:NG] = q[-NG:]
        H[-NG:] = h[:NG]
        Q[-NG:] = q[:NG]
    else:
        gh, gq, rel = inflow.ghost_values(t_s)
        H[:NG] = gh + h[0] if rel else gh
        Q[:NG] = gq
        H[-NG:] = h[-1]
        Q[-NG:] = q[-1]
