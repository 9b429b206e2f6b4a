"""The live test vectors' random poses (psdbake.bake.write.live._random_inputs), whose
rotations are computed for all controls at once, hold the bits of the per-control
arithmetic they replaced (the reference below), on mixed rotation / translation / scalar
controls, near an example and anywhere; and a vector's weights are
DriverEvaluator.weights's bits."""

from __future__ import annotations

import numpy as np
import pytest

from psdbake.bake.write import live
from psdbake.rig.rotation_math import (
    scipy_from_rotvec,
    scipy_inverse,
    scipy_normalized,
    scipy_product,
)


def per_control(controls, examples, rng, near):  # the arithmetic before the batching
    base = examples[int(rng.integers(len(examples)))] if near and examples else None
    out = []
    for i, c in enumerate(controls):
        column = [e[i] for e in examples]
        if c["kind"] == "rotation":
            rest = scipy_normalized(np.asarray(c["rest_rotation"], dtype=np.float64))
            if base is not None:
                turn = scipy_from_rotvec(rng.normal(0.0, live.NEAR_SD, 3))
                rel = scipy_product(
                    scipy_product(scipy_inverse(rest), scipy_normalized(base[i])), turn
                )
            else:
                q = rng.normal(size=4)
                rel = scipy_normalized(q / np.linalg.norm(q))
            out.append(scipy_product(rest, rel))
            continue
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
        out.append(value)
    return out


def random_rig(seed: int) -> tuple[list[dict], list[list[np.ndarray]]]:
    rng = np.random.default_rng(seed)
    kinds = rng.choice(["rotation", "rotation", "rotation", "translation", "scalar"], 40)
    controls: list[dict] = []
    for kind in kinds:
        q = rng.normal(size=4)
        c = {"kind": str(kind), "scale": float(rng.uniform(0.5, 2.0))}
        if kind == "rotation":
            c["rest_rotation"] = (q / np.linalg.norm(q) * rng.uniform(0.9, 1.1)).tolist()
        elif kind == "translation":
            c["rest_translation"] = rng.normal(size=3).tolist()
        else:
            c["rest_value"] = float(rng.uniform(0, 1))
        controls.append(c)
    examples = []
    for _ in range(5):
        inputs = []
        for c in controls:
            if c["kind"] == "rotation":
                q = rng.normal(size=4)
                inputs.append(q / np.linalg.norm(q))
            elif c["kind"] == "translation":
                inputs.append(rng.normal(size=3))
            else:
                inputs.append(np.array([rng.uniform(0, 1)]))
        examples.append(inputs)
    return controls, examples


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("near", [True, False])
def test_random_inputs_hold_the_per_control_bits(seed: int, near: bool) -> None:
    controls, examples = random_rig(seed)
    got = live._random_inputs(controls, examples, np.random.default_rng(24), near)
    want = per_control(controls, examples, np.random.default_rng(24), near)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        assert g.tobytes() == w.tobytes()  # bit for bit, signed zeros included


def test_random_inputs_with_rotations_only_and_none() -> None:
    controls, examples = random_rig(9)
    keep = [i for i, c in enumerate(controls) if c["kind"] == "rotation"]
    rot = [controls[i] for i in keep]
    rot_examples = [[e[i] for i in keep] for e in examples]
    for near in (True, False):
        got = live._random_inputs(rot, rot_examples, np.random.default_rng(1), near)
        want = per_control(rot, rot_examples, np.random.default_rng(1), near)
        assert [g.tobytes() for g in got] == [w.tobytes() for w in want]
    others = [c for c in controls if c["kind"] != "rotation"]
    other_examples = [
        [e[i] for i, c in enumerate(controls) if c["kind"] != "rotation"] for e in examples
    ]
    got = live._random_inputs(others, other_examples, np.random.default_rng(1), True)
    want = per_control(others, other_examples, np.random.default_rng(1), True)
    assert [g.tobytes() for g in got] == [w.tobytes() for w in want]


@pytest.mark.parametrize("golden", ["elbow.psd.glb", "elbow.wpsd.glb"])
def test_vector_weights_are_the_evaluators(golden: str) -> None:
    """Each vector's cardinal and weights are DriverEvaluator.cardinal's and .weights's
    (weights from the one evaluation of the cardinal weights, c E + o)."""
    import json

    from conftest import ROOT

    from psdbake.bake.spec.rigging import load_rig
    from psdbake.bake.write.metadata import DriverEvaluator
    from psdbake.gltf.document import load

    path = ROOT / "tests/goldens" / golden
    if not path.exists():
        pytest.skip(f"no golden {golden}")
    doc = load(path)
    mesh = next(m for m in doc.json["meshes"] if "psdbake" in m.get("extras", {}))
    drivers = {k: v for k, v in mesh["extras"]["psdbake"]["drivers"].items()}
    drivers.pop("test_vectors", None)
    rig = load_rig(doc, 0)
    vectors = live.make_test_vectors(
        drivers, rig.skeleton, rig.mesh, rig.mesh_node, [("x", rig.skeleton.rest_pose())]
    )
    ev = DriverEvaluator.from_block(drivers)
    assert len(vectors) == 2 + live.RANDOM_VECTORS
    for v in vectors:
        values = ev.values_from_inputs([np.asarray(x).reshape(1, -1) for x in v["inputs"]])
        assert json.dumps(v["cardinal"]) == json.dumps(ev.cardinal(values)[0].tolist())
        assert json.dumps(v["weights"]) == json.dumps(ev.weights(values)[0].tolist())
