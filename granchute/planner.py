"""``granchute plan``: design a threshold campaign a lab can run, before anyone pours 150 litres of beads.

The paper could not measure below 24 deg because runs near threshold outlasted the silo. Given a
material, an angle, the lab's chute and noise, and a target 1-sigma precision on F_c, the planner
proposes

- the flows: five Froude numbers from 1.125 F_c to 1.725 F_c, the span of the paper's 29 deg
  campaign (F = 0.75 ... 1.15 with F_c = 2/3), with their thickness h, velocity u and the discharge
  per unit width q = h u (Forterre & Pouliquen 2003, §4.1) that the lab sets at the silo gate;
- per flow, its own forcing frequencies around that flow's viscous cutoff f_c (closed form,
  :func:`granchute.theory.cutoff_frequency_hz`): three below (0.3, 0.55, 0.8 f_c) and two or three
  above (1.15, 1.3, 1.5 f_c), each above-cutoff frequency kept only if it is **detectable at the
  far probe** (criterion below);
- the probes: a close pair unambiguous at the lowest frequency (spacing below 0.4 lambda, v_phi
  from theory) and a far probe inside the chute (at most ``OUTLET_MARGIN_M`` before its end), where
  the forced wave is still linear, A' exp(sigma_max x) < 0.05 h0 (A' the forcing amplitude plus 4
  noise rms, the scene's rule, docs/cli.md), and where 1.3 f_c is still detectable; or the lab's
  own probe positions;
- the record duration, from **pilot virtual campaigns** with the lab's noise: the full chain
  (virtual chute, detector, analysis, extrapolation) is run at two short durations (8 and 16 cycles
  of the lowest frequency by default); their F_c errors are fitted by err^2 = A^2/T + S^2, a
  statistical part that longer records shrink and a floor S that no duration removes;
- the material each run consumes, q x chute width x (duration + settling time).

**Detectability.** A harmonic of amplitude a in a record of length T over noise of one-sided
spectral density G [m^2/Hz] has a least-squares amplitude error sqrt(G/T) (each quadrature of
a cos(2 pi f t - phi) has variance G/T). A frequency is detectable at the far probe x when
A exp(sigma(f) x) >= ``min_snr`` sqrt(G/T) (default 10: a 10 % amplitude error), with A the forcing
amplitude at the nozzle, sigma the theory's growth rate, T the shorter pilot's record (the plan's
runs are never shorter) and G the sum of the lab's noise level (``noise_mm`` rms in
``NOISE_BAND_HZ``, spread flat: G = noise^2 / band) and the virtual detector's white noise at that
layer, G_det = 2 s_h^2 / fs with s_h = L_a s_V / (V0 t) the per-sample thickness noise.

**Light.** A layer of thickness h passes t = exp(-h/L_a) of the light (paper figure 4); a
thickness change A then moves the signal by V0 t A / L_a. The detector **resolves** a flow when the
forcing amplitude moves the signal by at least ``min_adc_steps`` (10) ADC steps: V0 t A / L_a >=
10 LSB, so that quantisation (LSB/sqrt 12) stays below 3 % of the amplitude. Otherwise the plan
warns and gives the gain (or lamp power) factor that puts the layer at half the ADC range above dark
(:meth:`granchute.optics.Detector.for_layer`).

It says how sure it is: the pilots' errors and the predicted error of the plan. A target no plan
within ``max_duration_s`` reaches raises :class:`TargetUnreachableError` with the best error the
budget allows. A virtual campaign of the plan (``granchute campaign`` on the TOML it writes) checks it.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import optimize

from granchute import theory
from granchute.errors import GranchuteWarning, OptionError, PhysicsDomainError, RecordingError
from granchute.materials import MATERIALS, Material, get_material
from granchute.optics import Detector

__all__ = ["NOISE_BAND_HZ", "Plan", "TargetUnreachableError", "design_campaign", "light_check",
           "measure_noise_mm", "plan_experiment"]

FROUDE_SPAN = (1.125, 1.725)
"""Flows in units of F_c: the span of the paper's 29 deg campaign (0.75 ... 1.15 with F_c = 2/3)."""
BELOW_CUTOFF = (0.3, 0.55, 0.8)
"""Frequencies below each flow's cutoff, in units of its f_c."""
ABOVE_CUTOFF = (1.15, 1.3, 1.5)
"""Candidate frequencies above it (the first two required, all kept only where detectable)."""
PAPER_CHUTE_LENGTH_M = 2.0
"""The paper's plane: "2 m long and 35 cm wide" (Forterre & Pouliquen 2003, §2)."""
OUTLET_MARGIN_M = 0.1
"""No probe closer than this to the chute's outlet, where the flow leaves the dense regime [m]."""
NOISE_BAND_HZ = (0.1, 30.0)
"""Band of a lab's noise level ``noise_mm`` (the band the forcing frequencies live in) [Hz]."""


