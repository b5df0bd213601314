"""Small numerical helpers shared by every stage: weighted least squares, the phase wrap, and a
cache for the designs a record's length fixes.

One implementation each, so that a fix reaches every fit (threshold, dispersion, calibration,
signal) at once. Private: the public faces are the stages that use them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import OptionError

__all__ = ["LinearFit", "cached_while_small", "weighted_least_squares", "wrap_phase"]

FloatArray = NDArray[np.float64]
Scale = Literal["absolute", "residual", "birge-if-improbable"]
_T = TypeVar("_T", float, FloatArray)


@dataclass(frozen=True)
class LinearFit:
    """Result of a weighted linear least-squares fit ``y ≈ design @ coefficients``.

    Attributes
    ----------
    coefficients : ndarray, shape (p,)
        Best-fit parameters, in the units of ``y`` per unit of each design column.
    covariance : ndarray, shape (p, p)
        Parameter covariance (1σ² units), scaled as the fit's ``scale`` asked.
    chi2 : float
        Weighted sum of squared residuals (with the errors as given, before any scaling).
    dof : int
        Degrees of freedom, n − p.
    """

    coefficients: FloatArray
    covariance: FloatArray
    chi2: float
    dof: int

    @property
    def errors(self) -> FloatArray:
        """1σ parameter errors, √diag(covariance)."""
        return np.sqrt(np.diag(self.covariance))


def weighted_least_squares(design: ArrayLike, y: ArrayLike, *, sigma: ArrayLike | None = None,
                           covariance: ArrayLike | None = None, scale: Scale = "absolute",
                           eigen_floor: float = 1e-6, p_improbable: float = 0.01) -> LinearFit:
    """Generalised (weighted) linear least squares with the parameter covariance and χ².

    Minimises rᵀ C⁻¹ r with r = y − A β, where C = diag(σ²) (``sigma``), the full ``covariance``,
    or the identity (neither given). The system is whitened and solved by ``numpy.linalg.lstsq``;
    the covariance is (Aᵀ C⁻¹ A)⁻¹ (pseudo-inverse, so a rank-deficient design gives finite numbers
    in its well-determined directions).

    Parameters
    ----------
    design : array_like, shape (n, p)
        Design matrix A.
    y : array_like, shape (n,)
        Observations.
    sigma : array_like, shape (n,), optional
        1σ errors of ``y`` (independent). Mutually exclusive with ``covariance``.
    covariance : array_like, shape (n, n), optional
        Full covariance of ``y``. Its eigenvalues are floored at ``eigen_floor`` times the largest
        before inversion, so that nearly singular covariances (strongly correlated pairs) stay usable.
    scale : {"absolute", "residual", "birge-if-improbable"}
        ``"absolute"``: the errors are taken as absolute. ``"residual"``: the covariance is scaled by
        χ²/dof (errors unknown or relative; NaN when dof = 0). ``"birge-if-improbable"``: scaled by the
        Birge ratio χ²/dof only when χ² is improbably large (p < ``p_improbable``), i.e. when the
        scatter says the errors were underestimated or the model misfits.

    Returns
    -------
    LinearFit
    """
    A0 = np.asarray(design, dtype=np.float64)
    b0 = np.asarray(y, dtype=np.float64)
    if A0.ndim != 2 or b0.shape != (A0.shape[0],):
        raise OptionError(f"design of shape {A0.shape} and y of shape {b0.shape} do not match: give (n, p) and (n,)")
    if sigma is not None and covariance is not None:
        raise OptionError("give sigma or covariance, not both")
    n, p = A0.shape
    if covariance is not None:
        C = np.asarray(covariance, dtype=np.float64)
        lam, U = np.linalg.eigh(C)
        lam = np.maximum(lam, eigen_floor * float(np.max(lam)))
        W = (U / np.sqrt(lam)).T  # W^T W = C^-1
        A, b = W @ A0, W @ b0
    elif sigma is not None:
        w = 1.0 / np.asarray(sigma, dtype=np.float64)
        A, b = A0 * w[:, None], b0 * w
    else:
        A, b = A0, b0
    coef_raw, *_ = np.linalg.lstsq(A, b, rcond=None)
    coef: FloatArray = np.asarray(coef_raw, dtype=np.float64)
    resid = b - A @ coef
    chi2 = float(resid @ resid)
    dof = int(n - p)
    cov: FloatArray = np.asarray(np.linalg.pinv(A.T @ A), dtype=np.float64)
    if scale == "residual":
        cov = cov * (chi2 / dof if dof > 0 else np.nan)
    elif scale == "birge-if-improbable":
        from scipy import stats

        if dof > 0 and stats.chi2.sf(chi2, dof) < p_improbable:
            cov = cov * (chi2 / dof)
    elif scale != "absolute":
        raise OptionError(f"scale={scale!r} is not one of 'absolute', 'residual', 'birge-if-improbable'")
    return LinearFit(coefficients=coef, covariance=cov, chi2=chi2, dof=dof)


@overload
def wrap_phase(phi: float) -> float: ...
@overload
def wrap_phase(phi: FloatArray) -> FloatArray: ...
def wrap_phase(phi: float | FloatArray) -> float | FloatArray:
    """Wrap a phase [rad] to (−π, π]; a float stays a float, an array stays an array."""
    out = np.pi - np.mod(np.pi - np.asarray(phi, dtype=np.float64), 2 * np.pi)
    return float(out) if np.ndim(out) == 0 else np.asarray(out, dtype=np.float64)


_R = TypeVar("_R")

DESIGN_CACHE_ELEMENTS = 1 << 21
"""Largest result [float64 elements, 16 MB] :func:`cached_while_small` keeps."""


def cached_while_small(elements: Callable[..., int], *, maxsize: int = 4) -> Callable[[Callable[..., _R]],
                                                                                      Callable[..., _R]]:
    """Keep the last ``maxsize`` results of a function of hashable arguments (``functools.lru_cache``)
    whose size, ``elements(*args)`` float64 values, is at most :data:`DESIGN_CACHE_ELEMENTS`; larger
    ones are computed each time, so that the cache never holds more than about 16 MB × ``maxsize``.
    For the designs and windows a record's length fixes, shared by the pairs and halves of one
    recording and by the records of one length; the function returns read-only arrays."""

    def decorate(fn: Callable[..., _R]) -> Callable[..., _R]:
        cached = functools.lru_cache(maxsize=maxsize)(fn)

        @functools.wraps(fn)
        def call(*args: Any, **kwargs: Any) -> _R:
            small = elements(*args, **kwargs) <= DESIGN_CACHE_ELEMENTS
            return cached(*args, **kwargs) if small else fn(*args, **kwargs)

        return call

    return decorate
