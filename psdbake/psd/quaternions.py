"""Quaternion helpers for :mod:`psdbake.psd.pose_space`: (..., 4) arrays in (x, y, z, w).

Plain numpy, vectorized over leading axes; the pose-space distances are built from them.
"""

from __future__ import annotations

import numpy as np

#: below this |v| of a quaternion, log/exp use their series limits
SMALL = 1e-12


def canonical(q: np.ndarray) -> np.ndarray:
    """q or -q, whichever has w >= 0 (the hemisphere around the identity)."""
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + np.cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector theta * axis (|.| <= pi) of unit quaternions (..., 4)."""
    q = canonical(q)
    v, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    # angle / sin(angle/2) -> 2 / w as s -> 0 (w -> 1 on the canonical hemisphere).
    factor = np.where(s > SMALL, angle / np.where(s > SMALL, s, 1.0), 2.0 / np.maximum(w, 0.5))
    return v * factor[..., None]


def quat_exp(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) of rotation vectors (..., 3)."""
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    # sin(angle/2) / angle = 0.5 * sinc(angle / (2 pi)) with numpy's normalized sinc.
    k = 0.5 * np.sinc(half / np.pi)
    return np.concatenate([r * k[..., None], np.cos(half)[..., None]], axis=-1)


def rotate_by_rotvec(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate the fixed vector t (3,) by rotation vectors r (..., 3)."""
    angle = np.linalg.norm(r, axis=-1)[..., None]
    sin_over = np.sinc(angle / np.pi)  # sin(a) / a
    half = np.sinc(angle / (2.0 * np.pi))
    one_minus_cos_over = 0.5 * half * half  # (1 - cos a) / a^2
    rt = np.sum(r * t, axis=-1, keepdims=True)
    return t * np.cos(angle) + sin_over * np.cross(r, t) + one_minus_cos_over * r * rt


def geodesic_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Angle (radians, [0, pi]) of the rotation taking qb to qa; broadcasting (..., 4)."""
    s = np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    minus = np.linalg.norm(qa - s * qb, axis=-1)
    plus = np.linalg.norm(qa + s * qb, axis=-1)
    return 4.0 * np.arctan2(minus, plus)


def angle_between(ua: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """Angle (radians) between unit vectors, exact 0 for identical inputs."""
    cross = np.linalg.norm(np.cross(ua, ub), axis=-1)
    dot = np.sum(ua * ub, axis=-1)
    return np.arctan2(cross, dot)


def wrap_abs(delta: np.ndarray) -> np.ndarray:
    """|delta| wrapped to [0, pi]."""
    return np.abs(np.remainder(delta + np.pi, 2.0 * np.pi) - np.pi)
