"""Radial basis kernels, polynomial tails and the automatic radius.

Every kernel is written as a function of the *scaled* radius ``rho = r / sigma`` where ``r``
is a pose-space distance (feature units, see :mod:`psdbake.psd.pose_space`) and ``sigma``
is the kernel scale in the same units. The scale convention is chosen so that each kernel
equals scipy's :class:`scipy.interpolate.RBFInterpolator` kernel of the same name at the
``epsilon`` of the table's scipy column (:func:`scipy_epsilon`):

====================  ===========================  ==========  ===========  ===============  ====
name                  phi(rho), rho = r / sigma    min degree  compact      scipy epsilon    auto
====================  ===========================  ==========  ===========  ===============  ====
gaussian              exp(-rho^2 / 2)              -1          no           1/(sigma*sqrt2)  0.5
inverse_multiquadric  1 / sqrt(1 + rho^2)          -1          no           1/sigma          1
inverse_quadratic     1 / (1 + rho^2)              -1          no           1/sigma          1
wendland              (1 - rho)_+^4 (4 rho + 1)    -1          yes (r<sig)  (not in scipy)   1
multiquadric          -sqrt(1 + rho^2)             0           no           1/sigma          1
linear                -rho                         0           no           1/sigma          1
thin_plate            rho^2 log(rho)               1           no           1/sigma          1
cubic                 rho^3                        1           no           1/sigma          1
quintic               -rho^5                       2           no           1/sigma          1
====================  ===========================  ==========  ===========  ===============  ====

Defaults (:data:`DEFAULT_KERNELS`): gaussian for both methods (WPSD's since issue 26).

``auto``: ``sigma: auto`` for PSD is this multiple of the mean pairwise example distance
(:func:`auto_sigma`; WPSD has its own per-row rule, :mod:`psdbake.psd.wpsd`). The Gaussian's
mean-distance width extrapolates (docs/defaults.md: 7 of 115 real far poses harmed, the
candy-wrapper forearm 3.7x LBS between its examples); at half of it, none of 135 far poses
is harmed on the real and procedural rigs and the real rigs' held-out error is 9x lower
than wendland's.

Why these signs: they are scipy's. With them the (conditionally) positive definite kernels
have a kernel matrix that is positive definite on the subspace orthogonal to the
polynomial tail, so the ridge term ``Phi + lambda I`` (scipy's ``smoothing``) damps the
system instead of pushing it towards singularity. The sign does not change the interpolant
itself when ``lambda = 0``.

Minimum polynomial degrees are scipy's ``_NAME_TO_MIN_DEGREE`` (Fasshauer, *Meshfree
Approximation Methods with MATLAB*, ch. 8): a conditionally positive definite kernel of
order m needs a polynomial tail of degree >= m - 1. Unlike scipy, the default degree is the
minimum (``-1`` = no tail for gaussian, as in the PSD paper, so that delta -> 0 far from the
examples; scipy defaults to at least a constant), and an explicit degree below the minimum
is an error rather than a warning, because the system may then have no unique solution.

Caveats worth knowing:
- ``linear``, ``thin_plate``, ``cubic`` and ``quintic`` are scale invariant: with their
  polynomial tail and ``lambda = 0`` the interpolant does not depend on sigma (sigma only
  changes what a given ridge lambda means).
- ``wendland`` (C2, phi_{3,1}) is positive definite in R^d only for d <= 3; in larger pose
  spaces it is usually fine but not guaranteed; the solver's condition check reports it.
- Distances for rotation controls are geodesic, not Euclidean (see ``pose_space``), so
  positive definiteness is not guaranteed by theory for every pose set; the solvers
  therefore always check the condition number.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import combinations_with_replacement

import numpy as np

from psdbake.errors import InputError

KernelFunction = Callable[[np.ndarray], np.ndarray]


def _gaussian(rho: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * rho * rho)


def _inverse_multiquadric(rho: np.ndarray) -> np.ndarray:
    return 1.0 / np.sqrt(1.0 + rho * rho)


def _inverse_quadratic(rho: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + rho * rho)


def _wendland(rho: np.ndarray) -> np.ndarray:
    t = np.clip(1.0 - rho, 0.0, None)
    t2 = t * t
    return t2 * t2 * (4.0 * rho + 1.0)


def _multiquadric(rho: np.ndarray) -> np.ndarray:
    return -np.sqrt(1.0 + rho * rho)


def _linear(rho: np.ndarray) -> np.ndarray:
    return -rho


def _thin_plate(rho: np.ndarray) -> np.ndarray:
    # rho^2 log rho -> 0 as rho -> 0; guard the log so rho == 0 gives exactly 0.
    safe = np.where(rho > 0.0, rho, 1.0)
    return rho * rho * np.log(safe)


def _cubic(rho: np.ndarray) -> np.ndarray:
    return rho * rho * rho


def _quintic(rho: np.ndarray) -> np.ndarray:
    r2 = rho * rho
    return -(r2 * r2 * rho)


@dataclass(frozen=True)
class KernelInfo:
    """Domain facts about one kernel.

    ``function`` maps the scaled radius rho = r / sigma to phi. ``min_degree`` is the
    minimum polynomial tail degree (-1: none). ``compact``: phi(rho) = 0 for rho >= 1.
    ``scipy_name`` / ``epsilon_factor``: scipy's RBFInterpolator kernel equal to this one at
    ``epsilon = epsilon_factor / sigma`` (None when scipy has no such kernel).
    ``auto_scale``: PSD's ``sigma: auto`` = this x the mean pairwise example distance.
    """

    function: KernelFunction
    min_degree: int
    compact: bool
    scipy_name: str | None
    epsilon_factor: float | None
    auto_scale: float = 1.0


#: kernel name -> facts. The single source of truth for kernel names.
KERNELS: dict[str, KernelInfo] = {
    "gaussian": KernelInfo(_gaussian, -1, False, "gaussian", 1.0 / np.sqrt(2.0), 0.5),
    "inverse_multiquadric": KernelInfo(
        _inverse_multiquadric, -1, False, "inverse_multiquadric", 1.0
    ),
    "inverse_quadratic": KernelInfo(_inverse_quadratic, -1, False, "inverse_quadratic", 1.0),
    "wendland": KernelInfo(_wendland, -1, True, None, None),
    "multiquadric": KernelInfo(_multiquadric, 0, False, "multiquadric", 1.0),
    "linear": KernelInfo(_linear, 0, False, "linear", 1.0),
    "thin_plate": KernelInfo(_thin_plate, 1, False, "thin_plate_spline", 1.0),
    "cubic": KernelInfo(_cubic, 1, False, "cubic", 1.0),
    "quintic": KernelInfo(_quintic, 2, False, "quintic", 1.0),
}

#: the default kernel per method, from the evidence in docs/defaults.md: PSD's Gaussian at half
#: the mean distance is 9x more accurate between the examples of the real rigs than wendland
#: and harms no far pose; WPSD's per-row Gaussian, with its own sigma grid, falloff and
#: ridge guard (issue 26), is 2.6x more accurate between the examples than wendland over the
#: nine rigs (0.025x against 0.064x LBS) and harms none of their 135 far poses (wendland: 1)
DEFAULT_KERNELS = {"psd": "gaussian", "wpsd": "gaussian"}


def kernel_info(name: str) -> KernelInfo:
    """Look a kernel up by name; unknown names raise :class:`InputError` listing the choices."""
    try:
        return KERNELS[name]
    except KeyError:
        raise InputError(
            f"unknown kernel {name!r}; choose one of {', '.join(sorted(KERNELS))}"
        ) from None


def evaluate_kernel(name: str, r: np.ndarray, sigma: float) -> np.ndarray:
    """phi(r / sigma) for distances ``r`` (any shape, feature units) and scale ``sigma``."""
    return kernel_info(name).function(np.asarray(r, dtype=np.float64) / sigma)


def scipy_epsilon(name: str, sigma: float) -> float:
    """The ``epsilon`` that makes scipy's RBFInterpolator kernel equal ours at ``sigma``."""
    info = kernel_info(name)
    if info.epsilon_factor is None:
        raise InputError(f"kernel {name!r} has no scipy RBFInterpolator equivalent")
    return info.epsilon_factor / sigma


