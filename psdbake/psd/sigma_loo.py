"""PSD's ``sigma: auto`` from the data: Rippa's leave-one-out rule over a short grid.

Math. With the augmented kernel matrix M of :mod:`psdbake.psd.solve` at scale sigma and
A = (M^-1)[:N, :N], the RBF coefficients of vertex i are lambda_i = A D_i (D_i (N, 3) the
examples' correctives there, rest included as a zero row). Rippa (1999) shows that the
interpolant built without example k misses d_ik by exactly

    e_ik = lambda_ik / A_kk                                      (model units, bind space)

so every example's leave-one-out error costs one inverse. Each candidate sigma =
m x (the kernel's automatic sigma: ``auto_scale`` x the mean pairwise example distance),
m in :data:`SIGMA_MULTIPLES`, is scored by

    E(m) = sum_i sum_k |e_ik(m)|^2

over the vertices that carry a corrective (a fixed stride of at most
:data:`psdbake.psd.wpsd.loo.LOO_VERTICES`, as WPSD's rule), and the least E wins. A
candidate qualifies only when its system is no worse conditioned than
:data:`psdbake.psd.solve.WARN_CONDITION` and its ridge moves no example by more than
``max_offset``; the kernel's own multiple (1) always qualifies, so the rule never gives
a bake a warning or an error the fixed rule would not.

Why (docs/defaults.md): the Gaussian at half the mean distance is 0.044x LBS between
CesiumMan's examples, 0.019x at the full mean; but the full mean overshoots between the
candy-wrapper forearm's examples (2.8x LBS). The leave-one-out error tells them apart from
the examples alone (it picks the full mean on CesiumMan, 0.75 x on Fox, a quarter less on
the forearm). Only the Gaussian is measured; the other kernels keep their fixed multiple
(:data:`LOO_KERNELS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import SolveError
from psdbake.psd.kernels import auto_sigma, kernel_info
from psdbake.psd.pose_space import PoseSpace
from psdbake.psd.solve import WARN_CONDITION, build, prepare_examples
from psdbake.psd.wpsd.loo import LOO_VERTICES, TIE, score_vertices

#: multiples of the kernel's automatic sigma (Gaussian: 0.25 to 1 x the mean distance)
SIGMA_MULTIPLES = (0.5, 1.0, 1.5, 2.0)
#: kernels whose ``sigma: auto`` takes the leave-one-out multiple (the others: 1)
LOO_KERNELS = frozenset({"gaussian"})


@dataclass(frozen=True)
class SigmaChoice:
    """The chosen sigma (feature units) and multiple; per candidate E (model units^2),
    the ridge offset (model units) and the condition number of M."""

    sigma: float
    multiple: float
    multiples: tuple[float, ...]
    scores: tuple[float, ...]
    offsets: tuple[float, ...]
    conditions: tuple[float, ...]


def loo_score(lhs: np.ndarray, n: int, ridge: float, d: np.ndarray) -> tuple[float, float, float]:
    """(E, R, cond) for the augmented matrix ``lhs`` with N = ``n`` examples and
    correctives ``d`` (N, 3V'): E the summed squared leave-one-out error, R = ridge x the
    largest |lambda_ik| (how far the ridge moves the fit off example k), cond the 2-norm
    condition number; (inf, inf, cond) when the system is singular."""
    cond = float(np.linalg.cond(lhs))
    if not np.isfinite(cond):
        return float("inf"), float("inf"), cond
    rhs = np.zeros((lhs.shape[0], n))
    rhs[:n] = np.eye(n)
    try:
        a = np.linalg.solve(lhs, rhs)[:n]
    except np.linalg.LinAlgError:
        return float("inf"), float("inf"), cond
    diag = np.diag(a)
    if np.any(diag == 0.0):
        return float("inf"), float("inf"), cond
    lam = a @ d
    e = lam / diag[:, None]
    off = ridge * float(np.linalg.norm(lam.reshape(n, -1, 3), axis=2).max()) if lam.size else 0.0
    return float(np.sum(e * e)), off, cond


def choose_sigma(
    features: ArrayLike,
    names: Sequence[str],
    correctives: np.ndarray,
    *,
    space: PoseSpace | None = None,
    kernel: str,
    degree: int | None = None,
    ridge: float = 0.0,
    include_rest: bool = True,
    max_offset: float | None = None,
    multiples: tuple[float, ...] = SIGMA_MULTIPLES,
    limit: int = LOO_VERTICES,
) -> SigmaChoice:
    """The PSD sigma of least leave-one-out error (module docstring).

    ``features`` / ``names`` as :func:`psdbake.psd.solve.build` takes them (sculpted
    examples, no rest), ``correctives`` (N', V, 3) in solver order (rest first when
    ``include_rest``). A kernel outside :data:`LOO_KERNELS`, or no corrective at all:
    the fixed multiple 1.
    """
    ex = prepare_examples(features, names, space, include_rest=include_rest)
    info = kernel_info(kernel)
    base = info.auto_scale * auto_sigma(ex.space.distance_matrix(ex.features, ex.features))
    verts = score_vertices(correctives, limit)
    if kernel not in LOO_KERNELS or verts.size == 0:
        return SigmaChoice(base, 1.0, (1.0,), (0.0,), (0.0,), (0.0,))
    n = ex.features.shape[0]
    d = np.ascontiguousarray(correctives[:, verts, :]).reshape(n, -1)
    scores, offsets, conds = [], [], []
    for m in multiples:
        try:
            system = build(
                features,
                names,
                space=space,
                kernel=kernel,
                sigma=float(m) * base,
                degree=degree,
                ridge=ridge,
                include_rest=include_rest,
            )
        except SolveError:  # duplicates at this width, a tail the examples cannot fix
            scores.append(float("inf"))
            offsets.append(float("inf"))
            conds.append(float("inf"))
            continue
        e, r, c = loo_score(system.lhs, n, system.ridge, d)
        scores.append(e)
        offsets.append(r)
        conds.append(c)
    best = _select(multiples, scores, offsets, conds, max_offset)
    return SigmaChoice(
        float(multiples[best]) * base,
        float(multiples[best]),
        tuple(float(m) for m in multiples),
        tuple(scores),
        tuple(offsets),
        tuple(float(c) for c in conds),
    )


def _select(
    multiples: Sequence[float],
    scores: list[float],
    offsets: list[float],
    conds: list[float],
    max_offset: float | None,
) -> int:
    """Index of the least score among the qualifying candidates; ties (within TIE) go to
    the multiple 1, else to the smaller multiple."""
    s, o, c = np.array(scores), np.array(offsets), np.array(conds)
    fixed = np.array([m == 1.0 for m in multiples])
    ok = np.isfinite(s) & (
        fixed | ((c <= WARN_CONDITION) & (True if max_offset is None else o <= max_offset))
    )
    if not ok.any():
        return int(np.flatnonzero(fixed)[0]) if fixed.any() else 0
    least = float(np.min(s[ok]))
    tied = np.flatnonzero(ok & (s <= least * (1.0 + TIE) + 1e-300))
    one = [k for k in tied if fixed[k]]
    return int(one[0] if one else tied[0])
