"""Per-joint facts for choosing controls: rest rotation and bone axis.

The **bone axis** of a joint is the unit direction from the joint to its child joint,
expressed in the joint's own local frame at rest (``inv(G_joint) @ origin(G_child)``), so it
is the axis a rest-relative rotation (``{relative: ...}``, ``--joint NAME+=ROT``) twists
about, and the natural ``twist_axis`` of a ``swing_twist`` control. With several child
joints the first (lowest node index) is used; a leaf joint has none. :func:`axis_name`
names it ``+x``/``-y``/... when it is within :data:`AXIS_SNAP_DEG` of a principal axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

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
