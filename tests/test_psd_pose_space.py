"""Pose features and distances: wrap-free near 180 degrees, sign invariance, slices."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.errors import InputError
from psdbake.psd.pose_space import Control, PoseSpace

PARAMS = ["rotvec", "swing_twist", "swing", "twist", "quaternion"]


def _about(axis: str, degrees: list[float]) -> np.ndarray:
    vec = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis]
    return Rotation.from_rotvec(np.radians(degrees)[:, None] * np.array(vec)).as_quat()


@pytest.mark.parametrize("param", PARAMS)
@pytest.mark.parametrize("swing_dims", [2, 3])
def test_179_and_minus_179_are_close(param: str, swing_dims: int) -> None:
    # about the twist axis every parameterization that sees twist must give ~2 degrees;
    # about a perpendicular axis every one that sees swing must.
    for rot_axis in ("x", "z"):
        space = PoseSpace(
            [Control("j", parameterization=param, twist_axis="x", swing_dims=swing_dims)]
        )
        f = space.features([_about(rot_axis, [179.0, -179.0])])
        d = np.degrees(space.distance_matrix(f, f)[0, 1])
        sees = {
            "rotvec": True,
            "quaternion": True,
            "swing_twist": True,
            "swing": rot_axis != "x",
            "twist": rot_axis == "x",
        }[param]
        if sees:
            assert d == pytest.approx(2.0, abs=1e-3)
        else:
            assert d == pytest.approx(0.0, abs=1e-9)


def test_rotvec_distance_is_geodesic_angle() -> None:
    rots = Rotation.random(30, random_state=3)
    space = PoseSpace([Control("j")])
    f = space.features([rots.as_quat()])
    d = space.distance_matrix(f, f)
    ref = np.array([[(a.inv() * b).magnitude() for b in rots] for a in rots])
    np.testing.assert_allclose(d, ref, atol=1e-12)
    # from rest the distance is |rotvec|
    rest = space.rest_features()[None]
    np.testing.assert_allclose(space.distance_matrix(rest, f)[0], rots.magnitude(), atol=1e-12)


def test_swing_twist_split() -> None:
    space = PoseSpace([Control("j", parameterization="swing_twist", twist_axis="y")])
    twist = Rotation.from_rotvec([0, 0.7, 0])
    swing = Rotation.from_rotvec([0.4, 0, -0.3])
    f = space.features([(swing * twist).as_quat()[None]])
    np.testing.assert_allclose(f[0], [-0.3, 0.4, 0.7], atol=1e-12)  # e1 = z, e2 = x for y
    assert space.slices == (slice(0, 3),)


def test_twist_axis_vector_and_scale() -> None:
    space = PoseSpace(
        [
            Control("a", parameterization="twist", twist_axis=(0, 0, 2.0), scale=2.0),
            Control("t", kind="translation", scale=0.01),
            Control("s", kind="scalar"),
        ]
    )
    q = _about("z", [10.0, 30.0])
    f = space.features([q, [[100.0, 0, 0], [0, 0, 0]], [0.5, 0.25]])
    assert f.shape == (2, 5)
    assert [s.stop - s.start for s in space.slices] == [1, 3, 1]
    d2 = space.control_sq_distances(f, f)
    assert d2.shape == (2, 2, 3)
    np.testing.assert_allclose(np.sqrt(d2[0, 1]), [2 * np.radians(20), 1.0, 0.25], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_quaternion_distance_sign_invariant(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = Rotation.random(6, random_state=seed).as_quat()
    flip = np.where(rng.random(6) < 0.5, -1.0, 1.0)[:, None]
    for param in PARAMS:
        space = PoseSpace([Control("j", parameterization=param, twist_axis="z")])
        a = space.features([q])
        b = space.features([q * flip])
        np.testing.assert_allclose(
            space.distance_matrix(a, a), space.distance_matrix(b, a), atol=1e-12
        )
    space = PoseSpace([Control("j", parameterization="quaternion")])
    a = space.features([q])
    theta = np.array(
        [[(Rotation.from_quat(x).inv() * Rotation.from_quat(y)).magnitude() for y in q] for x in q]
    )
    np.testing.assert_allclose(space.distance_matrix(a, a), 4 * np.sin(theta / 4), atol=1e-12)


def test_bad_inputs() -> None:
    with pytest.raises(InputError, match="unknown parameterization"):
        Control("j", parameterization="euler")
    with pytest.raises(InputError, match="scale"):
        Control("j", scale=0)
    space = PoseSpace([Control("j")])
    with pytest.raises(InputError, match="norm"):
        space.features([[[0, 0, 0, 2.0]]])
    with pytest.raises(InputError, match=r"\(P, 4\)"):
        space.features([[[0, 0, 1.0]]])
    with pytest.raises(InputError, match="duplicate control"):
        PoseSpace([Control("j"), Control("j")])
