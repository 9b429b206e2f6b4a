"""Linear blend skinning (LBS) and its per-vertex inverse, on plain arrays.

Notation (column vectors, math convention ``M @ v``):

- vertex ``i`` with bind position ``p_i`` (mesh units), influences ``k = 1..K`` with joint
  indices ``j_ik`` (into the skin's joint list) and weights ``w_ik``;
- joint matrices ``M_j`` (4x4, ``global(joint) @ inverseBindMatrix``);
- blend matrix ``A_i = sum_k w_ik M_{j_ik}``, kept as its top 3x4 rows (the bottom row of an
  affine blend is ``(0, 0, 0, sum_k w_ik)`` and is never needed);
- skinned position ``A_i [p_i; 1]``; ``L_i`` is the 3x3 linear part of ``A_i``.

Weights are used exactly as given: nothing here renormalizes them (a caller that wants
normalized weights normalizes them itself, knowingly). Influences with weight 0 contribute
nothing whatever their joint index.

Everything is vectorized over vertices and processed in chunks of ``chunk`` vertices so that
the (chunk, K, 3, 4) gather stays bounded for meshes of a million vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Vertices per chunk. (65536, 8, 3, 4) float64 gathers are ~50 MB: fast and bounded.
DEFAULT_CHUNK = 65536

#: Default bound on cond(L_i) above which ``invert_lbs`` regularizes a vertex. cond(L_i) is the
#: worst-case amplification of the posed-space residual into the bind-space delta: 1e3 flags a
#: 50/50 two-joint blend twisted beyond ~179.9 degrees (cond ~ 1/cos(theta/2)).
DEFAULT_COND_LIMIT = 1e3


def _chunks(n: int, chunk: int) -> range:
    return range(0, n, max(int(chunk), 1))


def _check_influences(joints: np.ndarray, weights: np.ndarray, joint_count: int) -> None:
    if joints.shape != weights.shape or joints.ndim != 2:
        raise ValueError(f"joints {joints.shape} and weights {weights.shape} must both be (V, K)")
    used = weights != 0
    if used.any():
        j = joints[used]
        if j.min() < 0 or j.max() >= joint_count:
            raise ValueError(
                f"joint index out of range: {int(j.min())}..{int(j.max())} "
                f"for {joint_count} joint matrices"
            )


def blend_matrices(
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    chunk: int = DEFAULT_CHUNK,
) -> np.ndarray:
    """Per-vertex blend matrices ``A_i = sum_k w_ik M_{j_ik}``, top 3x4 rows.

    ``joints`` (V, K) int, ``weights`` (V, K) float, ``joint_mats`` (J, 4, 4).
    Returns (V, 3, 4) float64.
    """
    joints = np.asarray(joints)
    weights = np.asarray(weights, dtype=np.float64)
    mats = np.asarray(joint_mats, dtype=np.float64)[:, :3, :]
    _check_influences(joints, weights, mats.shape[0])
    # Unused influences may carry any index (validators allow it); point them at joint 0 so
    # the gather stays in range; their weight is 0 so they add nothing.
    safe = np.where(weights != 0, joints, 0)
    out = np.empty((joints.shape[0], 3, 4))
    for s in _chunks(joints.shape[0], chunk):
        e = s + chunk
        out[s:e] = np.einsum("vk,vkab->vab", weights[s:e], mats[safe[s:e]])
    return out


def apply_blend(blend: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``A_i [p_i; 1]`` for (V, 3, 4) blends and (V, 3) points. Returns (V, 3)."""
    return np.einsum("vab,vb->va", blend[:, :, :3], positions) + blend[:, :, 3]


def lbs(
    positions: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    chunk: int = DEFAULT_CHUNK,
) -> np.ndarray:
    """Skinned positions ``A_i [p_i; 1]`` (V, 3), same units as ``positions``."""
    positions = np.asarray(positions, dtype=np.float64)
    out = np.empty_like(positions)
    for s in _chunks(positions.shape[0], chunk):
        e = s + chunk
        out[s:e] = apply_blend(
            blend_matrices(joints[s:e], weights[s:e], joint_mats, chunk=chunk), positions[s:e]
        )
    return out


def _cofactor(m: np.ndarray) -> np.ndarray:
    """Cofactor matrices of (V, 3, 3): ``cof(L) = det(L) L^-T``, defined even when singular."""
    c0, c1, c2 = m[:, :, 0], m[:, :, 1], m[:, :, 2]
    # Columns of cof(L) are cross products of the other two columns of L.
    return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=2)


