"""The rotation-vector controls of a pose space computed together (issue 26).

A production rig's ``controls: all`` is one rotvec control per joint (67 on a Mixamo
character); :class:`~psdbake.psd.pose_space.PoseSpace` looping over them paid numpy's
per-call cost C times per evaluation, most of the sample stage. Here the G rotvec controls
are stacked on an axis of their own and every step is the per-control step broadcast over
it, element for element the same arithmetic (so the same bits):

- features: f_c = log(q_c) * scale_c (radians times scale), (P, G, 3);
- squared distances: d_c(a, b) = (scale_c * angle(exp(a_c / scale_c), exp(b_c / scale_c)))^2,
  (P, Q, G), in row blocks of at most :data:`BLOCK_ELEMENTS` quaternion components.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from psdbake.psd.quaternions import geodesic_angle, quat_exp, quat_log

#: the (rows, Q, G, 4) temporaries of one block of the distances stay under this many
#: float64 elements (32 MB)
BLOCK_ELEMENTS = 1 << 22


def rotvec_features(values: list[np.ndarray], scales: np.ndarray) -> np.ndarray:
    """Features (P, G, 3) of G rotvec controls: ``values`` G arrays (P, 4) of unit
    quaternions (x, y, z, w) relative to rest, ``scales`` (G,)."""
    return quat_log(np.stack(values, axis=1)) * scales[None, :, None]


def rotvec_sq_distances(fa: np.ndarray, fb: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Per-control squared distances (P, Q, G) between features fa (P, G, 3), fb (Q, G, 3)."""
    s = scales[:, None]
    qa, qb = quat_exp(fa / s), quat_exp(fb / s)
    out = np.empty((fa.shape[0], fb.shape[0], fa.shape[1]))
    rows = max(1, BLOCK_ELEMENTS // max(1, 4 * fb.shape[0] * fa.shape[1]))
    for start in range(0, fa.shape[0], rows):
        d = geodesic_angle(qa[start : start + rows, None], qb[None])
        out[start : start + rows] = (scales * d) ** 2
    return out


@dataclass(frozen=True)
class RotvecGroup:
    """The rotvec controls of a pose space (``indices``, at least two, else none), their
    ``scales`` and feature ``columns``; ``others`` the controls computed one by one."""

    indices: tuple[int, ...]
    others: tuple[int, ...]
    scales: np.ndarray
    columns: np.ndarray

    @classmethod
    def of(cls, controls: Sequence[Any], slices: Sequence[slice]) -> RotvecGroup:
        rv = [
            i
            for i, c in enumerate(controls)
            if c.kind == "rotation" and c.parameterization == "rotvec"
        ]
        if len(rv) < 2:
            rv = []
        cols = [k for i in rv for k in range(slices[i].start, slices[i].stop)]
        return cls(
            tuple(rv),
            tuple(i for i in range(len(controls)) if i not in set(rv)),
            np.array([float(controls[i].scale) for i in rv]),
            np.array(cols, dtype=np.intp),
        )

    def features(self, values: list[np.ndarray], out: np.ndarray) -> tuple[int, ...]:
        """Fill the group's columns of ``out`` (P, D) from per-control ``values``; returns
        the controls left to the caller."""
        if self.indices:
            f = rotvec_features([values[i] for i in self.indices], self.scales)
            out[:, self.columns] = f.reshape(f.shape[0], -1)
        return self.others

    def sq_distances(self, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> tuple[int, ...]:
        """Fill the group's controls of ``out`` (P, Q, C) from features a (P, D), b (Q, D);
        returns the controls left to the caller."""
        if self.indices:
            g = (len(self.indices), 3)
            fa = a[:, self.columns].reshape(-1, *g)
            fb = b[:, self.columns].reshape(-1, *g)
            out[:, :, list(self.indices)] = rotvec_sq_distances(fa, fb, self.scales)
        return self.others