class TargetUnreachableError(PhysicsDomainError):
    """No plan within the limits reaches the target F_c error; ``best_froude_err`` is what the budget allows.

    Attributes
    ----------
    best_froude_err : float
        Smallest predicted 1-sigma F_c error within ``max_duration_s``.
    plan : Plan
        The plan with runs of ``max_duration_s`` (what the budget buys).
    """

    def __init__(self, message: str, *, best_froude_err: float, plan: Plan) -> None:
        super().__init__(message)
        self.best_froude_err = best_froude_err
        self.plan = plan


@dataclass(frozen=True)
class Plan:
    """A proposed threshold campaign and the planner's confidence in it.

    Attributes
    ----------
    material : str or dict
        Material name, or the table of a user material (:meth:`granchute.materials.Material.to_dict`).
    theta_deg : float
        Inclination [deg].
    froude : list of float
        Flows to run.
    h_m, velocity_m_s : list of float
        Their thicknesses [m] and depth-averaged velocities [m/s] (velocity law).
    discharge_m2_s : list of float
        Discharge per unit width q = h u [m^2/s] of each flow.
    discharge_l_s : list of float
        Discharge over the chute's width, q x ``plane_width_m`` [L/s].
    cutoff_hz : list of float
        Each flow's predicted viscous cutoff [Hz].
    frequency_hz : list of list of float
        Forcing frequencies of each flow [Hz], bracketing its cutoff.
    probe_x_m : list of float
        Probe positions downstream of the nozzle [m].
    chute_length_m, plane_width_m : float
        The chute's length and width [m].
    amplitude_mm : float
        Forcing amplitude at the nozzle [mm].
    noise_mm : float
        The lab's rms δh noise in ``NOISE_BAND_HZ`` [mm] (0: none given, the virtual detector's only).
    detectable_amplitude_mm : list of float
        Smallest amplitude detectable at each flow in the shorter pilot's record [mm].
    la_m : float
        Attenuation length of the light check [m].
    transmitted_fraction : list of float
        Light each layer passes, exp(-h/L_a).
    adc_steps : list of float
        ADC steps the forcing amplitude moves the signal by, with the detector's gain.
    gain_factor : list of float or None
        Per flow, the gain factor the light check suggests (None where the detector resolves it).
    duration_s : float
        Record duration of each run [s].
    settling_s : float
        Time for the flow to settle before recording, counted in the material [s].
    litres_per_run : list of float
        Flowing material consumed by one run of each flow [L].
    total_litres : float
        All runs [L].
    target_froude_err : float
        Requested 1-sigma precision of F_c.
    predicted_froude_err : float
        Precision predicted for the plan from the pilots.
    pilots : list of dict
        The pilot campaigns: duration_s, critical_froude and its total, statistical and systematic
        errors, compute_s.
    exponent : float
        Exponent p of the pilots' statistical errors, err ~ T^-p (0.5 expected).
    notes : list of str
        How sure the planner is and why, and what the lab should check.
    """

    material: str | dict[str, Any]
    theta_deg: float
    froude: list[float]
    h_m: list[float]
    velocity_m_s: list[float]
    discharge_m2_s: list[float]
    discharge_l_s: list[float]
    cutoff_hz: list[float]
    frequency_hz: list[list[float]]
    probe_x_m: list[float]
    chute_length_m: float
    plane_width_m: float
    amplitude_mm: float
    noise_mm: float
    detectable_amplitude_mm: list[float]
    la_m: float
    transmitted_fraction: list[float]
    adc_steps: list[float]
    gain_factor: list[float | None]
    duration_s: float
    settling_s: float
    litres_per_run: list[float]
    total_litres: float
    target_froude_err: float
    predicted_froude_err: float
    pilots: list[dict[str, Any]] = field(default_factory=list)
    exponent: float = 0.5
    notes: list[str] = field(default_factory=list)

    @property
    def n_runs(self) -> int:
        """Number of runs (flows x their frequencies)."""
        return sum(len(f) for f in self.frequency_hz)

    def campaign(self, *, seed: int = 1, fs_hz: float = 100_000.0, duration_s: float | None = None,
                 model: str = "viscous", alpha: float = 1.0) -> dict[str, Any]:
        """The plan as a campaign document (the tables of a CAMPAIGN.toml, ``docs/cli.md``).

        The sweep gives one frequency list per flow. The lab's noise, when given, is the scene's broadband
        natural noise at the nozzle (white in ``NOISE_BAND_HZ``), so that virtual runs carry it.
        """
        from granchute.scene import scene_tables

        noise: dict[str, Any] = {}
        if self.noise_mm > 0:
            noise = {"noise_mm": self.noise_mm, "noise_spectrum": "white", "noise_band_hz": list(NOISE_BAND_HZ)}
        base = scene_tables(material=self.material, model=model, alpha=alpha, amplitude_mm=self.amplitude_mm,
                            x_m=self.probe_x_m, duration_s=float(duration_s or self.duration_s), fs_hz=fs_hz,
                            seed=seed, **noise)
        return {"base": base, "sweep": {"theta_deg": [self.theta_deg], "froude": self.froude,
                                        "frequency_hz": self.frequency_hz}}

    def campaign_toml(self, **kwargs: Any) -> str:
        """The plan as CAMPAIGN.toml text (``docs/cli.md``, "Campaign TOML"; written with tomli-w)."""
        from granchute._fileio import dump_toml

        header = (f"# granchute plan: {self.material_name} at {self.theta_deg:g} deg, target F_c error "
                  f"{self.target_froude_err:g} (predicted {self.predicted_froude_err:.3g})\n"
                  f"# sweep.frequency_hz holds one list of forcing frequencies per flow (per entry of froude)\n")
        return header + dump_toml(self.campaign(**kwargs))

    @property
    def material_name(self) -> str:
        """The material's name."""
        return self.material if isinstance(self.material, str) else str(self.material.get("name", "custom"))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready plan."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def to_frame(self) -> pd.DataFrame:
        """One row per flow: froude, h_m, velocity_m_s, discharge_m2_s, cutoff_hz, transmitted_fraction,
        n_frequencies, litres_per_run."""
        return pd.DataFrame({"froude": self.froude, "h_m": self.h_m, "velocity_m_s": self.velocity_m_s,
                             "discharge_m2_s": self.discharge_m2_s, "cutoff_hz": self.cutoff_hz,
                             "transmitted_fraction": self.transmitted_fraction,
                             "n_frequencies": [len(f) for f in self.frequency_hz],
                             "litres_per_run": self.litres_per_run or [math.nan] * len(self.froude)})


