"""Per-joint facts for choosing controls: rest rotation, bone axis, and motion in the clips.

The **bone axis** of a joint is the unit direction from the joint to its child joint,
expressed in the joint's own local frame at rest (``inv(G_joint) @ origin(G_child)``), so it
is the axis a rest-relative rotation (``{relative: ...}``, ``--joint NAME+=ROT``) twists
about, and the natural ``twist_axis`` of a ``swing_twist`` control. With several child
joints the first (lowest node index) is used; a leaf joint has none. :func:`axis_name`
names it ``+x``/``-y``/... when it is within :data:`AXIS_SNAP_DEG` of a principal axis.

**How joints move in the clips** (:func:`joint_motions`, for ``inspect``, ``init`` and
``bend:DEG``). For a joint with rest rotation ``q_rest`` and clip rotation ``q(t)`` the
**rest-relative rotation** is ``r(t) = q_rest^-1 * q(t)``: the rotation that ``--joint
NAME+=ROT`` and a ``{relative: ROT}`` pose give, in the joint's own rest frame. Its rotation
vector is ``v(t) = angle(t) * axis(t)`` (radians, shortest arc).

The **main axis** of a joint in a clip is the unit ``a`` that maximizes ``sum_t (v(t).a)^2``:
the top eigenvector of the second moment ``M = sum_t v(t) v(t)^T`` (not centred: a hinge
passes through the rest pose, and the rest is ``v = 0``). For a pure hinge every ``v(t)`` is
parallel to it. The **bend** about ``a`` at ``t`` is the twist angle of ``r(t)`` about ``a``,
``2 atan2(r_xyz . a, r_w)`` (degrees), exact for a hinge and the part about ``a`` otherwise;
``a`` is signed so that the clip's mean bend is positive, so the range reads "7°-160°".
``hinge`` is the share of the motion about that axis, ``sum (v.a)^2 / sum |v|^2`` (1 for a
pure hinge). The sums run over the joint's rotation keys in the clip (the extremes of a
LINEAR or STEP hinge are at keys; no slerp, so no scipy), vectorized over every key of every
joint at once and reduced per joint by index: ``O(keys)`` time and memory.

A joint **moves** in a clip when its rest-relative angle exceeds :data:`MOVE_DEG` somewhere.

No scipy here: ``inspect`` imports this module at startup.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from psdbake.errors import ErrorPath, InputError
from psdbake.rig.clips import Clip
from psdbake.rig.rotation import JointRotation, axis_angle_rotation
from psdbake.rig.rotation_math import euler_xyz_deg
from psdbake.rig.skeleton import Skeleton

#: a bone axis this close (degrees) to +-x/y/z is named after it
AXIS_SNAP_DEG = 5.0


@dataclass(frozen=True)
class JointFrame:
    """``rest_rotation`` (x, y, z, w); ``rest_euler_deg`` the same as psdbake's
    ``euler:X,Y,Z`` (extrinsic XYZ) angles; ``bone_axis`` (3,) unit vector or None."""

    node: int
    rest_rotation: tuple[float, ...]  # 4
    rest_euler_deg: tuple[float, ...]  # 3
    bone_axis: tuple[float, ...] | None  # 3


def joint_parents(skeleton: Skeleton, joints: Sequence[int]) -> np.ndarray:
    """(N,) for every node, its nearest proper ancestor that is in ``joints`` (-1 for none).

    One pass over the nodes in topological order (parents first), so O(N) whatever the
    depth: ``up[n] = parent`` when the parent is a joint, else ``up[parent]``.
    """
    member = np.zeros(skeleton.node_count, dtype=bool)
    member[np.asarray(list(joints), dtype=np.int64)] = True
    parents = skeleton.parents.tolist()
    is_member = member.tolist()
    up = [-1] * skeleton.node_count
    for n in skeleton.order.tolist():  # a loop over nodes (the hierarchy), not vertices
        p = parents[n]
        if p >= 0:
            up[n] = p if is_member[p] else up[p]
    return np.asarray(up, dtype=np.int64)


def joint_frames(skeleton: Skeleton, joints: Sequence[int]) -> dict[int, JointFrame]:
    """:class:`JointFrame` of every joint in ``joints`` (node indices).

    Linear in the node count: the joint parent of every joint comes from
    :func:`joint_parents`, and every bone axis from one batched solve over the
    (joint parent, joint) pairs; a joint's axis is that of its lowest-index child joint at a
    non-zero distance.
    """
    globals_ = skeleton.global_matrices(skeleton.rest_pose())[0]
    joints = [int(j) for j in joints]
    children = np.unique(np.asarray(joints, dtype=np.int64))  # ascending node index
    owner = joint_parents(skeleton, joints)[children]
    keep = owner >= 0
    children, owner = children[keep], owner[keep]
    local = np.linalg.solve(globals_[owner], globals_[children][:, :, 3:4])[:, :3, 0]
    length = np.linalg.norm(local, axis=1)
    moving = length > 0
    owner, local, length = owner[moving], local[moving], length[moving]
    first_owner, first = np.unique(owner, return_index=True)  # lowest child per joint
    unit = (local[first] / length[first, None]).tolist()
    # rounded as Python floats: numpy scalars' round() costs 4 us each (inspect, 100k joints)
    axes = {
        j: tuple(round(v, 6) + 0.0 for v in axis)
        for j, axis in zip(first_owner.tolist(), unit, strict=True)
    }
    out = {}
    quats = np.asarray(skeleton.rest_rotation, dtype=np.float64)[joints].tolist()
    for j, quat in zip(joints, quats, strict=True):
        euler = euler_xyz_deg(quat)
        qx, qy, qz, qw = (round(v, 7) + 0.0 for v in quat)
        ex, ey, ez = (round(float(v), 3) + 0.0 for v in euler)
        out[j] = JointFrame(j, (qx, qy, qz, qw), (ex, ey, ez), axes.get(j))
    return out


def axis_name(axis: Sequence[float] | None) -> str | None:
    """``+x`` ... ``-z`` when ``axis`` is within AXIS_SNAP_DEG of one, else None."""
    if axis is None:
        return None
    a = np.asarray(axis, dtype=np.float64)
    k = int(np.argmax(np.abs(a)))
    if abs(a[k]) < np.cos(np.radians(AXIS_SNAP_DEG)):
        return None
    return ("+" if a[k] > 0 else "-") + "xyz"[k]


def describe(frame: JointFrame) -> str:
    """``rest euler:0,0,-90  bone +y`` (what inspect prints after a joint's name)."""
    euler = ",".join(f"{v:g}" for v in frame.rest_euler_deg)
    if frame.bone_axis is None:
        bone = "leaf"
    else:
        bone = (
            axis_name(frame.bone_axis) or "(" + ", ".join(f"{v:.3g}" for v in frame.bone_axis) + ")"
        )
    return f"rest euler:{euler}  bone {bone}"


# ----------------------------------------------------------------------------- motion
#: a joint whose rest-relative rotation never exceeds this (degrees) does not move in a clip
MOVE_DEG = 0.5


@dataclass(frozen=True)
class ClipMotion:
    """One joint in one clip: ``axis`` (3,) unit, the joint's local rest frame; the bend
    about it ranges over [``low_deg``, ``high_deg``]; ``hinge`` in [0, 1] (see module)."""

    clip: str
    axis: tuple[float, float, float]
    low_deg: float
    high_deg: float
    hinge: float

    @property
    def range_deg(self) -> float:
        return self.high_deg - self.low_deg

    def describe(self) -> str:
        """``bends about local (0.936, 0.013, 0.352), 7°-160° in walk``."""
        axis = ", ".join(f"{v:.3f}" for v in self.axis)
        text = f"bends about local ({axis}), {self.low_deg:.0f}°-{self.high_deg:.0f}°"
        if self.hinge < 0.95:
            text += f" ({self.hinge:.0%} of its motion)"
        return f"{text} in {self.clip}"

    def to_json(self) -> dict[str, object]:
        return {
            "clip": self.clip,
            "axis": list(self.axis),
            "low_deg": self.low_deg,
            "high_deg": self.high_deg,
            "hinge": self.hinge,
        }


@dataclass(frozen=True)
class JointMotion:
    """A joint's bind position (world, model units), its joint parent and children (node
    indices within the joint set) and its motion in each clip that moves it."""

    node: int
    world_position: tuple[float, float, float]
    parent: int | None
    children: tuple[int, ...]
    clips: tuple[ClipMotion, ...]

    @property
    def main(self) -> ClipMotion | None:
        """The clip motion with the largest range (None when no clip moves the joint)."""
        return max(self.clips, key=lambda m: m.range_deg, default=None)


def joint_motions(
    skeleton: Skeleton, joints: Sequence[int], clips: Sequence[Clip]
) -> dict[int, JointMotion]:
    """:class:`JointMotion` of every joint in ``joints`` over ``clips``."""
    nodes = np.asarray([int(j) for j in joints], dtype=np.int64)
    world = skeleton.global_matrices(skeleton.rest_pose())[0][nodes, :3, 3]
    up = joint_parents(skeleton, nodes.tolist())  # O(nodes), whatever the depth
    parents = {int(j): (int(up[j]) if up[j] >= 0 else None) for j in nodes}
    children: dict[int, list[int]] = {int(j): [] for j in nodes}
    for j in sorted(parents):
        parent = parents[j]
        if parent is not None:
            children[parent].append(j)
    per_joint: dict[int, list[ClipMotion]] = {int(j): [] for j in nodes}
    for clip in clips:
        for j, motion in _clip_motions(skeleton, nodes, clip).items():
            per_joint[j].append(motion)
    return {
        int(j): JointMotion(
            int(j),
            (float(world[k, 0]) + 0.0, float(world[k, 1]) + 0.0, float(world[k, 2]) + 0.0),
            parents[int(j)],
            tuple(children[int(j)]),
            tuple(per_joint[int(j)]),
        )
        for k, j in enumerate(nodes)
    }


def _relative(rest: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Unit rest-relative quaternions ``rest^-1 * q`` (M, 4), w >= 0, rows paired."""
    rx, ry, rz, rw = -rest[:, 0], -rest[:, 1], -rest[:, 2], rest[:, 3]  # conjugate
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.stack(
        [
            rw * qx + rx * qw + ry * qz - rz * qy,
            rw * qy - rx * qz + ry * qw + rz * qx,
            rw * qz + rx * qy - ry * qx + rz * qw,
            rw * qw - rx * qx - ry * qy - rz * qz,
        ],
        axis=-1,
    )
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return np.where(out[:, 3:] < 0, -out, out)


def _rotvec(rel: np.ndarray) -> np.ndarray:
    """Rotation vectors (M, 3), radians, of unit quaternions with w >= 0."""
    s = np.linalg.norm(rel[:, :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, rel[:, 3:])
    scale = np.divide(angle, s, out=np.full_like(s, 2.0), where=s > 1e-12)
    return rel[:, :3] * scale


#: keys per block of the per-key passes: their temporaries stay a few tens of MB whatever
#: the clip's length (a 2M-key clip otherwise held ~450 MB of them at once)
KEY_BLOCK = 1 << 18


def _relative_blocks(
    skeleton: Skeleton, owners: np.ndarray, slot: np.ndarray, keys: np.ndarray
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(owner slots, unit rest-relative quaternions) of ``keys`` in blocks of KEY_BLOCK."""
    for s in range(0, len(keys), KEY_BLOCK):
        part, q = slot[s : s + KEY_BLOCK], keys[s : s + KEY_BLOCK]
        yield (
            part,
            _relative(skeleton.rest_rotation[owners[part]], q / np.linalg.norm(q, axis=1)[:, None]),
        )


def _clip_motions(skeleton: Skeleton, nodes: np.ndarray, clip: Clip) -> dict[int, ClipMotion]:
    """Main axis and bend range of every joint in ``nodes`` that ``clip`` rotates, from its
    rotation keys: every key of every joint in one array, reduced per joint by index (the
    extremes of a LINEAR or STEP hinge are at its keys; a CUBICSPLINE may pass them a
    little between keys)."""
    wanted = {int(j) for j in nodes}
    channels = [c for c in clip.channels if c.path == "rotation" and c.node in wanted]
    channels = [c for c in channels if c.input.size]
    if not channels:
        return {}
    owners = np.asarray(sorted({c.node for c in channels}), dtype=np.int64)
    slot = np.concatenate(
        [np.full(c.input.size, np.searchsorted(owners, c.node)) for c in channels]
    )
    keys = np.concatenate([np.asarray(c.values(), dtype=np.float64) for c in channels])
    moment = np.zeros((owners.size, 3, 3))
    peak = np.zeros(owners.size)
    for part, rel in _relative_blocks(skeleton, owners, slot, keys):
        v = _rotvec(rel)
        np.add.at(moment, part, v[:, :, None] * v[:, None, :])
        np.maximum.at(peak, part, np.linalg.norm(v, axis=1))
    axis = np.linalg.eigh(moment)[1][..., -1]  # (J, 3), eigenvalues ascending
    total = np.trace(moment, axis1=1, axis2=2)
    along = np.einsum("ji,jik,jk->j", axis, moment, axis)
    low, high = np.full(owners.size, np.inf), np.full(owners.size, -np.inf)
    signed = np.zeros(owners.size)
    for part, rel in _relative_blocks(skeleton, owners, slot, keys):
        bend = np.degrees(
            2.0 * np.arctan2(np.einsum("mi,mi->m", rel[:, :3], axis[part]), rel[:, 3])
        )
        bend = (bend + 180.0) % 360.0 - 180.0
        np.minimum.at(low, part, bend)
        np.maximum.at(high, part, bend)
        signed += np.bincount(part, weights=bend, minlength=owners.size)
    flip = signed < 0
    axis[flip] *= -1.0  # signed so that the clip bends positively about it
    low, high = np.where(flip, -high, low), np.where(flip, -low, high)
    hinge = np.divide(along, total, out=np.ones_like(total), where=total > 0)
    out = {}
    for k in np.flatnonzero(np.degrees(peak) > MOVE_DEG):
        a = tuple(float(round(v, 6)) + 0.0 for v in axis[k])
        out[int(owners[k])] = ClipMotion(
            clip.name,
            (a[0], a[1], a[2]),
            float(round(low[k], 3)) + 0.0,
            float(round(high[k], 3)) + 0.0,
            float(round(min(1.0, hinge[k]), 4)),
        )
    return out


def resolve_joint_rotation(
    rotation: JointRotation,
    skeleton: Skeleton,
    node: int,
    clips: Sequence[Clip],
    *,
    path: ErrorPath = None,
) -> JointRotation:
    """``rotation`` with a rig form (``bend:DEG``, ``world_axis:X,Y,Z,DEG``) measured on the
    rig: a rest-relative rotation of DEG about the joint's main axis (the clip where it
    ranges most) or about ``R^T a`` (``R`` the rotation of the joint's world rest matrix,
    ``a`` the world axis). Anything else is returned as it is."""
    form = rotation.rig
    if form is None or rotation.resolved:
        return rotation
    name = skeleton.names[node]
    if form.kind == "bend":
        main = joint_motions(skeleton, [node], clips)[node].main
        if main is None:
            listed = ", ".join(repr(c.name) for c in clips) or "the file has none"
            raise InputError(
                f"{name}: {rotation.text!r} bends about the joint's main axis in the clips, "
                f"but no clip rotates {name!r} (clips: {listed}); give the axis instead, "
                f"e.g. {name}+=world_axis:1,0,0,{form.angle_deg:g} or axis:x,y,z,DEG",
                path=path,
            )
        local = np.asarray(main.axis)
    else:
        world = skeleton.global_matrices(skeleton.rest_pose())[0][node, :3, :3]
        u, _, vt = np.linalg.svd(world)  # the rotation nearest the (maybe scaled) matrix
        local = (u @ vt).T @ np.asarray(form.axis)
    return replace(
        rotation, rotation=axis_angle_rotation(local.tolist(), form.angle_deg), resolved=True
    )
