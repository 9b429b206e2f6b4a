"""The wrong-angle check's sweep (:mod:`psdbake.bake.examples.angle_checks`) in closed form.

For one example pose and P joints, the sample's skinned mesh splits by each joint's subtree:
``x_v = a_pv + b_pv`` with ``a_pv = sum_{k in subtree(p)} w_vk M_k [p_v; 1]`` (the part that
moves with joint p), ``b_pv`` the rest, ``s_pv`` the subtree's weight sum. Turning joint p
moves its subtree rigidly, by ``A = G(theta) G^-1`` in world space, so the swept mesh is
``M a_pv + s_pv t + b_pv`` (``M``, ``t`` the linear part and translation of ``A``), and
with ``c = sculpt - b`` its squared distance to the sculpt is

    |c|^2 + <M^T M, sum a a^T> + |t|^2 sum s^2 - 2 <M, sum c a^T> - 2 t . sum s c
    + 2 t . M sum s a

(:meth:`SubtreeSplits.fit` keeps those sums). No (P, n, 3) split is formed: with ``X_vj``
(``W_vj``) vertex v's skinned position (weight) through joint j and ``B`` (P, J) the
subtree masks, ``a_pv = sum_j B_pj X_vj``, so each sum is ``B`` applied to sums over the
sample per joint (pair), e.g. ``sum_v a_pv a_pv^T = B G B^T`` with ``G_jk = sum_v X_vj
X_vk^T``: (influences)^2 per vertex, once per pose.

A turn by ``theta`` about the unit axis ``u`` from the rest rotation ``R0`` is ``R0 (I +
sin(theta) U + (1 - cos(theta)) U^2)`` (Rodrigues, ``U = [u]x``), linear in ``e = (1,
sin(theta), 1 - cos(theta))``; so are ``M`` and ``t``, and the squared distance is the
quadratic form ``e^T Z e`` of a 3x3 ``Z`` per joint and axis (:func:`sweep_forms`): every
swept angle costs O(1), whatever the sample and the joint's depth.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.spec.rigging import BakeRig
from psdbake.rig.evaluate import morph_weights, morphed_positions
from psdbake.rig.rotation_math import quaternion_matrices
from psdbake.rig.skeleton import NodePose, Skeleton, compose_trs, joint_matrices


class SubtreeSplits:
    """The sample skinned at one pose, split by each of P joints' subtrees (module doc)."""

    def __init__(
        self,
        rig: BakeRig,
        pose: NodePose,
        nodes: np.ndarray,
        idx: np.ndarray,
        below: dict[int, np.ndarray] | None = None,
    ) -> None:
        """``nodes`` (P,) the joints, ``idx`` the sample's vertices; ``below`` a cache of
        each node's subtree as a (J,) mask of the skin's joints (filled here)."""
        mesh, skeleton = rig.mesh, rig.skeleton
        assert mesh.joints is not None and mesh.weights is not None  # a BakeRig is skinned
        globals_ = skeleton.global_matrices(pose)[0]
        mats = joint_matrices(rig.skin, globals_[None])[0][:, :3, :]
        skin_joints = np.asarray(rig.skin.joints, dtype=np.int64)
        below = {} if below is None else below
        for n in nodes.tolist():
            if n not in below:
                below[n] = _subtree(skeleton, n)[skin_joints]
        self.masks = np.stack([below[n] for n in nodes.tolist()]).astype(np.float64)  # (P, J)
        base = morphed_positions(mesh, morph_weights(mesh, skeleton, pose, rig.mesh_node)[0])
        homogeneous = np.column_stack([base[idx], np.ones(len(idx))])
        joints, weights = mesh.joints[idx], mesh.weights[idx]
        slots = np.flatnonzero(weights.any(axis=0))  # influence slots in use: a handful
        self.joints, self.weights = joints[:, slots].T, weights[:, slots].T  # (K, n)
        self.x = np.stack(
            [
                weights[:, k, None] * np.einsum("vij,vj->vi", mats[joints[:, k]], homogeneous)
                for k in slots
            ]
        )  # (K, n, 3): each slot's share of the skinned position
        self.total = self.x.sum(axis=0)
        self.count = len(idx)
        parents = skeleton.parents[nodes]
        self.parent = np.where(
            (parents >= 0)[:, None, None], globals_[np.maximum(parents, 0)], np.eye(4)
        )
        self.inverse = np.linalg.inv(globals_[nodes])
        self.translation, self.scale = pose.translation[0, nodes], pose.scale[0, nodes]

    def at_pose(self) -> np.ndarray:
        """(n, 3): the sample skinned at the pose (every split's ``a + b``)."""
        return self.total

    def fit(self, sculpt: np.ndarray) -> None:
        """Fix the sculpt (n, 3) that the sweeps measure against: the sums of the module
        doc per joint, with ``c = sculpt - b = r + a`` (``r = sculpt - x``)."""
        B, J = self.masks, self.masks.shape[1]
        r = sculpt - self.total
        x, w, j = self.x, self.weights, self.joints
        pairs = (j[:, None] * J + j[None, :]).ravel()  # slot pairs (k, l): joint pair index
        flat = j.ravel()
        gram = _sums(pairs, (x[:, None, :, :, None] * x[None, :, :, None, :]).reshape(-1, 9), J * J)
        aa = _both(B, gram.reshape(J, J, 9)).reshape(-1, 3, 3)  # sum a a^T
        ar = B @ _sums(flat, (x[..., :, None] * r[None, :, None, :]).reshape(-1, 9), J)
        ra = B @ np.bincount(flat, np.sum(x * r[None], axis=-1).ravel(), minlength=J)
        self.aa, self.ac = aa, ar.reshape(-1, 3, 3) + aa  # sum a a^T, sum a c^T
        self.cc = float(np.sum(r * r)) + 2.0 * ra + np.trace(aa, axis1=1, axis2=2)
        ww = np.bincount(pairs, (w[:, None] * w[None]).ravel(), minlength=J * J)
        self.ss = _both(B, ww.reshape(J, J, 1))[:, 0]
        wx = _sums(pairs, (w[:, None, :, None] * x[None]).reshape(-1, 3), J * J)
        self.sa = _both(B, wx.reshape(J, J, 3))
        self.sc = B @ _sums(flat, (w[..., None] * r[None]).reshape(-1, 3), J) + self.sa

    def rms(self, which: np.ndarray, quats: np.ndarray) -> np.ndarray:
        """(Q, T): the rms distance of the fitted sculpt to the mesh with joint
        ``which[q]``'s local rotation set to each of ``quats[q]`` (Q, T, 4) (any rotation;
        the sweep's turns about one axis take :func:`sweep_forms`)."""
        t = quats.shape[1]
        local = compose_trs(
            np.repeat(self.translation[which][:, None], t, axis=1),
            quats,
            np.repeat(self.scale[which][:, None], t, axis=1),
        )
        move = self.parent[which][:, None] @ local @ self.inverse[which][:, None]
        m, shift = move[..., :3, :3], move[..., :3, 3]
        aa, ac = self.aa[which][:, None], self.ac[which][:, None]  # (Q, 1, 3, 3)
        m_sa = (m @ self.sa[which][:, None, :, None])[..., 0]  # (Q, T, 3): M sum s a
        total = (
            self.cc[which][:, None]
            + np.sum((m.swapaxes(-1, -2) @ m) * aa, axis=(-1, -2))  # |M a|^2
            + self.ss[which][:, None] * np.sum(shift * shift, axis=-1)  # |s t|^2
            - 2.0 * np.sum(m * ac.swapaxes(-1, -2), axis=(-1, -2))  # c . M a
            - 2.0 * np.sum(shift * self.sc[which][:, None], axis=-1)  # c . s t
            + 2.0 * np.sum(shift * m_sa, axis=-1)  # M a . s t
        )
        return np.sqrt(np.maximum(total, 0.0) / self.count)

    def sweep_forms(self, which: np.ndarray, rest: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """(Q, 3, 3): ``Z`` of the module doc for joint ``which[q]`` turned about the unit
        ``axis[q]`` (Q, 3) from the local rotation ``rest[q]`` (Q, 4)."""
        u = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
        cross = np.zeros((len(u), 3, 3))  # U v = u x v
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
        cross = cross - cross.swapaxes(1, 2)
        r0 = quaternion_matrices(rest)
        basis = np.stack([r0, r0 @ cross, r0 @ cross @ cross], axis=1)  # (Q, 3, 3, 3)
        parent, inverse = self.parent[which], self.inverse[which]
        p3, i3 = parent[:, None, :3, :3], inverse[:, None, :3, :3]
        rs = basis * self.scale[which][:, None, None, :]  # R S: columns scaled
        m = p3 @ rs @ i3  # (Q, 3, 3, 3): M = sum_i e_i m[i]
        h = (p3 @ (rs @ inverse[:, None, :3, 3:]))[..., 0]  # (Q, 3, 3): t = sum_i e_i h[i]
        h[:, 0] += (parent[:, :3, :3] @ self.translation[which][..., None])[..., 0]
        h[:, 0] += parent[:, :3, 3]
        aa, ac = self.aa[which], self.ac[which]
        ss, sc, sa = self.ss[which], self.sc[which], self.sa[which]
        # quadratic terms: <M_i^T M_j, aa> + ss h_i . h_j + h_i . M_j sa + h_j . M_i sa
        mm = np.einsum("qiab,qjac,qbc->qij", m, m, aa)
        hh = np.einsum("qia,qja->qij", h, h) * ss[:, None, None]
        hm = np.einsum("qia,qjab,qb->qij", h, m, sa)
        z = mm + hh + hm + hm.swapaxes(1, 2)
        # linear terms (-2 <M_i, c a^T> - 2 h_i . sc) split between Z_0i and Z_i0
        lin = -np.einsum("qiab,qba->qi", m, ac) - np.einsum("qia,qa->qi", h, sc)
        z[:, 0, :] += lin
        z[:, :, 0] += lin
        z[:, 0, 0] += self.cc[which]
        return z


class SubtreeSplit:
    """:class:`SubtreeSplits` of one joint (``rms`` over (T, 4) quaternions, (T,))."""

    def __init__(self, rig: BakeRig, pose: NodePose, node: int, idx: np.ndarray) -> None:
        self.splits = SubtreeSplits(rig, pose, np.array([node]), idx)

    def at_pose(self) -> np.ndarray:
        return self.splits.at_pose()

    def fit(self, sculpt: np.ndarray) -> None:
        self.splits.fit(sculpt)

    def rms(self, quats: np.ndarray) -> np.ndarray:
        return self.splits.rms(np.zeros(1, dtype=np.int64), np.asarray(quats)[None])[0]

    def turned_rms(self, rest: np.ndarray, axis: np.ndarray, degrees: np.ndarray) -> np.ndarray:
        """(T,): the rms with the joint turned ``degrees`` about ``axis`` from ``rest``."""
        z = self.splits.sweep_forms(np.zeros(1, dtype=np.int64), rest[None], axis[None])
        return form_rms(z, np.asarray(degrees, dtype=np.float64)[None], self.splits.count)[0]


def form_rms(z: np.ndarray, degrees: np.ndarray, count: int) -> np.ndarray:
    """(Q, T): ``sqrt(e^T Z_q e / count)`` at ``e = (1, sin, 1 - cos)`` of ``degrees``."""
    theta = np.radians(degrees)
    e = np.stack([np.ones_like(theta), np.sin(theta), 1.0 - np.cos(theta)], axis=-1)
    total = np.einsum("qti,qij,qtj->qt", e, z, e)
    return np.sqrt(np.maximum(total, 0.0) / count)


def sweep(
    splits: SubtreeSplits,
    which: np.ndarray,
    rest: np.ndarray,
    axis: np.ndarray,
    coarse_deg: float,
    fine_deg: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(angles in degrees (Q,), rms (Q,)) of the best fit of the fitted sculpt over turns
    of joint ``which[q]`` about ``axis[q]`` (Q, 3) from its rest rotation ``rest[q]``
    (Q, 4): every ``coarse_deg`` over [-180, 180), then every ``fine_deg`` within one
    coarse step of the best."""
    z = splits.sweep_forms(which, rest, axis)
    coarse = np.arange(-180.0, 180.0, coarse_deg)
    errors = form_rms(z, np.broadcast_to(coarse, (len(which), coarse.size)), splits.count)
    centre = coarse[np.argmin(errors, axis=1)]
    fine = centre[:, None] + np.arange(-coarse_deg, coarse_deg + 1e-9, fine_deg)
    errors = form_rms(z, fine, splits.count)
    k = np.argmin(errors, axis=1)
    rows = np.arange(len(which))
    return (fine[rows, k] + 180.0) % 360.0 - 180.0, errors[rows, k]


def _both(masks: np.ndarray, pair_sums: np.ndarray) -> np.ndarray:
    """(P, C): ``sum_jk B_pj B_pk S_jkc`` of masks ``B`` (P, J) and pair sums (J, J, C)."""
    J, C = pair_sums.shape[1], pair_sums.shape[2]
    half = (masks @ pair_sums.reshape(J, J * C)).reshape(len(masks), J, C)
    return np.einsum("pk,pkc->pc", masks, half)


def _sums(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """(size, C): the rows of ``values`` (M, C) summed by ``index`` (M,), in one pass."""
    c = values.shape[1]
    flat = (index[:, None] * c + np.arange(c)).ravel()
    return np.bincount(flat, values.ravel(), minlength=size * c).reshape(size, c)


def _subtree(skeleton: Skeleton, node: int) -> np.ndarray:
    """(N,) bool: ``node`` and every node below it, in one pass over the topological order
    (parents first, so a node's parent is settled before it): linear in the node count,
    where a walk up one level at a time costs nodes x depth (a 100k-deep chain: 1e10)."""
    parents = skeleton.parents.tolist()
    inside = [False] * skeleton.node_count
    inside[node] = True
    for n in skeleton.order.tolist():
        p = parents[n]
        if p >= 0 and inside[p]:
            inside[n] = True
    return np.array(inside, dtype=bool)
