"""How far the NORMAL deltas are from right on a mesh whose normals match no recipe.

When the stored normals n_s are authored (custom split normals, a DCC's own weighting),
a NORMAL delta ``N(p + d) - N(p)`` of the closest recipe N adds the recipe's change to
them: ``n' = normalize(n_s + N(p + d) - N(p))``. What an artist expects is the authored
normal turned with the surface: ``R n_s``, R the smallest rotation taking ``a = N(p)`` to
``b = N(p + d)`` (both unit; Rodrigues with k = a x b: ``R v = c v + k x v + k (k . v) /
(1 + c)``, c = a . b). :func:`fallback_angle` measures the angle between the two (degrees)
over the vertices a target moves; the bake warns only where the largest exceeds
:data:`WARN_DEG`, saying by how much and what to do.
"""

from __future__ import annotations

import threading

import numpy as np

from psdbake.bake.targets.normals import normalize

#: the bake warns when the fallback's normals are further than this from the authored
#: normals turned with the surface (degrees) at some vertex of some target
WARN_DEG = 1.0


def fallback_angle(stored: np.ndarray, recipe: np.ndarray, delta: np.ndarray) -> float:
    """Max angle (degrees) over the rows with a non-zero ``delta`` between
    normalize(stored + delta) and the stored normal turned by the rotation taking the
    recipe normal ``recipe`` to normalize(recipe + delta). All (V, 3); 0 when none moves."""
    rows = np.flatnonzero(np.any(delta != 0.0, axis=1))
    if not rows.size:
        return 0.0
    n = normalize(np.asarray(stored[rows], dtype=np.float64))
    a = normalize(np.asarray(recipe[rows], dtype=np.float64))
    d = np.asarray(delta[rows], dtype=np.float64)
    b = normalize(a + d)
    ok = np.any(a != 0.0, axis=1) & np.any(b != 0.0, axis=1) & np.any(n != 0.0, axis=1)
    n, a, b, d = n[ok], a[ok], b[ok], d[ok]
    c = np.sum(a * b, axis=1, keepdims=True)
    k = np.cross(a, b)
    turned = c * n + np.cross(k, n) + k * np.sum(k * n, axis=1, keepdims=True) / (1.0 + c)
    got = normalize(n + d)
    cross = np.linalg.norm(np.cross(got, turned), axis=1)
    angle = np.degrees(np.arctan2(cross, np.sum(got * turned, axis=1)))
    return float(angle.max(initial=0.0))


class FallbackMeter:
    """The largest :func:`fallback_angle` over the targets (thread-safe) and its target."""

    def __init__(self, stored: np.ndarray, recipe: np.ndarray) -> None:
        self.stored, self.recipe = stored, recipe
        self._lock = threading.Lock()
        self.worst: tuple[float, int] = (0.0, -1)

    def add(self, target: int, delta: np.ndarray) -> None:
        angle = fallback_angle(self.stored, self.recipe, delta)
        with self._lock:
            if angle > self.worst[0]:
                self.worst = (angle, target)
