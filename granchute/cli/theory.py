"""``granchute theory``: the linear theory's threshold, cutoff and dispersion relation for one flow."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from granchute.cli._common import Command, UsageError, float_list, print_json

if TYPE_CHECKING:  # pragma: no cover - the library is imported when the command runs
    from granchute.theory import StabilitySummary

__all__ = ["COMMAND"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``granchute theory`` (docs/cli.md)."""
    p.add_argument("--material", default="glass-beads", help="glass-beads (default) or sand")
    p.add_argument("--theta-deg", type=float, required=True, help="inclination [deg]")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--froude", type=float, help="Froude number F = u/sqrt(g h cos theta)")
    g.add_argument("--h-mm", type=float, help="thickness [mm]; u from the velocity law unless --velocity-m-s")
    p.add_argument("--velocity-m-s", type=float, help="measured depth-averaged velocity [m/s], with --h-mm")
    p.add_argument("--alpha", type=float, default=1.0, help="shape factor <u^2>/<u>^2 (default 1)")
    p.add_argument("--model", choices=("inviscid", "viscous"), default="viscous",
                   help="viscous (default; Gray & Edwards term, with a cutoff) or inviscid (the paper's)")
    p.add_argument("--convention", choices=("paper", "gray-edwards"), default="paper",
                   help="velocity-law convention: u/sqrt(gh) (paper, default) or u/sqrt(gh cos theta)")
    p.add_argument("--frequencies-hz", type=float_list, help="comma-separated frequencies (default 0.5..20 Hz)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    """Build the base state, summarise its stability, print it as text or JSON."""
    import numpy as np

    from granchute import theory
    from granchute.materials import get_material

    mat = get_material(args.material)
    if args.velocity_m_s is not None and args.h_mm is None:
        raise UsageError("--velocity-m-s needs --h-mm (a measured base state)")
    state = theory.flow_state(
        mat, args.theta_deg, froude=args.froude,
        h_m=None if args.h_mm is None else args.h_mm * 1e-3,
        u_m_s=args.velocity_m_s, alpha=args.alpha, model=args.model, convention=args.convention,
    )
    freqs = np.asarray(args.frequencies_hz if args.frequencies_hz else np.arange(1, 41) * 0.5)
    summary = theory.stability_summary(state, freqs, material=mat, convention=args.convention)
    if args.json:
        print_json(summary.to_dict())
    else:
        _print_text(summary)
    return 0


def _print_text(s: StabilitySummary) -> None:
    st, fc, hc = s.state, s.cutoff_frequency_hz, s.critical_thickness_m
    p = print
    p(f"granchute theory: {st.material}, theta = {st.theta_deg:g} deg, {st.model} model, alpha = {st.alpha:g}")
    p(f"  base state   h = {st.h_m * 1e3:.4f} mm, u = {st.u_m_s * 100:.3f} cm/s, F = {st.froude:.4f}"
      f" (h_stop = {s.hstop_m * 1e3:.4f} mm)")
    p(f"  friction     a = {st.coeffs.a:.5f}, b = {st.coeffs.b:.5f}"
      + (f", Re = {s.reynolds:.3f}" if s.reynolds else ""))
    p(f"  waves        c0 u0 = {st.kinematic_wave_speed_m_s:.4f} m/s (kinematic), "
      f"c+ u0 = {st.gravity_wave_speed_m_s:.4f} m/s (gravity)")
    hc_txt = "none (unstable for every flowing layer)" if hc is None else f"{hc * 1e3:.4f} mm"
    p(f"  threshold    F_c = {s.critical_froude:.4f}, h_c = {hc_txt}; "
      f"this flow is {'UNSTABLE' if st.unstable else 'stable'}")
    p(f"  cutoff       f_c = {'none' if fc is None else f'{fc:.4f} Hz'}")
    p("")
    p(s.curve.to_frame().to_string(index=False, float_format=lambda v: f"{v:11.5f}"))


COMMAND = Command("theory", "linear stability theory: threshold, cutoff and dispersion relation", add_arguments, run)
