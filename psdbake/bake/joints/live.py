"""Live drivers for helper joints: their transforms as PSD functions of the pose.

``mesh.extras.psdbake`` of a ``joints`` bake (format 1) holds ``"encoding": "joints"``, the
``drivers`` block of :mod:`psdbake.bake.write.metadata` (pose space, kernel, solved matrices;
``target_weights`` is N x 0: there are no targets), and ``helpers``::

    "helpers": {
      "nodes": [...], "parents": [...],          # helper nodes and their parent nodes
      "pivots": K x 3,                           # rest local translation (parent frame)
      "example_translation": N x K x 3,          # t_kh, the delta at example k (rest: 0)
      "example_rotation": N x K x 3,             # r_kh, rotation vector (radians)
      "example_log_scale": N x K,                # ln s_kh, uniform scale (rest: 0)
      "skin": {...}, "primitives": [...],        # what a strip restores (psdbake.bake.write.joints)
      "influences": W, "clips": [...]
    }

Live evaluation at a pose x (Mukai & Kuriyama 2016: helper transforms as functions of the
pose; here the PSD interpolant of the fitted example transforms): the cardinal weights
``c(x)`` exactly as for morph targets (steps 1-4 of :mod:`psdbake.bake.write.metadata`), then per
helper ``translation = pivot + sum_k c_k t_kh``, ``rotation = exp(sum_k c_k r_kh)`` (a rotation
vector blend, geodesic for one example) and ``scale = exp(sum_k c_k ln s_kh)`` (x, y, z
alike). At an example pose c is one-hot, so
the live helpers reproduce the fitted ones there; the baked clips hold the per-frame fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from psdbake.bake.write.metadata import DriverEvaluator


def live_block(example_rotation: np.ndarray, example_translation: np.ndarray) -> dict:
    """The per-example transforms: (N, K, 3, 3) ``s R`` and (N, K, 3) deltas."""
    n, k = example_translation.shape[:2]
    scale = np.cbrt(np.linalg.det(example_rotation))
    rot = example_rotation / scale[..., None, None]
    rv = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(n, k, 3)
    return {
        "example_translation": np.asarray(example_translation, dtype=np.float64).tolist(),
        "example_rotation": rv.tolist(),
        "example_log_scale": np.log(scale).tolist(),
    }


@dataclass(frozen=True)
class HelperEvaluator:
    """Helper local TRS from pose values, using only a ``joints`` bake's metadata block."""

    drivers: DriverEvaluator
    pivots: np.ndarray
    translation: np.ndarray
    rotvec: np.ndarray
    log_scale: np.ndarray

    @classmethod
    def from_block(cls, block: dict) -> HelperEvaluator:
        h = block["helpers"]
        k = len(h["nodes"])
        return cls(
            DriverEvaluator.from_block(block["drivers"]),
            np.asarray(h["pivots"], dtype=np.float64).reshape(k, 3),
            np.asarray(h["example_translation"], dtype=np.float64).reshape(-1, k, 3),
            np.asarray(h["example_rotation"], dtype=np.float64).reshape(-1, k, 3),
            np.asarray(h["example_log_scale"], dtype=np.float64).reshape(-1, k),
        )

    def from_cardinal(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, K, 3) local translations, (P, K, 4) xyzw rotations and (P, K) uniform
        scales for cardinal weights (P, N)."""
        t = self.pivots[None] + np.einsum("pn,nka->pka", c, self.translation)
        rv = np.einsum("pn,nka->pka", c, self.rotvec)
        q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat().reshape(*rv.shape[:2], 4)
        return t, q, np.exp(c @ self.log_scale)

    def locals_from_pose(
        self,
        rotations: dict[str, ArrayLike] | None = None,
        translations: dict[str, ArrayLike] | None = None,
        morph_weights: ArrayLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Helper local (translation, rotation, scale) from the control nodes' local rotations
        (x, y, z, w) / translations by node name (unlisted: at rest), as
        :meth:`DriverEvaluator.weights_from_locals` takes them."""
        values = self.drivers.values_from_locals(rotations, translations, morph_weights)
        return self.from_cardinal(self.drivers.cardinal(list(values)))
