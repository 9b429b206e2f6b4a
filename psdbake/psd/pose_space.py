"""Pose features and pose-space distances.

A pose is the state of C *controls*. Rotation controls take the joint's local rotation
*relative to its rest rotation* as unit quaternions in glTF order (x, y, z, w); translation
controls take a translation relative to rest (3 values); scalar controls take one value
relative to rest (a morph weight, one translation component, ...). Relative-to-rest input
puts the rest pose at a fixed point of feature space (:meth:`PoseSpace.rest_features`).

Each control maps to a block of feature columns (:attr:`PoseSpace.slices`) and defines a
distance between two poses, computed **from the features alone** so that an engine holding
only the example features can evaluate it live. All distances are multiplied by the
control's ``scale`` (a feature multiplier: one kernel radius can then serve controls with
different units, e.g. radians and centimetres); the features are multiplied by it too.

Rotation parameterizations (theta_ab = geodesic angle between rotations a and b, radians):

==============  ====  ===========================================  =========================
name            dims  features                                     distance (before scale)
==============  ====  ===========================================  =========================
rotvec          3     log map theta * axis, |.| <= pi              theta_ab (geodesic)
swing_twist     2+1   log of the swing (2D in the plane normal to  sqrt(swing_ab^2 +
                or    the twist axis, or 3D) + twist angle          twist_ab^2)
                3+1   in (-pi, pi]
swing           2|3   log of the swing                             swing_ab: angle between
                                                                   the rotated twist axes
twist           1     twist angle about the twist axis             |wrap(tau_a - tau_b)|
quaternion      4     2 q, hemisphere w >= 0                       min(|f_a - f_b|,
                                                                   |f_a + f_b|) =
                                                                   4 sin(theta_ab / 4)
==============  ====  ===========================================  =========================

Why not plain Euclidean distances on the features: no 3- or 4-dimensional chart of the
rotation group is free of a cut. The log map jumps from +pi to -pi (179 deg and -179 deg
about one axis are 2 deg apart but their rotation vectors are ~358 deg apart), a hemisphere
of quaternions jumps at w = 0, a twist angle wraps at +-pi. So the features are kept as the
compact, artist-readable charts (and serve the polynomial tail of the kernels that need
one), while each distance is the wrap-free one computed on the rotations they encode:

- ``rotvec``: theta_ab = 4 atan2(|q_a - s q_b|, |q_a + s q_b|), s = sign(q_a . q_b). This is
  the geodesic (arc) angle of SO(3): sign invariant and continuous through pi. It equals
  |rotvec_a - rotvec_b| whenever one of the poses is the rest pose, and to first order for
  nearby rotations, so the log map's Euclidean intuition holds where it is valid.
  atan2 is used instead of 2 arccos|q_a . q_b| because arccos loses half the digits near 1.
- ``quaternion``: features 2q (so small angles read in radians, like rotvec) on the w >= 0
  hemisphere; the distance min(|f_a - f_b|, |f_a + f_b|) is the chord of the unit
  quaternion sphere with q and -q identified. It is the Euclidean distance of the features
  except across the w = 0 equator (rotations near 180 deg), where the min picks -q_b.
  Chordal rather than geodesic: it grows like theta for small angles and saturates at
  2 sqrt(2) for 180 deg, so far poses are compressed.
- ``swing`` and ``twist``: q = swing * twist with twist about the twist axis t. The swing
  distance is the angle between the directions swing_a t and swing_b t (continuous even at
  a 180 deg swing, where the log of the swing jumps); the twist distance is the wrapped
  angle difference. At a 180 deg swing the twist is undefined; it is taken as 0 there.

For translation and scalar controls, the features are the scaled values and the distance is
Euclidean.

Positive definiteness: a Gaussian of a Euclidean distance is positive definite for any set
of distinct points; geodesic distances on SO(3) carry no such guarantee for every pose set
(in practice, with a handful of poses, the kernel matrices are well conditioned). The
solvers check the condition number of every system they factor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from psdbake.errors import InputError
from psdbake.psd.pose_batch import RotvecGroup, validated_together
from psdbake.psd.quaternions import (
    SMALL,
    angle_between,
    canonical,
    geodesic_angle,
    quat_exp,
    quat_log,
    quat_multiply,
    rotate_by_rotvec,
    wrap_abs,
)

#: control kind -> number of input values per pose (rotation: a quaternion x, y, z, w).
KIND_INPUT_DIMS: dict[str, int] = {"rotation": 4, "translation": 3, "scalar": 1}

#: rotation parameterization -> feature dims (swing_dims = number of swing dims, 2 or 3).
PARAMETERIZATION_DIMS = {
    "rotvec": lambda swing_dims: 3,
    "swing_twist": lambda swing_dims: swing_dims + 1,
    "swing": lambda swing_dims: swing_dims,
    "twist": lambda swing_dims: 1,
    "quaternion": lambda swing_dims: 4,
}

DEFAULT_PARAMETERIZATION = "rotvec"

#: named twist axes
AXES: dict[str, tuple[float, float, float]] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
}

#: input quaternions whose norm differs from 1 by more than this are rejected (they are
#: normalized otherwise: glTF writers store float32 quaternions).
QUATERNION_NORM_TOLERANCE = 1e-3


def _perpendicular_basis(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal e1, e2 with (e1, e2, t) right-handed; for t = x, y, z: the next axes."""
    for name in ("x", "y", "z"):
        if np.allclose(t, AXES[name]):
            i = "xyz".index(name)
            e1 = np.asarray(AXES["xyz"[(i + 1) % 3]])
            e2 = np.asarray(AXES["xyz"[(i + 2) % 3]])
            return e1, e2
    helper = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, t)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(t, e1)


