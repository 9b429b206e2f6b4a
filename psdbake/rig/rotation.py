"""Rotation syntax shared by ``psdbake pose --joint NAME=ROTATION`` and the bake spec.

Text forms (``parse_rotation``), angles in degrees, whitespace around numbers allowed::

    euler:X,Y,Z[:ORDER]     Euler angles; ORDER is a permutation of XYZ (default XYZ)
    quat:x,y,z,w            a quaternion in glTF order (scalar last)
    axis:x,y,z,ANGLE        ANGLE degrees about the axis (x, y, z), right-handed
    identity                no rotation

Forms measured on the rig, for a joint only (``--joint``, a spec pose's ``joints``), always
turning the joint from its *rest* rotation (``=`` and ``+=`` mean the same for them)::

    bend:DEG                DEG degrees about the joint's main axis in the clips: the axis
                            ``psdbake inspect`` prints ("bends about local (...)"), signed
                            so that the clip bends positively (psdbake.rig.bones)
    world_axis:X,Y,Z,DEG    DEG degrees about the world-space axis (X, Y, Z) at bind, i.e.
                            about the local axis ``R^T (X, Y, Z)`` with ``R`` the rotation
                            of the joint's world matrix at rest

They are parsed here (:class:`RigForm`) and turned into a rotation by
:func:`psdbake.rig.bones.resolve_joint_rotation`, which knows the rig.

Mapping forms (``rotation_from_mapping``, for the YAML spec), exactly one of::

    {euler_deg: [x, y, z], order: XYZ}       (order optional, default XYZ)
    {quaternion: [x, y, z, w]}
    {axis: [x, y, z], angle_deg: a}

**Euler convention.** ORDER names the axes in the order they are *applied*, each about the
parent's fixed axes (extrinsic rotations; the Blender and Maya convention): ``euler:a,b,c:XYZ``
rotates by ``a`` about X first, then by ``b`` about Y, then by ``c`` about Z, so its matrix
is ``Rz(c) @ Ry(b) @ Rx(a)``. The three numbers are always the X, Y and Z angles whatever
ORDER is (``euler:10,20,30:ZYX`` applies 30 about Z, then 20 about Y, then 10 about X).
ORDER is case-insensitive. In scipy terms this is ``Rotation.from_euler(order.lower(),
[angles in ORDER's order], degrees=True)`` (lower case = extrinsic).

**Quaternions** must be unit: a norm within 1e-3 of 1 is normalized silently (rounded input
such as ``quat:0,0,0.7071,0.7071``); anything else is an error, as is the zero quaternion.
``q`` and ``-q`` are the same rotation; quaternions returned here have ``w >= 0``.

**Absolute and rest-relative.** ``pose --joint NAME=ROT`` (and a bare rotation in the spec)
*replaces* the joint's local rotation (rest or clip), as a glTF node's ``rotation`` does.
``pose --joint NAME+=ROT`` (spec: ``NAME: {relative: ROT}``) composes ROT onto the joint's
*rest* rotation: ``q_local = q_rest * q_rot``, i.e. ROT turns the joint about its own rest
axes (the axes ``inspect`` prints the bone axis in). That is also what a rotation control
measures (``q_rest^-1 * q_local``), so a relative example's pose-space value is ROT itself.

Every malformed input raises :class:`~psdbake.errors.InputError` naming what was given and
listing the allowed forms.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from psdbake.errors import InputError
from psdbake.rig.rotation_forms import JOINT_FORMS, TEXT_FORMS

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

DEFAULT_ORDER = "XYZ"
#: How far a quaternion's norm may be from 1 and still be normalized silently.
UNIT_TOLERANCE = 1e-3
MAPPING_FORMS = (
    "{euler_deg: [x, y, z], order: XYZ}, {quaternion: [x, y, z, w]} or "
    "{axis: [x, y, z], angle_deg: a}"
)
_AXES = "XYZ"


def _scipy_rotation() -> type[Rotation]:
    """scipy's Rotation class, imported on first use (scipy.spatial is slow to import,
    and ``psdbake --version`` / ``inspect`` need no rotations)."""
    from scipy.spatial.transform import Rotation

    return Rotation


def euler_rotation(angles_deg: Sequence[float | str], order: str = DEFAULT_ORDER) -> Rotation:
    """Rotation from X, Y, Z angles in degrees applied in ``order`` about fixed axes."""
    order = _check_order(order)
    angles = _numbers(angles_deg, 3, "euler angles")
    by_axis = dict(zip(_AXES, angles, strict=True))
    return _scipy_rotation().from_euler(order.lower(), [by_axis[a] for a in order], degrees=True)


def quaternion_rotation(quat: Sequence[float | str]) -> Rotation:
    """Rotation from an (x, y, z, w) quaternion, normalized if its norm is within
    :data:`UNIT_TOLERANCE` of 1."""
    return _scipy_rotation().from_quat(normalize_quaternion(quat))


def axis_angle_rotation(axis: Sequence[float | str], angle_deg: float | str) -> Rotation:
    """Rotation of ``angle_deg`` degrees about ``axis`` (any non-zero length)."""
    a = np.asarray(_numbers(axis, 3, "axis"))
    norm = float(np.linalg.norm(a))
    if norm == 0.0:
        raise InputError("rotation axis is zero; give a direction such as 0,0,1")
    (angle,) = _numbers([angle_deg], 1, "angle")
    return _scipy_rotation().from_rotvec(a / norm * math.radians(angle))


def normalize_quaternion(
    quat: Sequence[float | str], tolerance: float = UNIT_TOLERANCE
) -> np.ndarray:
    """Unit (x, y, z, w) quaternion with ``w >= 0``; error when the norm is off by more
    than ``tolerance``."""
    q = np.asarray(_numbers(quat, 4, "quaternion (x, y, z, w)"))
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > tolerance:
        raise InputError(
            f"quaternion {_fmt(q)} is not unit (norm {norm:.6g}); give x, y, z, w with "
            f"norm 1 (within {tolerance:g})"
        )
    q = q / norm
    return -q if q[3] < 0 else q


def euler_intrinsic(angles_deg: Sequence[float], order: str = DEFAULT_ORDER) -> Rotation:
    """The *other* common reading of the same Euler angles: ``order`` applied about the
    rotating (intrinsic) axes, ``Rotation.from_euler(order.upper(), ...)``; what a sculpt
    posed by a tool with that convention used (see :mod:`psdbake.bake.sculpts.checks`)."""
    order = _check_order(order)
    by_axis = dict(zip(_AXES, _numbers(angles_deg, 3, "euler angles"), strict=True))
    return _scipy_rotation().from_euler(order, [by_axis[a] for a in order], degrees=True)


def euler_form(value: str | Mapping[str, Any]) -> tuple[list[float], str] | None:
    """(X, Y, Z angles in degrees, ORDER) when ``value`` is an Euler form, else None."""
    if isinstance(value, str):
        kind, _, rest = value.strip().partition(":")
        if kind.strip().lower() != "euler":
            return None
        numbers, osep, order = rest.partition(":")
        return _numbers(_split(numbers), 3, "euler angles"), (
            order.strip().upper() if osep else DEFAULT_ORDER
        )
    if isinstance(value, Mapping) and value.get("euler_deg") is not None:
        return _numbers(value["euler_deg"], 3, "euler angles"), str(
            value.get("order", DEFAULT_ORDER)
        ).upper()
    return None


@dataclass(frozen=True)
class RigForm:
    """``bend:DEG`` (``axis`` None: the joint's measured main axis) or
    ``world_axis:X,Y,Z,DEG`` (``axis`` the world-space axis, unit)."""

    kind: str  # "bend" | "world_axis"
    angle_deg: float
    axis: tuple[float, float, float] | None = None


def parse_rig_form(text: str) -> RigForm | None:
    """:class:`RigForm` when ``text`` is ``bend:...`` or ``world_axis:...``, else None."""
    kind, sep, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if not sep or kind not in ("bend", "world_axis"):
        return None
    try:
        if kind == "bend":
            (angle,) = _numbers(_split(rest), 1, "bend:DEG angle")
            return RigForm("bend", angle)
        values = _numbers(_split(rest), 4, "world_axis:X,Y,Z,DEG")
        axis = np.asarray(values[:3])
        norm = float(np.linalg.norm(axis))
        if norm == 0.0:
            raise InputError("world_axis: the axis is zero; give a direction such as 1,0,0")
        x, y, z = (float(v) for v in axis / norm)
        return RigForm("world_axis", values[3], (x, y, z))
    except InputError as error:
        raise InputError(f"rotation {text!r}: {error.message}; use {JOINT_FORMS}") from error


def parse_rotation(text: str) -> Rotation:
    """Rotation from one of the text forms in the module docstring."""
    raw = text.strip()
    kind, sep, rest = raw.partition(":")
    kind = kind.strip().lower()
    if parse_rig_form(raw) is not None:
        raise InputError(
            f"rotation {text!r} is measured on the rig, so it is for a joint only "
            f"(pose --joint NAME+={raw}, or a spec pose's joints)"
        )
    if kind == "identity" and not sep:
        return _scipy_rotation().identity()
    if not sep or kind not in ("euler", "quat", "axis"):
        raise InputError(f"rotation {text!r} is not understood; use {TEXT_FORMS}")
    try:
        if kind == "euler":
            numbers, osep, order = rest.partition(":")
            return euler_rotation(_split(numbers), order.strip() if osep else DEFAULT_ORDER)
        values = _split(rest)
        if kind == "quat":
            return quaternion_rotation(values)
        if len(values) != 4:
            raise InputError(f"axis: expected 4 numbers x,y,z,DEG, got {len(values)}")
        return axis_angle_rotation(values[:3], values[3])
    except InputError as error:
        raise InputError(f"rotation {text!r}: {error.message}; use {TEXT_FORMS}") from error


def rotation_from_mapping(value: Mapping[str, Any]) -> Rotation:
    """Rotation from one of the spec's mapping forms (see the module docstring)."""
    if not isinstance(value, Mapping):
        raise InputError(f"rotation {value!r} is not a mapping; use {MAPPING_FORMS}")
    keys = set(value)
    forms = {
        "euler_deg": ({"euler_deg"}, {"order"}),
        "quaternion": ({"quaternion"}, set()),
        "axis": ({"axis", "angle_deg"}, set()),
    }
    chosen = [name for name in forms if name in keys]
    if len(chosen) != 1:
        raise InputError(f"rotation {dict(value)!r} needs exactly one of {MAPPING_FORMS}")
    required, optional = forms[chosen[0]]
    missing, extra = required - keys, keys - required - optional
    if missing or extra:
        problems = [f"missing {sorted(missing)}"] * bool(missing)
        problems += [f"unknown {sorted(extra)}"] * bool(extra)
        raise InputError(f"rotation {dict(value)!r}: {', '.join(problems)}; use {MAPPING_FORMS}")
    try:
        if chosen[0] == "euler_deg":
            order = value.get("order", DEFAULT_ORDER)
            if not isinstance(order, str):
                raise InputError(f"order {order!r} is not text such as XYZ")
            return euler_rotation(_sequence(value["euler_deg"]), order)
        if chosen[0] == "quaternion":
            return quaternion_rotation(_sequence(value["quaternion"]))
        return axis_angle_rotation(_sequence(value["axis"]), value["angle_deg"])
    except InputError as error:
        raise InputError(f"rotation {dict(value)!r}: {error.message}") from error


def to_rotation(value: str | Mapping[str, Any] | Rotation) -> Rotation:
    """Any accepted form (text, mapping, or already a ``Rotation``) -> ``Rotation``."""
    if isinstance(value, _scipy_rotation()):
        return value
    if isinstance(value, str):
        return parse_rotation(value)
    return rotation_from_mapping(value)


def as_quat(rotation: Rotation) -> np.ndarray:
    """(x, y, z, w) float64 quaternion(s) with ``w >= 0`` (glTF order); (4,) or (N, 4)."""
    q = np.asarray(rotation.as_quat(), dtype=np.float64)
    return np.where(q[..., 3:] < 0, -q, q)


@dataclass(frozen=True)
class JointRotation:
    """A rotation given for a joint: absolute (replaces the local rotation) or ``relative``
    (composed onto the rest rotation); ``text`` is how it was written, when it was text."""

    rotation: Rotation
    relative: bool = False
    text: str | None = None
    #: (X, Y, Z degrees, ORDER) when given as Euler angles (for the convention check)
    euler: tuple[list[float], str] | None = None
    #: a form measured on the rig (``bend:``, ``world_axis:``); ``resolved`` once measured
    rig: RigForm | None = None
    resolved: bool = True

    @classmethod
    def of_rig_form(cls, form: RigForm, text: str) -> JointRotation:
        """A rig form, not yet measured (its ``rotation`` is set by ``resolve``)."""
        return cls(_scipy_rotation().identity(), True, text, None, form, False)

    def local(self, rest: Sequence[float] | np.ndarray) -> np.ndarray:
        """The joint's local (x, y, z, w) quaternion given its rest quaternion."""
        if not self.resolved:
            raise InputError(f"rotation {self.text!r} was not measured on the rig")
        if not self.relative:
            return as_quat(self.rotation)
        return as_quat(
            _scipy_rotation().from_quat(np.asarray(rest, dtype=np.float64)) * self.rotation
        )

    def spec_text(self) -> str:
        """The spec's YAML value for this rotation (``"euler:..."`` or ``{relative: ...}``)."""
        text = self.text if self.text is not None else format_rotation(self.rotation)
        return f'{{relative: "{text}"}}' if self.relative else f'"{text}"'


def parse_joint_override(text: str) -> tuple[str, JointRotation]:
    """``NAME=ROT`` (absolute) or ``NAME+=ROT`` (rest-relative), the ``pose --joint``
    argument -> (name, rotation). The name is everything before the first ``=`` (less a
    trailing ``+``); names may contain ``:``."""
    name, sep, rotation = text.partition("=")
    relative = name.endswith("+")
    name = name.removesuffix("+").strip()
    if not sep or not name:
        raise InputError(
            f"--joint {text!r} is not NAME=ROT (absolute) or NAME+=ROT (onto the rest "
            f"rotation); ROT is one of {JOINT_FORMS}"
        )
    try:
        form = parse_rig_form(rotation)
        if form is not None:
            return name, JointRotation.of_rig_form(form, rotation.strip())
        rot = parse_rotation(rotation)
        return name, JointRotation(rot, relative, rotation.strip(), euler_form(rotation))
    except InputError as error:
        raise InputError(f"--joint {name}: {error.message}") from error


def parse_joint_rotation(text: str) -> tuple[str, Rotation]:
    """``NAME=ROTATION`` -> (name, rotation); see :func:`parse_joint_override` for ``+=``."""
    name, joint = parse_joint_override(text)
    if joint.relative:
        raise InputError(f"--joint {text!r}: a relative rotation needs the rest rotation")
    return name, joint.rotation


def format_rotation(rotation: Rotation, digits: int = 6) -> str:
    """The ``quat:x,y,z,w`` text form of ``rotation`` (parseable by :func:`parse_rotation`)."""
    return "quat:" + ",".join(f"{v:.{digits}g}" for v in as_quat(rotation))


# ----------------------------------------------------------------------------- helpers
def _check_order(order: str) -> str:
    upper = order.upper()
    if sorted(upper) != list(_AXES):
        raise InputError(f"Euler order {order!r} is not a permutation of XYZ (e.g. XYZ, ZYX)")
    return upper


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",")]


def _sequence(value: Any) -> Sequence[Any]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise InputError(f"{value!r} is not a list of numbers")
    return value


def _numbers(values: Sequence[Any], count: int, what: str) -> list[float]:
    """``count`` finite floats from numbers or numeric strings."""
    if len(values) != count:
        raise InputError(f"{what}: expected {count} numbers, got {len(values)}")
    out = []
    for v in values:
        try:
            if isinstance(v, bool):
                raise ValueError
            f = float(v)
        except (TypeError, ValueError):
            raise InputError(f"{what}: {v!r} is not a number") from None
        if not math.isfinite(f):
            raise InputError(f"{what}: {v!r} is not finite")
        out.append(f)
    return out


def _fmt(q: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:g}" for v in q) + ")"
