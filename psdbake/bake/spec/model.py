"""The bake spec: a versioned YAML file, validated into typed models.

The field names below are a public contract (users' spec files and build scripts depend on
them); the format carries its version in ``psdbake: 1``. ``psdbake schema`` prints the JSON
Schema generated from these models, so the schema and the code cannot drift.

Example (every field, with its default where it has one)::

    psdbake: 1
    mesh: Arm                     # mesh name or index; all its primitives are baked together
    solver:
      method: psd                 # psd | wpsd
      kernel: gaussian            # psd and wpsd: gaussian; psdbake.psd.kernels.KERNELS
                                  # (why: docs/defaults.md)
      sigma: auto                 # auto = mean pairwise example distance x 0.25-1 (gaussian,
                                  # by leave-one-out; others 1); wpsd: per weight row, its
                                  # mean x 1-3 (gaussian 0.5-3), by leave-one-out
      regularization: 1.0e-8      # ridge lambda added to the kernel matrix diagonal
      polynomial: null            # null = the kernel's minimum degree; or 0 / 1
      normalize: null             # none | always | above_one | bounded; null = none (psd),
                                  # wpsd: above_one (every kernel)
      falloff: auto               # auto | none | fade width (pose-space units); psd.falloff
      bound: null                 # null = true for wpsd: no vertex moves further (posed)
                                  # than its largest example corrective; psd.bound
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
      max_targets: 64             # wpsd: upper bound on targets (unit's constant included)
      weights: unit               # unit: every stored weight in [0, 1] | signed
      lost_correctives: fail      # wpsd: fail | warn when an example's corrective is lost
      strict: false               # true: any warning about the input fails (build steps)

Errors are :class:`psdbake.errors.SpecError` whose message reads
``spec.yaml:12: examples[1].pose.time: Input should be a valid number``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    field_validator,
    model_validator,
)

from psdbake.errors import InputError, SpecError
from psdbake.psd.falloff import DEFAULT_FALLOFF
from psdbake.psd.kernels import DEFAULT_KERNELS
from psdbake.rig.rotation import (
    JointRotation,
    euler_form,
    parse_rig_form,
    parse_rotation,
    rotation_from_mapping,
)
from psdbake.rig.rotation_forms import JOINT_FORMS

SPEC_VERSION = 1
Ref = str | int  # a name, or an index into the glTF array
Rotation = Literal["rotvec", "swing_twist", "swing", "twist", "quaternion"]
Normalize = Literal["none", "always", "above_one", "bounded"]
Falloff = Literal["auto", "none"] | Annotated[float, Field(gt=0)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


#: the kernels a KHR_interactivity live graph evaluates (no polynomial tail; output.live)
LIVE_GRAPH_KERNELS = ("gaussian", "wendland", "inverse_quadratic", "inverse_multiquadric")


class SolverSpec(_Model):
    method: Literal["psd", "wpsd"] = "psd"
    kernel: str = DEFAULT_KERNELS["psd"]  # wpsd: DEFAULT_KERNELS["wpsd"] (_method_kernel)
    sigma: Literal["auto"] | Annotated[float, Field(gt=0)] = "auto"
    regularization: Annotated[float, Field(ge=0)] = 1.0e-8
    polynomial: Literal[0, 1] | None = None
    normalize: Normalize | None = None
    falloff: Falloff = DEFAULT_FALLOFF
    bound: bool | None = None
    clamp: bool = False
    rest_example: bool = True

    @model_validator(mode="before")
    @classmethod
    def _method_kernel(cls, data: Any) -> Any:
        """No ``kernel`` given: the method's default (docs/defaults.md has the evidence)."""
        if isinstance(data, dict) and data.get("kernel") is None:
            method = data.get("method", "psd")
            if method in DEFAULT_KERNELS:
                data = {**data, "kernel": DEFAULT_KERNELS[method]}
        return data

    @field_validator("kernel")
    @classmethod
    def _known_kernel(cls, value: str) -> str:
        from psdbake.psd.kernels import KERNELS

        if value not in KERNELS:
            raise ValueError(f"unknown kernel {value!r}; allowed: {', '.join(KERNELS)}")
        return value

    def normalize_mode(self) -> Normalize:
        """The normalization in effect: the explicit one, else none (psd) and above_one
        (wpsd, every kernel). ``bounded`` is no default since issue 26: it gives up
        exactness at the examples (Gaussian WPSD held-out 0.82x LBS on Fox against 0.062x
        with above_one); the posed bound (``solver.bound``, on for wpsd) keeps every vertex
        within its largest example corrective instead (docs/defaults.md)."""
        if self.normalize is not None:
            return self.normalize
        return "none" if self.method == "psd" else "above_one"

    @model_validator(mode="after")
    def _bound_needs_wpsd(self) -> SolverSpec:
        if self.bound and self.method == "psd":
            raise ValueError(
                "bound: true needs method: wpsd (PSD's targets share one weight per example "
                "across all vertices, so a per-vertex bound cannot be baked into them)"
            )
        return self

    def bound_mode(self) -> bool:
        """Whether the posed-space bound of :mod:`psdbake.psd.bound` applies: the explicit
        value, else on for wpsd (docs/defaults.md: it holds the bound at 1.05 on every rig
        and costs nothing between the examples) and off for psd (not expressible)."""
        return self.method == "wpsd" if self.bound is None else self.bound

    def wpsd_options(self) -> dict[str, Any]:
        """The keyword arguments of :func:`psdbake.psd.wpsd.build` this solver section
        means. ``sigma: auto`` is None: WPSD takes a multiple (chosen by leave-one-out in
        the bake, :mod:`psdbake.psd.wpsd.loo`) of each weight row's own mean pairwise
        distance in its weighted metric (a global sigma leaves vertices bound to one
        control near-singular)."""
        return {
            "kernel": self.kernel,
            "sigma": None if self.sigma == "auto" else float(self.sigma),
            "degree": self.polynomial,
            "ridge": self.regularization,
            "include_rest": self.rest_example,
            "clamp": self.clamp,
            "normalize": self.normalize_mode(),
            "falloff": self.falloff,
        }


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


