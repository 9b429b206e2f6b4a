"""The examples stage's serial checks after issue 11 part E give the results of the code
they replaced: the hashed seam grouping equals ``np.unique(axis=0)``'s, the finiteness
fast path finds what the per-row test found, and the pose checks' sample from the
inversion pass equals the one measured from the correctives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from psdbake.bake.sculpts import seams as sculpt_seams
from psdbake.bake.sculpts.formats import _check_finite
from psdbake.errors import SculptError

ROOT = Path(__file__).resolve().parent.parent


def _rows(seed: int, n: int, signed_zero: bool, nan: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(-2, 3, (max(1, n // 3), 5)).astype(np.float64) * 0.5
    rows = base[rng.integers(0, len(base), n)]
    if signed_zero:  # -0.0 and +0.0 are equal rows for np.unique
        rows[rng.integers(0, n, max(1, n // 4))] *= -1.0
    if nan:
        rows[rng.integers(0, n), 2] = np.nan
    return rows


def _same_groups(rows: np.ndarray) -> None:
    got = sculpt_seams._group_rows(rows)
    want = sculpt_seams._group_rows_sorted(rows)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype
        assert np.array_equal(g, w)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 400),
    signed_zero=st.booleans(),
    nan=st.booleans(),
)
@example(seed=0, n=1, signed_zero=False, nan=False)
@example(seed=1, n=50, signed_zero=True, nan=True)
def test_hashed_grouping_equals_unique(seed: int, n: int, signed_zero: bool, nan: bool) -> None:
    _same_groups(_rows(seed, n, signed_zero, nan))


def test_hash_collisions_fall_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every row hashing alike (a zero multiplier) leaves the answer to the sort."""
    rows = _rows(3, 300, True, False)
    monkeypatch.setattr(sculpt_seams, "_MIX", np.uint64(0))
    assert sculpt_seams._group_rows_hashed(rows) is None
    _same_groups(rows)


def test_grouping_of_a_skinned_mesh() -> None:
    """The bake's seam rows (position, joints, weights) of the elbow fixture."""
    from psdbake.bake.spec.rigging import load_rig
    from psdbake.gltf.document import load

    rig = load_rig(load(ROOT / "fixtures" / "elbow" / "elbow.glb"), 0)
    joints, weights = rig.influences
    rows = np.column_stack([rig.mesh.positions, joints, weights])
    _same_groups(rows)
    _same_groups(rig.mesh.positions)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_finite_fast_path_finds_what_the_row_test_found(dtype, bad: float) -> None:
    positions = np.random.default_rng(0).normal(size=(1000, 3)).astype(dtype)
    _check_finite(positions, Path("s.npy"))  # finite: no error
    _check_finite(positions[:0], Path("s.npy"))  # empty: no error
    positions[[17, 400], [1, 2]] = bad
    with pytest.raises(SculptError, match=r"2 vertices are NaN or infinite \(first: vertex 17\)"):
        _check_finite(positions, Path("s.npy"))


@pytest.mark.parametrize("rig_name", ["elbow", "shoulder"])
def test_pose_sample_from_the_inversion_pass(rig_name: str) -> None:
    """``resolve_examples(moves=)`` fills what ``largest_move`` measures, so the pose
    checks sample the same vertices and warn alike."""
    from psdbake.bake.examples import pose_checks
    from psdbake.bake.examples.correctives import resolve_examples
    from psdbake.bake.pipeline import check_file

    folder = ROOT / "fixtures" / rig_name
    prep = check_file(folder / f"{rig_name}.glb", folder / f"{rig_name}.psd.yaml")
    moves = np.full(prep.rig.mesh.vertex_count, np.nan)
    examples = resolve_examples(prep.rig, prep.spec, prep.tolerance, moves)
    sculpted = [e for e in examples if e.sculpt is not None]
    assert sculpted
    assert np.array_equal(moves, pose_checks.largest_move(len(moves), sculpted))
    assert pose_checks.pose_warnings(
        prep.rig, prep.spec, examples, prep.tolerance, moves
    ) == pose_checks.pose_warnings(prep.rig, prep.spec, examples, prep.tolerance)