def lbs_normals(
    normals: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    chunk: int = DEFAULT_CHUNK,
) -> np.ndarray:
    """Skinned unit normals ``normalize(L_i^-T n_i)`` (V, 3).

    Computed as ``sign(det L_i) cof(L_i) n_i`` (``cof = det * inverse-transpose``), which is
    the same direction but needs no inversion, so a singular blend yields a finite vector
    instead of NaN. Zero-length results (fully collapsed blends) stay zero.
    """
    normals = np.asarray(normals, dtype=np.float64)
    out = np.empty_like(normals)
    for s in _chunks(normals.shape[0], chunk):
        e = s + chunk
        lin = blend_matrices(joints[s:e], weights[s:e], joint_mats, chunk=chunk)[:, :, :3]
        sign = np.where(np.linalg.det(lin) < 0, -1.0, 1.0)
        n = np.einsum("vab,vb->va", _cofactor(lin), normals[s:e]) * sign[:, None]
        length = np.linalg.norm(n, axis=1, keepdims=True)
        out[s:e] = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return out


@dataclass(frozen=True)
class InversionReport:
    """What ``invert_lbs`` had to regularize.

    ``condition`` holds cond(L_i) = sigma_max / sigma_min per vertex (inf when singular, NaN
    where a ``floor`` let ``invert_lbs`` skip the vertex).
    ``regularized`` lists the vertices with cond above ``cond_limit`` (their deltas are damped,
    so ``lbs(p + e)`` misses the sculpt there by up to ``max_residual``, in mesh units).
    ``zero_residual``: the largest posed residual ``|s_i - lbs(p_i)|`` among vertices left
    with ``e_i = 0`` (what the sculpt asked there and the result does not do), mesh units.
    """

    vertex_count: int
    cond_limit: float
    condition: np.ndarray = field(repr=False)
    regularized: np.ndarray
    max_residual: float
    zero_residual: float = 0.0

    @property
    def count(self) -> int:
        """Number of regularized vertices."""
        return int(self.regularized.size)

    @property
    def worst_condition(self) -> float:
        """Largest cond(L_i) over the inverted vertices (0.0 when none)."""
        return float(np.nanmax(self.condition, initial=0.0))

    @property
    def worst_vertex(self) -> int | None:
        """Index of the vertex with the largest condition number."""
        if np.isnan(self.condition).all():
            return None
        return int(np.nanargmax(self.condition))


