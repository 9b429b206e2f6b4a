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


def joint_frames(skeleton: Skeleton, joints: Sequence[int]) -> dict[int, JointFrame]:
    """:class:`JointFrame` of every joint in ``joints`` (node indices)."""
    globals_ = skeleton.global_matrices(skeleton.rest_pose())[0]
    members = set(int(j) for j in joints)
    out = {}
    for j in joints:
        j = int(j)
        axis: tuple[float, float, float] | None = None
        for child in sorted(members):
            parent = int(skeleton.parents[child])
            while parent >= 0 and parent not in members:
                parent = int(skeleton.parents[parent])
            if parent != j:
                continue
            local = np.linalg.solve(globals_[j], globals_[child][:, 3])[:3]
            length = float(np.linalg.norm(local))
            if length > 0:
                x, y, z = (float(round(v, 6)) + 0.0 for v in local / length)
                axis = (x, y, z)
                break
        quat = np.asarray(skeleton.rest_rotation[j], dtype=np.float64)
        euler = euler_xyz_deg(quat)
        qx, qy, qz, qw = (float(round(v, 7)) + 0.0 for v in quat)
        ex, ey, ez = (float(round(v, 3)) + 0.0 for v in euler)
        out[j] = JointFrame(j, (qx, qy, qz, qw), (ex, ey, ez), axis)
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
