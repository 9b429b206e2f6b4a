"""What any solver could reach on the real rigs: two lower bounds for the goals of issue 9
(part of ``make quality``, written into ``bench/out/quality/defaults.md``).

Both are computed from the truth itself (the DQS pose the sculpts come from), so no
interpolant can do better; errors are RMS over a pose set relative to LBS's, as in
:mod:`quality_defaults`.

- **Within the bound.** Item 2 of the issue caps how far a vertex may move from LBS at
  any pose: |u_i| <= f b_i (posed space, f = BOUND_FACTOR, b_i the largest posed
  corrective any example gave vertex i). The closest such move to the truth's
  u*_i = truth_i - LBS_i is its radial projection, so the smallest error any bounded
  method can have at vertex i is max(0, |u*_i| - f b_i).
- **PSD's span.** PSD gives every vertex the same weights c_k(x), so its posed move is
  sum_k c_k L_i(x) d_ik. Per pose, the least-squares c over all vertices is the best any
  PSD weights (any kernel, sigma, falloff) can do at that pose.
"""

from __future__ import annotations

import numpy as np

from bench.quality_real import BOUND_FACTOR, Poses


def _ratio(err: np.ndarray, ps: Poses) -> float:
    return float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(ps.lbs_err**2)))


def _lbs(ps: Poses, p: int) -> np.ndarray:
    return np.einsum("vab,vb->va", ps.blends[p, :, :, :3], ps.base[p]) + ps.blends[p, :, :, 3]


def within_bound(rr, ps: Poses, limit: np.ndarray) -> float:
    """Least error / LBS of any move within BOUND_FACTOR x ``limit`` (V,) at every pose."""
    err = np.empty_like(ps.lbs_err)
    for p in range(ps.truth.shape[0]):
        need = np.linalg.norm(ps.truth[p] - _lbs(ps, p), axis=1)
        err[p] = np.maximum(0.0, need - BOUND_FACTOR * limit) / rr.diag
    return _ratio(err, ps)


def psd_span(rr, ps: Poses) -> float:
    """Least error / LBS of any PSD weights, chosen per pose by least squares."""
    err = np.empty_like(ps.lbs_err)
    d = rr.correctives[1:]  # bind space (N, V, 3), rest excluded (its corrective is 0)
    for p in range(ps.truth.shape[0]):
        basis = np.einsum("vab,kvb->kva", ps.blends[p, :, :, :3], d)
        need = ps.truth[p] - _lbs(ps, p)
        a = basis.reshape(basis.shape[0], -1).T
        c, *_ = np.linalg.lstsq(a, need.ravel(), rcond=None)
        err[p] = np.linalg.norm(need - np.einsum("k,kva->va", c, basis), axis=1) / rr.diag
    return _ratio(err, ps)


def table(reals: list, limit_of) -> str:
    """Markdown: per real rig, both bounds on the held-out and far sets."""
    lines = [
        "| rig | within the bound: held | far | PSD's span: held | far |",
        "|---|---|---|---|---|",
    ]
    for rr in reals:
        lim = limit_of(rr)
        cells = [
            within_bound(rr, rr.held, lim),
            within_bound(rr, rr.far, lim),
            psd_span(rr, rr.held),
            psd_span(rr, rr.far),
        ]
        lines.append(f"| {rr.case.name} | " + " | ".join(f"{v:.4f}" for v in cells) + " |")
    return "\n".join(lines)
