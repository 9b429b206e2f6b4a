"""Issue 11 part F: the targets and verify stages' fast paths give the bits of the paths
they replaced (``np.array_equal`` / ``==`` on floats, not a tolerance).

- the normal-scheme detection (welded recipes only on the seams, the comparison per axis)
  against ``tests/reference_normals.py`` (every recipe over the whole mesh, row layout);
- the normal contributions in face blocks against one whole-array block;
- the accessor encoder's zero-row test and min/max one column at a time;
- the bake itself on 1, 2 and 3 threads is covered by ``tests/test_bake_memory.py``
  (streamed targets against the held reference, PSD and WPSD) and below.
"""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from psdbake.bake import pipeline
from psdbake.bake.pipeline import bake_file
from psdbake.bake.targets import area as normal_area
from psdbake.bake.targets import normals
from psdbake.bake.targets import scheme as normal_scheme
from psdbake.bake.targets import stream as targets
from psdbake.gltf import encoding
from tests import reference_normals
from tests.test_bake_normals import MESHES
from tests.test_bake_normals import reference_normals as naive_normals


def _candidates_equal(got: dict, want: dict) -> bool:
    """The same keys in the same order and the same floats (NaN equal to NaN)."""
    return list(got) == list(want) and all(
        np.array_equal(np.array(got[k]), np.array(want[k]), equal_nan=True) for k in want
    )


