"""The bake spec: a versioned YAML file, validated into typed models.

The field names below are a public contract (users' spec files and build scripts depend on
them); the format carries its version in ``psdbake: 1``. ``psdbake schema`` prints the JSON
Schema generated from these models, so the schema and the code cannot drift.

Example (every field, with its default where it has one)::

    psdbake: 1
    mesh: Arm                     # mesh name or index; all its primitives are baked together
    solver:
      method: psd                 # psd | wpsd
      kernel: wendland            # see psdbake.psd.kernels.KERNELS (why: docs/defaults.md)
      sigma: auto                 # auto = mean pairwise distance of the example poses
      regularization: 1.0e-8      # ridge lambda added to the kernel matrix diagonal
      polynomial: null            # null = the kernel's minimum degree; or 0 / 1
      normalize: null             # none | always | above_one; null = none (psd), above_one (wpsd)
      clamp: false                # clamp driver weights to [0, 1]
      rest_example: true          # add the rest pose as an example with a zero corrective
    controls:                     # or the string "all": every joint of the skin, rotvec
      - joint: upperarm           # node name or index
        rotation: rotvec          # rotvec | swing_twist | swing | twist | quaternion
        twist_axis: x             # x | y | z or a 3-vector, for swing/twist parameterizations
        scale: 1.0                # multiplies this control's features (pose-space units)
      - translation: hips         # a node's local translation (3 dims)
      - morph_weight: smile       # an existing morph target's weight (1 dim)
    examples:
      - name: flex_90
        pose: {joints: {lowerarm: {euler_deg: [0, 0, 90], order: XYZ}}}
        sculpt: sculpts/flex_90.obj
      - name: walk_12
        pose: {animation: Walk, frame: 12}
        sculpt: sculpts/walk_12.npy
      - name: fix
        pose: {joints: {lowerarm: {quaternion: [0, 0, 0.7071068, 0.7071068]}}}
        corrective: {morph_target: elbow_fix}
    output:
      animations: all             # all | [clip names or indices]
      sample_rate: 30             # driver-curve samples per second, plus every keyframe
      tolerance: auto             # model units; auto = 1e-4 x bounding-box diagonal
      target_prefix: "psd_"       # names of the morph targets psdbake adds
      sparse: auto                # auto | always | never: sparse accessors for targets
      max_targets: 64             # wpsd: upper bound on basis targets

Errors are :class:`psdbake.errors.SpecError` whose message reads
``spec.yaml:12: examples[1].pose.time: Input should be a valid number``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from psdbake.errors import SpecError
from psdbake.psd.kernels import DEFAULT_KERNEL

SPEC_VERSION = 1
Ref = str | int  # a name, or an index into the glTF array
Rotation = Literal["rotvec", "swing_twist", "swing", "twist", "quaternion"]
Normalize = Literal["none", "always", "above_one"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SolverSpec(_Model):
    method: Literal["psd", "wpsd"] = "psd"
    kernel: str = DEFAULT_KERNEL
    sigma: Literal["auto"] | Annotated[float, Field(gt=0)] = "auto"
    regularization: Annotated[float, Field(ge=0)] = 1.0e-8
    polynomial: Literal[0, 1] | None = None
    normalize: Normalize | None = None
    clamp: bool = False
    rest_example: bool = True

    @field_validator("kernel")
    @classmethod
    def _known_kernel(cls, value: str) -> str:
        from psdbake.psd.kernels import KERNELS

        if value not in KERNELS:
            raise ValueError(f"unknown kernel {value!r}; allowed: {', '.join(KERNELS)}")
        return value

    def normalize_mode(self) -> Normalize:
        """The normalization in effect: the explicit one, else none (psd) / above_one (wpsd,
        see :data:`psdbake.psd.wpsd.DEFAULT_NORMALIZE`)."""
        if self.normalize is not None:
            return self.normalize
        return "above_one" if self.method == "wpsd" else "none"


TwistAxis = Literal["x", "y", "z"] | Annotated[list[float], Field(min_length=3, max_length=3)]


class ControlSpec(_Model):
    """One axis group of the pose space: exactly one of joint, translation, morph_weight."""

    joint: Ref | None = None
    translation: Ref | None = None
    morph_weight: Ref | None = None
    rotation: Rotation = "rotvec"
    twist_axis: TwistAxis = "x"
    scale: Annotated[float, Field(gt=0)] = 1.0

    @model_validator(mode="after")
    def _exactly_one(self) -> ControlSpec:
        refs = ("joint", "translation", "morph_weight")
        given = [k for k in refs if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "a control needs exactly one of 'joint', 'translation', 'morph_weight'"
                + (f" (got {', '.join(given)})" if given else "")
            )
        return self

    @property
    def kind(self) -> Literal["rotation", "translation", "scalar"]:
        if self.joint is not None:
            return "rotation"
        return "translation" if self.translation is not None else "scalar"

    @property
    def ref(self) -> Ref:
        for value in (self.joint, self.translation, self.morph_weight):
            if value is not None:
                return value
        raise AssertionError("validated to have one reference")


class JointRotationSpec(_Model):
    """A joint's local rotation (it replaces the rest or clip rotation), one of:
    ``euler_deg`` [x, y, z] with ``order`` (axes in the order applied, about the parent's
    fixed axes: XYZ = X first; see :mod:`psdbake.rig.rotation`), a glTF ``quaternion``
    [x, y, z, w], or ``axis`` [x, y, z] with ``angle_deg``."""

    euler_deg: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    order: str = "XYZ"
    quaternion: Annotated[list[float], Field(min_length=4, max_length=4)] | None = None
    axis: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    angle_deg: float | None = None

    @model_validator(mode="after")
    def _one_form(self) -> JointRotationSpec:
        forms = [self.euler_deg, self.quaternion, self.axis]
        if sum(f is not None for f in forms) != 1:
            raise ValueError(
                "give exactly one of 'euler_deg' (with 'order'), 'quaternion', "
                "or 'axis' (with 'angle_deg')"
            )
        if (self.axis is None) != (self.angle_deg is None):
            raise ValueError("'axis' and 'angle_deg' go together")
        if self.euler_deg is not None:
            order = self.order.upper()
            if sorted(order) != ["X", "Y", "Z"]:
                raise ValueError(f"order must be a permutation of XYZ, got {self.order!r}")
        return self


class PoseSpec(_Model):
    """A pose: a clip at a time or frame, then joint rotations and morph weights over it.

    Unlisted joints stay at rest (or at the clip's value when ``animation`` is given).
    """

    animation: Ref | None = None
    time: float | None = None
    frame: Annotated[int, Field(ge=0)] | None = None
    fps: Annotated[float, Field(gt=0)] = 30.0
    joints: dict[Ref, JointRotationSpec] = Field(default_factory=dict)
    translations: dict[Ref, Annotated[list[float], Field(min_length=3, max_length=3)]] = Field(
        default_factory=dict
    )
    morph_weights: dict[Ref, float] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _clip_time(self) -> PoseSpec:
        if self.animation is None:
            if self.time is not None or self.frame is not None:
                raise ValueError("'time' and 'frame' need 'animation'")
        elif (self.time is None) == (self.frame is None):
            raise ValueError("with 'animation', give exactly one of 'time' or 'frame'")
        return self

    def clip_time(self) -> float | None:
        """Seconds into the clip: ``time``, or ``frame / fps``."""
        if self.animation is None:
            return None
        return float(self.time) if self.time is not None else self.frame / self.fps


class CorrectiveSpec(_Model):
    morph_target: Ref


class ExampleSpec(_Model):
    name: Annotated[str, Field(min_length=1)]
    pose: PoseSpec
    sculpt: str | None = None
    corrective: CorrectiveSpec | None = None

    @model_validator(mode="after")
    def _one_source(self) -> ExampleSpec:
        if (self.sculpt is None) == (self.corrective is None):
            raise ValueError("give exactly one of 'sculpt' (a posed mesh file) or 'corrective'")
        return self


class OutputSpec(_Model):
    animations: Literal["all"] | list[Ref] = "all"
    sample_rate: Annotated[float, Field(gt=0, le=1000)] = 30.0
    tolerance: Literal["auto"] | Annotated[float, Field(gt=0)] = "auto"
    target_prefix: str = "psd_"
    sparse: Literal["auto", "always", "never"] = "auto"
    max_targets: Annotated[int, Field(ge=1, le=1024)] = 64
    compression: Literal["none", "meshopt"] = "none"


class Spec(_Model):
    """A whole bake spec (format version 1)."""

    psdbake: Literal[1]
    mesh: Ref
    solver: SolverSpec = Field(default_factory=SolverSpec)
    controls: Literal["all"] | Annotated[list[ControlSpec], Field(min_length=1)] = "all"
    examples: Annotated[list[ExampleSpec], Field(min_length=1)]
    output: OutputSpec = Field(default_factory=OutputSpec)
    _path: Path = PrivateAttr(default=Path("<spec>"))
    _lines: dict[str, int] = PrivateAttr(default_factory=dict)

    @property
    def path(self) -> Path:
        """The spec file (relative paths inside it are relative to its folder)."""
        return self._path

    def error(self, where: str, message: str) -> SpecError:
        """A SpecError reading ``spec.yaml:LINE: where: message`` (line of ``where``, or of
        its closest enclosing field)."""
        field = where
        while field and field not in self._lines:
            field = field.rsplit("[", 1)[0] if field.endswith("]") else field.rpartition(".")[0]
        line = self._lines.get(field)
        return SpecError(f"{self._path}{f':{line}' if line else ''}: {where}: {message}")

    @model_validator(mode="after")
    def _unique_names(self) -> Spec:
        seen: set[str] = set()
        for example in self.examples:
            if example.name in seen:
                raise ValueError(f"example name {example.name!r} is used twice")
            seen.add(example.name)
        return self


def json_schema() -> dict[str, Any]:
    """The spec's JSON Schema (draft 2020-12), as ``psdbake schema`` prints it."""
    schema = Spec.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "psdbake spec, format 1"
    return schema


# --- loading with file:line:field errors -------------------------------------------------


def _node_lines(node: yaml.Node, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple, int]]:
    """Yield (field path, 1-based line) for every node of a composed YAML document."""
    yield path, node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            yield (*path, key.value), key.start_mark.line + 1
            yield from _node_lines(value, (*path, key.value))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            yield from _node_lines(item, (*path, i))