# ------------------------------------------------------------------ light and noise
class LightCheck(NamedTuple):
    """The light each flow's layer passes, and whether the detector resolves its forcing.

    Attributes
    ----------
    transmitted_fraction : list of float
        t = exp(-h/L_a) per flow.
    adc_steps : list of float
        V0 t A / (L_a LSB): ADC steps the forcing amplitude A moves the signal by.
    gain_factor : list of float or None
        Factor on the gain V0 putting the layer at half the ADC range above dark, where the detector
        does not resolve the flow (None where it does).
    notes : list of str
        The warning, when some flow is not resolved.
    """

    transmitted_fraction: list[float]
    adc_steps: list[float]
    gain_factor: list[float | None]
    notes: list[str]


def light_check(froude: Sequence[float], h_m: Sequence[float], *, la_m: float, amplitude_mm: float,
                detector: Detector | None = None, min_adc_steps: float = 10.0) -> LightCheck:
    """Transmitted light of each layer and whether the detector resolves the forcing (paper figure 4).

    The detector resolves a flow when V0 exp(-h/L_a) A / L_a >= ``min_adc_steps`` LSB: the forcing
    amplitude A [m] moves the signal by at least that many ADC steps (quantisation, LSB/sqrt(12),
    then stays below 3 % of A at 10 steps). Otherwise the suggested gain factor puts the layer at half
    the ADC range above dark (:meth:`granchute.optics.Detector.for_layer`).

    Parameters
    ----------
    froude, h_m : sequence of float
        The flows and their thicknesses [m].
    la_m : float, keyword-only
        Attenuation length L_a [m].
    amplitude_mm : float, keyword-only
        Forcing amplitude [mm].
    detector : Detector, optional
        The lab's detector (default: the virtual one, V0 = 5 V on a ±10 V 16-bit ADC).
    min_adc_steps : float, keyword-only
        ADC steps the forcing must span.
    """
    det = detector or Detector()
    A = amplitude_mm * 1e-3
    t = [math.exp(-h / la_m) for h in h_m]
    steps = [det.i0_v * ti * A / la_m / det.volts_per_count for ti in t]
    gain: list[float | None] = [None if s >= min_adc_steps else
                                det.for_layer(h, la_m=la_m).i0_v / det.i0_v for h, s in zip(h_m, steps, strict=True)]
    bad = [i for i, g in enumerate(gain) if g is not None]
    notes = []
    if bad:
        def each(fmt: str, vals: Sequence[float], sep: str = ", ") -> str:
            return sep.join(fmt.format(vals[i]) for i in bad)

        notes.append(
            f"light: at F = {each('{:g}', froude)} the layers ({each('{:.1f}', [h * 1e3 for h in h_m])} mm) pass "
            f"{each('{:.2%}', t)} of the light, so the forcing amplitude {amplitude_mm:g} mm moves the signal by "
            f"{each('{:.1f}', steps)} ADC steps, fewer than the {min_adc_steps:g} this plan needs, with the gain "
            f"V0 = {det.i0_v:g} V on a {det.adc_min_v:g}..{det.adc_max_v:g} V {det.adc_bits}-bit ADC; raise the "
            f"amplifier gain (or the lamp power) by x{each('{:.0f}', [g or 0.0 for g in gain], ', x')} for those flows "
            f"(each layer then sits at half the ADC range), or run thinner layers")
    return LightCheck(transmitted_fraction=t, adc_steps=steps, gain_factor=gain, notes=notes)