def resolve_degree(name: str, degree: int | None) -> int:
    """The polynomial tail degree to use: the kernel's minimum when ``degree`` is None.

    Raises :class:`InputError` when ``degree`` is below the kernel's minimum (the system
    would not be guaranteed solvable) or below -1.
    """
    minimum = kernel_info(name).min_degree
    if degree is None:
        return minimum
    degree = int(degree)
    if degree < -1:
        raise InputError(f"polynomial degree must be >= -1, got {degree}")
    if degree < minimum:
        raise InputError(
            f"kernel {name!r} needs a polynomial term of degree >= {minimum} "
            f"(conditionally positive definite), got degree {degree}"
        )
    return degree


def monomial_powers(ndim: int, degree: int) -> np.ndarray:
    """Exponents (R, ndim) of every monomial of total degree <= ``degree`` (R = 0 for -1).

    Ordered by total degree: 1, x_1..x_n, x_1^2, x_1 x_2, ... (same set as scipy).
    """
    rows: list[np.ndarray] = []
    for total in range(degree + 1):
        for combo in combinations_with_replacement(range(ndim), total):
            row = np.zeros(ndim, dtype=np.int64)
            for axis in combo:
                row[axis] += 1
            rows.append(row)
    if not rows:
        return np.zeros((0, ndim), dtype=np.int64)
    return np.stack(rows)


def polynomial_matrix(x: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """Monomials of ``x`` (P, D): returns (P, R) with entry prod_d x_pd ** powers_rd."""
    x = np.asarray(x, dtype=np.float64)
    if powers.shape[0] == 0:
        return np.zeros((x.shape[0], 0))
    return np.prod(x[:, None, :] ** powers[None, :, :], axis=-1)


def auto_sigma(distances: np.ndarray) -> float:
    """Automatic kernel scale: the mean pairwise distance between distinct examples.

    ``distances`` is the (N, N) symmetric example-to-example distance matrix, rest pose
    included when it is an example (what weightDriver and Unreal's pose driver do). Units
    are feature units. Raises :class:`InputError` when there are fewer than two examples or
    all of them coincide.
    """
    d = np.asarray(distances, dtype=np.float64)
    n = d.shape[0]
    if d.ndim != 2 or d.shape[1] != n:
        raise InputError(f"auto_sigma needs a square distance matrix, got shape {d.shape}")
    if n < 2:
        raise InputError("auto_sigma needs at least two example poses")
    iu = np.triu_indices(n, k=1)
    sigma = float(np.mean(d[iu]))
    if not np.isfinite(sigma) or sigma <= 0.0:
        raise InputError("auto_sigma: all example poses coincide (mean distance is 0)")
    return sigma


def validate_sigma(sigma: float) -> float:
    """``sigma`` as a positive finite float, or :class:`InputError`."""
    s = float(sigma)
    if not np.isfinite(s) or s <= 0.0:
        raise InputError(f"kernel sigma must be a positive finite number, got {sigma!r}")
    return s
