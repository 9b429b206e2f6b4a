"""Bounded correction in posed space: no vertex moves further than its largest sculpt did.

Issue 9's bound: at any pose x, vertex i may move away from plain skinning by at most
BOUND_FACTOR times the largest corrective any example gave it, measured where it is seen
(posed space):

    m_i(x) = | L_i(x) delta_i(x) |        posed displacement (model units): L_i(x) the 3x3
                                           linear part of vertex i's LBS blend at x, delta_i
                                           the interpolated bind-space corrective
    b_i    = max_k | L_i(x_k) d_ik |       the largest posed corrective of any example k (the
                                           displacement the bake reproduces at x_k)
    delta_i(x) <- delta_i(x) / M(m_i(x) / b_i)          M = :func:`soft_max_one`, a C1 max(1, .)

Properties:

* **Identity wherever the bound already holds** (m_i <= b_i): at every example (m_i(x_k)
  = |L_i(x_k) d_ik| <= b_i), so exactness is untouched, and everywhere the interpolant
  stays within its examples.
* **m_i(x) <= BOUND_FACTOR b_i everywhere** (1.048): u / M(u) peaks at u = sqrt(1 + 4
  band), whatever the kernel, sigma, conditioning or normalization produced.
* **C1 in the pose** wherever delta_i is: M is C1 and |.| is smooth away from 0 (where M
  is 1 anyway).
* The direction of delta_i is kept: only its length is normalized.

Why posed space and not the weights. ``normalize: bounded`` bounds sum_k |c_ik|, which
bounds |delta_i| by max_k |d_ik| in *bind* space. Two things escape it. (1) The LBS inverse
amplifies: d_ik = L_i(x_k)^-1 e_ik is longer than the sculpted e_ik where the blend at x_k
is nearly singular (a twisting forearm; up to 1.46x on CesiumMan), and applied at a pose
where the blend is not singular it moves the vertex that much further than any sculpt
did. (2) It costs accuracy wherever the exact interpolant relies on cancelling weights
(near-duplicate examples: large |c| with opposite signs, a small, correct sum). This
normalization acts on the quantity the bound is about, so it does neither.

**Between the examples** (issue 26; Gaussian rows, :data:`BETWEEN_KERNELS`) the limit is
looser: b_i(x) = b_i (1 + (BETWEEN_FACTOR - 1) n_i(x)), n_i the *between share* of
:func:`between_share`, 1 within BETWEEN_SHARE h_k of
some sculpted example k (h_k its own radius in vertex i's WPSD metric, the falloff's ball,
:mod:`psdbake.psd.falloff`) and 0 beyond h_k of every one. Why: the truth between two
neighbouring examples legitimately exceeds both (Fox's held-out Walk/Run keys, against the
DQS truth: up to 1.44 b_i at a vertex; a bound of 1.048 b_i there alone costs 0.035x LBS,
with Gaussian WPSD at the row mean 0.046x instead of 0.031x unbounded), while the overshoot
the bound exists for (the chain rig's 99 b_i, ill-conditioned cancelling weights) is
far from the examples, outside every ball, where the limit stays b_i. The limit is b_i or
more at every pose, so the bound is still the identity at every example.

Only per-vertex fields can carry it: WPSD's low-rank encoding samples the exact field
(:mod:`psdbake.bake.encode.wpsd`). PSD's targets share one weight per example across all
vertices, so a per-vertex length normalization is not expressible there.
"""

from __future__ import annotations

import numpy as np

from psdbake.psd.falloff import coverage
from psdbake.psd.solve import BOUND_FACTOR, soft_max_one

__all__ = [
    "BETWEEN_FACTOR",
    "BETWEEN_KERNELS",
    "BETWEEN_SHARE",
    "BOUND_FACTOR",
    "LENGTH_FACTOR",
    "LENGTH_FLOOR",
    "apply_bound",
    "between_limit",
    "between_share",
    "bound_scale",
]

#: the limit's multiple deep between the examples, n_i(x) = 1 (docs/defaults.md: Fox's
#: held-out truth reaches 1.44 b_i; 1.5 recovers the unbounded held-out error there)
BETWEEN_FACTOR = 1.5
#: n_i(x) is 1 within this share of an example's own radius h_k, fading to 0 at h_k
BETWEEN_SHARE = 0.5
#: the kernels whose bound is looser between the examples (docs/defaults.md: measured for
#: the default, the Gaussian; wendland's and the inverse multiquadric's forearm got worse
#: with it, 0.600 -> 0.638 and 1.14 -> 1.45x LBS held-out, so they keep the plain b_i)
BETWEEN_KERNELS = frozenset({"gaussian"})
#: between the examples the limit is at most this times l_i(x), the interpolant of the
#: examples' posed lengths (:func:`between_limit`; docs/defaults.md "WPSD's forearm": with
#: LENGTH_FLOOR 0.7 the forearm goes 0.774x -> 0.570x LBS held-out, every other rig of
#: ``make quality`` and the character as they were; 1.0 gives 0.545x but moves the hand's
#: far 0.2157 -> 0.2152 and leaves no margin at the examples)
LENGTH_FACTOR = 1.1
#: ... and never below this share of b_i (l_i dips, or goes negative, where the examples'
#: cardinal functions have negative lobes). 0.5 gives the forearm 0.540x, but the
#: character's Crouch clip starts at 3.0x LBS's max error (its encoding: 20 targets)
LENGTH_FLOOR = 0.7