def _virtual_detector_psd(h_m: float, la_m: float, fs_hz: float, detector: Detector | None = None) -> float:
    """One-sided δh noise density [m^2/Hz] of the virtual detector at a layer (white up to fs/2).

    s_V^2 = s_e^2 + r_shot^2 V0 (V0 t) + LSB^2/12, s_h = L_a s_V / (V0 t), G = 2 s_h^2 / fs; the gain is
    the one the virtual scene uses (raised with :meth:`Detector.for_layer` below 20 % of the light).
    """
    det = detector or Detector()
    t = math.exp(-h_m / la_m)
    if detector is None and t < 0.2:
        det = det.for_layer(h_m, la_m=la_m)
    signal = det.i0_v * t
    var_v = det.electronic_noise_v**2 + det.shot_noise_rel**2 * det.i0_v * signal + det.volts_per_count**2 / 12
    return 2.0 * (la_m * math.sqrt(var_v) / signal) ** 2 / fs_hz


def measure_noise_mm(recording: Any, *, la_m: float | None = None,
                     band_hz: tuple[float, float] = NOISE_BAND_HZ) -> tuple[float, list[float]]:
    """The rms δh noise [mm] of a quiet recording in ``band_hz``: the largest over its probes, and each.

    δh comes from :func:`granchute.signal.recording_to_dh`; its power spectrum
    (:func:`granchute.signal.power_spectrum`, Hann segments of up to 10 s) is integrated over the band.

    Parameters
    ----------
    recording : Recording
        A recording of the flowing layer without forcing (or of the lamp through a still layer).
    la_m : float, optional
        L_a [m] when the recording has none.
    band_hz : (float, float)
        Band [Hz].

    Raises
    ------
    RecordingError
        When no L_a is known, or the recording is shorter than four cycles of the band's low edge.
    """
    from granchute.signal import power_spectrum, recording_to_dh

    la = recording.la_m if la_m is None else la_m
    if la is None:
        raise RecordingError(f"{recording.source or 'noise recording'}: no attenuation length L_a, so its "
                             f"noise cannot be given in mm: pass --la-mm or a --lab profile with la_m")
    dh = recording_to_dh(recording if recording.la_m == la else recording.with_overrides(la_m=la))
    n_s = dh.dh.shape[1] / dh.fs_hz
    lo, hi = band_hz
    if n_s < 4.0 / max(lo, 0.25):
        raise RecordingError(f"{recording.source or 'noise recording'}: {n_s:.2f} s is too short to measure the "
                             f"noise down to {lo:g} Hz; record at least {4.0 / max(lo, 0.25):.0f} s of the quiet flow")
    spec = power_spectrum(dh, segment_s=min(10.0, n_s / 4))
    f = spec.frequency_hz
    sel = (f >= lo) & (f <= hi)
    df = float(f[1] - f[0])
    per_probe = [float(math.sqrt(np.sum(spec.psd[p, sel]) * df) * 1e3) for p in range(spec.psd.shape[0])]
    return max(per_probe), per_probe



# ------------------------------------------------------------------ design (theory only)
def _round_hz(f: float) -> float:
    step = 0.05 if f < 5 else (0.1 if f < 20 else 0.5)
    return round(max(step, round(f / step) * step), 3)


def _sigma(state: theory.FlowState, f_hz: float) -> float:
    return float(theory.dispersion(state, [f_hz]).sigma_per_m[0])


def _detectable_limit_hz(state: theory.FlowState, fc: float, x_m: float, log_ratio: float) -> float:
    """Highest frequency above f_c still detectable at x: sigma(f) x = -ln(A / a_min)."""
    def g(f: float) -> float:
        return _sigma(state, f) * x_m + log_ratio

    hi = 1.5 * fc
    while g(hi) > 0 and hi < 100 * fc:
        hi *= 1.5
    return float(optimize.brentq(g, fc, hi, xtol=1e-6)) if g(hi) <= 0 else hi


def _check_probes(probe_x_m: Sequence[float], chute_length_m: float) -> list[float]:
    x = [float(v) for v in probe_x_m]
    if len(x) < 2 or not all(math.isfinite(v) and v > 0 for v in x) or any(b <= a for a, b in itertools.pairwise(x)):
        raise OptionError(f"probe_x_m={list(probe_x_m)!r}: give at least two increasing positions > 0 [m]")
    if x[-1] > chute_length_m:
        raise OptionError(f"probe_x_m={x!r}: the far probe lies beyond the chute (chute_length_m="
                          f"{chute_length_m:g}); move it or give the chute's real length")
    return x


