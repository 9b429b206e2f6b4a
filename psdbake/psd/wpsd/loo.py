"""WPSD kernel scale from the data: Rippa's leave-one-out rule over a short grid.

Math. For one weight row u with (reduced, merged) kernel system M_u (the K x K kernel
matrix Phi_u + lambda I, bordered by a constant for degree 0) and inverse block
A_u = (M_u^-1)[:K, :K], the RBF coefficients of a vertex i on that row are
lambda_i = A_u D_i, D_i (K, 3) its group correctives (example j's corrective times its
group share, summed per group). Rippa (1999, "An algorithm for selecting a good value for
the parameter c in radial basis function interpolation") shows that the interpolant built
without example g misses d_ig by exactly

    e_ig = lambda_ig / (A_u)_gg                                 (model units, bind space)

so the leave-one-out error of every example costs one inverse, not K refits. The bake
scores each candidate scale s of :data:`SIGMA_SCALES` (row sigma_u = s x the row's mean
pairwise weighted example distance, :func:`psdbake.psd.wpsd.rows.row_auto_sigma`) by

    E(s) = sum_i sum_g |e_ig(s)|^2

over the vertices that carry a corrective (at most :data:`LOO_VERTICES` of them, a fixed
stride, so the choice is deterministic and independent of the encoder's chunks), and
takes the smallest E (the Gaussian: one candidate narrower when the next wider scores
over :data:`KERNEL_CLIFF` x that, the onset of ringing): one scale for the whole mesh,
so neighbouring vertices never get different kernels (no seams between the examples).

Why (docs/defaults.md): wendland WPSD at 1.5 x the row mean (the fixed rule before this)
reads Fox 0.114x / CesiumMan 0.047x LBS between its examples; a wider support interpolates
the gait better, but the candy-wrapper forearm, whose correctives flip across the 180
degree twist, then overshoots between its examples. The rule sees that from the
examples alone: it picks 3 x on every real rig (Fox 0.063x, CesiumMan 0.030x) and 1.5 x on
the forearm. The score is that of the plain interpolant (before normalization, falloff and
bound), which is what the kernel width changes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from psdbake.psd.wpsd.build import AUTO_SIGMA_SCALE, build
from psdbake.psd.wpsd.rows import CHUNK_BYTES, Structure, structure_runs
from psdbake.psd.wpsd.solver import WPSDSystem, row_matrices

#: candidate multiples of each row's mean pairwise weighted example distance
#: (docs/defaults.md: adding 4 x gained 17% between the real rigs' examples and harmed a
#: finger and a hand far pose; without 3 x, 0.014x instead of 0.010x there)
SIGMA_SCALES = (1.0, 1.5, 2.0, 3.0)
#: per kernel where it differs (issue 26, docs/defaults.md "Far poses"): the Gaussian's
#: tail reaches further than wendland's compact support, so its grid starts lower (from 1 x
#: on, the candy-wrapper forearm overshoots between its examples: 1.66x LBS; it takes 0.5)
KERNEL_SIGMA_SCALES = {"gaussian": (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)}
#: the score's vertex sample (a fixed stride over the vertices with a corrective). Its cost
#: grows with the unique weight rows it meets: 2.8 s with 4,096 unique rows of 41
#: examples, 21.5 s with 20,000 (4 candidates, one core, machine under load)
LOO_VERTICES = 4096
#: the bake's ``max_offset``: the ridge may move an example by at most this share of the
#: bake tolerance (issue 26: 0.01 left the production character, whose auto tolerance is
#: 1.92e-5 model units, no Gaussian width but the narrowest, held-out 0.118x LBS; at 0.1,
#: 1.5 x: 0.030x, its examples still 0.005x)
TOLERANCE_SHARE = 0.1
#: relative difference of scores below which they are a tie
TIE = 1e-9
#: per kernel: when the next wider candidate scores more than this factor above the
#: chosen one, the score's minimum sits at the onset of ringing, and the one narrower
#: candidate is taken (issue 26, docs/defaults.md "WPSD between the examples"). The score
#: leaves one example out, so every system it solves is sparser, and better conditioned
#: at a given width, than the bake's own: the bake's system rings earlier. Fox's Gaussian
#: scores 83.5 at 1.5 x and 1,610 at 2 x; at 1.5 x it reads 0.053x LBS between its
#: examples, at 1 x 0.031x
KERNEL_CLIFF = {"gaussian": 10.0}
#: vertices per block of the score (K x K matrices gathered per vertex)
_BLOCK = 4096


@dataclass(frozen=True)
class ScaleChoice:
    """The chosen multiple of the row mean; per candidate E(s) (model units^2) and the
    ridge offset R(s) (model units)."""

    scale: float
    scales: tuple[float, ...]
    scores: tuple[float, ...]
    offsets: tuple[float, ...]


def score_vertices(correctives: np.ndarray, limit: int = LOO_VERTICES) -> np.ndarray:
    """Indices of the vertices the score uses: those with a nonzero corrective in any
    example, every k-th so that at most ``limit`` remain. ``correctives`` (N, V, 3)."""
    moved = np.flatnonzero(np.any(correctives != 0.0, axis=(0, 2)))
    step = max(1, -(-moved.size // max(1, int(limit))))
    return moved[::step]


def loo_error(
    system: WPSDSystem, correctives: np.ndarray, chunk_bytes: int = CHUNK_BYTES
) -> tuple[float, float]:
    """(E, R): E = sum_i sum_g |e_ig|^2 of the module docstring for ``system`` as built,
    and R = max_ig lambda_ridge |lambda_ig|, how far the ridge moves the interpolant off
    the examples themselves (the fitted value is d_ig - lambda_ridge lambda_ig).

    ``correctives`` (N, V, 3) in the system's example order (rest included when it is an
    example), for the system's V vertices. The rest example is scored like any other:
    leaving it out asks how well the others predict its zero corrective. Rows whose
    examples merge into one group (K = 1: a vertex on controls no example moves) say
    nothing about the width and are skipped (with a constant tail their A_gg is 0).
    Row matrices are formed ``chunk_bytes`` at a time. Returns (inf, inf) when a row's
    system is singular.
    """
    total, off = 0.0, 0.0
    order = np.argsort(system.row_index, kind="stable")
    rows_sorted = system.row_index[order]
    n = system.examples.features.shape[0]
    step = max(1, chunk_bytes // (8 * 4 * (n + 1) ** 2))
    for lo, hi in structure_runs(system.row_structure):
        st = system.structures[int(system.row_structure[lo])]
        if st.reps.size < 2:
            continue
        # group data: D_g = sum_{j in g} share_j d_j
        groups = np.zeros((st.reps.size, st.labels.size))
        groups[st.labels, np.arange(st.labels.size)] = st.share
        for a in range(lo, hi, step):
            b = min(hi, a + step)
            e2, r = _run_error(system, correctives, st, groups, a, b, order, rows_sorted)
            if not np.isfinite(e2):
                return float("inf"), float("inf")
            total, off = total + e2, max(off, r)
    return total, off


def _run_error(
    system: WPSDSystem,
    correctives: np.ndarray,
    st: Structure,
    groups: np.ndarray,
    lo: int,
    hi: int,
    order: np.ndarray,
    rows_sorted: np.ndarray,
) -> tuple[float, float]:
    """(sum |e|^2, max ridge offset) over the vertices of rows lo..hi (one structure)."""
    a_full, _, _ = row_matrices(system, lo, hi)
    # back to the reduced K x K block: columns of a_full carry each group's share
    a_red = a_full[:, st.reps][:, :, st.reps] / st.share[st.reps][None, None, :]
    if not np.all(np.isfinite(a_red)):
        return float("inf"), float("inf")
    diag = np.einsum("ukk->uk", a_red)
    a, b = np.searchsorted(rows_sorted, [lo, hi])
    verts = order[a:b]
    total, off = 0.0, 0.0
    for c in range(0, verts.size, _BLOCK):
        v = verts[c : c + _BLOCK]
        u = system.row_index[v] - lo
        d = np.einsum("gj,jvk->vgk", groups, correctives[:, v, :])
        lam = np.einsum("vgh,vhk->vgk", a_red[u], d)
        e = lam / diag[u][:, :, None]
        total += float(np.sum(e * e))
        if lam.size:
            off = max(off, system.ridge * float(np.linalg.norm(lam, axis=2).max()))
    return total, off


def select_scale(
    system: WPSDSystem,
    correctives: np.ndarray,
    base_sigma: np.ndarray,
    scales: tuple[float, ...] = SIGMA_SCALES,
    max_offset: float | None = None,
) -> ScaleChoice:
    """Score ``system`` with row sigma = s x ``base_sigma`` (U,) for each s in ``scales``
    and return the smallest E (ties within TIE: AUTO_SIGMA_SCALE if tied, else the
    smaller scale) among the scales whose ridge offset R stays within ``max_offset``
    (model units; None: no limit). A wide kernel is ill-conditioned, so the ridge then
    moves the interpolant off its own examples
    (measured: Gaussian WPSD at 3 x on `make quality`'s procedural elbow, 2.1e-4 at an
    example against a 2.0e-4 bake tolerance). When no scale qualifies, the one with the
    smallest R. Then the kernel's cliff rule (:func:`_narrower`, :data:`KERNEL_CLIFF`)."""
    if any(not b > a for a, b in zip(scales, scales[1:], strict=False)):
        raise ValueError(f"sigma scales must be strictly ascending, got {scales}")
    measured = [
        loo_error(replace(system, row_sigma=float(s) * base_sigma), correctives) for s in scales
    ]
    scores = np.array([m[0] for m in measured])
    offsets = np.array([m[1] for m in measured])
    ok = np.isfinite(scores) & (True if max_offset is None else offsets <= max_offset)
    if ok.any():
        # scores equal to TIE are a tie (a scale-invariant kernel such as linear gives the
        # same interpolant at every width): keep the library's fixed multiple then
        least = np.min(scores[ok])
        tied = np.flatnonzero(ok & (scores <= least * (1.0 + TIE) + 1e-300))
        fixed = [k for k in tied if scales[k] == AUTO_SIGMA_SCALE]
        best = int(fixed[0] if fixed else tied[0])
        best = _narrower(system.kernel, scales, scores, ok, best)
    else:
        best = int(np.argmin(np.where(np.isfinite(offsets), offsets, np.inf)))
    return ScaleChoice(
        float(scales[best]),
        tuple(float(s) for s in scales),
        tuple(float(v) for v in scores),
        tuple(float(v) for v in offsets),
    )


