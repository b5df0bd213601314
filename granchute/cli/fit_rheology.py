"""``granchute fit-rheology``: which nu factor, alpha (and beta) measured cutoffs prefer (docs/rheology.md)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from granchute.cli._common import Command, UsageError, print_json

if TYPE_CHECKING:  # pragma: no cover - the library is imported when the command runs
    from granchute.rheology import RheologyFit

__all__ = ["COMMAND"]


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r}: name one or more of nu_factor, alpha, beta")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``granchute fit-rheology`` (docs/rheology.md)."""
    p.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="campaign OUTDIR(s) (their flows.csv) or CSV table(s) of measured cutoffs")
    p.add_argument("--fit", type=_names, default=["nu_factor", "alpha"],
                   help="parameters to fit, comma-separated: nu_factor, alpha, beta (default nu_factor,alpha)")
    p.add_argument("--material", default=None,
                   help="material name (default: the campaign's, else glass-beads)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")


def run(args: argparse.Namespace) -> int:
    """Read the sources, fit, print the parameters, the tests of the defaults and the warnings."""
    from granchute.errors import OptionError
    from granchute.rheology import PARAMETERS, fit_rheology, read_sources

    bad = [n for n in args.fit if n not in PARAMETERS]
    if bad:
        raise UsageError(f"--fit {','.join(args.fit)}: {bad} not among {list(PARAMETERS)}")
    obs = read_sources(args.sources)
    try:
        result = fit_rheology(obs, fit=args.fit, material=args.material)
    except OptionError as exc:
        raise UsageError(str(exc)) from exc
    if args.json:
        print_json(result.to_dict())
    else:
        _print_text(result)
    return 0


def _fmt(v: float | None, spec: str = ".4g") -> str:
    return "null" if v is None else format(v, spec)


def _print_text(r: RheologyFit) -> None:
    p = print
    p(f"granchute fit-rheology: {r.material.name}, {r.data.shape[0]} data at "
      f"{r.data['theta_deg'].nunique()} angle(s), fitted {', '.join(r.names)}")
    for n in r.names:
        t = r.default_tests[n]
        prof = r.profiles[n]
        p(f"  {n:10s} = {_fmt(r.values[n])} +- {_fmt(r.errors[n], '.2g')}"
          f"   (default {r.defaults[n]:g}: delta chi2 = {t['delta_chi2_default']:.3g}, "
          f"p = {t['p_value_default']:.3g}; {'constrained' if prof.constrained else 'NOT constrained'})")
    for k, n in enumerate(r.names):
        for j in range(k + 1, len(r.names)):
            p(f"  correlation {n}, {r.names[j]}: {r.correlation[k, j]:+.3f}")
    pv = "n/a" if r.p_value is None else f"{r.p_value:.3g}"
    p(f"  chi2 = {r.chi2:.4g} for dof = {r.dof} (p = {pv}); defaults: chi2 = {r.chi2_defaults:.4g} "
      f"for {r.data.shape[0]} data (p = {r.p_value_defaults:.3g})")


COMMAND = Command("fit-rheology", "fit the model's nu factor, alpha (and beta) to measured cutoffs",
                  add_arguments, run)
