"""Helper joints: the corrected deformation approximated by plain skinning (SSDR-style fit).

The exact bake adds a corrective ``d_fi`` before skinning, so at frame f vertex i lands at
``LBS_f(p_i + d_fi) = LBS_f(p_i) + r_fi`` with the posed-space residual
``r_fi = Lin(A_fi) d_fi`` (``A_fi = sum_j w_ij M_fj`` the vertex's blend matrix).

Model. Helper h is a new node parented to skin joint ``j = parent[h]``, its rest local
transform a translation to its pivot ``c_h`` (parent node coordinates) and its inverse bind
matrix ``T(-c_h) IBM_j``. Its animated local transform is a similarity,
``T(c_h + t_fh) R_fh S(s_fh)`` (uniform scale s: volume where LBS collapses), so its joint
matrix is ``M_fh = M_fj Q_j D_fh Q_j^-1`` with ``Q_j = IBM_j^-1`` and the *delta*
``D_fh u = s_fh R_fh (u - c_h) + c_h + t_fh`` acting on ``u = IBM_j p`` (the vertex in the
parent's bind frame). The fit carries ``s R`` as one matrix. A helper's skin weight
``w_ih`` is taken out of its parent's weight (``0 <= sum_{h: parent j} w_ih <= w_ij``), so

    posed_fi = LBS_f(p_i) + sum_h w_ih B_fh (D_fh u_ih - u_ih),   B_fh = Lin(M_fj Q_j),

which is exactly LBS wherever the helpers are at rest: far from every example (where the
corrective is zero) the file still plays the original skinning.

Fit (Le & Deng 2012, *SSDR*, with the primary bones locked, as Dem Bones' extended solver
and Mukai 2015 do), alternating least squares over every fit frame (clip samples and
example poses):

- **placement**: every vertex goes to its dominant parent joint; the K helpers are shared
  among joints in proportion to the residual energy ``sum_f |r_fi|^2`` their vertices carry
  and placed by weighted k-means (bind positions) inside each joint's vertices;
- **transforms** (per helper, others fixed): weighted Kabsch/Umeyama per frame on
  ``D u_i ~ u_i + B^-1 r_rem,i / w_ih`` with weights ``w_ih^2``;
- **weights** (per vertex, transforms fixed): box-constrained least squares over the
  vertex's ``slots`` nearest candidate helpers (projected coordinate descent, vectorized over
  vertices), ``0 <= w_ih`` and the parent's budget.

Units: positions and errors in model units (vertex distances in posed space).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: alternating iterations (transforms then weights)
ITERATIONS = 8
#: projected coordinate-descent sweeps per weight update
WEIGHT_SWEEPS = 25
#: ridge on the helper weights, relative to the mean diagonal of their normal equations
WEIGHT_RIDGE = 1e-6
#: vertices per chunk in the weight update (bounds the (F, chunk, slots, 3) array)
CHUNK = 4096
#: vertices whose residual energy is below this fraction of the largest get no helper
ENERGY_FLOOR = 1e-4
#: range of a helper's uniform scale (a glTF scale channel [s, s, s])
SCALE_MIN, SCALE_MAX = 0.5, 2.0


@dataclass(frozen=True)
class HelperFit:
    """K fitted helpers on the support vertices S.

    ``parent`` (K,) skin joint index; ``pivot`` (K, 3) in the parent's node coordinates;
    ``rotation`` (F, K, 3, 3) (``s R``, scaled) and ``translation`` (F, K, 3) the delta ``D_fh``
    (local translation channel = ``pivot + translation``); ``weights`` (S, K) skin weights
    (dense, at most ``slots`` non-zero per row); ``error`` (F, S) posed distance of the
    model from the exact result.
    """

    parent: np.ndarray
    pivot: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    weights: np.ndarray
    error: np.ndarray

    @property
    def count(self) -> int:
        return int(self.parent.size)


@dataclass(frozen=True)
class FitInput:
    """What the fit sees. ``positions`` (S, 3) bind positions; ``joints``/``weights`` (S, I)
    the original influences; ``joint_mats`` (F, J, 4, 4) at every fit frame;
    ``inverse_binds`` (J, 4, 4); ``residual`` (F, S, 3) the posed-space corrective."""

    positions: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    joint_mats: np.ndarray
    inverse_binds: np.ndarray
    residual: np.ndarray
    #: (S,) helper influences each vertex may take (None: as many as the fit allows)
    free_slots: np.ndarray | None = None

    def parent_weight(self, joint: int) -> np.ndarray:
        """(S,) the original weight of every vertex on skin joint ``joint``."""
        return np.where(self.joints == joint, self.weights, 0.0).sum(axis=1)


def posed_residual(blend_linear: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """``r_fi = Lin(A_fi) d_fi``: (F, S, 3, 3) blends and (F, S, 3) deltas -> (F, S, 3)."""
    return np.einsum("fsab,fsb->fsa", blend_linear, deltas)


def _frames(data: FitInput, parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``B_fh = Lin(M_fj Q_j)`` (F, K, 3, 3) and ``u_ih = IBM_j p_i`` (S, K, 3)."""
    q = np.linalg.inv(data.inverse_binds[parent])
    b = (data.joint_mats[:, parent] @ q[None])[..., :3, :3]
    ibm = data.inverse_binds[parent]
    u = np.einsum("kab,sb->ska", ibm[:, :3, :3], data.positions) + ibm[None, :, :3, 3]
    return b, u