def _with_isolated_seam(pos: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two extra vertices at one new position (a weld group) in no face, and one extra
    copy of a face vertex in no face (its group has members in faces)."""
    extra = np.array([[5.0, 5.0, 5.0], [5.0, 5.0, 5.0], pos[faces[0, 0]]])
    return np.concatenate([pos, extra]), faces


@pytest.mark.parametrize("isolated", [False, True])
@pytest.mark.parametrize("seam", [True, False])
@pytest.mark.parametrize("mesh", MESHES)
@pytest.mark.parametrize("weighting,weld", normals.CANDIDATES)
def test_detection_gives_the_whole_mesh_candidate_errors(mesh, weighting, weld, seam, isolated):
    pos, faces = MESHES[mesh](seam=seam)
    if isolated:
        pos, faces = _with_isolated_seam(pos, faces)
    stored = naive_normals(pos, faces, weighting, weld).astype(np.float32)
    if isolated:
        stored[-3:] = [0.0, 0.0, 1.0]
    got = normal_scheme.detect_normal_scheme(pos, faces, stored)
    want = reference_normals.candidate_errors(pos, faces, stored)
    assert _candidates_equal(got.candidates, want)


@pytest.mark.parametrize("block", [1, 7, 64])
@pytest.mark.parametrize("mesh", MESHES)
def test_detection_in_vertex_blocks_gives_the_whole_mesh_errors(mesh, block, monkeypatch):
    """Seams that straddle vertex blocks, blocks with no seam vertex, and a block of one
    vertex: the same candidates as the whole-mesh reference (the bake's meshes above
    32768 vertices take this path; the fixtures here are smaller than one block)."""
    pos, faces = _with_isolated_seam(*MESHES[mesh](seam=True))
    stored = naive_normals(pos, faces, "angle", True).astype(np.float32)
    stored[-3:] = [0.0, 0.0, 1.0]
    monkeypatch.setattr(normal_scheme, "VERTEX_BLOCK", block)
    got = normal_scheme.detect_normal_scheme(pos, faces, stored)
    assert _candidates_equal(got.candidates, reference_normals.candidate_errors(pos, faces, stored))


def test_detection_on_noisy_normals_and_no_faces() -> None:
    pos, faces = MESHES["sphere"](seam=True)
    rng = np.random.default_rng(3)
    stored = naive_normals(pos, faces, "area", True) + 0.05 * rng.standard_normal(pos.shape)
    stored[::9] = 0.0  # no stored normal there
    got = normal_scheme.detect_normal_scheme(pos, faces, stored)
    assert _candidates_equal(got.candidates, reference_normals.candidate_errors(pos, faces, stored))
    none = np.zeros((0, 3), dtype=np.int64)
    flat = np.tile([0.0, 0.0, 1.0], (len(pos), 1))
    got = normal_scheme.detect_normal_scheme(pos, none, flat)
    assert _candidates_equal(got.candidates, reference_normals.candidate_errors(pos, none, flat))


@pytest.mark.parametrize("weighting", ["area", "angle", "uniform"])
def test_face_blocks_give_the_whole_array_contributions(weighting, monkeypatch) -> None:
    pos, faces = MESHES["sphere"](seam=True)  # the poles' degenerate faces included
    scheme = normals.NormalScheme(weighting, False, 0.0, 0.0, True)
    region = normals.shared_region(pos, faces, np.ones(len(pos), bool), scheme, None)
    assert region is not None
    rng = np.random.default_rng(4)
    moved = [b + rng.normal(0, 0.01, len(b)) for b in region.region.base]
    monkeypatch.setattr(normal_area, "FACE_BLOCK", 10**9)
    whole = region.region.contributions(moved)
    for block in (1, 7, 64):
        monkeypatch.setattr(normal_area, "FACE_BLOCK", block)
        for got, want in zip(region.region.contributions(moved), whole, strict=True):
            assert np.array_equal(got, want)


# Each value drawn as np.float32 (hypothesis rejects a float the dtype cannot hold exactly):
# a denormal-adjacent tiny, the largest finite float32 and the infinities are the edges that
# the per-column fast path must reduce like np.max / np.min along the axis.
_floats = st.sampled_from(
    [
        np.float32(v)
        for v in (0.0, -0.0, 1.0, -2.5, 1e-30, np.inf, -np.inf, np.finfo(np.float32).max)
    ]
)


@settings(max_examples=200)
@given(
    hnp.arrays(
        np.float32,
        st.tuples(st.integers(1, 40), st.sampled_from([1, 2, 3, 4, 16])),
        elements=_floats,
    )
)
@example(np.array([[-0.0, 0.0, -0.0]], dtype=np.float32))
def test_encoder_zero_rows_and_extremes_are_the_axis_reductions(c: np.ndarray) -> None:
    assert np.array_equal(encoding.nonzero_rows(c), np.any(c != 0, axis=1))
    for fn in (np.max, np.min):
        got = encoding._column_extreme(c, fn)
        want = fn(c, axis=0)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
        assert got.tolist() == want.tolist()


def test_encoder_extremes_keep_nan_and_integer_types() -> None:
    c = np.array([[1.0, np.nan], [-3.0, 2.0]], dtype=np.float32)
    assert np.array_equal(encoding._column_extreme(c, np.max), c.max(axis=0), equal_nan=True)
    ints = np.array([[3, 65535], [0, 7]], dtype=np.uint16)
    assert encoding._column_extreme(ints, np.min).tolist() == [0, 7]
    assert encoding._column_extreme(ints, np.min).dtype == np.uint16


@pytest.fixture(scope="module")
def chain2(tmp_path_factory) -> dict[str, Path]:
    """The two-primitive chain tube (issue 11's rig, small): 8 examples, 2 s clips."""
    from fixtures.chain import ChainCase, write_case

    folder = tmp_path_factory.mktemp("chain2f")
    return write_case(folder, ChainCase(vertices=10_050, primitives=2, examples=8, clip_seconds=2))


def _report(report) -> dict:
    data = report.to_json()
    data.pop("output", None)  # the path written
    data.get("totals", {}).pop("seconds", None)
    return data


def _recording(started: list):
    """:func:`targets.detect_soon` that also appends what it yields to ``started``."""

    @contextlib.contextmanager
    def record(prep, enabled=True):
        with targets.detect_soon(prep, enabled) as pending:
            started.append(pending)
            yield pending

    return record


@pytest.mark.parametrize("method", ["psd", "wpsd"])
def test_detection_beside_the_bake_gives_the_inline_bytes(method, chain2, tmp_path, monkeypatch):
    """The scheme detected on its own thread from the start of the bake (2 and 3 workers)
    writes the bytes and the report of the detection run inline in the targets stage."""
    futures: list = []
    monkeypatch.setenv("PSDBAKE_THREADS", "1")
    inline = bake_file(chain2["glb"], chain2[method], tmp_path / "inline.glb")
    monkeypatch.setattr(pipeline, "detect_soon", _recording(futures))
    for threads in ("2", "3"):
        monkeypatch.setenv("PSDBAKE_THREADS", threads)
        out = tmp_path / f"beside_{threads}.glb"
        beside = bake_file(chain2["glb"], chain2[method], out)
        assert futures[-1] is not None  # detected on its own thread
        assert out.read_bytes() == (tmp_path / "inline.glb").read_bytes()
        assert _report(beside) == _report(inline)


def test_a_failed_bake_stops_the_detection_beside_it(chain2, monkeypatch):
    """An error after the detection started (here in the encode stage) stops it at its next
    vertex block and waits for its thread: the bake's own error comes out, and no detection
    work goes on after bake_file returns."""
    pending: list = []

    def fail(*args, **kwargs):
        raise RuntimeError("the encode stage failed")

    monkeypatch.setenv("PSDBAKE_THREADS", "2")
    monkeypatch.setattr(normal_scheme, "VERTEX_BLOCK", 1)  # 10,050 blocks: still running
    monkeypatch.setattr(pipeline, "detect_soon", _recording(pending))
    monkeypatch.setattr(pipeline, "_encode", fail)
    with pytest.raises(RuntimeError, match="the encode stage failed"):
        bake_file(chain2["glb"], chain2["psd"], chain2["glb"].with_name("never.glb"))
    assert pending and pending[0] is not None
    assert pending[0].future.done()
    assert isinstance(pending[0].future.exception(), normal_scheme.DetectionStopped)
    assert not [t for t in threading.enumerate() if t.name.startswith("psdbake-normals")]


@settings(max_examples=100)
@given(
    hnp.arrays(
        np.int64,
        st.tuples(st.integers(0, 30), st.sampled_from([1, 3])),
        elements=st.integers(0, 50),
    )
)
def test_compact_is_unique_with_inverse(f: np.ndarray) -> None:
    values, inverse = normal_area.compact(f)
    want_values, want_inverse = np.unique(f, return_inverse=True)
    assert np.array_equal(values, want_values) and values.dtype == want_values.dtype
    assert inverse.shape == f.shape and np.array_equal(
        inverse.reshape(-1), want_inverse.reshape(-1)
    )


def test_moved_vertices_in_no_face_give_no_region() -> None:
    pos, faces = MESHES["cylinder"](seam=True)
    pos = np.concatenate([pos, [[9.0, 9.0, 9.0]]])  # a vertex in no face
    moved = np.zeros(len(pos), dtype=bool)
    moved[-1] = True
    scheme = normals.NormalScheme("angle", True, 0.0, 0.0, True)
    d = np.zeros_like(pos)
    d[-1] = 0.5
    assert np.array_equal(normals.normal_deltas(pos, faces, d, scheme), np.zeros_like(pos))
    region = normals.shared_region(pos, faces, moved, scheme, None)
    assert region is None or len(region.rows) == 0