def _condition(lin: np.ndarray, cof: np.ndarray, det: np.ndarray, cond_limit: float) -> np.ndarray:
    """2-norm condition numbers (n,) of 3x3 ``lin``, given its cofactors and determinants.

    A batched SVD is the slow part of inverting a skin, so it is kept for the few vertices
    that need it. The Frobenius condition ``||L||_F ||cof L||_F / |det L|`` bounds cond_2
    from above (cond_2 <= cond_F <= 3 cond_2); where it is within ``cond_limit`` the exact
    cond_2 = sqrt(l_max / l_min) comes from the closed-form eigenvalues of the symmetric
    L^T L (Smith 1961), with l_min = det(L)^2 / (l_max l_mid) to avoid cancellation; it is
    accurate there because l_max / l_min <= cond_limit^2. The others get the SVD.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.linalg.norm(lin, axis=(1, 2)) * np.linalg.norm(cof, axis=(1, 2)) / np.abs(det)
    cond = np.full(lin.shape[0], np.inf)
    easy = np.isfinite(bound) & (bound <= cond_limit)
    if easy.any():
        a = np.einsum("vki,vkj->vij", lin[easy], lin[easy])  # L^T L
        q = np.trace(a, axis1=1, axis2=2) / 3.0
        off = a[:, 0, 1] ** 2 + a[:, 0, 2] ** 2 + a[:, 1, 2] ** 2
        diag = a[:, [0, 1, 2], [0, 1, 2]] - q[:, None]
        p = np.sqrt(((diag**2).sum(axis=1) + 2.0 * off) / 6.0)
        safe = np.where(p > 0, p, 1.0)
        b = (a - q[:, None, None] * np.eye(3)) / safe[:, None, None]
        r = np.clip(np.linalg.det(b) / 2.0, -1.0, 1.0)
        phi = np.arccos(r) / 3.0
        l_max = np.where(p > 0, q + 2.0 * p * np.cos(phi), q)
        l_mid = np.where(p > 0, q + 2.0 * p * np.cos(phi + 4.0 * np.pi / 3.0), q)
        l_min = det[easy] ** 2 / (l_max * l_mid)
        cond[easy] = np.sqrt(l_max / l_min)
    hard = ~easy
    if hard.any():
        sv = np.linalg.svd(lin[hard], compute_uv=False)  # descending
        with np.errstate(divide="ignore", invalid="ignore"):
            cond[hard] = np.where(sv[:, 2] > 0, sv[:, 0] / sv[:, 2], np.inf)
    return cond


def invert_lbs(
    sculpt: np.ndarray,
    positions: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    joint_mats: np.ndarray,
    *,
    cond_limit: float = DEFAULT_COND_LIMIT,
    chunk: int = DEFAULT_CHUNK,
    floor: float = 0.0,
) -> tuple[np.ndarray, InversionReport]:
    """Bind-space deltas ``e_i`` such that ``lbs(p + e) == sculpt``.

    LBS is affine per vertex, ``A_i [p_i + e_i; 1] = A_i [p_i; 1] + L_i e_i``, so the exact
    pre-skinning corrective is ``e_i = L_i^-1 r_i`` with ``r_i = s_i - A_i [p_i; 1]`` (posed
    residual, mesh units). Solved in closed form, batched: ``L^-1 = cof(L)^T / det(L)``.

    Where ``cond(L_i) > cond_limit`` (strong twists collapse the blend: a 50/50 blend of two
    joints twisted 180 degrees apart has rank 1) the exact solve would amplify the residual
    without bound, so those vertices use a damped pseudo-inverse ``L^+ = V diag(f(s)) U^T``
    with ``f(s) = 1/s`` for ``s >= s_floor`` and ``f(s) = s / s_floor^2`` below, where
    ``s_floor = sigma_max / cond_limit``: exact along well-determined directions, continuous
    at the floor, and zero along fully collapsed ones (which no delta can reach anyway).
    A vertex with an all-zero blend (no weight) gets ``e = 0`` and ``cond = inf``.

    ``floor`` (mesh units, default 0): deltas shorter than it are set to exactly 0, and
    vertices whose exact delta is shorter are not examined further (``condition`` NaN: not
    computed); damping only shortens a delta, so their result is zero either way. A sculpt
    usually moves a region, so this skips the conditioning work on most of the mesh.

    Returns ``(deltas (V, 3), InversionReport)``.
    """
    sculpt = np.asarray(sculpt, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if sculpt.shape != positions.shape:
        raise ValueError(f"sculpt {sculpt.shape} and positions {positions.shape} differ")
    if not cond_limit > 1:
        raise ValueError(f"cond_limit must be > 1, got {cond_limit}")
    n = positions.shape[0]
    deltas = np.zeros((n, 3))
    condition = np.empty(n)
    max_residual = 0.0
    zero_residual = 0.0
    for s in _chunks(n, chunk):
        e = s + chunk
        blend = blend_matrices(joints[s:e], weights[s:e], joint_mats, chunk=chunk)
        lin = blend[:, :, :3]
        resid = sculpt[s:e] - apply_blend(blend, positions[s:e])
        cof = _cofactor(lin)
        det = np.einsum("va,va->v", lin[:, :, 0], cof[:, :, 0])
        if floor > 0:
            # The damped inverse never lengthens a delta (f(s) <= 1/s), so a vertex whose
            # exact delta is below the floor ends at zero either way: skip it.
            with np.errstate(divide="ignore", invalid="ignore"):
                exact = np.einsum("vba,vb->va", cof, resid) / det[:, None]
                short = np.einsum("va,va->v", exact, exact) < floor * floor
            active = np.flatnonzero(~short)  # NaN / inf (singular) stay active
            condition[s:e] = np.nan
            if short.any():
                zero_residual = max(
                    zero_residual, float(np.linalg.norm(resid[short], axis=1).max())
                )
            lin, resid, cof, det = lin[active], resid[active], cof[active], det[active]
            rows = active + s
        else:
            rows = np.arange(s, min(e, n))
        cond = _condition(lin, cof, det, cond_limit)
        condition[rows] = cond
        ok = cond <= cond_limit
        if ok.any():  # e = L^-1 r = cof(L)^T r / det(L)
            deltas[rows[ok]] = np.einsum("vba,vb->va", cof[ok], resid[ok]) / det[ok, None]
        bad = ~ok
        if bad.any():
            u, sig, vt = np.linalg.svd(lin[bad])
            s_floor = sig[:, :1] / cond_limit
            with np.errstate(divide="ignore", invalid="ignore"):
                f = np.where(sig >= s_floor, 1.0 / sig, sig / s_floor**2)
            f = np.where((sig > 0) & np.isfinite(f), f, 0.0)
            coeff = np.einsum("vba,vb->va", u, resid[bad]) * f  # U^T r scaled by f(s)
            d = np.einsum("vab,va->vb", vt, coeff)  # V coeff
            deltas[rows[bad]] = d
            left = resid[bad] - np.einsum("vab,vb->va", lin[bad], d)
            max_residual = max(max_residual, float(np.linalg.norm(left, axis=1).max()))
    if floor > 0:
        below = np.linalg.norm(deltas, axis=1) < floor
        below &= ~np.isnan(condition)  # the skipped ones are counted above
        if below.any():
            zero_residual = max(
                zero_residual,
                float(
                    np.linalg.norm(
                        sculpt[below]
                        - lbs(positions[below], joints[below], weights[below], joint_mats),
                        axis=1,
                    ).max()
                ),
            )
        deltas[below] = 0.0
    report = InversionReport(
        vertex_count=n,
        cond_limit=float(cond_limit),
        condition=condition,
        regularized=np.flatnonzero(condition > cond_limit),
        max_residual=max_residual,
        zero_residual=zero_residual,
    )
    return deltas, report