def design_campaign(material: Material | str, theta_deg: float, *, alpha: float = 1.0, amplitude_mm: float = 0.05,
                    noise_mm: float = 0.0, n_flows: int = 5, first_probe_m: float = 0.06,
                    chute_length_m: float = PAPER_CHUTE_LENGTH_M, probe_x_m: Sequence[float] | None = None,
                    record_s: float | None = None, pilot_cycles: float = 8.0, fs_hz: float = 100_000.0,
                    min_snr: float = 10.0) -> dict[str, Any]:
    """Flows, per-flow frequencies and probe positions of a threshold campaign, from the theory (no duration yet).

    Parameters
    ----------
    material : Material or str
        Material.
    theta_deg : float
        Inclination [deg].
    alpha : float, keyword-only
        Shape factor.
    amplitude_mm : float, keyword-only
        Forcing amplitude at the nozzle [mm].
    noise_mm : float, keyword-only
        The lab's rms δh noise in ``NOISE_BAND_HZ`` [mm].
    n_flows : int, keyword-only
        Number of flows.
    first_probe_m : float, keyword-only
        Position of the first probe of a designed layout [m].
    chute_length_m : float, keyword-only
        Chute length [m]: no probe beyond ``chute_length_m - OUTLET_MARGIN_M`` in a designed layout.
    probe_x_m : sequence of float, optional
        The lab's probe positions [m] (instead of a designed layout).
    record_s : float, optional
        Record length detectability is judged for [s] (default ``pilot_cycles`` of the lowest
        frequency: the shorter pilot's).
    pilot_cycles : float, keyword-only
        Cycles of the lowest frequency in the shorter pilot.
    fs_hz : float, keyword-only
        Acquisition rate [Hz] (the detector's white noise density).
    min_snr : float, keyword-only
        Least amplitude-to-error ratio of a detectable harmonic (module docstring, "Detectability").

    Returns
    -------
    dict
        ``froude, h_m, velocity_m_s, cutoff_hz, frequency_hz`` (one list per flow), ``probe_x_m,
        amplitude_mm, detectable_amplitude_mm, record_s, notes``.

    Raises
    ------
    PhysicsDomainError
        When there is no threshold at this angle, the noise hides the forcing, or the chute is too
        short for a close pair and a far probe.
    """
    mat = get_material(material)
    Fc = theory.critical_froude(alpha=alpha, gamma=mat.gamma, theta_deg=theta_deg)
    if Fc <= 0:
        raise PhysicsDomainError(
            f"{mat.name} at theta_deg={theta_deg:g} is unstable for every flowing layer (F_c = 0): there is no "
            f"threshold to extrapolate; plan sigma measurements instead"
        )
    Fs = [round(float(Fc * r), 4) for r in np.linspace(*FROUDE_SPAN, n_flows)]
    states = [theory.flow_state(mat, theta_deg, froude=F, alpha=alpha) for F in Fs]
    cuts = [theory.cutoff_frequency_hz(s) for s in states]
    if any(c is None for c in cuts):
        raise PhysicsDomainError(f"no viscous cutoff for some flows at theta_deg={theta_deg:g}; check alpha={alpha}")
    fcs = [float(c) for c in cuts if c is not None]
    below = [[f if f < fc else round(r * fc, 3) for r in BELOW_CUTOFF for f in [_round_hz(r * fc)]] for fc in fcs]
    f_low = min(b[0] for b in below)
    T = float(record_s or pilot_cycles / f_low)
    A, noise = amplitude_mm * 1e-3, noise_mm * 1e-3
    band = NOISE_BAND_HZ[1] - NOISE_BAND_HZ[0]
    a_min = [min_snr * math.sqrt((noise**2 / band + _virtual_detector_psd(s.h_m, mat.la_m, fs_hz)) / T)
             for s in states]
    if max(a_min) >= A:
        raise PhysicsDomainError(
            f"the noise hides the forcing: a {amplitude_mm:g} mm forcing is below the detectable "
            f"{max(a_min) * 1e3:.3g} mm in {T:.3g} s records (noise {noise_mm:g} mm rms in {NOISE_BAND_HZ[0]:g}-"
            f"{NOISE_BAND_HZ[1]:g} Hz); force harder (amplitude_mm) or lower the noise")
    notes: list[str] = []
    log_ratio = [math.log(A / a) for a in a_min]
    smax = [max(float(theory.dispersion(s, np.linspace(0.01, 1.0, 60) * fc).sigma_per_m.max()), 1e-6)
            for s, fc in zip(states, fcs, strict=True)]
    lin = [math.log(0.05 * s.h_m / (A + 4 * noise)) / sm for s, sm in zip(states, smax, strict=True)]
    if probe_x_m is not None:
        probes = _check_probes(probe_x_m, chute_length_m)
        if probes[-1] > min(lin):
            notes.append(f"the far probe at {probes[-1]:g} m sees waves beyond the linear range (limit "
                         f"{min(lin):.2f} m, A exp(sigma_max x) < 0.05 h0): lower the forcing amplitude")
    else:
        v_min = min(float(theory.dispersion(s, [f_low]).phase_velocity_m_s[0]) for s in states)
        close = round(min(0.1, 0.4 * v_min / f_low), 3)
        det = [lr / -_sigma(s, ABOVE_CUTOFF[1] * fc) for s, fc, lr in zip(states, fcs, log_ratio, strict=True)]
        limits = {"the chute's end": chute_length_m - OUTLET_MARGIN_M, "linearity": min(lin),
                  f"detection of {ABOVE_CUTOFF[1]:g} f_c": min(det)}
        why = min(limits, key=lambda k: limits[k])
        x_far = math.floor(limits[why] * 100) / 100
        if x_far < first_probe_m + 2 * close:
            fix = {"linearity": f"force more gently than amplitude_mm={amplitude_mm:g} (noise counts 4 rms)",
                   "the chute's end": "use a longer chute"}.get(why, "lower the noise or force harder")
            raise PhysicsDomainError(f"the far probe would sit at {x_far:.2f} m, limited by {why}: too close to "
                                     f"the pair at {first_probe_m:g} m and {first_probe_m + close:g} m; {fix}")
        probes = [first_probe_m, round(first_probe_m + close, 3), x_far]
        notes.append(f"the far probe sits at {x_far:g} m, set by {why}")
    x_far = probes[-1]
    freqs = []
    for s, fc, lr, b, F in zip(states, fcs, log_ratio, below, Fs, strict=True):
        above = [f for r in ABOVE_CUTOFF for f in [_round_hz(r * fc)] if f > fc and _sigma(s, f) * x_far + lr >= 0]
        if len(above) < 2:
            f_det = _detectable_limit_hz(s, fc, x_far, lr)
            above = [round(fc + (f_det - fc) * r, 3) for r in (0.45, 0.9)]
            notes.append(f"at F = {F:g} only frequencies up to {f_det:.3g} Hz (cutoff {fc:.3g} Hz) are detectable "
                         f"at the far probe ({x_far:g} m); its frequencies above the cutoff are squeezed there")
        freqs.append(sorted(set(b + above)))
    return {"froude": Fs, "h_m": [s.h_m for s in states], "velocity_m_s": [s.u_m_s for s in states],
            "cutoff_hz": fcs, "frequency_hz": freqs, "probe_x_m": probes, "amplitude_mm": amplitude_mm,
            "detectable_amplitude_mm": [a * 1e3 for a in a_min], "record_s": T, "notes": notes}


