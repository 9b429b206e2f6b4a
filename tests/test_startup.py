"""Startup stays light (issue 11) and the light code gives what the heavy code gave.

``psdbake --version`` and ``--help`` import no numpy; ``psdbake inspect`` imports no scipy,
no spec models, no solver core, no pydantic (typer 0.29 would import it to coerce every
argument: the reason for the pin in pyproject.toml); ``inspect --json`` no rich either.
Timing is not asserted here: ``python -m bench.startup`` measures it.

The numpy replacements of scipy on the inspect path (rest matrices, rest Euler angles) are
held to scipy: the same bits for the matrices (the bake uses them too), and within
1e-12 degrees, the same after inspect's rounding, for the angles.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import sample_files, sample_params
from hypothesis import example, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from psdbake.gltf.document import load
from psdbake.rig.bones import joint_frames
from psdbake.rig.rotation_math import euler_xyz_deg, matrix_quaternion, quaternion_matrices
from psdbake.rig.skeleton import compose_trs, read_skeleton, read_skin

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"

# What the console script does (``from psdbake.cli import main; main()``), then the
# names of the modules the run left in sys.modules, as JSON on stderr.
PROBE = (
    "import json, sys\n"
    "from psdbake.cli import main\n"
    "sys.argv = ['psdbake', *sys.argv[1:]]\n"
    "try:\n    main()\nexcept SystemExit:\n    pass\n"
    "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
)
NEVER = {"scipy", "yaml", "pygltflib", "matplotlib"}
BAKE_STACK = {
    "psdbake.bake.spec.model",
    "psdbake.bake.pipeline",
    "psdbake.bake.write.metadata",
    "psdbake.psd",
}


def _loaded(*args: str) -> set[str]:
    """Top-level packages and psdbake modules a ``psdbake ARGS`` run imported."""
    run = subprocess.run(
        [sys.executable, "-c", PROBE, *args], capture_output=True, text=True, check=True
    )
    names = json.loads(run.stderr.strip().splitlines()[-1])
    return {n.split(".")[0] for n in names} | {n for n in names if n.startswith("psdbake.")}


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--version"], ["--help"], ["inspect", "--help"]])
def test_version_and_help_import_no_numpy(args: list[str]) -> None:
    loaded = _loaded(*args)
    heavy = loaded & (NEVER | {"numpy", "pydantic"} | BAKE_STACK)
    assert not heavy, (args, sorted(heavy))
    if args == ["--version"]:
        assert "rich" not in loaded  # typer draws --help with rich; --version needs none


@pytest.mark.slow
@pytest.mark.parametrize("as_json", [False, True], ids=["tables", "json"])
def test_inspect_imports_no_scipy_nor_the_bake(as_json: bool, tmp_path: Path) -> None:
    from psdbake.bake.pipeline import bake_file

    baked = tmp_path / "baked.glb"  # a psdbake block: inspect reads its headline
    bake_file(ELBOW, ROOT / "fixtures" / "elbow" / "elbow.psd.yaml", baked)
    for path in (ELBOW, baked):
        loaded = _loaded("inspect", *(["--json"] if as_json else []), str(path))
        heavy = loaded & (NEVER | BAKE_STACK | {"pydantic"} | ({"rich"} if as_json else set()))
        assert not heavy, (path.name, sorted(heavy))
        assert {"numpy", "psdbake.app.inspect", "psdbake.rig.bones"} <= loaded  # it ran


unit = st.floats(-1.0, 1.0, allow_nan=False, width=64)


@given(st.lists(st.tuples(unit, unit, unit, unit), min_size=1, max_size=40))
@example([(0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.7071068, 0.7071068), (1.0, 0.0, 0.0, 0.0)])
@example([(0.0, 0.0, 0.0, -2.0), (1e-3, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5)])
def test_quaternion_matrices_are_scipys_bits(quats: list[tuple[float, ...]]) -> None:
    q = np.array(quats)
    q = q[np.linalg.norm(q, axis=1) > 1e-150]  # scipy rejects zero (and underflowing) norms
    if len(q):
        assert np.array_equal(quaternion_matrices(q), Rotation.from_quat(q).as_matrix())


def test_quaternion_matrices_reject_zero_and_keep_shape() -> None:
    with pytest.raises(ValueError, match="zero norm"):
        quaternion_matrices(np.zeros((2, 4)))
    q = Rotation.random(12, random_state=3).as_quat().reshape(3, 4, 4)
    assert np.array_equal(
        quaternion_matrices(q), Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(3, 4, 3, 3)
    )
    t = np.arange(36.0).reshape(3, 4, 3)
    m = compose_trs(t, q, np.full((3, 4, 3), 2.0))
    assert np.array_equal(m[..., :3, :3], quaternion_matrices(q) * 2.0)
    assert np.array_equal(m[..., :3, 3], t) and np.all(m[..., 3, :] == [0, 0, 0, 1])


@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.0, 1e-13, 1e-9, 1e-7, 1e-4]),
)
@example(0, 0.0)
def test_matrix_quaternion_is_scipys_bits(seed: int, noise: float) -> None:
    """Rotation blocks as a glTF node ``matrix`` holds them: exact, or off by the rounding of
    a few printed digits (the SVD path), including the 180-degree turns and the identity
    (ties in Shepperd's choice)."""
    rng = np.random.default_rng(seed)
    blocks = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
    blocks += list(Rotation.random(8, random_state=seed).as_matrix())
    for block in blocks:
        m = block + noise * rng.normal(size=(3, 3))
        assert np.array_equal(matrix_quaternion(m), Rotation.from_matrix(m).as_quat())


def _scipy_euler(quat: tuple[float, ...]) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns at gimbal lock; the values are what count
        return Rotation.from_quat(np.asarray(quat)).as_euler("xyz", degrees=True)


GIMBAL = [
    tuple(Rotation.from_euler("xyz", e, degrees=True).as_quat())
    for e in ([0, 90, 0], [0, -90, 0], [10, 90, 20], [30, -90, 5], [180, 0, 0], [0, 0, 180])
]


@given(st.tuples(unit, unit, unit, unit).filter(lambda q: np.linalg.norm(q) > 1e-3))
@example((0.0, 0.0, 0.0, -1.0))
@example((1.0, 0.0, 0.0, 0.0))
@example((0.0, 1.0, 0.0, 0.0))
@example((0.0, 0.0, 1.0, 0.0))
@example(GIMBAL[0])
@example(GIMBAL[1])
@example(GIMBAL[2])
@example(GIMBAL[3])
@example(GIMBAL[4])
@example(GIMBAL[5])
def test_euler_matches_scipy(quat: tuple[float, float, float, float]) -> None:
    got = np.array(euler_xyz_deg(quat))
    ref = _scipy_euler(quat)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.array_equal(np.round(got, 3) + 0.0, np.round(ref, 3) + 0.0)  # what inspect shows


@pytest.mark.parametrize(
    "path", [pytest.param(ELBOW, id=ELBOW.name), *sample_params(sample_files())]
)
def test_joint_frames_are_what_scipy_gave(path: Path) -> None:
    """inspect's joint lines: every skin's rest rotations, Euler angles and bone axes as the
    scipy code computed them (rest matrices from scipy's Rotation, as_euler)."""
    doc = load(path)
    skeleton = read_skeleton(doc)
    joints = sorted(
        {int(j) for i in range(len(doc.json.get("skins", []))) for j in read_skin(doc, i).joints}
    )
    if not joints:
        pytest.skip("no skin")
    frames = joint_frames(skeleton, joints)
    for j in joints:
        quat = np.asarray(skeleton.rest_rotation[j], dtype=np.float64)
        euler = tuple(float(round(v, 3)) + 0.0 for v in _scipy_euler(tuple(quat)))
        assert frames[j].rest_euler_deg == euler, skeleton.names[j]


@pytest.mark.slow
@pytest.mark.parametrize(("given", "seen"), [(None, "1"), ("2", "2")])
def test_the_command_runs_one_blas_thread_unless_told(given: str | None, seen: str) -> None:
    """``psdbake`` sets OPENBLAS_NUM_THREADS=1 before numpy loads (OpenBLAS's worker thread
    costs a short command more than its work); a value the user set is kept."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    probe = PROBE.replace(
        "json.dumps(sorted(sys.modules))", "json.dumps(os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    run = subprocess.run(
        [sys.executable, "-c", "import os\n" + probe, "--version"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    assert json.loads(run.stderr.strip().splitlines()[-1]) == seen
