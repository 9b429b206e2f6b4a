"""The bake spec: field contract, defaults, and file:line:field error messages."""

from __future__ import annotations

import json

import pytest

from psdbake.bake.spec.loader import load_spec, parse_spec
from psdbake.bake.spec.model import Spec, json_schema
from psdbake.errors import SpecError

MINIMAL = """\
psdbake: 1
mesh: Arm
examples:
  - name: flex
    pose: {joints: {lowerarm: {euler_deg: [0, 0, 90]}}}
    sculpt: flex.obj
"""


def test_minimal_spec_takes_documented_defaults() -> None:
    spec = parse_spec(MINIMAL, "s.yaml")
    assert spec.solver.method == "psd"
    assert spec.solver.kernel == "gaussian"  # psd's default; wpsd's too (issue 26)
    assert (
        parse_spec(MINIMAL.replace("mesh: Arm", "mesh: Arm\nsolver: {method: wpsd}")).solver.kernel
        == "gaussian"
    )
    assert spec.solver.sigma == "auto"
    assert spec.solver.regularization == 1e-8
    assert spec.solver.normalize_mode() == "none"
    assert spec.solver.bound_mode() is False  # not expressible in PSD's shared weights
    assert spec.controls == "all"
    assert spec.output.sample_rate == 30
    assert spec.output.tolerance == "auto"
    assert spec.examples[0].pose.joints["lowerarm"].order == "XYZ"


def test_issue_example_fields_parse() -> None:
    text = """\
psdbake: 1
mesh: Body
solver: {method: wpsd, kernel: gaussian, sigma: auto, regularization: 1.0e-8}
controls:
  - {joint: upperarm_L, rotation: swing_twist, twist_axis: y, scale: 1.0}
  - joint: lowerarm_L
  - morph_weight: smile
examples:
  - name: arm_up
    pose: {joints: {upperarm_L: {euler_deg: [0, 0, 90], order: XYZ}}}
    sculpt: sculpts/arm_up.obj
  - name: walk_12
    pose: {animation: Walk, time: 0.5}
    sculpt: sculpts/walk_12.npy
  - name: elbow_fix
    pose: {joints: {lowerarm_L: {quaternion: [0, 0, 0.7071068, 0.7071068]}}}
    corrective: {morph_target: elbow_fix}
output: {animations: all, sample_rate: 30, tolerance: auto}
"""
    spec = parse_spec(text)
    assert spec.solver.normalize_mode() == "above_one"  # wpsd default for every kernel
    assert spec.solver.bound_mode() is True  # wpsd default: the posed bound
    assert [c.kind for c in spec.controls] == ["rotation", "rotation", "scalar"]
    assert spec.controls[0].twist_axis == "y"
    assert spec.examples[1].pose.clip_time() == 0.5
    assert spec.examples[2].corrective.morph_target == "elbow_fix"


def test_frame_is_converted_with_fps() -> None:
    spec = parse_spec(
        MINIMAL.replace(
            "{joints: {lowerarm: {euler_deg: [0, 0, 90]}}}", "{animation: Flex, frame: 12, fps: 24}"
        )
    )
    assert spec.examples[0].pose.clip_time() == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("text", "line", "field", "problem"),
    [
        (
            MINIMAL.replace("mesh: Arm", "mesh: Arm\nsolver: {method: rbf}"),
            3,
            "solver.method",
            "'psd' or 'wpsd'",
        ),
        (
            MINIMAL.replace(
                "sculpt: flex.obj", "sculpt: flex.obj\n    corrective: {morph_target: a}"
            ),
            4,
            "examples[0]",
            "exactly one of 'sculpt'",
        ),
        (
            MINIMAL.replace("euler_deg: [0, 0, 90]", "euler_deg: [0, 90]"),
            5,
            "examples[0].pose.joints.lowerarm.euler_deg",
            "at least 3",
        ),
        (
            MINIMAL + "output: {sample_rat: 30}\n",
            7,
            "output.sample_rat",
            "allowed here: animations, sample_rate",
        ),
        (
            MINIMAL.replace("mesh: Arm", "mesh: Arm\nsolver: {kernel: gauss}"),
            3,
            "solver.kernel",
            "allowed: gaussian",
        ),
        (
            MINIMAL.replace("mesh: Arm", "mesh: Arm\nsolver: {bound: true}"),
            3,
            "solver",
            "bound: true needs method: wpsd",
        ),
    ],
)
def test_errors_name_file_line_and_field(text: str, line: int, field: str, problem: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(text, "my.yaml")
    message = str(info.value)
    assert message.startswith(f"my.yaml:{line}: {field}: "), message
    assert problem in message


def test_version_is_required_and_checked() -> None:
    with pytest.raises(SpecError, match="missing 'psdbake: 1'"):
        parse_spec(MINIMAL.replace("psdbake: 1\n", ""), "a.yaml")
    with pytest.raises(SpecError, match="version 2 is not supported"):
        parse_spec(MINIMAL.replace("psdbake: 1", "psdbake: 2"), "a.yaml")


def test_yaml_syntax_error_names_line(tmp_path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("psdbake: 1\nmesh: [Arm\n")
    with pytest.raises(SpecError, match=r"bad\.yaml:\d+: not valid YAML"):
        load_spec(path)


def test_duplicate_example_names_rejected() -> None:
    text = MINIMAL + "  - name: flex\n    pose: {}\n    sculpt: b.obj\n"
    with pytest.raises(
        SpecError, match=r"<spec>:7: examples\[1\].name: example name 'flex' is already used"
    ):
        parse_spec(text)


def test_control_needs_exactly_one_reference() -> None:
    text = MINIMAL + "controls:\n  - {joint: a, morph_weight: b}\n"
    with pytest.raises(SpecError, match="exactly one of 'joint', 'translation', 'morph_weight'"):
        parse_spec(text)


def test_schema_is_json_and_names_contract_fields() -> None:
    schema = json.loads(json.dumps(json_schema()))
    assert set(schema["properties"]) == set(Spec.model_fields)
    for name in ("psdbake", "mesh", "solver", "controls", "examples", "output"):
        assert name in schema["properties"]
    assert schema["required"] == ["psdbake", "mesh", "examples"]
