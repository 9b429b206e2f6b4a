"""Quaternion <-> matrix and quaternion -> Euler angles: scipy's results, without scipy.

``psdbake inspect`` needs a skin's rest matrices and rest Euler angles, and importing
``scipy.spatial.transform`` costs it more than everything else together. Each function
here is scipy's ``Rotation`` method with scipy's operations in scipy's order, so the
results are scipy's: the same bits for the matrices and quaternions (the bake uses them
too, so its output bytes do not move) and within 1e-12 degrees for the Euler angles
(``tests/test_startup.py`` holds all three to scipy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def quaternion_matrices(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of (..., 4) xyzw quaternions, normalized first.

    ``q / |q|``, then ``R = [[x2 - y2 - z2 + w2, 2 (xy - zw), 2 (xz + yw)], ...]``: scipy's
    ``Rotation.from_quat(q).as_matrix()`` with its operations in its order, so the bits are
    scipy's (a test holds them to it), without importing scipy (``psdbake inspect``).
    ValueError for a zero quaternion (a GltfError upstream, as for scipy).
    """
    q = np.asarray(quat, dtype=np.float64)
    norm = np.sqrt(
        q[..., 0] * q[..., 0]
        + q[..., 1] * q[..., 1]
        + q[..., 2] * q[..., 2]
        + q[..., 3] * q[..., 3]
    )
    if np.any(norm == 0):
        raise ValueError("found zero norm quaternions")
    x, y, z, w = (q[..., i] / norm for i in range(4))
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    rows = (
        (x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)),
        (2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)),
        (2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_quaternion(rotation: np.ndarray) -> np.ndarray:
    """The unit (x, y, z, w) quaternion of a 3x3 rotation matrix with a positive determinant.

    scipy's ``Rotation.from_matrix(m).as_quat()`` with its operations in its order (a test
    holds the bits to it), without importing scipy: a block that is not orthogonal within
    1e-12 (``m m^T`` against I) is replaced by the nearest rotation ``U V^T`` of its SVD,
    then Shepperd's method from the largest of the diagonal and the trace, normalized.
    """
    m = np.asarray(rotation, dtype=np.float64)
    if not np.linalg.det(m) > 0:
        raise ValueError("non-positive determinant (left-handed or null frame)")
    if not np.all(np.isclose(m @ m.T, np.eye(3), atol=1e-12)):
        u, _, vt = np.linalg.svd(m[None], full_matrices=False)  # batched, as scipy calls it
        m = (u @ vt)[0]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    choice = int(np.argmax([m[0, 0], m[1, 1], m[2, 2], trace]))
    if choice == 3:
        q = [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1 + trace]
    else:
        i = choice
        j, k = (i + 1) % 3, (i + 2) % 3
        q = [0.0, 0.0, 0.0, m[k, j] - m[j, k]]
        q[i] = 1 - trace + 2 * m[i, i]
        q[j] = m[j, i] + m[i, j]
        q[k] = m[k, i] + m[i, k]
    x, y, z, w = (float(v) for v in q)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array([x / norm, y / norm, z / norm, w / norm])


def euler_xyz_deg(quat: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Extrinsic XYZ Euler angles in degrees (psdbake's ``euler:X,Y,Z``) of an (x, y, z, w)
    quaternion, normalized first; each angle in [-180, 180].

    scipy's ``Rotation.from_quat(q).as_euler("xyz", degrees=True)`` without importing scipy
    (``psdbake inspect``): the same method (Bernardes & Viollario 2022) with scipy's
    operations in scipy's order, in libm's ``atan2``/``hypot`` as scipy's compiled code uses
    them; a test holds it within 1e-12 degrees of scipy (mostly the same bits). With
    ``Y = +-90`` (gimbal lock) the third angle is 0 and the first takes the whole turn.
    """
    x, y, z, w = (float(v) for v in quat)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    # Bernardes & Viollario's a, b, c, d for the sequence x, y, z (i, j, k = 0, 1, 2; sign +1)
    a, b, c, d = w - y, x + z, y + w, z - x
    half_sum, half_diff = math.atan2(b, a), math.atan2(d, c)
    middle = 2 * math.atan2(math.hypot(c, d), math.hypot(a, b))
    if abs(middle) <= 1e-7:  # gimbal lock, Y = -90: only first + third is defined
        first, third = 2 * half_sum, 0.0
    elif abs(middle - math.pi) <= 1e-7:  # gimbal lock, Y = +90: only first - third
        first, third = -2 * half_diff, 0.0
    else:
        first, third = half_sum - half_diff, half_sum + half_diff
    out = []
    for angle in (first, middle - math.pi / 2, third):
        if angle < -math.pi:
            angle += 2 * math.pi
        elif angle > math.pi:
            angle -= 2 * math.pi
        out.append(angle * (180.0 / math.pi))
    return out[0], out[1], out[2]


# ------------------------------------------------- scipy's Rotation arithmetic, vectorized
# scipy's compiled Rotation loops over rows and pays about a microsecond per quaternion for
# a product (a buffer allocated per row); a 67-joint clip's sampling paid it ~100k times.
# These are its row operations in its order (x, y, z, w), on whole arrays: the same bits
# (tests/test_rotation_math.py holds them to scipy). The transcendental functions must be
# libm's, as scipy's compiled loop calls them: numpy's float64 sin and cos gave libm's bits
# on all of 700k angles here, its arctan2 differed on 2.8% (a SIMD kernel on AVX-512), so
# atan2 runs through ``math``; the test would catch a numpy whose sin or cos differs.


def scipy_normalized(quat: np.ndarray) -> np.ndarray:
    """``Rotation.from_quat(q).as_quat()``: (..., 4) divided by ``sqrt(((x x + y y) + z z)
    + w w)``. ValueError for a zero quaternion, as scipy."""
    q = np.asarray(quat, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if np.any(norm == 0):
        raise ValueError("found zero norm quaternions")
    return q / norm[..., None]


def scipy_inverse(quat: np.ndarray) -> np.ndarray:
    """``Rotation.inv``: the vector part times -1 (so 0 becomes -0, as scipy's)."""
    return np.asarray(quat, dtype=np.float64) * np.array([-1.0, -1.0, -1.0, 1.0])


def scipy_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``(Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat()`` for quaternions that
    are already scipy-normalized (as scipy holds them): the Hamilton product ``p q``,
    broadcast, then normalized."""
    p0, p1, p2, p3 = (p[..., i] for i in range(4))
    q0, q1, q2, q3 = (q[..., i] for i in range(4))
    out = np.stack(
        [
            p3 * q0 + q3 * p0 + (p1 * q2 - p2 * q1),
            p3 * q1 + q3 * p1 + (p2 * q0 - p0 * q2),
            p3 * q2 + q3 * p2 + (p0 * q1 - p1 * q0),
            p3 * q3 - p0 * q0 - p1 * q1 - p2 * q2,
        ],
        axis=-1,
    )
    return scipy_normalized(out)


def scipy_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """``Rotation.from_rotvec(v).as_quat()`` (M, 3) -> (M, 4): ``sin(a/2)/a * v`` and
    ``cos(a/2)``, the Taylor series ``0.5 - a^2/48 + a^4/3840`` at ``a <= 1e-3``."""
    v = np.asarray(rotvec, dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    angle = np.sqrt(x * x + y * y + z * z)
    small = angle <= 1e-3
    angle2 = angle * angle
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(
            small, 0.5 - angle2 / 48 + angle2 * angle2 / 3840, np.sin(angle / 2) / angle
        )
    return np.stack([scale * x, scale * y, scale * z, np.cos(angle / 2)], axis=-1)


_ATAN2 = np.frompyfunc(math.atan2, 2, 1)


def scipy_as_rotvec(quat: np.ndarray) -> np.ndarray:
    """``Rotation.from_quat(q).as_rotvec()`` of scipy-normalized (M, 4) quaternions: the
    canonical sign (w > 0, else the first non-zero of w, x, y, z positive), ``a = 2
    atan2(|v|, w)``, ``a / sin(a/2) * v``, the Taylor series ``2 + a^2/12 + 7 a^4/2880`` at
    ``a <= 1e-3``."""
    q = np.asarray(quat, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    q = np.where(flip[..., None], q * -1.0, q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    norm = np.sqrt(x * x + y * y + z * z)
    angle = 2 * np.asarray(_ATAN2(norm, w), dtype=np.float64)
    small = angle <= 1e-3
    angle2 = angle * angle
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(
            small, 2 + angle2 / 12 + 7 * angle2 * angle2 / 2880, angle / np.sin(angle / 2)
        )
    return np.stack([scale * x, scale * y, scale * z], axis=-1)
