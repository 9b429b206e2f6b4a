"""The spec's nesting check on libyaml's parser (issue 26 item 6: ~6 ms a bake): the same
errors, word for word, as on PyYAML's own parser."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from psdbake.bake.spec import loader
from psdbake.errors import SpecError

DEEP = "psdbake: 1\nexamples:\n  - " + "[" * 70 + "1" + "]" * 70 + "\n"
BROKEN = "psdbake: 1\nexamples: [\n  - name: a\n    pose: {x: 1\n"  # an unclosed flow mapping
FINE = "psdbake: 1\nmesh: 0\nexamples:\n  - name: a\n    pose: {frame: 3}\n"


def _message(text: str) -> str:
    try:
        loader.parse_spec(text, "s.yaml")
    except SpecError as exc:
        return str(exc)
    return "no error"


@pytest.mark.parametrize("text", [DEEP, BROKEN, FINE], ids=["deep", "broken", "fine"])
def test_errors_the_same_with_and_without_libyaml(text: str, monkeypatch) -> None:
    assert yaml.__with_libyaml__, "PyYAML here is built with libyaml"
    fast = _message(text)
    monkeypatch.delattr(yaml, "CSafeLoader")
    assert _message(text) == fast
    if text is DEEP:
        assert "s.yaml:3: YAML nested deeper than 64 levels" in fast


def test_depth_line_from_libyaml_is_pyyamls() -> None:
    text = "a:\n  b:\n" + "".join(f"{'  ' * (i + 2)}k{i}:\n" for i in range(70)) + "      x: 1\n"
    lines = []
    for parser in (yaml.CSafeLoader, yaml.SafeLoader):
        with pytest.raises(SpecError) as info:
            loader._check_depth(yaml.parse(text, Loader=parser), Path("s.yaml"), SpecError)
        lines.append(str(info.value))
    assert lines[0] == lines[1] and "nested deeper" in lines[0]
