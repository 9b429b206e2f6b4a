"""Fuzzing the spec loader: any text either validates or raises one SpecError line.

Three generators: raw text (anything a file may hold), YAML documents built from random
values (so the structure reaches the models), and mutations of a valid spec (one field
replaced by a random value, so validation runs deep). Never another exception type, never
a multi-line message, and every message names the spec path.
"""

from __future__ import annotations

import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from psdbake.bake.spec.loader import MAX_YAML_NODES, parse_spec
from psdbake.bake.spec.model import Spec
from psdbake.errors import SpecError

VALID = {
    "psdbake": 1,
    "mesh": "Arm",
    "solver": {"method": "psd", "kernel": "wendland", "sigma": "auto"},
    "controls": [{"joint": "lowerarm", "rotation": "swing_twist", "twist_axis": "x"}],
    "examples": [
        {
            "name": "flex",
            "pose": {"joints": {"lowerarm": {"relative": "euler:0,0,90"}}},
            "sculpt": "flex.obj",
        },
        {
            "name": "walk",
            "pose": {"animation": "Walk", "frame": 3, "joints": {"upperarm": "axis:0,0,1,30"}},
            "sculpt": "walk.npy",
        },
    ],
    "output": {"tolerance": "auto", "lost_correctives": "fail"},
}

scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(["euler:0,0,90", "quat:0,0,0,1", "identity", "relative", "auto", "all"])
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.text(max_size=8) | st.sampled_from(list(VALID)), inner, max_size=4)
    ),
    max_leaves=20,
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


PATHS = [p for p in _paths(VALID) if p]


def _replaced(path, value):
    import copy

    data = copy.deepcopy(VALID)
    node = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    return data


def _loads_or_one_line(text: str) -> None:
    try:
        spec = parse_spec(text, "fuzz.yaml")
    except SpecError as error:
        message = str(error)
        assert "\n" not in message.strip(), message
        assert message.startswith("fuzz.yaml"), message
        return
    assert isinstance(spec, Spec)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200))
@example("\x08")  # a control character: PyYAML's ReaderError is several lines
@example("psdbake: 1\nmesh: &a [*a]\n")
@example("psdbake: 1\n? [a, b]\n: c\nmesh: A\nexamples: []\n")
@example("!!python/object:os.system ls\n")
@example("psdbake: 1\nmesh: A\nexamples:\n- {name: a, pose: {joints: {j: 5}}, sculpt: x}\n")
def test_any_text(text: str) -> None:
    _loads_or_one_line(text)


@settings(max_examples=300, deadline=None)
@given(values)
@example({"[": None})  # a key that looks like part of a location
@example({"\n": None})  # a key with a newline: the location must stay on one line
def test_any_document(value) -> None:
    _loads_or_one_line(yaml.safe_dump({"psdbake": 1, "doc": value}))
    if isinstance(value, dict):
        _loads_or_one_line(yaml.safe_dump({**value, "psdbake": 1}))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(PATHS), values)
def test_valid_spec_with_one_field_replaced(path, value) -> None:
    _loads_or_one_line(yaml.safe_dump(_replaced(path, value)))


def test_valid_spec_loads() -> None:
    spec = parse_spec(yaml.safe_dump(VALID), "fuzz.yaml")
    assert spec.examples[0].pose.joints["lowerarm"].relative == "euler:0,0,90"


def test_alias_bomb_is_refused_before_expansion() -> None:
    levels = ["a0: &a0 [" + ", ".join(["x"] * 9) + "]"]
    levels += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    text = "psdbake: 1\nmesh: A\njunk:\n" + "\n".join("  " + ln for ln in levels)
    try:
        parse_spec(text, "bomb.yaml")
    except SpecError as error:
        assert f"more than {MAX_YAML_NODES:,} values" in str(error)
        assert str(error).startswith("bomb.yaml:")
    else:  # pragma: no cover
        raise AssertionError("an alias bomb was accepted")


def test_every_schema_field_has_a_description() -> None:
    """Editors with YAML schema support show these on hover (issue 12)."""
    from psdbake.bake.spec.model import json_schema

    schema = json_schema()
    models = [("Spec", schema), *schema["$defs"].items()]
    missing = [
        f"{name}.{field}"
        for name, model in models
        for field, prop in model.get("properties", {}).items()
        if not prop.get("description")
    ]
    assert missing == []
