"""Linear blend skinning (LBS) on plain arrays (the inverse: :mod:`psdbake.rig.inversion`).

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

import numpy as np

#: Vertices per chunk. (65536, 8, 3, 4) float64 gathers are ~50 MB: fast and bounded.
DEFAULT_CHUNK = 65536


def chunks(n: int, chunk: int) -> range:
    """Start indices of ``chunk``-sized blocks of ``range(n)`` (at least 1 per block)."""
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
    mats = np.asarray(joint_mats, dtype=np.float64)[:, :3, :]
    # One sparse product (W @ M, :func:`influence_matrix`): the sums of the per-vertex
    # gather it replaced, in the same order, an order of magnitude faster.
    influence = influence_matrix(joints, weights, mats.shape[0])
    flat = np.ascontiguousarray(mats).reshape(mats.shape[0], 12)
    out = np.empty((influence.shape[0], 3, 4))
    for s in chunks(influence.shape[0], chunk):
        e = min(s + chunk, influence.shape[0])
        out[s:e] = (influence[s:e] @ flat).reshape(e - s, 3, 4)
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
    for s in chunks(positions.shape[0], chunk):
        e = s + chunk
        out[s:e] = apply_blend(
            blend_matrices(joints[s:e], weights[s:e], joint_mats, chunk=chunk), positions[s:e]
        )
    return out


def posed_lengths(
    deltas: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
    linear: np.ndarray,
    *,
    below: np.ndarray | None = None,
) -> np.ndarray:
    """m_pi = |L_i(x_p) delta_pi|: bind-space offsets (P, V, 3) as seen after skinning.

    ``joints`` / ``weights`` (V, K) influences, ``linear`` (P, J, 3, 3) the joint matrices'
    linear parts at each pose. Returns (P, V), model units.

    With ``below`` (V,): ||L_i(x_p)|| <= sum_k |w_ik| max_j ||L_pj||_2, so where that upper
    bound times |delta_pi| is <= below_i the entry is *known* to be within it and is
    returned as the upper bound; only the other entries are computed exactly (for a bound
    that rarely acts, almost none). Exact entries are computed pose by pose from one sparse
    product ``W[rows] @ L_p`` (:func:`influence_matrix`).
    """
    d = np.asarray(deltas, dtype=np.float64)
    lin = np.asarray(linear, dtype=np.float64)
    length = np.sqrt(np.einsum("pva,pva->pv", d, d))
    influence = influence_matrix(joints, weights, lin.shape[1])
    if below is None:
        exact = np.ones(length.shape, dtype=bool)
        out = length
    else:
        spectral = np.linalg.norm(lin, ord=2, axis=(-2, -1)).max(axis=1)  # (P,)
        wsum = np.abs(np.asarray(weights, dtype=np.float64)).sum(axis=1)  # (V,)
        out = length * spectral[:, None]
        out *= wsum[None, :]
        exact = out > np.asarray(below)[None, :]
    for p in np.flatnonzero(exact.any(axis=1)):
        rows = np.flatnonzero(exact[p])
        blend = (influence[rows] @ lin[p].reshape(-1, 9)).reshape(-1, 3, 3)
        moved = np.einsum("cab,cb->ca", blend, d[p, rows])
        out[p, rows] = np.sqrt(np.einsum("ca,ca->c", moved, moved))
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
    for s in chunks(normals.shape[0], chunk):
        e = s + chunk
        lin = blend_matrices(joints[s:e], weights[s:e], joint_mats, chunk=chunk)[:, :, :3]
        sign = np.where(np.linalg.det(lin) < 0, -1.0, 1.0)
        n = np.einsum("vab,vb->va", _cofactor(lin), normals[s:e]) * sign[:, None]
        length = np.linalg.norm(n, axis=1, keepdims=True)
        out[s:e] = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return out


#: skins of at most this many vertices are an :class:`Influence` (numpy sums), larger ones
#: scipy.sparse's CSR matrix: its products are 3-6x faster (measured at 16k vertices: 1.1
#: against 6 ms for 12 columns, 13 against 47 ms for 204), but its ~0.1 s import is more
#: than a skin this size spends in them (issue 26's character: 15,932 vertices)
NUMPY_VERTICES = 32768
#: :class:`Influence` products run over row blocks of about this many bytes of output
BLOCK_BYTES = 1 << 17


class Influence:
    """The skin weights as a (V, J) matrix without scipy: ``W @ M`` adds, per row,
    ``w_ik M_{j_ik}`` for k = 1..K one after another from +0.0, as scipy's CSR product of
    :func:`influence_matrix` does (the same products in the same order, so the same bits).
    Indexing rows (a slice or an index array) gives the matrix of those rows."""

    def __init__(self, joints: np.ndarray, weights: np.ndarray, joint_count: int) -> None:
        self.joints, self.weights = joints, weights
        self.shape = (weights.shape[0], joint_count)

    def __getitem__(self, rows: slice | np.ndarray) -> Influence:
        return Influence(self.joints[rows], self.weights[rows], self.shape[1])

    def __matmul__(self, mats: np.ndarray) -> np.ndarray:
        mats = np.asarray(mats, dtype=np.float64)
        out = np.zeros((self.shape[0], mats.shape[1]))
        # in row blocks of BLOCK_BYTES: the gathered terms and the sums stay in a core's
        # cache across the K influences (whole (V, C) passes went to memory K times each)
        rows = max(1, BLOCK_BYTES // (8 * max(1, mats.shape[1])))
        term = np.empty((min(rows, out.shape[0]), mats.shape[1]))
        for s in range(0, out.shape[0], rows):
            block, t = out[s : s + rows], term[: min(rows, out.shape[0] - s)]
            for k in range(self.weights.shape[1]):
                np.take(mats, self.joints[s : s + rows, k], axis=0, out=t)
                t *= self.weights[s : s + rows, k, None]
                block += t
        return out


def influence_matrix(joints: np.ndarray, weights: np.ndarray, joint_count: int):
    """The skin weights as a (V, J) sparse matrix: row i holds ``w_ik`` at column ``j_ik``.

    Every influence is stored (zero weights too, at joint 0, and repeated joints as repeated
    entries, in influence order), so a row of ``W @ M`` adds ``w_ik M_{j_ik}`` for
    k = 1..K one after another from zero: the order of the per-vertex gather-and-sum
    (``einsum("vk,vkab->vab")``) it replaces, so the blend matrices keep their bits.
    Up to :data:`NUMPY_VERTICES` rows it is an :class:`Influence` (the same sums, no scipy).
    """
    joints = np.asarray(joints)
    weights = np.asarray(weights, dtype=np.float64)
    _check_influences(joints, weights, joint_count)
    v, k = weights.shape
    safe = np.where(weights != 0, joints, 0).astype(np.int32)
    if v <= NUMPY_VERTICES:
        return Influence(safe, weights, joint_count)
    import scipy.sparse  # here: keeps ``import psdbake`` light

    return scipy.sparse.csr_matrix(
        (weights.reshape(-1), safe.reshape(-1), np.arange(0, v * k + 1, k, dtype=np.int64)),
        shape=(v, joint_count),
    )


_INVERSION = ("InversionReport", "invert_lbs", "invert_lbs_many", "DEFAULT_COND_LIMIT")


def __getattr__(name: str):
    # The LBS inverse lives in psdbake.rig.inversion (which builds on this module); these
    # names stay importable from here.
    if name in _INVERSION:
        from psdbake.rig import inversion

        return getattr(inversion, name)
    raise AttributeError(f"module 'psdbake.rig.skinning' has no attribute {name!r}")