# ------------------------------------------------------------------ the plan (pilots and duration)
def _check_options(**values: float) -> None:
    for name, v in values.items():
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise OptionError(f"{name}={v!r} must be a finite number > 0")


def plan_experiment(material: Material | str, theta_deg: float, *, target_froude_err: float = 0.01,
                    alpha: float = 1.0, plane_width_m: float = 0.35, chute_length_m: float | None = None,
                    probe_x_m: Sequence[float] | None = None, noise_mm: float = 0.0, la_m: float | None = None,
                    amplitude_mm: float = 0.05, detector: Detector | None = None, settling_s: float = 10.0,
                    pilot_cycles: tuple[float, float] = (8.0, 16.0), fs_hz: float = 100_000.0,
                    safety: float = 1.3, max_duration_s: float = 600.0, silo_litres: float = 150.0, seed: int = 11,
                    min_snr: float = 10.0, experiment: Callable[..., Any] | None = None, workers: int | None = None,
                    progress: bool = False) -> Plan:
    """Plan a threshold campaign reaching ``target_froude_err`` (1 sigma) on F_c.

    Parameters
    ----------
    material : Material or str
        Material.
    theta_deg : float
        Inclination [deg].
    target_froude_err : float, keyword-only
        Requested 1-sigma precision of F_c.
    alpha : float
        Shape factor of the virtual flows.
    plane_width_m : float
        Width of the chute [m] (the paper's is 35 cm), for the discharge and the material.
    chute_length_m : float, optional
        Length of the chute [m] (default: the paper's 2 m, with a note).
    probe_x_m : sequence of float, optional
        The lab's probe positions [m] (default: designed, see :func:`design_campaign`).
    noise_mm : float
        The lab's rms δh noise in ``NOISE_BAND_HZ`` [mm] (:func:`measure_noise_mm` on a quiet
        recording); the pilots carry it as natural noise at the nozzle. 0: the virtual detector's only.
    la_m : float, optional
        The lab's attenuation length [m] for the light check (default: the material's).
    amplitude_mm : float
        Forcing amplitude at the nozzle [mm].
    detector : Detector, optional
        The lab's detector for the light check (default: the virtual one).
    settling_s : float
        Flow time before recording starts, per run [s] (counted in the material).
    pilot_cycles : (float, float)
        Record durations of the two pilot virtual campaigns, in cycles of the lowest frequency.
    fs_hz : float
        Sampling rate of the pilots and of the plan [Hz].
    safety : float
        Factor on the duration predicted to reach the target.
    max_duration_s : float
        Longest run proposed [s].
    silo_litres : float
        Material one filling of the silo holds [L] (the paper's: 150 L); runs needing more are noted.
    seed : int
        Base seed of the pilots.
    min_snr : float
        Least amplitude-to-error ratio of a detectable harmonic (module docstring).
    experiment : callable, optional
        The campaign's experiment function (default: the virtual chute and the analysis).
    workers : int, optional
        Local worker processes for the pilots.
    progress : bool
        Progress bars of the pilots on stderr.

    Raises
    ------
    OptionError
        For a non-positive or non-finite target, width, length, amplitude, rate, duration or safety
        factor, a negative noise or settling time, or pilot cycles that are not two increasing numbers.
    TargetUnreachableError
        When no duration up to ``max_duration_s`` reaches the target (its message gives the best error).
    PhysicsDomainError
        When the material has no threshold at this angle, or the pilots do not determine F_c.
    """
    mat = get_material(material)
    _check_options(target_froude_err=target_froude_err, plane_width_m=plane_width_m, amplitude_mm=amplitude_mm,
                   fs_hz=fs_hz, safety=safety, max_duration_s=max_duration_s, min_snr=min_snr,
                   **({} if chute_length_m is None else {"chute_length_m": chute_length_m}),
                   **({} if la_m is None else {"la_m": la_m}))
    for name, v in (("noise_mm", noise_mm), ("settling_s", settling_s)):
        if not (math.isfinite(v) and v >= 0):
            raise OptionError(f"{name}={v!r} must be a finite number >= 0")
    if len(pilot_cycles) != 2 or not 0 < pilot_cycles[0] < pilot_cycles[1]:
        raise OptionError(f"pilot_cycles={pilot_cycles!r} must be two increasing positive numbers of cycles")
    notes = []
    if chute_length_m is None:
        notes.append(f"no chute length given: the paper's {PAPER_CHUTE_LENGTH_M:g} m plane is assumed "
                     f"(give the chute's length)")
    if noise_mm == 0:
        notes.append("no lab noise given: detectability and the pilots know only the virtual detector's noise, "
                     "far below a real flow's; measure a quiet recording of the flow and give its noise")
    length = PAPER_CHUTE_LENGTH_M if chute_length_m is None else float(chute_length_m)
    design = design_campaign(mat, theta_deg, alpha=alpha, amplitude_mm=amplitude_mm, noise_mm=noise_mm,
                             chute_length_m=length, probe_x_m=probe_x_m, pilot_cycles=pilot_cycles[0],
                             fs_hz=fs_hz, min_snr=min_snr)
    la = mat.la_m if la_m is None else float(la_m)
    light = light_check(design["froude"], design["h_m"], la_m=la, amplitude_mm=amplitude_mm, detector=detector)
    if light.notes:
        warnings.warn(light.notes[0], GranchuteWarning, stacklevel=2)
    q = [h * u for h, u in zip(design["h_m"], design["velocity_m_s"], strict=True)]
    registered = MATERIALS.get(mat.name) == mat
    draft = Plan(material=mat.name if registered else mat.to_dict(), theta_deg=float(theta_deg),
                 froude=design["froude"], h_m=design["h_m"], velocity_m_s=design["velocity_m_s"],
                 discharge_m2_s=q, discharge_l_s=[v * plane_width_m * 1e3 for v in q],
                 cutoff_hz=design["cutoff_hz"], frequency_hz=design["frequency_hz"], probe_x_m=design["probe_x_m"],
                 chute_length_m=length, plane_width_m=plane_width_m, amplitude_mm=amplitude_mm,
                 noise_mm=float(noise_mm), detectable_amplitude_mm=design["detectable_amplitude_mm"], la_m=la,
                 transmitted_fraction=light.transmitted_fraction, adc_steps=light.adc_steps,
                 gain_factor=light.gain_factor, duration_s=0.0, settling_s=settling_s, litres_per_run=[],
                 total_litres=0.0, target_froude_err=target_froude_err, predicted_froude_err=math.nan)
    f_low = min(f[0] for f in draft.frequency_hz)
    pilot_durations_s = [round(c / f_low, 2) for c in pilot_cycles]
    pilots = _run_pilots(draft, pilot_durations_s, seed=seed, fs_hz=fs_hz, alpha=alpha, experiment=experiment,
                         workers=workers, progress=progress)
    fit = _fit_pilots(pilots)
    duration, predicted, reached, fit_notes = _choose_duration(fit, target_froude_err, safety=safety,
                                                               max_duration_s=max_duration_s)
    litres = [v * plane_width_m * (duration + settling_s) * 1e3 for v in q]
    total = float(sum(L * len(f) for L, f in zip(litres, draft.frequency_hz, strict=True)))
    over = [F for F, L in zip(draft.froude, litres, strict=True) if L > silo_litres]
    if over:
        notes.append(f"runs at F = {', '.join(f'{F:g}' for F in over)} need more than one silo "
                     f"({silo_litres:g} L) each: {max(litres):.0f} L at most, {total:.0f} L in all")
    plan = Plan(**{**draft.to_dict(), "duration_s": float(duration), "litres_per_run": litres,
                   "total_litres": total, "predicted_froude_err": predicted, "pilots": pilots,
                   "exponent": fit.exponent, "notes": [*notes, *design["notes"], *light.notes, *fit_notes]})
    if not reached:
        why = ("no duration removes its floor (the even fit's truncation at these flows): ask for "
               f"{predicted:.4f} or more, or add flows nearer F_c" if fit.floor >= target_froude_err else
               f"ask for {predicted:.4f} or more, or allow runs longer than max_duration_s")
        raise TargetUnreachableError(
            f"target F_c error {target_froude_err:g} is out of reach: the best within max_duration_s="
            f"{max_duration_s:g} s is {predicted:.4f} (floor {fit.floor:.4f}); {why}",
            best_froude_err=predicted, plan=plan)
    return plan


