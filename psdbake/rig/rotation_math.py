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
