"""Live drivers outside the bake: the block's test vectors, and driving a pose from the block.

**Test vectors** (``drivers.test_vectors`` of :mod:`psdbake.bake.metadata`): poses with the
weights the Python reference :class:`~psdbake.bake.metadata.DriverEvaluator` gives there,
written at bake time so that any runtime (runtime/js, or one written later for another
engine) can check itself against the file (``selfTest()``). Each vector is::

    {"name": str,                 # "rest", "example:<name>", "random:<i>"
     "inputs": [[...], ...],      # per control, in control order: the node's LOCAL
                                  # rotation [x, y, z, w] | local translation [x, y, z] |
                                  # [morph weight of the control's target]
     "cardinal": [N floats],      # c(x), the example weights after clamp/normalize/falloff
     "weights": [M floats]}       # w = c E + o, psdbake's target weights

Only types a Blender custom property keeps: strings, floats, lists of floats, no nulls.

Which poses: rest; up to :data:`MAX_EXAMPLE_VECTORS` of the examples (evenly spread over
their order); :data:`RANDOM_VECTORS` random poses from a generator seeded with
:data:`SEED` (the same bytes on every bake): half near an example (its relative rotation
turned by a random rotation vector of sd :data:`NEAR_SD` radians per axis, translations and
scalars moved by 10% of their example range), half anywhere (uniform random rotations,
translations and scalars over 1.5x their example range), so the vectors exercise the
kernel, the tail and the falloff far from every example.

**Driving a pose** (``psdbake pose --drive``): the block's drivers evaluated at a posed
skeleton, their weights put into the mesh node's morph weights in place of whatever the
baked channels gave, so the posed mesh shows the corrective at any pose.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.examples.correctives import Example
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.bake.write import metadata
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.errors import InputError
from psdbake.psd.solve import PSDSolver
from psdbake.rig.evaluate import morph_weights
from psdbake.rig.mesh import MeshData
from psdbake.rig.rotation_math import (
    scipy_from_rotvec,
    scipy_inverse,
    scipy_normalized,
    scipy_product,
)
from psdbake.rig.skeleton import NodePose, Skeleton

#: the test vectors' random generator seed (fixed: bakes are byte-deterministic)
SEED = 24
#: at most this many example poses get a test vector (big bakes stay small)
MAX_EXAMPLE_VECTORS = 16
#: random test poses per bake (half near an example, half anywhere)
RANDOM_VECTORS = 4
#: sd (radians, per rotation-vector axis) of the turn of a "near" random pose
NEAR_SD = 0.2


def control_inputs(
    controls: list[dict], skeleton: Skeleton, mesh: MeshData, pose: NodePose, node: int | None
) -> list[np.ndarray]:
    """Per-control local inputs (the test vectors' form) at every frame of ``pose``:
    rotation (T, 4), translation (T, 3), scalar (T,) (``node``: the mesh's node, whose
    morph weights the scalar controls read)."""
    weights = None
    out: list[np.ndarray] = []
    for c in controls:
        if c["kind"] == "rotation":
            out.append(np.asarray(pose.rotation[:, c["node"]], dtype=np.float64))
        elif c["kind"] == "translation":
            out.append(np.asarray(pose.translation[:, c["node"]], dtype=np.float64))
        else:
            if weights is None:
                weights = morph_weights(mesh, skeleton, pose, node)
            out.append(weights[:, c["target"]])
    return out


def _random_inputs(
    controls: list[dict], examples: list[list[np.ndarray]], rng: np.random.Generator, near: bool
) -> list[np.ndarray]:
    """One random pose's inputs (see the module docstring). The draws are made control by
    control in control order; the rotations' arithmetic then runs on all of them at once
    (element for element the per-control arithmetic: the same bits, one numpy call per step
    instead of one per step and control)."""
    base = examples[int(rng.integers(len(examples)))] if near and examples else None
    out: list[np.ndarray] = [np.empty(0)] * len(controls)
    rotations: list[int] = []
    draws: list[np.ndarray] = []
    for i, c in enumerate(controls):
        if c["kind"] == "rotation":
            rotations.append(i)
            if base is not None:
                draws.append(rng.normal(0.0, NEAR_SD, 3))  # a turn's rotation vector
            else:
                q = rng.normal(size=4)
                draws.append(q / np.linalg.norm(q))  # a 1-D norm, as scipy's caller had it
            continue
        column = [e[i] for e in examples]
        rest = np.asarray(
            c["rest_translation"] if c["kind"] == "translation" else [c["rest_value"]]
        )
        offsets = np.asarray(column, dtype=np.float64).reshape(len(column), -1) - rest
        span = float(np.abs(offsets).max()) if offsets.size else 0.0
        span = span if span > 0 else 1.0 / float(c["scale"])
        if base is not None:
            value = np.asarray(base[i]).reshape(-1) + rng.normal(0.0, 0.1 * span, rest.shape)
        else:
            value = rest + rng.uniform(-1.5 * span, 1.5 * span, rest.shape)
        out[i] = value
    if rotations:  # scipy's Rotation arithmetic, its bits (rotation_math), (R, 4) at once
        rests = [np.asarray(controls[i]["rest_rotation"], dtype=np.float64) for i in rotations]
        rest = scipy_normalized(np.stack(rests))
        if base is not None:
            posed = scipy_normalized(np.stack([np.asarray(base[i]) for i in rotations]))
            turn = scipy_from_rotvec(np.stack(draws))
            rel = scipy_product(scipy_product(scipy_inverse(rest), posed), turn)
        else:
            rel = scipy_normalized(np.stack(draws))
        for k, q in zip(rotations, scipy_product(rest, rel), strict=True):
            out[k] = q
    return out


def make_test_vectors(
    drivers: dict,
    skeleton: Skeleton,
    mesh: MeshData,
    node: int | None,
    example_poses: list[tuple[str, NodePose]],
) -> list[dict]:
    """The ``drivers.test_vectors`` list for a drivers block (see the module docstring)."""
    controls = drivers["controls"]
    evaluator = DriverEvaluator.from_block(drivers)
    rest_pose = skeleton.rest_pose()
    named: list[tuple[str, list[np.ndarray]]] = [
        ("rest", [v[0] for v in control_inputs(controls, skeleton, mesh, rest_pose, node)])
    ]
    examples = [
        (name, [v[0] for v in control_inputs(controls, skeleton, mesh, pose, node)])
        for name, pose in example_poses
    ]
    if len(examples) > MAX_EXAMPLE_VECTORS:
        pick = np.linspace(0, len(examples) - 1, MAX_EXAMPLE_VECTORS).round().astype(int)
        chosen = [examples[int(k)] for k in pick]
    else:
        chosen = examples
    named += [(f"example:{name}", inputs) for name, inputs in chosen]
    rng = np.random.default_rng(SEED)
    example_inputs = [inputs for _, inputs in examples]
    for k in range(RANDOM_VECTORS):
        near = k % 2 == 0
        named.append((f"random:{k}", _random_inputs(controls, example_inputs, rng, near=near)))
    out = []
    for name, inputs in named:
        flat = [np.asarray(v, dtype=np.float64).reshape(1, -1) for v in inputs]
        cardinal = evaluator.cardinal(evaluator.values_from_inputs(flat))
        # step 5 as DriverEvaluator.weights computes it (c E + o, whatever the block holds),
        # from the one evaluation of c: the same bits at half the cost
        weights = cardinal @ evaluator.target_weights
        if evaluator.target_offset is not None:
            weights = weights + evaluator.target_offset
        out.append(
            {
                "name": name,
                "inputs": [f[0].tolist() for f in flat],
                "cardinal": cardinal[0].tolist(),
                "weights": weights[0].tolist(),
            }
        )
    return out


def driver_block(
    solver: PSDSolver,
    binding: PoseSpaceBinding,
    rig: BakeRig,
    target_weights: np.ndarray,
    examples: list[Example],
    target_offset: np.ndarray | None = None,
) -> dict:
    """:func:`psdbake.bake.metadata.driver_block` with its ``test_vectors``."""
    block = metadata.driver_block(solver, binding, rig, target_weights, target_offset)
    block["test_vectors"] = make_test_vectors(
        block, rig.skeleton, rig.mesh, rig.mesh_node, [(e.name, e.pose) for e in examples]
    )
    return block


def drive_pose(
    block: dict | None, mesh: MeshData, skeleton: Skeleton, pose: NodePose, node: int | None
) -> NodePose:
    """``pose`` with the mesh node's weights of psdbake's targets replaced by the drivers'
    weights at the pose (the other targets keep the pose's weights). ``block``: the mesh's
    ``extras.psdbake`` (None or not a target bake: :class:`InputError`)."""
    if not isinstance(block, dict) or "drivers" not in block:
        raise InputError(
            f"--drive: mesh {mesh.name!r} has no psdbake drivers (extras.psdbake): "
            "bake it with psdbake first"
        )
    if block.get("encoding") == "joints":
        raise InputError(
            f"--drive: mesh {mesh.name!r} is a helper-joints bake (output.encoding: joints); "
            "--drive evaluates morph-target bakes"
        )
    if node is None:
        raise InputError(f"--drive: mesh {mesh.name!r} is used by no node")
    evaluator = DriverEvaluator.from_block(block["drivers"])
    inputs = control_inputs(block["drivers"]["controls"], skeleton, mesh, pose, node)
    live = evaluator.weights(evaluator.values_from_inputs(inputs))
    weights = morph_weights(mesh, skeleton, pose, node).copy()
    first = int(block["targets"]["first"])
    weights[:, first : first + live.shape[1]] = live
    return pose.with_weights(node, weights)