def _format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _clean_loc(loc: tuple[Any, ...]) -> tuple[Any, ...]:
    """Drop pydantic's union-branch labels (``list[...]``, ``literal[...]``) from a location."""
    return tuple(
        p for p in loc if not (isinstance(p, str) and ("[" in p or p in ("int", "str", "float")))
    )


def parse_spec(text: str, path: str | Path = "<spec>") -> Spec:
    """Parse and validate spec text; errors name ``path:line: field: problem``."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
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
    try:
        spec = Spec.model_validate(data)
    except ValidationError as exc:
        lines = dict(_node_lines(node)) if node is not None else {}
        # In a union (``"all" | [controls]``) the deepest error is the one about what the
        # user actually wrote, not the branch they did not mean.
        errors = exc.errors(include_url=False)
        err = max(errors, key=lambda e: len(_clean_loc(tuple(e["loc"]))))
        loc = _clean_loc(tuple(err["loc"]))
        line = next((lines[loc[:n]] for n in range(len(loc), -1, -1) if loc[:n] in lines), None)
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = f"unknown field (allowed here: {_allowed_fields(loc)})"
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        where = f"{Path(path)}:{line}" if line else str(Path(path))
        raise SpecError(f"{where}: {_format_loc(loc)}: {msg}{more}") from exc
    spec._path = Path(path)
    spec._lines = {_format_loc(loc): line for loc, line in _node_lines(node)}
    return spec


def _allowed_fields(loc: tuple[Any, ...]) -> str:
    """The field names a model accepts at ``loc`` (for 'unknown field' messages)."""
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
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read spec: {exc.strerror}", path=path) from exc
    except UnicodeDecodeError as exc:
        raise SpecError("the spec is not UTF-8 text", path=path) from exc
    return parse_spec(text, path)


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2)