# ---------------------------------------------------------------------------------------
# controls
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Control:
    """One pose control.

    ``kind``: rotation | translation | scalar. ``parameterization`` (rotation only): rotvec
    (default) | swing_twist | swing | twist | quaternion. ``twist_axis``: "x" | "y" | "z" or a
    3-vector (normalized here), in the joint's local frame. ``swing_dims``: 2 (coordinates in
    the plane normal to the twist axis) or 3 (the full swing rotation vector).
    ``scale``: multiplier applied to features and distances (1 / the control's unit radius).
    """

    name: str
    kind: str = "rotation"
    parameterization: str = DEFAULT_PARAMETERIZATION
    twist_axis: str | tuple[float, float, float] = "x"
    swing_dims: int = 2
    scale: float = 1.0
    axis: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in KIND_INPUT_DIMS:
            raise InputError(
                f"control {self.name!r}: unknown kind {self.kind!r}; "
                f"choose one of {', '.join(KIND_INPUT_DIMS)}"
            )
        if self.kind == "rotation" and self.parameterization not in PARAMETERIZATION_DIMS:
            raise InputError(
                f"control {self.name!r}: unknown parameterization {self.parameterization!r}; "
                f"choose one of {', '.join(PARAMETERIZATION_DIMS)}"
            )
        if self.swing_dims not in (2, 3):
            raise InputError(f"control {self.name!r}: swing_dims must be 2 or 3")
        scale = float(self.scale)
        if not np.isfinite(scale) or scale <= 0.0:
            raise InputError(f"control {self.name!r}: scale must be positive, got {self.scale!r}")
        if isinstance(self.twist_axis, str):
            if self.twist_axis not in AXES:
                raise InputError(
                    f"control {self.name!r}: twist_axis must be x, y, z or a 3-vector, "
                    f"got {self.twist_axis!r}"
                )
            axis = np.asarray(AXES[self.twist_axis], dtype=np.float64)
        else:
            axis = np.asarray(self.twist_axis, dtype=np.float64)
            norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
            if not np.isfinite(norm) or norm < 1e-9:
                raise InputError(
                    f"control {self.name!r}: twist_axis vector must be 3 finite numbers, "
                    f"not all zero; got {self.twist_axis!r}"
                )
            axis = axis / norm
        object.__setattr__(self, "axis", axis)

    @property
    def dims(self) -> int:
        """Number of feature columns."""
        if self.kind == "rotation":
            return PARAMETERIZATION_DIMS[self.parameterization](self.swing_dims)
        return KIND_INPUT_DIMS[self.kind]

    # -- rotation decomposition ---------------------------------------------------------

    def _swing_twist(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(swing rotation vectors (P, 3), twist angles (P,)) of unit quaternions (P, 4)."""
        q = canonical(q)
        t = self.axis
        vt = q[:, :3] @ t
        w = q[:, 3]
        norm = np.hypot(vt, w)
        degenerate = norm < SMALL  # 180 deg swing: twist undefined, take identity
        safe = np.where(degenerate, 1.0, norm)
        twist_q = np.concatenate(
            [
                np.where(degenerate, 0.0, vt / safe)[:, None] * t,
                np.where(degenerate, 1.0, w / safe)[:, None],
            ],
            axis=1,
        )
        tau = np.where(degenerate, 0.0, 2.0 * np.arctan2(vt, w))
        # tau is in [-pi, pi] because w >= 0 on the canonical hemisphere; map -pi to pi.
        tau = np.where(tau <= -np.pi, np.pi, tau)
        conj = twist_q * np.array([-1.0, -1.0, -1.0, 1.0])
        swing = quat_log(quat_multiply(q, conj))
        return swing, tau

    def _swing_features(self, swing: np.ndarray) -> np.ndarray:
        if self.swing_dims == 3:
            return swing
        e1, e2 = _perpendicular_basis(self.axis)
        return np.stack([swing @ e1, swing @ e2], axis=1)

    def _swing_vector(self, feats: np.ndarray) -> np.ndarray:
        """Swing rotation vectors (..., 3) from (unscaled) swing features (..., 2|3)."""
        if self.swing_dims == 3:
            return feats
        e1, e2 = _perpendicular_basis(self.axis)
        return feats[..., 0:1] * e1 + feats[..., 1:2] * e2

    # -- features and distances ---------------------------------------------------------

    def features(self, values: np.ndarray) -> np.ndarray:
        """Scaled features (P, dims) of validated values (P, input dims)."""
        if self.kind != "rotation":
            return values * self.scale
        p = self.parameterization
        if p == "rotvec":
            f = quat_log(values)
        elif p == "quaternion":
            f = 2.0 * canonical(values)
        else:
            swing, tau = self._swing_twist(values)
            if p == "twist":
                f = tau[:, None]
            elif p == "swing":
                f = self._swing_features(swing)
            else:
                f = np.concatenate([self._swing_features(swing), tau[:, None]], axis=1)
        return f * self.scale

    def rest_features(self) -> np.ndarray:
        """Features (dims,) of the rest pose (identity rotation, zero offset)."""
        if self.kind != "rotation":
            return np.zeros(self.dims)
        return self.features(np.array([[0.0, 0.0, 0.0, 1.0]]))[0]

    def sq_distances(self, fa: np.ndarray, fb: np.ndarray) -> np.ndarray:
        """Squared distances (P, Q) between scaled features fa (P, dims) and fb (Q, dims)."""
        s = self.scale
        if self.kind != "rotation":
            diff = fa[:, None, :] - fb[None, :, :]
            return np.sum(diff * diff, axis=-1)
        p = self.parameterization
        if p == "quaternion":
            minus = np.sum((fa[:, None, :] - fb[None, :, :]) ** 2, axis=-1)
            plus = np.sum((fa[:, None, :] + fb[None, :, :]) ** 2, axis=-1)
            return np.minimum(minus, plus)
        a, b = fa / s, fb / s
        if p == "rotvec":
            d = geodesic_angle(quat_exp(a)[:, None, :], quat_exp(b)[None, :, :])
            return (s * d) ** 2
        total = np.zeros((fa.shape[0], fb.shape[0]))
        if p in ("swing", "swing_twist"):
            n = self.swing_dims
            ua = rotate_by_rotvec(self._swing_vector(a[:, :n]), self.axis)
            ub = rotate_by_rotvec(self._swing_vector(b[:, :n]), self.axis)
            total += angle_between(ua[:, None, :], ub[None, :, :]) ** 2
        if p in ("twist", "swing_twist"):
            total += wrap_abs(a[:, None, -1] - b[None, :, -1]) ** 2
        return total * (s * s)


# ---------------------------------------------------------------------------------------
# pose space
# ---------------------------------------------------------------------------------------


class PoseSpace:
    """The pose space spanned by an ordered list of controls.

    ``features(values)`` maps poses to the (P, D) feature matrix, control c occupying
    columns ``slices[c]``; ``control_sq_distances(fa, fb)`` gives the per-control squared
    distances (P, Q, C) (WPSD weights them by skin weights); ``distance_matrix(fa, fb)`` is
    sqrt of their sum (P, Q). Distances are in scaled feature units (radians times scale for
    rotations). Everything is computed from features, so a solver that keeps the example
    features can evaluate new poses without the original quaternions.
    """

    def __init__(self, controls: Sequence[Control]) -> None:
        controls = tuple(controls)
        if not controls:
            raise InputError("a pose space needs at least one control")
        names = [c.name for c in controls]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"duplicate control names: {', '.join(map(repr, dupes))}")
        self.controls: tuple[Control, ...] = controls
        self.slices: tuple[slice, ...] = tuple(self._slices())
        self.n_features: int = sum(c.dims for c in controls)
        # the rotvec controls, computed together (pose_batch), and the others one by one
        self._batch = RotvecGroup.of(controls, self.slices)
        self._rotations = [i for i, c in enumerate(controls) if c.kind == "rotation"]

    @classmethod
    def euclidean(cls, ndim: int, name: str = "x") -> PoseSpace:
        """A space of ``ndim`` scalar controls named ``name0..``: plain Euclidean features."""
        return cls([Control(f"{name}{i}", kind="scalar") for i in range(ndim)])

    def _slices(self) -> list[slice]:
        out, start = [], 0
        for c in self.controls:
            out.append(slice(start, start + c.dims))
            start += c.dims
        return out

    @property
    def n_controls(self) -> int:
        return len(self.controls)

    @property
    def control_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.controls)

    def _validate(self, values: Sequence[ArrayLike] | Mapping[str, ArrayLike]) -> list[np.ndarray]:
        if isinstance(values, Mapping):
            missing = [c.name for c in self.controls if c.name not in values]
            extra = sorted(set(values) - set(self.control_names))
            if missing or extra:
                raise InputError(
                    f"pose values: missing controls {missing}, unknown controls {extra}"
                )
            values = [values[c.name] for c in self.controls]
        values = list(values)
        if len(values) != self.n_controls:
            raise InputError(
                f"pose values: expected {self.n_controls} controls "
                f"({', '.join(self.control_names)}), got {len(values)}"
            )
        widths = [KIND_INPUT_DIMS[c.kind] for c in self.controls]
        fast = validated_together(widths, self._rotations, values, QUATERNION_NORM_TOLERANCE)
        if fast is not None:  # else the per-control pass names the first bad control
            return fast
        out: list[np.ndarray] = []
        count: int | None = None
        for c, v in zip(self.controls, values, strict=True):
            a = np.asarray(v, dtype=np.float64)
            width = KIND_INPUT_DIMS[c.kind]
            if width == 1 and a.ndim == 1:
                a = a[:, None]
            if a.ndim != 2 or a.shape[1] != width:
                raise InputError(
                    f"control {c.name!r} ({c.kind}): expected values of shape (P, {width}), "
                    f"got {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise InputError(f"control {c.name!r}: values must be finite")
            if count is None:
                count = a.shape[0]
            elif a.shape[0] != count:
                raise InputError(
                    f"control {c.name!r}: {a.shape[0]} poses, other controls have {count}"
                )
            if c.kind == "rotation":
                norm = np.linalg.norm(a, axis=1)
                bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE)
                if bad.size:
                    raise InputError(
                        f"control {c.name!r}: quaternion of pose {int(bad[0])} has norm "
                        f"{norm[bad[0]]:.6g} (expected unit quaternions x, y, z, w)"
                    )
                a = a / norm[:, None]
            out.append(a)
        return out

    def features(self, values: Sequence[ArrayLike] | Mapping[str, ArrayLike]) -> np.ndarray:
        """Feature matrix (P, D) of P poses.

        ``values``: one array per control (in control order, or a mapping by name):
        rotation (P, 4) unit quaternions (x, y, z, w) relative to rest; translation (P, 3);
        scalar (P,) or (P, 1).
        """
        vals = self._validate(values)
        out = np.empty((vals[0].shape[0], self.n_features))
        for i in self._batch.features(vals, out):  # the rest, one control at a time
            out[:, self.slices[i]] = self.controls[i].features(vals[i])
        return out

    def rest_features(self) -> np.ndarray:
        """Features (D,) of the rest pose."""
        return np.concatenate([c.rest_features() for c in self.controls])

    def check_features(self, f: ArrayLike, what: str = "features") -> np.ndarray:
        """``f`` as a float (P, D) array with this space's D, or :class:`InputError`."""
        a = np.asarray(f, dtype=np.float64)
        if a.ndim == 1 and a.shape[0] == self.n_features:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] != self.n_features:
            raise InputError(
                f"{what}: expected shape (P, {self.n_features}) for controls "
                f"{', '.join(self.control_names)}, got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise InputError(f"{what}: features must be finite")
        return a

    def control_sq_distances(self, fa: ArrayLike, fb: ArrayLike) -> np.ndarray:
        """Per-control squared distances (P, Q, C) between features fa (P, D), fb (Q, D)."""
        a = self.check_features(fa)
        b = self.check_features(fb)
        out = np.empty((a.shape[0], b.shape[0], self.n_controls))
        for i in self._batch.sq_distances(a, b, out):  # the rest, one control at a time
            sl = self.slices[i]
            out[:, :, i] = self.controls[i].sq_distances(a[:, sl], b[:, sl])
        return out

    def sq_distance_matrix(self, fa: ArrayLike, fb: ArrayLike) -> np.ndarray:
        """Squared pose distances (P, Q): the sum over controls."""
        a = self.check_features(fa)
        b = self.check_features(fb)
        sums = self._batch.sq_sums(a, b)  # all controls rotvec: kept sums (pose_batch)
        return self.control_sq_distances(a, b).sum(axis=-1) if sums is None else sums

    def distance_matrix(self, fa: ArrayLike, fb: ArrayLike) -> np.ndarray:
        """Pose distances (P, Q) = sqrt(sum_c d_c^2), scaled feature units."""
        return np.sqrt(self.sq_distance_matrix(fa, fb))

    def describe(self) -> list[dict[str, object]]:
        """Plain-data description of the controls (for metadata and live evaluators)."""
        return [
            {
                "name": c.name,
                "kind": c.kind,
                "parameterization": c.parameterization if c.kind == "rotation" else None,
                "twist_axis": c.axis.tolist() if c.kind == "rotation" else None,
                "swing_dims": c.swing_dims,
                "scale": float(c.scale),
                "columns": [sl.start, sl.stop],
            }
            for c, sl in zip(self.controls, self.slices, strict=True)
        ]