@pytest.fixture(scope="module")
def chain_case(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A two-primitive chain (50 seam pairs where the primitives meet), 4 examples."""
    from fixtures.chain import ChainCase, write_case

    return write_case(
        tmp_path_factory.mktemp("chain"), ChainCase(vertices=2000, primitives=2, examples=4)
    )


@pytest.mark.parametrize("threads", ["1", "2", "3"])
def test_examples_read_on_threads_keep_the_serial_errors_and_notes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chain_case: dict[str, Path], threads: str
) -> None:
    """The sculpts are read on worker threads: the notes come in spec order and the error
    is the first broken example's in spec order, on any thread count."""
    import shutil

    from psdbake.bake.pipeline import check_file
    from psdbake.errors import PsdbakeError

    monkeypatch.setenv("PSDBAKE_THREADS", threads)
    folder = tmp_path / "chain"
    shutil.copytree(chain_case["glb"].parent, folder)
    glb, spec = folder / "chain.glb", folder / "psd.yaml"
    rows, local = sculpt_seams._seam_rows(check_file(glb, spec).rig)
    one = rows[np.unique(local, return_index=True)[1]]  # one vertex of each seam group
    for name in ("ex_03", "ex_01"):  # seams moved apart: a note each, in spec order
        s = np.load(folder / "sculpts" / f"{name}.npy")
        s[one, 1] += 0.01
        np.save(folder / "sculpts" / f"{name}.npy", s)
    notes = [n for n in check_file(glb, spec).warnings if "seam vertices" in n]
    assert [n.split("'")[1] for n in notes] == ["ex_01", "ex_03"]
    # a wrong vertex count in ex_02, NaN in ex_01 and ex_03: ex_01 is named
    np.save(folder / "sculpts" / "ex_02.npy", np.zeros((5, 3), np.float32))
    for name in ("ex_01", "ex_03"):
        s = np.load(folder / "sculpts" / f"{name}.npy")
        s[7] = np.nan
        np.save(folder / "sculpts" / f"{name}.npy", s)
    with pytest.raises(PsdbakeError, match=r"ex_01\.npy.*NaN"):
        check_file(glb, spec)


def test_the_seam_caches_take_concurrent_misses() -> None:
    """The examples stage reads sculpts on worker threads, which all miss the per-mesh
    caches at once (diagonal, seam rows, welded positions) while dead entries of an earlier
    mesh wait to be swept: no error, and one value per mesh and kind. (Before the cache
    had a lock this raised KeyError or "dictionary changed size" within a few trials.)"""
    import gc
    import sys
    import threading

    class Mesh:
        pass

    class Rig:
        def __init__(self) -> None:
            self.mesh = Mesh()

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    errors: list[BaseException] = []
    values: list[tuple] = []
    try:
        for _ in range(200):
            dead = [Rig() for _ in range(20)]
            for r in dead:
                sculpt_seams._cached(r, "diagonal", lambda: (np.zeros(1), np.zeros(0)))
            del dead, r
            # the rigs hold no cycles, so they died at the del; a young-generation pass
            # catches anything else (a full gc.collect() rescans the whole suite's heap,
            # 200 times: 36 s of the suite)
            gc.collect(0)
            rig = Rig()
            start = threading.Barrier(4)

            def one(kind: str, rig: Rig = rig, start: threading.Barrier = start) -> None:
                start.wait()
                try:
                    values.append((kind, sculpt_seams._cached(rig, kind, lambda: (np.zeros(1),))))
                except Exception as error:  # the test's subject: any error at all
                    errors.append(error)

            kinds = ("diagonal", "seam_rows", "positions", "diagonal")
            threads = [threading.Thread(target=one, args=(k,)) for k in kinds]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            assert not errors, errors[:3]
            same = [v for k, v in values[-4:] if k == "diagonal"]
            assert same[0] is same[1]  # both threads got the one cached value
    finally:
        sys.setswitchinterval(interval)