def _place(data: FitInput, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Parents (K,) and per-vertex cluster labels (S,) (-1: no helper)."""
    energy = (data.residual**2).sum(axis=(0, 2))
    dominant = data.joints[np.arange(len(data.joints)), np.argmax(data.weights, axis=1)]
    active = energy > ENERGY_FLOOR * energy.max(initial=0.0)
    per_joint = np.bincount(dominant[active], weights=energy[active])
    order = np.argsort(-per_joint, kind="stable")
    order = order[per_joint[order] > 0]
    share = np.zeros(per_joint.size, dtype=np.int64)
    for _ in range(count):  # greedy: the joint with the most energy per helper gets one more
        gain = per_joint[order] / (share[order] + 1.0) ** 2
        share[order[np.argmax(gain)]] += 1
    parents: list[int] = []
    labels = np.full(len(energy), -1, dtype=np.int64)
    for joint in order:
        members = np.flatnonzero(active & (dominant == joint))
        k = int(min(share[joint], members.size))
        if k == 0:
            continue
        sub = _kmeans(data.positions[members], energy[members], k, rng)
        labels[members] = sub + len(parents)
        parents += [int(joint)] * k
    return np.asarray(parents, dtype=np.int64), labels


def _kmeans(x: np.ndarray, w: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Weighted k-means labels (n,) with a k-means++ start (deterministic for a seeded rng)."""
    centers = [x[np.argmax(w)]]
    for _ in range(1, k):
        d2 = np.min(((x[:, None] - np.asarray(centers)[None]) ** 2).sum(axis=2), axis=1)
        p = w * d2
        centers.append(x[rng.choice(len(x), p=p / p.sum())] if p.sum() > 0 else x[0])
    c = np.asarray(centers)
    labels = np.zeros(len(x), dtype=np.int64)
    for _ in range(20):
        labels = np.argmin(((x[:, None] - c[None]) ** 2).sum(axis=2), axis=1)
        mass = np.bincount(labels, weights=w, minlength=k)
        for a in range(3):
            s = np.bincount(labels, weights=w * x[:, a], minlength=k)
            c[:, a] = np.where(mass > 0, s / np.maximum(mass, 1e-300), c[:, a])
    return labels


def _candidates(
    data: FitInput, parent: np.ndarray, labels: np.ndarray, slots: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex its ``slots`` candidate helpers (S, slots) (-1: none) and their upper bounds
    (the parent weights), nearest cluster centroid first, only helpers whose parent the
    vertex is bound to."""
    k = parent.size
    upper = np.stack([data.parent_weight(int(j)) for j in parent], axis=1)  # (S, K)
    centroid = np.stack(
        [
            data.positions[labels == h].mean(axis=0) if np.any(labels == h) else np.full(3, np.inf)
            for h in range(k)
        ]
    )
    d2 = ((data.positions[:, None] - centroid[None]) ** 2).sum(axis=2)
    d2 = np.where(upper > 0, d2, np.inf)
    d2[np.arange(len(labels))[labels >= 0], labels[labels >= 0]] = -1.0  # own cluster first
    order = np.argsort(d2, axis=1, kind="stable")[:, :slots]
    ok = np.isfinite(np.take_along_axis(d2, order, axis=1))
    # vertices carrying no residual keep no helper (no influence slot spent on nothing)
    energy = (data.residual**2).sum(axis=(0, 2))
    ok &= (energy > ENERGY_FLOOR * energy.max(initial=0.0))[:, None]
    if data.free_slots is not None:
        ok &= np.arange(order.shape[1])[None] < data.free_slots[:, None]
    cand = np.where(ok, order, -1)
    return cand, upper


def _one(b, rot, trans, u, pivot, h: int, idx: np.ndarray) -> np.ndarray:
    """(F, n, 3) ``B_fh (D_fh u_ih - u_ih)`` per unit weight, helper h on vertices idx."""
    rel = u[idx, h] - pivot[h]
    moved = rel @ rot[:, h].transpose(0, 2, 1) - rel[None] + trans[:, h, None]
    return moved @ b[:, h].transpose(0, 2, 1)


def _model(parts: tuple, weights: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(F, n, 3) the helpers' posed displacement on vertices idx."""
    b, u, pivot, rot, trans = parts
    out = np.zeros((rot.shape[0], idx.size, 3))
    for h in range(pivot.shape[0]):
        on = np.flatnonzero(weights[idx, h] != 0)
        if on.size:
            out[:, on] += (
                _one(b, rot, trans, u, pivot, h, idx[on]) * weights[idx[on], h][None, :, None]
            )
    return out


def _kabsch(src: np.ndarray, dst: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted similarity fit per frame (Umeyama 1991): ``s R src + T ~ dst`` with R a
    rotation and s in [SCALE_MIN, SCALE_MAX]; src (n, 3), dst (F, n, 3), a (n,). Returns
    (s R (F, 3, 3), T (F, 3))."""
    a = a / a.sum()
    s_mean = a @ src
    d_mean = a @ dst  # (F, 3)
    cov = ((src - s_mean) * a[:, None]).T @ (dst - d_mean[:, None])  # (F, 3, 3)
    uu, _, vt = np.linalg.svd(cov)
    v, ut = vt.transpose(0, 2, 1), uu.transpose(0, 2, 1)
    fix = np.ones((cov.shape[0], 3))
    fix[:, 2] = np.where(np.linalg.det(v @ ut) < 0, -1.0, 1.0)
    r = v @ (fix[:, :, None] * ut)
    spread = a @ ((src - s_mean) ** 2).sum(axis=1)
    sv = np.linalg.svd(cov, compute_uv=False)
    scale = np.clip((sv * fix).sum(axis=1) / max(spread, 1e-300), SCALE_MIN, SCALE_MAX)
    r = r * scale[:, None, None]
    return r, d_mean - np.einsum("fab,b->fa", r, s_mean)


def _fit_transforms(data: FitInput, parts: tuple, weights: np.ndarray, model: np.ndarray) -> None:
    """Per helper, weighted Kabsch per frame (in place), the other helpers held fixed;
    ``model`` (F, S, 3) is kept equal to the helpers' displacement."""
    b, u, pivot, rot, trans = parts
    for h in range(pivot.shape[0]):
        members = np.flatnonzero(weights[:, h] > 1e-6)
        w = weights[members, h]
        old = _one(b, rot, trans, u, pivot, h, members) * w[None, :, None]
        if members.size < 3:
            rot[:, h], trans[:, h] = np.eye(3), 0.0
        else:
            rem = data.residual[:, members] - (model[:, members] - old)
            local = rem @ np.linalg.inv(b[:, h]).transpose(0, 2, 1)
            src = u[members, h]
            r, t = _kabsch(src, src[None] + local / w[None, :, None], w**2)
            # D u = R u + (c + t - R c) = R u + T
            rot[:, h] = r
            trans[:, h] = t - pivot[h] + np.einsum("fab,b->fa", r, pivot[h])
        model[:, members] += _one(b, rot, trans, u, pivot, h, members) * w[None, :, None] - old


def _fit_weights(
    data: FitInput, parts: tuple, cand: np.ndarray, upper: np.ndarray, parent: np.ndarray
) -> np.ndarray:
    """Box-constrained least squares for every vertex's candidate weights -> (S, K)."""
    b, u, pivot, rot, trans = parts
    s_count, slots = cand.shape
    out = np.zeros((s_count, pivot.shape[0]))
    flat_residual = data.residual.transpose(1, 0, 2).reshape(s_count, -1)
    safe = np.where(cand >= 0, cand, 0)
    for s in range(0, s_count, CHUNK):
        e = min(s + CHUNK, s_count)
        c, valid = safe[s:e], cand[s:e] >= 0
        a = np.zeros((e - s, slots, rot.shape[0], 3))  # vertex-major: reshapes are views
        for h in range(pivot.shape[0]):
            vi, mi = np.nonzero(valid & (c == h))
            if vi.size:
                a[vi, mi] = _one(b, rot, trans, u, pivot, h, vi + s).transpose(1, 0, 2)
        flat = a.reshape(e - s, slots, -1)  # (n, slots, 3F)
        gram = flat @ flat.transpose(0, 2, 1)
        rhs = (flat @ flat_residual[s:e, :, None])[..., 0]
        diag = np.einsum("nkk->nk", gram)
        gram += WEIGHT_RIDGE * (diag.mean(axis=1) + 1e-30)[:, None, None] * np.eye(slots)
        ub = np.where(valid, np.take_along_axis(upper[s:e], c, axis=1), 0.0)
        same = (parent[c][:, :, None] == parent[c][:, None, :]) & valid[:, None, :]
        same &= ~np.eye(slots, dtype=bool)[None]
        w = np.zeros((e - s, slots))
        for _ in range(WEIGHT_SWEEPS):
            for m in range(slots):
                g = gram[:, m]
                num = rhs[:, m] - np.einsum("nl,nl->n", g, w) + g[:, m] * w[:, m]
                budget = ub[:, m] - np.einsum("nl,nl->n", same[:, m], w)
                w[:, m] = np.clip(num / np.maximum(g[:, m], 1e-300), 0.0, np.maximum(budget, 0))
        rows = np.arange(s, e)[:, None].repeat(slots, 1)
        np.add.at(out, (rows[valid], c[valid]), w[valid])
    return out


def displacement(
    data: FitInput, fit: HelperFit, frames: slice, rotation: np.ndarray, translation: np.ndarray
) -> np.ndarray:
    """(T, S, 3) the helpers' posed displacement at ``frames`` of the fit input, with the
    deltas ``rotation`` (T, K, 3, 3) / ``translation`` (T, K, 3) in place of the fit's (what
    the reduced channels or the live drivers give)."""
    sub = FitInput(
        data.positions,
        data.joints,
        data.weights,
        data.joint_mats[frames],
        data.inverse_binds,
        data.residual[frames],
        data.free_slots,
    )
    b, u = _frames(sub, fit.parent)
    parts = (b, u, fit.pivot, rotation, translation)
    return _model(parts, fit.weights, np.arange(len(data.positions)))


def _rows(data: FitInput, rows: np.ndarray) -> FitInput:
    return FitInput(
        data.positions,
        data.joints,
        data.weights,
        data.joint_mats[rows],
        data.inverse_binds,
        data.residual[rows],
        data.free_slots,
    )


def fit_helpers(
    data: FitInput, count: int, slots: int, *, rows: np.ndarray | None = None, seed: int = 0
) -> HelperFit:
    """Fit ``count`` helpers with at most ``slots`` helper influences per vertex.

    ``rows``: the frames the placement and weights are fitted on (default all); the
    per-frame transforms of every frame are then fitted with those weights (two
    Gauss-Seidel passes over the helpers), so the cost of the alternation scales with
    ``len(rows)`` instead of every sampled frame.
    """
    return finish_frames(data, fit_on_rows(data, count, slots, rows=rows, seed=seed), rows)


def fit_on_rows(
    data: FitInput, count: int, slots: int, *, rows: np.ndarray | None = None, seed: int = 0
) -> HelperFit:
    """The alternation on the frames ``rows`` only: placement, weights, and the transforms
    and errors of those frames (what :func:`finish_frames` extends to every frame)."""
    sub = data if rows is None else _rows(data, rows)
    rng = np.random.default_rng(seed)
    parent, labels = _place(sub, count, rng)
    k = parent.size
    b, u = _frames(sub, parent)
    pivot = np.stack([u[labels == h, h].mean(axis=0) for h in range(k)]) if k else np.zeros((0, 3))
    cand, upper = _candidates(sub, parent, labels, slots)
    weights = np.zeros((len(labels), k))
    own = np.flatnonzero(labels >= 0)
    weights[own, labels[own]] = 0.5 * upper[own, labels[own]]
    f = sub.residual.shape[0]
    parts = (b, u, pivot, np.tile(np.eye(3), (f, k, 1, 1)), np.zeros((f, k, 3)))
    model = np.zeros_like(sub.residual)
    all_vertices = np.arange(len(labels))
    for _ in range(ITERATIONS if k else 0):
        _fit_transforms(sub, parts, weights, model)
        weights = _fit_weights(sub, parts, cand, upper, parent)
        model = _model(parts, weights, all_vertices)
    err = np.linalg.norm(model - sub.residual, axis=2)
    return HelperFit(parent, pivot, parts[3], parts[4], weights, err)


def _rest_where_nearer(
    residual: np.ndarray, rotation: np.ndarray, translation: np.ndarray, model: np.ndarray
) -> None:
    """In place: every helper at rest (identity delta, zero displacement) in the frames f
    where rest is at least as near the residual over the support, |r_f|^2 <=
    |model_f - r_f|^2 (sums, model units^2), or where the fit misses some vertex by more
    than the frame's largest corrective, max_i |model_fi - r_fi| > max_i |r_fi| (model
    units). There the helpers play plain LBS, as the exact bake's faded correctives nearly
    do, instead of a fit that is worse than no correction. Measured on Fox's Survey clip
    (`bench.quality_helpers`, 16 helpers, WPSD defaults; issue 26): keys over 1.05x LBS
    34 of 83 -> 7 with the sum test alone -> 0 with both; held-out 0.276x LBS unchanged."""
    miss = np.linalg.norm(model - residual, axis=2)
    rest = np.sum(residual**2, axis=(1, 2)) <= np.sum(miss**2, axis=1)
    rest |= miss.max(axis=1, initial=0.0) > np.linalg.norm(residual, axis=2).max(
        axis=1, initial=0.0
    )
    rotation[rest], translation[rest], model[rest] = np.eye(3), 0.0, 0.0


def finish_frames(data: FitInput, partial: HelperFit, rows: np.ndarray | None) -> HelperFit:
    """Every frame's transforms for the weights of ``partial`` (fitted on ``rows``): each
    frame starts from the transforms of the nearest fitted frame (itself when it was
    fitted) or from rest (every helper's delta the identity), whichever is nearer the
    frame's residual, then two Gauss-Seidel passes over the helpers.

    Why rest: where the exact bake fades out (its residual is zero), the nearest fitted
    frame may be one where the helpers were on; two passes from there do not bring all of
    them back (each helper compensates for the others), so the file played helpers where
    the morph bake plays LBS (measured on Fox's Survey clip, issue 26: 34 of 83 keys over
    1.05x LBS's max error, in runs of a few keys next to fitted frames)."""
    f, k = data.residual.shape[0], partial.count
    fitted = np.arange(f) if rows is None else np.asarray(rows)
    near = np.clip(np.searchsorted(fitted, np.arange(f)), 0, fitted.size - 1)
    left = np.clip(near - 1, 0, fitted.size - 1)
    near = np.where(
        np.abs(fitted[left] - np.arange(f)) < np.abs(fitted[near] - np.arange(f)), left, near
    )
    b, u = _frames(data, partial.parent)
    rotation, translation = partial.rotation[near], partial.translation[near]
    parts = (b, u, partial.pivot, rotation, translation)
    model = _model(parts, partial.weights, np.arange(len(data.positions)))
    _rest_where_nearer(data.residual, rotation, translation, model)
    for _ in range(2 if k else 0):
        _fit_transforms(data, parts, partial.weights, model)
    _rest_where_nearer(data.residual, rotation, translation, model)
    err = np.linalg.norm(model - data.residual, axis=2)
    return HelperFit(partial.parent, partial.pivot, parts[3], parts[4], partial.weights, err)
