"""psdbake.rig.rotation: text and mapping forms, conventions checked on known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.errors import InputError
from psdbake.rig.rotation import (
    as_quat,
    euler_rotation,
    format_rotation,
    normalize_quaternion,
    parse_joint_rotation,
    parse_rotation,
    rotation_from_mapping,
    to_rotation,
)

X, Y, Z = np.eye(3)
S = np.sqrt(0.5)


def rx(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_single_axis_known_answers() -> None:
    np.testing.assert_allclose(parse_rotation("euler:90,0,0").apply(Y), Z, atol=1e-12)
    np.testing.assert_allclose(parse_rotation("euler:0,90,0").apply(Z), X, atol=1e-12)
    np.testing.assert_allclose(parse_rotation("euler:0,0,90").apply(X), Y, atol=1e-12)
    np.testing.assert_allclose(as_quat(parse_rotation("euler:0,0,90")), [0, 0, S, S], atol=1e-12)


def test_xyz_order_applies_x_first_about_fixed_axes() -> None:
    # X 90 takes +Y to +Z, then Y 90 (fixed axis) takes +Z to +X.
    r = parse_rotation("euler:90,90,0:XYZ")
    np.testing.assert_allclose(r.apply(Y), X, atol=1e-12)
    np.testing.assert_allclose(r.as_matrix(), rz(0) @ ry(90) @ rx(90), atol=1e-12)
    # default order is XYZ
    np.testing.assert_allclose(parse_rotation("euler:90,90,0").as_matrix(), r.as_matrix())


@pytest.mark.parametrize(
    "order, matrix",
    [
        ("XYZ", lambda a, b, c: rz(c) @ ry(b) @ rx(a)),
        ("XZY", lambda a, b, c: ry(b) @ rz(c) @ rx(a)),
        ("YXZ", lambda a, b, c: rz(c) @ rx(a) @ ry(b)),
        ("YZX", lambda a, b, c: rx(a) @ rz(c) @ ry(b)),
        ("ZXY", lambda a, b, c: ry(b) @ rx(a) @ rz(c)),
        ("ZYX", lambda a, b, c: rx(a) @ ry(b) @ rz(c)),
    ],
)
def test_every_order_is_extrinsic_with_xyz_angles(order: str, matrix) -> None:
    a, b, c = 10.0, -35.0, 70.0
    expected = matrix(a, b, c)
    np.testing.assert_allclose(
        parse_rotation(f"euler:{a},{b},{c}:{order}").as_matrix(), expected, atol=1e-12
    )
    np.testing.assert_allclose(
        parse_rotation(f"euler:{a},{b},{c}:{order.lower()}").as_matrix(), expected, atol=1e-12
    )
    mapping = rotation_from_mapping({"euler_deg": [a, b, c], "order": order})
    np.testing.assert_allclose(mapping.as_matrix(), expected, atol=1e-12)
    # Blender/scipy: extrinsic lowercase sequence with angles in sequence order
    angles = dict(zip("XYZ", (a, b, c), strict=True))
    scipy_r = Rotation.from_euler(order.lower(), [angles[k] for k in order], degrees=True)
    np.testing.assert_allclose(scipy_r.as_matrix(), expected, atol=1e-12)


def test_quat_and_axis_forms() -> None:
    q = as_quat(parse_rotation("quat:0,0,0.7071,0.7071"))  # rounded: normalized silently
    np.testing.assert_allclose(q, [0, 0, S, S], atol=1e-12)
    np.testing.assert_allclose(
        as_quat(parse_rotation("quat: 0, 0, -0.7071067811865476, -0.7071067811865476")),
        [0, 0, S, S],
        atol=1e-12,
    )  # w >= 0
    r = parse_rotation("axis:0,0,2,90")
    np.testing.assert_allclose(r.apply(X), Y, atol=1e-12)
    assert parse_rotation("identity").magnitude() == 0
    m = rotation_from_mapping({"quaternion": [0, 0, S, S]})
    np.testing.assert_allclose(m.as_matrix(), rz(90), atol=1e-12)
    m = rotation_from_mapping({"axis": [1, 0, 0], "angle_deg": -30})
    np.testing.assert_allclose(m.as_matrix(), rx(-30), atol=1e-12)


def test_joint_assignment() -> None:
    name, r = parse_joint_rotation("lowerarm=euler:0,0,90")
    assert name == "lowerarm"
    np.testing.assert_allclose(r.as_matrix(), rz(90), atol=1e-12)
    name, _ = parse_joint_rotation("mixamorig:LeftArm=quat:0,0,0,1")
    assert name == "mixamorig:LeftArm"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "euler",
        "euler:1,2",
        "euler:1,2,3,4",
        "euler:a,b,c",
        "euler:1,2,3:XXY",
        "euler:1,2,3:XY",
        "euler:nan,0,0",
        "quat:0,0,0,0",
        "quat:0,0,0,2",
        "quat:1,2,3",
        "axis:0,0,0,90",
        "axis:1,0,0",
        "rotvec:1,2,3",
        "90,0,0",
        "identity:1",
    ],
)
def test_bad_text_is_an_input_error_naming_the_forms(text: str) -> None:
    with pytest.raises(InputError) as info:
        parse_rotation(text)
    assert "euler:X,Y,Z" in str(info.value) and "quat:x,y,z,w" in str(info.value)


@pytest.mark.parametrize(
    "value",
    [
        {},
        {"euler_deg": [1, 2, 3], "quaternion": [0, 0, 0, 1]},
        {"euler_deg": [1, 2]},
        {"euler_deg": "1,2,3"},
        {"euler_deg": [1, 2, 3], "order": "XYX"},
        {"euler_deg": [1, 2, 3], "oder": "XYZ"},
        {"quaternion": [0, 0, 0, 3]},
        {"axis": [0, 0, 1]},
        {"euler_deg": [True, 0, 0]},
        [1, 2, 3],
    ],
)
def test_bad_mapping_is_an_input_error(value) -> None:
    with pytest.raises(InputError):
        rotation_from_mapping(value)


def test_bad_joint_assignment() -> None:
    for text in ("lowerarm", "=euler:0,0,0", "lowerarm=euler:0,0"):
        with pytest.raises(InputError, match="--joint|rotation"):
            parse_joint_rotation(text)


def test_normalize_tolerance() -> None:
    np.testing.assert_allclose(normalize_quaternion([0, 0, 0, 1.0009]), [0, 0, 0, 1])
    with pytest.raises(InputError, match="not unit"):
        normalize_quaternion([0, 0, 0, 1.002])


@given(
    st.lists(st.floats(-179, 179), min_size=3, max_size=3),
    st.sampled_from(["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]),
)
def test_format_round_trips(angles: list[float], order: str) -> None:
    r = euler_rotation(angles, order)
    back = to_rotation(format_rotation(r, digits=17))
    np.testing.assert_allclose(back.as_matrix(), r.as_matrix(), atol=1e-12)
    assert to_rotation(r) is r
