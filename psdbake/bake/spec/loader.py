"""Loading a spec file: YAML with line numbers into the :mod:`psdbake.bake.spec.model` models.

Errors are one :class:`~psdbake.errors.SpecError` line, ``spec.yaml:LINE: field: problem``
(the line of the field, or of its closest enclosing one; an unknown field is reported
before the errors it causes, with a "did you mean"). Before anything is constructed, the
composed YAML graph is checked: aliases may expand to at most :data:`MAX_YAML_NODES`
values (an alias bomb is refused in milliseconds instead of exhausting memory), a
recursive alias and a key given twice in one mapping are errors, and two examples with
one name are reported at the second one's line.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from psdbake.bake.spec.model import FORM_TAGS, SPEC_VERSION, Spec
from psdbake.errors import InputError, SpecError
from psdbake.names import did_you_mean
from psdbake.reading import read_regular

#: a spec or manifest is text a person writes: past 16 MiB it is not one (read no further)
MAX_SPEC_BYTES = 16 * 2**20

#: most YAML nodes a spec may expand to through aliases (a real spec has a few hundred; a
#: "billion laughs" alias bomb has 9^9); checked on the composed graph before expanding
MAX_YAML_NODES = 100_000


def _node_lines(node: yaml.Node, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple, int]]:
    """Yield (field path, 1-based line) for every node of a composed YAML document; a
    mapping value's path gets its key's line (a block value starts on the next line)."""
    yield path, node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            yield (*path, key.value), key.start_mark.line + 1
            for sub, line in _node_lines(value, (*path, key.value)):
                if sub != (*path, key.value):
                    yield sub, line
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            yield from _node_lines(item, (*path, i))


def _expanded_size(root: yaml.Node, path: Path) -> int:
    """Nodes the document expands to (aliases counted at every use), without expanding:
    a memoized walk of the composed graph. A recursive alias, or more than
    :data:`MAX_YAML_NODES`, is a SpecError naming the line."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise SpecError(f"{path}:{node.start_mark.line + 1}: a YAML alias refers to itself")
        active.add(key)
        children: list[yaml.Node] = []
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        total = 1 + sum(size(c) for c in children)
        active.discard(key)
        if total > MAX_YAML_NODES:
            raise SpecError(
                f"{path}:{node.start_mark.line + 1}: YAML aliases here expand to more than "
                f"{MAX_YAML_NODES:,} values (an alias bomb?); write the values out instead of "
                "nesting aliases"
            )
        sizes[key] = total
        return total

    return size(root)


def _duplicate_keys(node: yaml.Node, path: Path) -> None:
    """YAML keeps the last of two equal keys silently; a spec must not (SpecError)."""
    stack, seen_nodes = [node], set()
    while stack:
        n = stack.pop()
        if id(n) in seen_nodes:
            continue
        seen_nodes.add(id(n))
        if isinstance(n, yaml.MappingNode):
            keys: dict[Any, int] = {}
            for key, value in n.value:
                if isinstance(key, yaml.ScalarNode):
                    line = key.start_mark.line + 1
                    if key.value in keys:
                        raise SpecError(
                            f"{path}:{line}: key {key.value!r} appears twice in this mapping "
                            f"(first at line {keys[key.value]}); YAML would keep only the last"
                        )
                    keys[key.value] = line
                stack.append(value)
        elif isinstance(n, yaml.SequenceNode):
            stack.extend(n.value)


#: deepest nesting of YAML collections a spec or a manifest may have (a spec needs about 6):
#: PyYAML composes recursively, so 10,000 nested brackets would exhaust the Python stack
MAX_YAML_DEPTH = 64


def check_depth(text: str, path: Path, error: type[InputError] = SpecError) -> None:
    """Refuse YAML nested deeper than :data:`MAX_YAML_DEPTH`, from the event stream (the
    parser is iterative; only the composer recurses), naming the line."""
    try:  # libyaml's events where it is built in (~0.2 ms against ~6 ms for a spec)
        _check_depth(
            yaml.parse(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)), path, error
        )
    except yaml.YAMLError:  # PyYAML's own parser then, for its own error (as before)
        _check_depth(yaml.parse(text, Loader=yaml.SafeLoader), path, error)


def _check_depth(events: Iterator[yaml.Event], path: Path, error: type[InputError]) -> None:
    depth = 0
    for event in events:
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                line = event.start_mark.line + 1 if event.start_mark is not None else 0
                raise error(f"{path}:{line}: YAML nested deeper than {MAX_YAML_DEPTH} levels")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def safe_load(text: str, path: Path, error: type[InputError] = SpecError) -> Any:
    """``yaml.safe_load`` with the nesting bounded first (:func:`check_depth`)."""
    check_depth(text, path, error)
    try:
        return yaml.safe_load(text)
    except RecursionError:  # (bounded above; a last resort)
        raise error(f"{path}: YAML nested too deeply") from None