def _run_pilots(draft: Plan, durations_s: list[float], *, seed: int, fs_hz: float, alpha: float,
                experiment: Callable[..., Any] | None, workers: int | None, progress: bool) -> list[dict[str, Any]]:
    """The pilot virtual campaigns of the draft plan, one per duration: F_c, its errors, and the compute time."""
    from granchute.campaign import load_campaign, run_campaign, run_experiment

    pilots = []
    for i, T in enumerate(durations_s):
        with tempfile.TemporaryDirectory(prefix="granchute-plan-") as tmp:
            t0 = time.perf_counter()
            res = run_campaign(load_campaign(draft.campaign(seed=seed + i, fs_hz=fs_hz, duration_s=T, alpha=alpha)),
                               Path(tmp) / "pilot", experiment=experiment or run_experiment, workers=workers,
                               progress=progress)
            ang = res.to_dict()["angles"][0]
            pilots.append({"duration_s": T, "critical_froude": ang["critical_froude"],
                           "critical_froude_err": ang["critical_froude_err"],
                           "critical_froude_stat_err": ang["critical_froude_stat_err"],
                           "critical_froude_sys_err": ang["critical_froude_sys_err"],
                           "compute_s": time.perf_counter() - t0})
    return pilots


class PilotFit(NamedTuple):
    """The pilots' errors fitted by err^2 = A^2 / T + S^2.

    Attributes
    ----------
    durations_s : ndarray
        The two pilots' durations [s].
    total_err : ndarray
        Their total F_c errors.
    exponent : float
        p of the statistical errors, err ~ T^-p (0.5 expected).
    amplitude : float
        A [s^0.5].
    floor : float
        S, the systematic floor no duration removes.
    notes : list of str
        What the fit says about itself.
    """

    durations_s: NDArray[np.float64]
    total_err: NDArray[np.float64]
    exponent: float
    amplitude: float
    floor: float
    notes: list[str]