def _narrower(
    kernel: str, scales: tuple[float, ...], scores: np.ndarray, ok: np.ndarray, best: int
) -> int:
    """``best``, or the next narrower qualifying scale when the next wider one (``scales``
    ascending) scores more than KERNEL_CLIFF x ``scores[best]`` (its ridge offset aside: a
    cliff is a cliff), the kernel's rule (:data:`KERNEL_CLIFF`). A wider scale that could
    not be scored (inf: its system did not solve) is no sign of ringing, and a perfect
    ``best`` (score 0) no onset of it: both keep ``best``."""
    cliff = KERNEL_CLIFF.get(kernel)
    wider = best + 1
    if cliff is None or wider >= len(scales) or not scores[best] > 0.0:
        return best
    if not np.isfinite(scores[wider]) or not scores[wider] > cliff * scores[best]:
        return best
    narrower = np.flatnonzero(ok[:best])
    return int(narrower[-1]) if narrower.size else best


def choose_scale(
    features: np.ndarray,
    names: list[str],
    skin_weights: np.ndarray,
    correctives: np.ndarray,
    *,
    scales: tuple[float, ...] | None = None,
    limit: int = LOO_VERTICES,
    max_offset: float | None = None,
    **build_options,
) -> ScaleChoice:
    """The multiple of ``scales`` for ``sigma: auto`` from the examples alone (None: the
    kernel's :data:`KERNEL_SIGMA_SCALES`, else :data:`SIGMA_SCALES`).

    ``features`` (N, D) / ``names`` as :func:`psdbake.psd.wpsd.build` takes them,
    ``skin_weights`` (V, C), ``correctives`` (N', V, 3) in solver order (rest included when
    the solver has one), ``build_options`` the other keywords of ``build`` (``sigma`` must
    be None), ``max_offset`` as :func:`select_scale`. The score runs on
    :func:`score_vertices` only.
    """
    if scales is None:
        scales = KERNEL_SIGMA_SCALES.get(str(build_options.get("kernel")), SIGMA_SCALES)
    verts = score_vertices(correctives, limit)
    if verts.size == 0:
        zero = tuple(0.0 for _ in scales)
        return ScaleChoice(AUTO_SIGMA_SCALE, tuple(scales), zero, zero)
    system = build(features, names, skin_weights[verts], sigma_scale=1.0, **build_options)
    return select_scale(system, correctives[:, verts], system.row_sigma, scales, max_offset)
