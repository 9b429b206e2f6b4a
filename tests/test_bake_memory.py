"""Issue 11, part D: the leaner paths of the PSD bake give the results of the ones they
replace (bit for bit), whatever the thread count."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from psdbake.bake import pipeline
from psdbake.bake.pipeline import bake_file
from psdbake.bake.targets import stream as targets
from psdbake.gltf.document import load
from psdbake.rig.inversion import invert_lbs_many
from tests import reference_targets
from tests.test_bake_speed import _rig

ELBOW = Path(__file__).resolve().parent.parent / "fixtures" / "elbow"


@pytest.mark.parametrize("floor", [0.0, 2e-4])
def test_condition_summaries_are_those_of_the_condition_numbers(floor: float) -> None:
    p, joints, weights, mats, sculpts = _rig(0)
    full = invert_lbs_many(sculpts, [p] * len(sculpts), joints, weights, mats, floor=floor)
    assert any(r.count for _, r in full)  # the damped path ran
    for workers, chunk in ((1, None), (2, 129), (3, 1000)):
        lean = invert_lbs_many(
            sculpts,
            [p] * len(sculpts),
            joints,
            weights,
            mats,
            floor=floor,
            workers=workers,
            chunk=chunk,
            keep_condition=False,
        )
        for (d1, r1), (d2, r2) in zip(full, lean, strict=True):
            c = r1.condition
            assert c is not None and r2.condition is None
            assert np.array_equal(d1, d2)
            # the formulas the bake and the reports used on the (V,) array
            assert r2.finite_condition == float(np.max(c[np.isfinite(c)], initial=1.0))
            assert r2.worst_condition == float(np.nanmax(c, initial=0.0))
            assert r2.worst_vertex == (None if np.isnan(c).all() else int(np.nanargmax(c)))
            assert np.array_equal(r2.regularized, np.flatnonzero(c > r1.cond_limit))
            assert (r1.worst_condition, r1.worst_vertex) == (r2.worst_condition, r2.worst_vertex)


def test_condition_summaries_when_nothing_is_computed() -> None:
    p, joints, weights, mats, sculpts = _rig(4, v=300, examples=2)
    ((_, r),) = invert_lbs_many(
        [p.astype(np.float32)],
        [p],
        joints,
        weights,
        mats[:1] * 0 + np.eye(4),
        floor=1.0,
        keep_condition=False,
    )
    assert (r.worst_condition, r.worst_vertex, r.finite_condition, r.count) == (0.0, None, 1.0, 0)


# --------------------------------------------------------------------------- targets stage


@pytest.fixture(scope="module")
def chain2(tmp_path_factory) -> dict[str, Path]:
    """The two-primitive chain tube (issue 11's rig, small): 8 examples, 2 s clips."""
    from fixtures.chain import ChainCase, write_case

    folder = tmp_path_factory.mktemp("chain2")
    return write_case(folder, ChainCase(vertices=10_050, primitives=2, examples=8, clip_seconds=2))


def _elbow_with_tangents(folder: Path) -> tuple[Path, Path]:
    """The elbow fixture with a TANGENT attribute (so TANGENT deltas are written)."""
    from psdbake.gltf.accessors import ARRAY_BUFFER
    from psdbake.gltf.document import save
    from psdbake.gltf.encoding import add_accessor
    from psdbake.rig.mesh import read_mesh

    doc = load(ELBOW / "elbow.glb")
    n = read_mesh(doc, 0).normals
    t = np.cross(n, [0.0, 0.0, 1.0])
    t[np.linalg.norm(t, axis=1) < 1e-6] = [1.0, 0.0, 0.0]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    tangents = np.concatenate([t, np.ones((len(t), 1))], axis=1).astype(np.float32)
    prim = doc.json["meshes"][0]["primitives"][0]
    prim["attributes"]["TANGENT"] = add_accessor(doc, tangents, target=ARRAY_BUFFER)
    src = folder / "elbow_t.glb"
    save(doc, src)
    spec = folder / "elbow.psd.yaml"
    spec.write_text((ELBOW / "elbow.psd.yaml").read_text())
    shutil.copytree(ELBOW / "sculpts", folder / "sculpts")  # where the spec names them
    return src, spec


def _reference_targets(prep, enc, names, *, sparse="auto", pending=None) -> int:
    mesh = prep.rig.mesh
    data = reference_targets.target_data(prep, enc, names)
    return reference_targets.add_targets(
        prep.doc, mesh.index, mesh.primitive_ranges, data, sparse=sparse
    )


def _case(name: str, chain2: dict[str, Path], folder: Path) -> tuple[Path, Path]:
    if name == "chain2 psd":
        return chain2["glb"], chain2["psd"]
    if name == "chain2 wpsd":
        return chain2["glb"], chain2["wpsd"]
    if name == "elbow tangents":
        return _elbow_with_tangents(folder)
    return ELBOW / "elbow.glb", ELBOW / "elbow.psd.yaml"


@pytest.mark.parametrize("shared", [True, False], ids=["shared region", "region per target"])
@pytest.mark.parametrize("case", ["chain2 psd", "chain2 wpsd", "elbow", "elbow tangents"])
def test_streamed_targets_are_the_held_targets_bytes(
    case: str, shared: bool, chain2, tmp_path: Path, monkeypatch
) -> None:
    """The streamed targets stage writes the bytes of the one it replaced (every target's
    full-mesh deltas held, then all accessors appended), on 1, 2 and 3 threads."""
    src, spec = _case(case, chain2, tmp_path)
    if not shared:  # never one shared region: each target gets its own
        monkeypatch.setattr(targets, "SHARED_REGION", 0)
        monkeypatch.setattr(reference_targets, "SHARED_REGION", 0)
    monkeypatch.setenv("PSDBAKE_THREADS", "1")
    with monkeypatch.context() as m:
        m.setattr(pipeline, "write_targets", _reference_targets)
        bake_file(src, spec, tmp_path / "reference.glb")
    reference = (tmp_path / "reference.glb").read_bytes()
    if case == "elbow tangents":
        assert b'"TANGENT"' in reference.split(b"BIN")[0].split(b"targets", 1)[1]
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("PSDBAKE_THREADS", threads)
        out = tmp_path / f"streamed_{threads}.glb"
        bake_file(src, spec, out)
        assert out.read_bytes() == reference, f"{case}, {threads} threads"


# --------------------------------------------------------------------------- sculpts


def _mapped_kb(path: Path) -> int | None:
    """Resident kB of the mappings of ``path`` in this process (Linux), else None."""
    try:
        text = Path("/proc/self/smaps").read_text()
    except OSError:
        return None
    total, inside = 0, False
    for line in text.splitlines():
        if line and not line[0].isupper():  # a mapping's header line
            inside = line.rstrip().endswith(str(path))
        elif inside and line.startswith("Rss:"):
            total += int(line.split()[1])
    return total


def test_released_sculpt_pages_read_the_same_values(tmp_path: Path) -> None:
    from psdbake.bake.sculpts.formats import map_positions, release_pages

    values = np.random.default_rng(0).normal(size=(200_000, 3)).astype(np.float32)
    path = tmp_path / "s.npy"
    np.save(path, values)
    mapped = map_positions(path)
    assert np.array_equal(np.asarray(mapped), values)  # every page read
    before = _mapped_kb(path)
    release_pages(mapped, 1000, 150_000)
    assert np.array_equal(np.asarray(mapped[:2000]), values[:2000])
    release_pages(mapped)
    after = _mapped_kb(path)
    if before is not None and after is not None:
        assert before >= 2000 and after < 64  # 2.4 MB resident, then (almost) none
    assert np.array_equal(np.asarray(mapped), values)
    plain = values.copy()
    release_pages(plain)  # not mapped: left alone
    assert np.array_equal(plain, values)


# --------------------------------------------------------------------------- correctives


@pytest.mark.parametrize("case", ["morphs", "elbow", "chain2 psd"])
def test_released_correctives_give_the_same_report(case: str, chain2, monkeypatch) -> None:
    """The PSD bake frees the corrective block after encoding; the example residuals,
    touched counts and everything else in the report are those of the bake keeping it
    (the morphs fixture has a ``corrective: {morph_target: ...}`` example)."""
    from psdbake.bake.pipeline import bake_document, prepare
    from psdbake.bake.spec.loader import load_spec

    if case == "morphs":
        src = ELBOW.parent / "morphs" / "morphs.glb"
        spec = ELBOW.parent / "morphs" / "morphs.psd.yaml"
    else:
        src, spec = _case(case, chain2, Path())

    def report() -> dict:
        r = bake_document(prepare(load(src), load_spec(spec))).to_json()
        r.pop("seconds", None)
        return r

    released = report()
    with monkeypatch.context() as m:
        m.setattr(pipeline, "release_correctives", lambda examples: examples)
        kept = report()
    assert released == kept
    assert any(e["vertices_touched"] for e in released["examples"])


def test_curve_error_is_the_same_on_any_thread_count() -> None:
    from psdbake.bake.encode import lowrank

    rng = np.random.default_rng(5)
    coeffs = rng.normal(size=(1000, 32))  # 1000 frames: column steps of 4,194 values
    targets = rng.normal(size=(32, 3 * 6_001))
    one = lowrank.measure(None, coeffs, targets, 6_001)
    for workers in (2, 3):
        many = lowrank.measure(None, coeffs, targets, 6_001, workers=workers)
        assert np.array_equal(one.frame_max, many.frame_max)
        assert np.array_equal(one.vertex_max, many.vertex_max)
        assert np.array_equal(one.frame_sumsq, many.frame_sumsq)
    # against a plain float32 product (the measure's own precision)
    r = coeffs.astype(np.float32) @ targets.astype(np.float32)
    norms = np.sqrt(r[:, 0::3] ** 2 + r[:, 1::3] ** 2 + r[:, 2::3] ** 2)
    np.testing.assert_allclose(one.frame_max, norms.max(axis=1), rtol=1e-6)


def test_one_shared_base_gives_the_deltas_of_one_base_per_example() -> None:
    p, joints, weights, mats, sculpts = _rig(1)
    shared = invert_lbs_many(sculpts, [p] * len(sculpts), joints, weights, mats, workers=2)
    copies = invert_lbs_many(sculpts, [p.copy() for _ in sculpts], joints, weights, mats)
    for (d1, r1), (d2, r2) in zip(shared, copies, strict=True):
        assert np.array_equal(d1, d2)
        assert np.array_equal(r1.condition, r2.condition, equal_nan=True)


def test_normal_scheme_results_stay_in_preference_order() -> None:
    from psdbake.bake.targets.normals import CANDIDATES
    from psdbake.bake.targets.scheme import detect_normal_scheme
    from psdbake.rig.mesh import read_mesh

    mesh = read_mesh(load(ELBOW / "elbow.glb"), 0)
    scheme = detect_normal_scheme(mesh.positions, mesh.triangles, mesh.normals)
    assert list(scheme.candidates) == list(CANDIDATES)  # evaluated grouped by weighting
    assert scheme.reproduces


def test_zero_chunks_are_not_written_and_the_bits_stay() -> None:
    """A chunk whose deltas are all +0.0 leaves the (zero-filled) output untouched: a
    marker in ``out`` survives exactly there, and every written bit is the default's."""
    p, joints, weights, mats, sculpts = _rig(2)
    from psdbake.rig.skinning import lbs

    far = [s.copy() for s in sculpts]
    for e, s in enumerate(far):  # moved: the first 1,000 vertices; the rest invert to 0
        s[1000:] = lbs(p, joints, weights, mats[e])[1000:]
    reference = invert_lbs_many(far, [p] * len(far), joints, weights, mats, floor=1e-3)
    out = [np.full((len(p), 3), np.nan) for _ in far]
    marked = invert_lbs_many(
        far, [p] * len(far), joints, weights, mats, floor=1e-3, chunk=100, out=out
    )
    skipped = 0
    for (d1, _), (d2, _) in zip(reference, marked, strict=True):
        kept = np.isnan(d2).any(axis=1)
        skipped += int(kept.sum())
        assert not d1[kept].view(np.uint64).any()  # only all-+0.0 rows were skipped
        assert np.array_equal(d1[~kept].view(np.uint64), d2[~kept].view(np.uint64))
    assert skipped > 0
