"""PSD in cardinal form: one kernel system shared by every vertex.

Math (N examples with features x_k, kernel phi, scale sigma, ridge lambda >= 0, polynomial
tail of degree m with R monomials p(x) evaluated on x / sigma):

    M = [[Phi + lambda I, P], [P^T, 0]],   Phi_ab = phi(d(x_a, x_b) / sigma),  P_ar = p_r(x_a)

    c(x) = A^T phi(x) + B^T p(x),   phi(x)_k = phi(d(x, x_k) / sigma),
    [A; B] = M^-1 [I_N; 0]          (A: (N, N), B: (R, N); M symmetric)

``c(x)`` are the *cardinal weights*: for lambda = 0, c_k(x_l) = 1 if k == l else 0, so the
corrective of vertex i at pose x is delta_i(x) = sum_k c_k(x) d_ik with d_ik the sculpted
corrective of example k: each d_k is a morph target and c_k(x(t)) its driver curve. This is
the same interpolant as solving Phi W = D for the 3V right-hand sides (and as scipy's
RBFInterpolator with ``smoothing = lambda``), reorganized so that the solve does not depend
on the mesh. With a tail of degree >= 0 the weights sum to 1 exactly (constants are
reproduced).

Everything an engine needs to evaluate c(x) live is on :class:`PSDSolver`: the example
features, the pose-space description (distance per control), kernel name, sigma,
``matrix`` (A) and ``poly_matrix`` (B) with ``powers`` (the monomials), plus the clamp and
normalize post-processing.

Post-processing (applied in this order):
- ``clamp``: c_k <- min(max(c_k, 0), 1).
- ``normalize``: "none" | "always" (c <- c / sum_k c_k) | "above_one" (only where the sum
  exceeds 1) | "bounded" (c <- c / m(sum_k |c_k|), m a C1 max(1, .), :func:`soft_max_one`).
  Rows whose sum is ~0 are left as they are.
- ``falloff``: c <- f(x) c with the coverage f of :mod:`psdbake.psd.falloff` (1 at and
  between the examples, 0 far from all of them).
All keep the exact interpolation at the examples (the weights there are already 0/1 with
sum 1, and f = 1) and change values only where they act.

Why "bounded": it makes sum_k |c_k(x)| <= BOUND_FACTOR (1.048) at *every* pose, so
|delta_i(x)| <= 1.048 max_k |d_ik| for every vertex, whatever the kernel, sigma or
conditioning: an ill-conditioned system can no longer turn large cancelling weights into
large displacements far from the examples. "above_one" bounds only the signed sum, which
such weights (e.g. [-1943, 2216]) keep near 1.

The rest pose is added as example 0 with a zero corrective unless ``include_rest=False``
(:attr:`PSDSolver.rest_index`); its weight is returned like the others and the caller
simply has no target for it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import InputError, SolveError
from psdbake.psd.falloff import Falloff, check_rest_metric, parse_falloff
from psdbake.psd.kernels import (
    DEFAULT_KERNELS,
    auto_sigma,
    evaluate_kernel,
    kernel_info,
    monomial_powers,
    polynomial_matrix,
    resolve_degree,
    validate_sigma,
)
from psdbake.psd.pose_space import PoseSpace

NORMALIZE_MODES = ("none", "always", "above_one", "bounded")
#: "bounded" divides by a C1 max(1, sum |c|): identity while sum |c| <= 1, a quadratic
#: blend over (1, 1 + 2 BOUND_BAND), then sum |c| - BOUND_BAND; so sum |c| stays below
#: BOUND_FACTOR (the maximum of s / m(s), at s = sqrt(1 + 4 b))
BOUND_BAND = 0.05
BOUND_FACTOR = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * BOUND_BAND))  # 1.0477

#: two examples closer than this times sigma are reported as duplicates (for the Gaussian a
#: pair at distance eps * sigma puts an eigenvalue ~ eps^2 in Phi).
DUPLICATE_TOLERANCE = 1e-6
#: condition numbers above this warn (exact interpolation then holds to ~ cond * 1e-16).
WARN_CONDITION = 1e10
#: condition numbers above this raise SolveError.
MAX_CONDITION = 1e13

DEFAULT_REST_NAME = "rest"


class IllConditionedWarning(UserWarning):
    """A kernel system was solved but its condition number is high."""


@dataclass(frozen=True)
class Examples:
    """Validated example poses: features (N, D), unique names, index of the rest example."""

    space: PoseSpace
    features: np.ndarray
    names: tuple[str, ...]
    rest_index: int | None


def prepare_examples(
    features: ArrayLike,
    names: Sequence[str],
    space: PoseSpace | None = None,
    *,
    include_rest: bool = True,
) -> Examples:
    """Validate example features and names; prepend the rest pose
    (``space.rest_features()``, named :data:`DEFAULT_REST_NAME`) as example 0.

    ``space`` None means plain Euclidean features (one scalar control per column).
    """
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2:
        raise InputError(f"example features must be (N, D), got shape {f.shape}")
    if space is None:
        space = PoseSpace.euclidean(f.shape[1])
    f = space.check_features(f, "example features")
    names = tuple(str(n) for n in names)
    if len(names) != f.shape[0]:
        raise InputError(f"{f.shape[0]} example poses but {len(names)} example names")
    rest_name = DEFAULT_REST_NAME
    all_names = ((rest_name,) if include_rest else ()) + names
    seen: set[str] = set()
    for n in all_names:
        if n in seen:
            what = " (the rest example's name)" if include_rest and n == rest_name else ""
            raise InputError(f"example name {n!r}{what} is used more than once")
        seen.add(n)
    rest_index: int | None = None
    if include_rest:
        rest = space.check_features(space.rest_features(), "rest features")
        f = np.concatenate([rest, f], axis=0)
        rest_index = 0
    if f.shape[0] < 1:
        raise InputError("no example poses")
    return Examples(space, f, all_names, rest_index)


def check_duplicates(distances: np.ndarray, names: Sequence[str], tolerance: float) -> None:
    """Raise :class:`SolveError` naming every pair of examples closer than ``tolerance``.

    ``distances``: (N, N) example distances. Checked before any factorization so that the
    user sees which sculpts collide rather than "singular matrix".
    """
    n = distances.shape[0]
    iu, ju = np.triu_indices(n, k=1)
    close = distances[iu, ju] <= tolerance
    if not np.any(close):
        return
    pairs = [
        f"examples {names[a]!r} and {names[b]!r} have the same pose "
        f"(distance {distances[a, b]:.3g})"
        for a, b in zip(iu[close], ju[close], strict=True)
    ]
    more = f" (and {len(pairs) - 3} more pairs)" if len(pairs) > 3 else ""
    raise SolveError(
        "; ".join(pairs[:3]) + more + ": remove or move one of each pair "
        "(a rest-pose duplicate means a sculpt was posed at rest)"
    )


def check_condition(
    condition: float,
    what: str,
    warn: float = WARN_CONDITION,
    maximum: float = MAX_CONDITION,
    *,
    emit: bool = True,
) -> str | None:
    """Raise :class:`SolveError` above ``maximum``; above ``warn`` return the one-line
    warning (naming ``what`` and the fix) and, with ``emit``, also warn with
    :class:`IllConditionedWarning` (library callers; the bake reports the line itself)."""
    if not np.isfinite(condition) or condition > maximum:
        raise SolveError(
            f"{what} is ill-conditioned (condition number {condition:.3g} > {maximum:.3g}); "
            "examples are nearly indistinguishable at this kernel scale: use a smaller "
            "sigma, a ridge lambda > 0, or remove near-duplicate examples"
        )
    if condition <= warn:
        return None
    note = (
        f"{what} has condition number {condition:.3g}; exact interpolation holds only to "
        f"about {condition * 1e-16:.1g}: a smaller solver.sigma or solver.regularization "
        "> 0 makes it better conditioned"
    )
    if emit:
        warnings.warn(note, IllConditionedWarning, stacklevel=3)
    return note


def soft_max_one(s: np.ndarray, band: float = BOUND_BAND) -> np.ndarray:
    """C1 max(1, s): 1 for s <= 1, 1 + (s - 1)^2 / (4 band) up to 1 + 2 band, then s - band."""
    u = s - 1.0
    return np.where(u <= 0.0, 1.0, np.where(u < 2.0 * band, 1.0 + u * u / (4.0 * band), s - band))


def postprocess(weights: np.ndarray, clamp: bool, normalize: str) -> np.ndarray:
    """Clamp to [0, 1] and/or normalize rows of ``weights`` (..., N) (see module doc)."""
    c = np.clip(weights, 0.0, 1.0) if clamp else weights
    if normalize == "none":
        return c
    if normalize == "bounded":
        return c / soft_max_one(np.abs(c).sum(axis=-1, keepdims=True))
    total = c.sum(axis=-1, keepdims=True)
    # near-zero sums (far from every example with clamping) would blow up: keep those rows.
    ok = np.abs(total) > 1e-12
    if normalize == "above_one":
        ok &= total > 1.0
    return np.where(ok, c / np.where(ok, total, 1.0), c)


def check_options(ridge: float, normalize: object) -> tuple[float, str]:
    """(ridge lambda, normalize mode) validated for PSD and WPSD alike, or
    :class:`InputError`: ``ridge`` finite and >= 0; ``normalize`` one of
    :data:`NORMALIZE_MODES` (a string: a bool is refused, as is anything else)."""
    lam = float(ridge)
    if not np.isfinite(lam) or lam < 0.0:
        raise InputError(f"ridge lambda must be >= 0, got {ridge!r}")
    if not isinstance(normalize, str) or normalize not in NORMALIZE_MODES:
        raise InputError(
            f"normalize must be one of {', '.join(NORMALIZE_MODES)}, got {normalize!r}"
        )
    return lam, normalize


@dataclass(frozen=True)
class PSDSystem:
    """The assembled (not yet factored) PSD system. Create with :func:`build`."""

    examples: Examples
    kernel: str
    sigma: float
    degree: int
    powers: np.ndarray
    ridge: float
    lhs: np.ndarray
    clamp: bool
    normalize: str
    falloff: Falloff | None = None


def build(
    features: ArrayLike,
    names: Sequence[str],
    *,
    space: PoseSpace | None = None,
    kernel: str = DEFAULT_KERNELS["psd"],
    sigma: float | None = None,
    degree: int | None = None,
    ridge: float = 0.0,
    include_rest: bool = True,
    clamp: bool = False,
    normalize: str = "none",
    falloff: str | float | None = "none",
    rest_metric: ArrayLike | None = None,
) -> PSDSystem:
    """Validate the examples and assemble the augmented kernel system M.

    ``features`` (N, D) are the example poses in ``space`` feature units (plain Euclidean
    when ``space`` is None), ``names`` their names (used in every error message).
    ``sigma`` None: the kernel's ``auto_scale`` x :func:`auto_sigma` (mean pairwise example
    distance, rest included; :data:`psdbake.psd.kernels.KERNELS`).
    ``degree`` None: the kernel's minimum. ``falloff``: auto | none | a fade width in
    feature units (:mod:`psdbake.psd.falloff`); ``rest_metric`` (C,) the per-control
    weights of the falloff's rest share metric (None: the RBF's own). Raises
    :class:`SolveError` for duplicate poses (distance <= :data:`DUPLICATE_TOLERANCE` x
    sigma) and :class:`InputError` for bad options.
    """
    info = kernel_info(kernel)
    lam, normalize = check_options(ridge, normalize)
    deg = resolve_degree(kernel, degree)
    ex = prepare_examples(features, names, space, include_rest=include_rest)
    dist = ex.space.distance_matrix(ex.features, ex.features)
    s = info.auto_scale * auto_sigma(dist) if sigma is None else validate_sigma(sigma)
    check_duplicates(dist, ex.names, DUPLICATE_TOLERANCE * s)
    powers = monomial_powers(ex.features.shape[1], deg)
    n, r = ex.features.shape[0], powers.shape[0]
    if r > n:
        raise SolveError(
            f"a degree-{deg} polynomial in {ex.features.shape[1]} feature dims has {r} terms "
            f"but there are only {n} examples; use fewer controls, more examples, or a "
            "kernel that needs no polynomial term"
        )
    lhs = np.zeros((n + r, n + r))
    lhs[:n, :n] = info.function(dist / s)
    lhs[:n, :n] += lam * np.eye(n)
    if r:
        pm = polynomial_matrix(ex.features / s, powers)
        lhs[:n, n:] = pm
        lhs[n:, :n] = pm.T
    n_c = ex.space.n_controls
    metric = None if rest_metric is None else check_rest_metric(list(np.ravel(rest_metric)), n_c)
    rule = parse_falloff(falloff, "psd", kernel, weighted=metric is not None)
    fade = Falloff.build(rule, dist, ex.rest_index, metric)
    return PSDSystem(ex, kernel, s, deg, powers, lam, lhs, bool(clamp), normalize, fade)


def solve(system: PSDSystem, *, warn: bool = True) -> PSDSolver:
    """Factor the system once and return the cardinal-weight solver.

    Raises :class:`SolveError` when the condition number exceeds :data:`MAX_CONDITION`;
    above :data:`WARN_CONDITION` the solver's ``condition_note`` says so and what to change
    (and, with ``warn``, an :class:`IllConditionedWarning` is issued too).
    """
    n = system.examples.features.shape[0]
    lhs = system.lhs
    condition = float(np.linalg.cond(lhs))
    if system.powers.shape[0] and not np.isfinite(condition):
        rank = np.linalg.matrix_rank(lhs[:n, n:])
        raise SolveError(
            f"the polynomial term of degree {system.degree} is not determined by the "
            f"examples (rank {rank} of {system.powers.shape[0]}): the examples lie in a "
            "lower-dimensional subspace; use degree 0 or a kernel that needs no polynomial"
        )
    note = check_condition(condition, "the PSD kernel matrix", emit=warn)
    rhs = np.zeros((lhs.shape[0], n))
    rhs[:n] = np.eye(n)
    try:
        z = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError as exc:  # cond check makes this unlikely
        raise SolveError(f"the PSD kernel matrix is singular ({exc})") from None
    return PSDSolver(
        space=system.examples.space,
        features=system.examples.features,
        names=system.examples.names,
        rest_index=system.examples.rest_index,
        kernel=system.kernel,
        sigma=system.sigma,
        degree=system.degree,
        powers=system.powers,
        ridge=system.ridge,
        matrix=z[:n],
        poly_matrix=z[n:],
        condition=condition,
        clamp=system.clamp,
        normalize=system.normalize,
        falloff=system.falloff,
        condition_note=note,
    )


@dataclass(frozen=True)
class PSDSolver:
    """Cardinal PSD weights c(x) = A^T phi(x) + B^T p(x / sigma), then clamp / normalize.

    Attributes: ``features`` (N, D) example features (rest first when included),
    ``names``, ``rest_index``, ``kernel``, ``sigma`` (feature units), ``degree``,
    ``powers`` (R, D) monomial exponents, ``ridge``, ``matrix`` A (N, N), ``poly_matrix``
    B (R, N), ``condition`` (2-norm condition number of M), ``clamp``, ``normalize``,
    ``falloff`` (None: off), ``condition_note`` (the ill-conditioning warning, or None).
    """

    space: PoseSpace
    features: np.ndarray
    names: tuple[str, ...]
    rest_index: int | None
    kernel: str
    sigma: float
    degree: int
    powers: np.ndarray
    ridge: float
    matrix: np.ndarray
    poly_matrix: np.ndarray
    condition: float
    clamp: bool
    normalize: str
    falloff: Falloff | None = None
    condition_note: str | None = None

    @property
    def n_examples(self) -> int:
        return self.features.shape[0]

    def kernel_vectors(self, x: ArrayLike) -> np.ndarray:
        """phi(d(x_p, x_k) / sigma) for query features x (P, D): (P, N)."""
        xq = self.space.check_features(x, "query features")
        return evaluate_kernel(
            self.kernel, self.space.distance_matrix(xq, self.features), self.sigma
        )

    def evaluate(self, x: ArrayLike, *, raw: bool = False) -> np.ndarray:
        """Cardinal weights (P, N) at query features x (P, D); ``raw`` skips clamp, normalize
        and falloff.

        Cost O(P N (N + D)); memory O(P N).
        """
        xq = self.space.check_features(x, "query features")
        weighted = self.falloff is not None and self.falloff.rest_metric is not None
        sq = self.space.control_sq_distances(xq, self.features) if weighted else None
        r = self.space.distance_matrix(xq, self.features) if sq is None else np.sqrt(sq.sum(-1))
        c = evaluate_kernel(self.kernel, r, self.sigma) @ self.matrix
        if self.powers.shape[0]:
            c += polynomial_matrix(xq / self.sigma, self.powers) @ self.poly_matrix
        if raw:
            return c
        c = postprocess(c, self.clamp, self.normalize)
        if self.falloff is not None:
            c *= self.falloff(r, sq)[:, None]
        return c

    def evaluate_deltas(
        self,
        x: ArrayLike,
        correctives: ArrayLike,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """delta(x) = sum_k c_k(x) d_k: (P, V, 3) from correctives (N, V, 3) (rest row zeros).

        One BLAS product (P, N) x (N, 3V); memory: the output P * V * 3 * 8 bytes (pass
        ``out`` to reuse a buffer: any (P, V, 3) float64 array, a non-contiguous one through
        a temporary of its size) plus the (P, N) weights.
        """
        d = np.asarray(correctives, dtype=np.float64)
        if d.ndim != 3 or d.shape[0] != self.n_examples or d.shape[2] != 3:
            raise InputError(
                f"correctives must be (N={self.n_examples}, V, 3) (one row per example, "
                f"rest included), got {d.shape}"
            )
        c = self.evaluate(x)
        shape = (c.shape[0], d.shape[1], 3)
        if out is None:
            out = np.empty(shape)
        elif out.shape != shape:
            raise InputError(f"out must have shape {shape}, got {out.shape}")
        flat = d.reshape(d.shape[0], -1)
        if out.flags.c_contiguous:  # its (P, 3V) reshape is a view: the product lands in it
            np.matmul(c, flat, out=out.reshape(shape[0], -1))
        else:  # a reshape would be a copy (the product lost): write it through
            out[...] = (c @ flat).reshape(shape)
        return out

    def describe(self) -> dict[str, object]:
        """Plain data for a live evaluator (JSON-ready)."""
        return {
            "kernel": self.kernel,
            "sigma": self.sigma,
            "degree": self.degree,
            "ridge": self.ridge,
            "clamp": self.clamp,
            "normalize": self.normalize,
            "falloff": None if self.falloff is None else self.falloff.describe(),
            "controls": self.space.describe(),
            "examples": list(self.names),
            "rest_index": self.rest_index,
            "features": self.features.tolist(),
            "matrix": self.matrix.tolist(),
            "powers": self.powers.tolist(),
            "poly_matrix": self.poly_matrix.tolist(),
        }
