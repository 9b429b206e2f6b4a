"""docs/drivers.schema.json describes the block every fixture bake writes.

The venv has no JSON Schema package (and the toolchain lock is not in yet), so this file
carries a validator for exactly the keywords the schema uses (the first test fails if the
schema starts using another one, so nothing is silently ignored). Every golden bake (the
fixture bakes, tests/goldens/manifest.yaml) validates; blocks broken in the ways a reader
must notice do not.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import ROOT

from psdbake.gltf.document import load

SCHEMA = json.loads((ROOT / "docs/drivers.schema.json").read_text())
KEYWORDS = {
    "$schema", "$id", "$ref", "$defs", "title", "description", "type", "const", "enum",
    "anyOf", "required", "properties", "additionalProperties", "items", "minItems",
    "maxItems", "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum", "dependentRequired",
}  # fmt: skip
GOLDENS = sorted((ROOT / "tests/goldens").glob("*.glb"))
TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
}


def _same(a: object, b: object) -> bool:
    """JSON equality (True is not 1)."""
    return type(a) is type(b) and a == b or (TYPES["number"](a) and TYPES["number"](b) and a == b)


def errors(value: Any, schema: dict, where: str = "$") -> list[str]:
    """Where ``value`` breaks ``schema`` (the keywords in KEYWORDS)."""
    if "$ref" in schema:
        target: Any = SCHEMA
        for part in schema["$ref"].removeprefix("#/").split("/"):
            target = target[part]
        return errors(value, target, where)
    out: list[str] = []
    if "type" in schema and not TYPES[schema["type"]](value):
        return [f"{where}: not {schema['type']}: {value!r:.60}"]
    if "const" in schema and not _same(value, schema["const"]):
        out.append(f"{where}: {value!r} is not {schema['const']!r}")
    if "enum" in schema and not any(_same(value, e) for e in schema["enum"]):
        out.append(f"{where}: {value!r:.60} not in {schema['enum']}")
    if "anyOf" in schema and all(errors(value, s, where) for s in schema["anyOf"]):
        out.append(f"{where}: matches none of anyOf: {value!r:.60}")
    if TYPES["number"](value):
        if "minimum" in schema and value < schema["minimum"]:
            out.append(f"{where}: {value} < {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            out.append(f"{where}: {value} > {schema['maximum']}")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            out.append(f"{where}: {value} <= {schema['exclusiveMinimum']}")
        if "exclusiveMaximum" in schema and value >= schema["exclusiveMaximum"]:
            out.append(f"{where}: {value} >= {schema['exclusiveMaximum']}")
    if isinstance(value, dict):
        out += [f"{where}: missing {k!r}" for k in schema.get("required", []) if k not in value]
        for k, needs in schema.get("dependentRequired", {}).items():
            if k in value:
                out += [f"{where}: {k!r} needs {n!r}" for n in needs if n not in value]
        props = schema.get("properties", {})
        for k, v in value.items():
            if k in props:
                out += errors(v, props[k], f"{where}.{k}")
            elif schema.get("additionalProperties") is False:
                out.append(f"{where}: unexpected {k!r}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0):
            out.append(f"{where}: fewer than {schema['minItems']} items")
        if len(value) > schema.get("maxItems", len(value)):
            out.append(f"{where}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, v in enumerate(value):
                out += errors(v, schema["items"], f"{where}[{i}]")
    return out


def _keywords(node: Any, under_properties: bool = False) -> set[str]:
    if isinstance(node, list):
        return set().union(*(_keywords(v) for v in node)) if node else set()
    if not isinstance(node, dict):
        return set()
    found = set() if under_properties else set(node)
    for k, v in node.items():
        if k in ("const", "enum"):
            continue
        # dependentRequired's keys are property names, like properties'
        found |= _keywords(v, under_properties=k in ("properties", "$defs", "dependentRequired"))
    return found


def _block(path: Path) -> dict:
    doc = load(path)
    (block,) = [
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    ]
    return block


def test_schema_uses_only_the_checked_keywords() -> None:
    assert _keywords(SCHEMA) <= KEYWORDS, _keywords(SCHEMA) - KEYWORDS


def test_goldens_are_every_fixture_bake() -> None:
    manifest = yaml.safe_load((ROOT / "tests/goldens/manifest.yaml").read_text())
    specs = {(ROOT / "tests/goldens" / job["spec"]).resolve() for job in manifest["jobs"]}
    assert specs == {p.resolve() for p in (ROOT / "fixtures").glob("*/*.yaml")}
    assert len(GOLDENS) == len(manifest["jobs"])


@pytest.mark.parametrize("path", GOLDENS, ids=[p.name for p in GOLDENS])
def test_fixture_bake_blocks_follow_the_schema(path: Path) -> None:
    block = _block(path)
    assert errors(block, SCHEMA) == []
    assert block["drivers"]["test_vectors"]  # the schema allows none; psdbake writes them


BROKEN = {
    "version 3": (lambda b: b.update(version=3), "not in [1, 2]"),
    "unknown kernel": (lambda b: b["drivers"].update(kernel="bessel"), "not in"),
    "null radius": (lambda b: b["drivers"]["falloff"]["radii"].__setitem__(0, None), "anyOf"),
    "no matrix": (lambda b: b["drivers"].pop("matrix"), "missing 'matrix'"),
    "short rest rotation": (
        lambda b: b["drivers"]["controls"][0].update(rest_rotation=[0.0, 1.0]),
        "fewer than 4",
    ),
    "vector without weights": (lambda b: b["drivers"]["test_vectors"][0].pop("weights"), "missing"),
    "string feature": (lambda b: b["drivers"]["features"][0].__setitem__(0, "x"), "not number"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_blocks_are_caught(case: str) -> None:
    block = copy.deepcopy(_block(ROOT / "tests/goldens/elbow.psd.glb"))
    mutate, message = BROKEN[case]
    mutate(block)
    found = errors(block, SCHEMA)
    assert any(message in e for e in found), found