def _fit_pilots(pilots: list[dict[str, Any]]) -> PilotFit:
    """Fit err^2 = A^2/T + S^2 through the two pilots (A^2 from their difference, S^2 >= 0 the floor)."""
    stat = np.array([p["critical_froude_stat_err"] or math.nan for p in pilots], dtype=float)
    total = np.array([p["critical_froude_err"] or math.nan for p in pilots], dtype=float)
    Ts = np.array([p["duration_s"] for p in pilots], dtype=float)
    notes = []
    if not (np.all(np.isfinite(total)) and np.all(np.isfinite(stat))) or np.any(stat <= 0):
        raise PhysicsDomainError(f"the pilot campaigns did not determine F_c (errors {total.tolist()}); "
                                 f"check the angle and the material")
    p = float(-np.log(stat[1] / stat[0]) / np.log(Ts[1] / Ts[0]))
    if p < 0.25:
        notes.append(f"lengthening the pilot record from {Ts[0]:g} s to {Ts[1]:g} s changed the statistical F_c error "
                     f"from {stat[0]:.4f} to {stat[1]:.4f}, where pure statistics would shrink it by "
                     f"{math.sqrt(Ts[1] / Ts[0]):.2f}x: the error estimates scatter more than they fall, so "
                     f"the predicted error below is itself uncertain")
    A2 = (total[0] ** 2 - total[1] ** 2) / (1.0 / Ts[0] - 1.0 / Ts[1])
    if A2 <= 0:  # no statistical decrease seen: take the statistics of the longer pilot as they are
        A2 = stat[1] ** 2 * Ts[1]
    floor = math.sqrt(max(total[1] ** 2 - A2 / Ts[1], 0.0))
    return PilotFit(durations_s=Ts, total_err=total, exponent=p, amplitude=math.sqrt(A2), floor=floor, notes=notes)


def _choose_duration(fit: PilotFit, target_froude_err: float, *, safety: float,
                     max_duration_s: float) -> tuple[int, float, bool, list[str]]:
    """The run duration reaching the target (times ``safety``, capped), its predicted error, whether it
    reaches the target, and the notes."""
    Ts, A, floor = fit.durations_s, fit.amplitude, fit.floor
    notes = list(fit.notes)
    room = target_froude_err**2 - floor**2
    T_need = A**2 / room * safety if room > 0 else math.inf
    reached = T_need <= max_duration_s
    duration = math.ceil(min(max(T_need, Ts[0]), max_duration_s))
    predicted = math.hypot(A / math.sqrt(duration), floor)
    errs = fit.total_err
    notes.append(f"pilots of {Ts[0]:g} s and {Ts[1]:g} s gave F_c errors of {errs[0]:.4f} and {errs[1]:.4f}; "
                 f"read as a statistical part that shrinks as 1/sqrt(T) ({A:.4f} for a 1 s record) plus a floor "
                 f"of {floor:.4f} that no duration removes, runs of {duration:g} s are predicted to give "
                 f"{predicted:.4f} (with a safety factor of {safety:g} on the duration)")
    return duration, predicted, reached, notes