def _check_rotation_text(value: str) -> str:
    from psdbake.rig.rotation import parse_rig_form, parse_rotation

    try:
        if parse_rig_form(value) is None:  # bend:/world_axis: are measured on the rig
            parse_rotation(value)
    except InputError as exc:
        raise ValueError(exc.message) from None
    return value


RotationText = Annotated[
    str,
    AfterValidator(_check_rotation_text),
    Field(
        description=f"A rotation as text, the same forms as `pose --joint`: {JOINT_FORMS}.",
        examples=["euler:0,0,90", "axis:0,0,1,90", "bend:90", "world_axis:1,0,0,90"],
    ),
]


class RelativeRotationSpec(_Model):
    """A rotation composed onto the joint's *rest* rotation (``q_rest * q``): it turns the
    joint about its own rest axes, as ``pose --joint NAME+=ROT`` does. The form to prefer:
    a bend of 90 degrees is ``{relative: "euler:0,0,90"}`` whatever the rest rotation is."""

    relative: Annotated[
        Annotated[RotationText, Tag("<text>")] | Annotated[JointRotationSpec, Tag("<mapping>")],
        Discriminator(lambda v: "<mapping>" if isinstance(v, dict) else "<text>"),
    ] = Field(description="The rotation to compose onto the rest rotation (text or mapping).")


def _joint_form(value: Any) -> str:
    if isinstance(value, dict):
        return "<relative>" if "relative" in value else "<mapping>"
    return "<text>"


#: tags of the rotation forms (dropped from error locations)
FORM_TAGS = ("<text>", "<relative>", "<mapping>")
JointPose = Annotated[
    Annotated[RotationText, Tag("<text>")]
    | Annotated[RelativeRotationSpec, Tag("<relative>")]
    | Annotated[JointRotationSpec, Tag("<mapping>")],
    Discriminator(_joint_form),
]