def between_share(r: np.ndarray, radii: np.ndarray, share: float = BETWEEN_SHARE) -> np.ndarray:
    """n(x) = 1 - prod_k (1 - g((r_k - s h_k) / ((1 - s) h_k))), s = ``share``, g the
    C1 smoothstep fade of :func:`psdbake.psd.falloff.coverage` (1 for t <= 0, 0 for t >= 1)
    over the last axis: 1 within s h_k of some example, 0 beyond h_k of every one, C1.

    ``r`` (..., P, N) query-to-example distances (pose-space units), ``radii``
    broadcastable to (..., 1, N) the falloff's own radii (+inf: a row that tells no two
    examples apart, which the falloff never fades either: 1 everywhere; -inf: the rest
    example, no ball). Returns (..., P) in [0, 1]. ``share`` is BETWEEN_SHARE for a bake;
    a file's gpu block records the one it was baked with (:mod:`psdbake.psd.wpsd.live`).
    """
    h = np.asarray(radii, dtype=np.float64)
    finite = np.isfinite(h)
    inner = np.where(finite, share * np.where(finite, h, 0.0), h)
    width = np.where(finite, (1.0 - share) * np.where(finite, h, 1.0), 1.0)
    return coverage(r, inner, width, None)


def between_limit(
    limit: np.ndarray, share: np.ndarray | None, lengths: np.ndarray | None = None
) -> np.ndarray:
    """b_i(x) = b_i (1 + (BETWEEN_FACTOR - 1) n_i(x)): ``limit`` (V,) model units, ``share``
    (P, V) from :func:`between_share` (None: the plain limit). Returns (P, V) or (V,).

    ``lengths`` (P, V): l_i(x) = sum_k c_ik(x) b_ik, the WPSD interpolant of the examples'
    own posed lengths b_ik = |L_i(x_k) d_ik| (model units; the solver's weights c_ik,
    normalization and falloff included: :meth:`WPSDSolver.interpolate_lengths`). With it,
    deep between the examples the limit follows them:

        b_i(x) = (1 - n) B_i(x) + n min(B_i(x), max(LENGTH_FACTOR l_i(x), LENGTH_FLOOR b_i))

    B_i(x) the limit above. At an example x_k, l_i = b_ik >= |L_i(x_k) d_ik|: still the
    identity there. Why (docs/defaults.md "WPSD's forearm"): where the bind-space
    correctives grow much faster than the posed ones (the LBS inverse of a candy-wrapper
    twist amplifies the larger twist's sculpt most), the Gaussian's cardinal functions,
    whose negative lobes cancel, overshoot between the examples while staying within
    B_i; the posed lengths grow slowly enough to interpolate."""
    b = np.asarray(limit, dtype=np.float64)
    if share is None:
        return b
    out = b[None, :] * (1.0 + (BETWEEN_FACTOR - 1.0) * share)
    if lengths is None:
        return out
    follow = np.maximum(LENGTH_FACTOR * np.asarray(lengths, dtype=np.float64), LENGTH_FLOOR * b)
    return out + share * np.minimum(follow - out, 0.0)


def bound_scale(moved: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """1 / M(m / b): the length factor, elementwise for moved and limit of one shape (or
    moved (P, V) and limit (V,)), model units. Limit 0: no corrective, factor 1."""
    b = np.asarray(limit, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(b > 0.0, np.asarray(moved, dtype=np.float64) / np.where(b > 0, b, 1.0), 0.0)
    return 1.0 / soft_max_one(u)


def apply_bound(deltas: np.ndarray, moved: np.ndarray, limit: np.ndarray) -> int:
    """Scale ``deltas`` (P, V, 3) in place so that |L delta| <= BOUND_FACTOR * limit.

    ``limit`` (V,) or per pose (P, V) (:func:`between_limit`); ``moved`` (P, V) =
    |L_i(x_p) delta_pi| before scaling (an upper bound where it is <= the limit is as
    good); returns how many (pose, vertex) entries were shortened (0: the field was within
    its bound everywhere, unchanged). Only those entries are touched.
    """
    b = np.broadcast_to(np.asarray(limit, dtype=np.float64), moved.shape)
    pose, vert = np.nonzero((moved > b) & (b > 0.0))
    if pose.size:
        deltas[pose, vert] *= bound_scale(moved[pose, vert], b[pose, vert])[:, None]
    return int(pose.size)