def _compose(text: str, path: Path) -> tuple[yaml.Node | None, Any]:
    """(composed node graph, constructed data), nesting and alias expansion bounded first."""
    check_depth(text, path)
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None, None
        _expanded_size(node, path)
        _duplicate_keys(node, path)
        return node, loader.construct_document(node)
    finally:
        loader.dispose()


def _duplicate_example_names(data: dict, lines: dict[tuple, int], path: Path) -> None:
    """Two examples with one name: the error names the second one's line."""
    examples = data.get("examples")
    if not isinstance(examples, list):
        return
    first: dict[str, int] = {}
    for i, example in enumerate(examples):
        name = example.get("name") if isinstance(example, dict) else None
        if not isinstance(name, str):
            continue
        if name in first:
            line = lines.get(("examples", i, "name"), lines.get(("examples", i)))
            raise SpecError(
                f"{path}:{line}: examples[{i}].name: example name {name!r} is already used by "
                f"examples[{first[name]}]; give each example its own name"
            )
        first[name] = i


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, str) and not re.fullmatch(r"[^\s\[\].]+", part):
            out += f"[{part!r}]"  # a key with spaces, dots or newlines stays one readable line
        elif isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "(top level)"


#: pydantic's labels for union branches in error locations: list[...], literal[...], ...
_UNION_LABEL = re.compile(r"[a-z_-]+\[.*\]")


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union-branch labels (``list[...]``, ``literal[...]``) from a location."""
    return tuple(
        p
        for p in loc
        if not (
            isinstance(p, str)
            and (_UNION_LABEL.fullmatch(p) or p in ("int", "str", "float", *FORM_TAGS))
        )
    )


def parse_spec(text: str, path: str | Path = "<spec>") -> Spec:
    """Parse and validate spec text; errors name ``path:line: field: problem``."""
    try:
        node, data = _compose(text, Path(path))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())  # one line
        raise SpecError(f"{Path(path)}{where}: not valid YAML: {problem}") from exc
    if not isinstance(data, dict):
        raise SpecError("the spec must be a YAML mapping with 'psdbake: 1' at the top", path=path)
    if "psdbake" not in data:
        raise SpecError("missing 'psdbake: 1' (the spec format version)", path=path)
    if data["psdbake"] != SPEC_VERSION:
        raise SpecError(
            f"spec format version {data['psdbake']!r} is not supported; this psdbake reads "
            f"'psdbake: {SPEC_VERSION}'",
            path=path,
        )
    lines = dict(_node_lines(node)) if node is not None else {}
    _duplicate_example_names(data, lines, Path(path))
    try:
        spec = Spec.model_validate(data)
    except ValidationError as exc:
        # In a union (``"all" | [controls]``) the deepest error is the one about what the
        # user actually wrote, not the branch they did not mean.
        errors = exc.errors(include_url=False)
        # An unknown field (a typo) explains the other errors best: it comes first.
        err = max(
            errors,
            key=lambda e: (e["type"] == "extra_forbidden", len(_clean_loc(tuple(e["loc"])))),
        )
        loc = _clean_loc(tuple(err["loc"]))
        line = next((lines[loc[:n]] for n in range(len(loc), -1, -1) if loc[:n] in lines), None)
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = f"unknown field (allowed here: {_allowed_fields(loc)})"
            if loc:
                msg += did_you_mean(str(loc[-1]), _allowed_fields(loc).replace(",", " ").split())
        elif len(loc) >= 2 and loc[-2] == "joints" and err["type"] == "string_type":
            msg = (
                'a joint rotation is text such as "euler:0,0,90", a mapping such as '
                '{euler_deg: [0, 0, 90]}, or {relative: "euler:0,0,90"} (onto the rest rotation)'
            )
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        where = f"{Path(path)}:{line}" if line else str(Path(path))
        raise SpecError(f"{where}: {_format_loc(loc)}: {msg}{more}") from exc
    spec._path = Path(path)
    spec._lines = {_format_loc(loc): line for loc, line in lines.items()}
    return spec


def _allowed_fields(loc: tuple[Any, ...]) -> str:
    """The field names a model accepts at ``loc`` (for 'unknown field' messages)."""
    if len(loc) >= 3 and loc[-3] == "joints" or len(loc) >= 4 and loc[-4] == "joints":
        return "euler_deg (with order), quaternion, axis (with angle_deg), or relative"
    model: type[BaseModel] = Spec
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            break
        inner = _model_in(field.annotation)
        if inner is None:
            break
        model = inner
    return ", ".join(model.model_fields)


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _model_in(arg)
        if found is not None:
            return found
    meta = getattr(annotation, "__origin__", None)
    return _model_in(meta) if meta is not None and meta is not annotation else None


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec file."""
    path = Path(path)
    raw = read_regular(path, "spec", error=SpecError, path=path, size=MAX_SPEC_BYTES + 1)
    if len(raw) > MAX_SPEC_BYTES:
        raise SpecError(f"the spec is over {MAX_SPEC_BYTES:,} bytes; is it a spec?", path=path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError("the spec is not UTF-8 text", path=path) from exc
    return parse_spec(text, path)