def joint_rotation(value: str | JointRotationSpec | RelativeRotationSpec) -> JointRotation:
    """A validated ``pose.joints`` value -> :class:`~psdbake.rig.rotation.JointRotation`."""
    relative = isinstance(value, RelativeRotationSpec)
    inner = value.relative if isinstance(value, RelativeRotationSpec) else value
    if isinstance(inner, str):
        form = parse_rig_form(inner)
        if form is not None:  # measured later, on the rig (rig.bones)
            return JointRotation.of_rig_form(form, inner)
        return JointRotation(parse_rotation(inner), relative, inner, euler_form(inner))
    mapping = inner.model_dump(exclude_unset=True)
    return JointRotation(rotation_from_mapping(mapping), relative, None, euler_form(mapping))


class PoseSpec(_Model):
    """A pose: a clip at a time or frame, then joint rotations and morph weights over it.

    Unlisted joints stay at rest (or at the clip's value when ``animation`` is given).
    """

    animation: Ref | None = None
    time: float | None = None
    frame: Annotated[int, Field(ge=0)] | None = None
    fps: Annotated[float, Field(gt=0)] = 30.0
    joints: dict[Ref, JointPose] = Field(
        default_factory=dict,
        description="Joint rotations by node name or index: text (euler:0,0,90), a mapping "
        "({euler_deg: [0, 0, 90]}), both absolute (they replace the local rotation), or "
        "{relative: ROT}, composed onto the rest rotation (the form to prefer).",
    )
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
        if self.time is not None:
            return float(self.time)
        assert self.frame is not None  # the validator requires one of time, frame
        return self.frame / self.fps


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


#: ``output.tolerance: auto`` = this fraction of the bind-pose bounding-box diagonal
AUTO_TOLERANCE = 1e-4


class OutputSpec(_Model):
    animations: Literal["all"] | list[Ref] = "all"
    sample_rate: Annotated[float, Field(gt=0, le=1000)] = 30.0
    tolerance: Literal["auto"] | Annotated[float, Field(gt=0)] = "auto"
    target_prefix: str = "psd_"
    sparse: Literal["auto", "always", "never"] = "auto"
    max_targets: Annotated[int, Field(ge=1, le=1024)] = 64
    weights: Literal["unit", "signed"] = "unit"
    lost_correctives: Literal["fail", "warn"] = "fail"
    compression: Literal["none", "meshopt"] = "none"
    strict: bool = False
    # Field descriptions for the schema are in docs.py (psdbake.bake.spec.docs).
    encoding: Literal["morph_targets", "joints"] = "morph_targets"
    helper_joints: Literal["auto"] | Annotated[int, Field(ge=1, le=64)] = "auto"
    max_influences: Annotated[int, Field(ge=4, le=8)] = 8
    live: Literal["off", "interactivity", "gpu"] = "off"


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
    def _live_graph(self) -> Spec:
        """output.live drives targets: gpu for WPSD, the graph kernels without a tail."""
        live, tail, k = self.output.live, self.solver.polynomial, self.solver.kernel
        if live != "off" and self.output.encoding == "joints":
            raise ValueError(f"output.live: {live} drives morph targets, not joints")
        if live == "gpu" and self.solver.method != "wpsd":
            raise ValueError("output.live: gpu evaluates WPSD (solver.method: wpsd), not PSD")
        if live == "interactivity" and (k not in LIVE_GRAPH_KERNELS or tail is not None):
            raise ValueError(
                f"output.live: interactivity evaluates {', '.join(LIVE_GRAPH_KERNELS)} (no "
                f"polynomial tail); not kernel {k!r}, polynomial {tail}"
            )
        return self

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
    from psdbake.bake.spec.docs import describe_schema

    schema = describe_schema(Spec.model_json_schema())
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "psdbake spec, format 1"
    return schema


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2)
