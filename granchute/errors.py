"""Domain exceptions and warnings of granchute.

Every message names the offending value and the way out, e.g.
``theta_deg=20.0 is below delta1=20.90 deg for glass-beads: no steady flow exists; the flow stops``.
The CLI maps :class:`GranchuteError` to exit status 1 with a one-line message.
"""

from __future__ import annotations

__all__ = [
    "BranchError",
    "CampaignError",
    "DataQualityWarning",
    "GranchuteError",
    "GranchuteWarning",
    "MissingDependencyError",
    "NumericalError",
    "OptionError",
    "PhysicsDomainError",
    "RecordingError",
    "SceneError",
    "ThresholdError",
]


class GranchuteError(Exception):
    """Base class of every error granchute raises on purpose."""


class PhysicsDomainError(GranchuteError, ValueError):
    """A parameter lies outside the domain where the physics is defined.

    Examples: theta outside (delta1, delta2), a thickness below the flowing state,
    alpha < 1, a non-positive Froude number, a negative frequency.
    """


class RecordingError(GranchuteError, ValueError):
    """A recording (file or array) is corrupt, inconsistent or unusable."""


class OptionError(GranchuteError, ValueError):
    """An argument of a granchute function is misused: an unknown ``method=``, ``limiter=`` or other choice,
    or a combination of options that cannot go together. The message lists the valid choices."""


class ThresholdError(GranchuteError, ValueError):
    """The data do not determine the cutoff or the threshold."""


class SceneError(GranchuteError, ValueError):
    """A scene or campaign description is invalid."""


class CampaignError(GranchuteError, RuntimeError):
    """A campaign cannot run or resume (existing results, dead scheduler, ...)."""


class NumericalError(GranchuteError, ArithmeticError):
    """A numerical method failed or left its domain of validity (CFL, blow-up, no convergence)."""


class BranchError(NumericalError):
    """The dispersion-relation branch could not be followed unambiguously."""


class MissingDependencyError(GranchuteError, ImportError):
    """An optional dependency is needed for this feature; the message says how to install it."""


class GranchuteWarning(UserWarning):
    """Base class of granchute's warnings."""


class DataQualityWarning(GranchuteWarning):
    """Data are usable but degraded: clipped samples, unknown L_a, weak harmonics, ..."""


def require(module: str, *, extra: str, feature: str) -> object:
    """Import an optional dependency or raise :class:`MissingDependencyError`.

    Parameters
    ----------
    module : str
        Importable module name, e.g. ``"nptdms"``.
    extra : str
        The granchute extra that installs it, e.g. ``"io"``.
    feature : str
        What the user asked for, used in the message.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{feature} needs the optional package {module!r}: install it with "
            f"`pip install 'granchute[{extra}]'`"
        ) from exc
