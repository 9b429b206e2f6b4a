"""The WPSD encoder's fast paths (issue 11, part C) give the bits of the code they replaced.

- the exact chunks computed on several threads, the error passes and coefficients over
  column blocks on several threads: the same encoding on 1, 2 and 3 threads, and the same
  baked file (chunks and blocks made small so that many of them run concurrently);
- the SVD probes settled by :func:`lowrank.svd_bounds` without a pass: the same basis as
  measuring every probe, and the bounds bracket every measurement;
- a shared weight row of consecutive vertices applied on views (no gather / scatter): the
  same deltas as the gathered path, on a permutation that forces it;
- :func:`threads.ordered_map`: results in item order, errors raised in order.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import example, given, settings
from hypothesis import strategies as st

from psdbake.bake import pipeline as P
from psdbake.bake import threads
from psdbake.bake.encode import lowrank
from psdbake.bake.encode import wpsd as encode_wpsd
from psdbake.psd import wpsd

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.chain import ChainCase, write_case  # noqa: E402


def test_ordered_map_keeps_the_item_order_on_any_thread_count() -> None:
    items = list(range(40))
    for workers in (1, 2, 3, 8):
        out = list(threads.ordered_map(lambda x: x * x, iter(items), workers, ahead=2))
        assert out == [x * x for x in items]


def test_ordered_map_raises_the_first_failure_in_order() -> None:
    def fn(x: int) -> int:
        if x in (5, 7):
            raise ValueError(f"item {x}")
        return x

    got: list[int] = []
    with pytest.raises(ValueError, match="item 5"):
        for y in threads.ordered_map(fn, range(20), 3):
            got.append(y)
    assert got == [0, 1, 2, 3, 4]


class _Field:
    """An exact field as the encoder iterates it: (columns, block (F, 3S)) chunks."""

    def __init__(self, a: np.ndarray, chunk: int) -> None:
        self.a, self.support = a, np.arange(a.shape[1] // 3)
        self.chunk = 3 * chunk
        # held in memory, as the encoder's cache: the probe on a few vertices may run
        self.chunks = list(range(0, a.shape[1], self.chunk))
        self.cache = self.chunks

    def __iter__(self):  # type: ignore[no-untyped-def]
        for lo in range(0, self.a.shape[1], self.chunk):
            hi = min(self.a.shape[1], lo + self.chunk)
            yield slice(lo, hi), self.a[:, lo:hi]


def _field(seed: int, frames: int, vertices: int, noisy: int) -> np.ndarray:
    """A smooth low-rank field plus per-frame noise on a few vertices (float32 values,
    as the encoder's cache holds them)."""
    rng = np.random.default_rng(seed)
    a = 0.01 * rng.normal(size=(frames, 6)) @ rng.normal(size=(6, 3 * vertices))
    a += 1e-4 * rng.normal(size=a.shape)
    a[:, : 3 * noisy] += 1e-3 * rng.normal(size=(frames, 3 * noisy))
    return a.astype(np.float32)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 2**31 - 1),
    st.integers(8, 40),
    st.integers(20, 300),
    st.integers(0, 5),
    st.integers(1, 30),
)
@example(seed=0, frames=40, vertices=300, noisy=0, rank=7)
def test_svd_bounds_bracket_the_measured_error(
    seed: int, frames: int, vertices: int, noisy: int, rank: int
) -> None:
    """lower <= lowrank.measure's float32 max error of the truncated SVD <= upper."""
    a = _field(seed, frames, vertices, noisy)
    blocks = _Field(a, 37)
    spec = lowrank.spectrum(blocks, frames, vertices)
    rank = min(rank, frames)
    norms = np.zeros(vertices)
    coeffs = lowrank.coefficients(blocks, spec.vectors[:, :rank], a.shape[1], norms)
    measured = lowrank.measure(blocks, spec.vectors[:, :rank], coeffs, vertices).max
    low, high = lowrank.svd_bounds(norms, coeffs, rank, frames)
    assert low <= measured <= high
    sq = np.square(a.astype(np.float64)).sum(axis=0)
    assert np.allclose(norms, sq[0::3] + sq[1::3] + sq[2::3], rtol=1e-12, atol=0)


def test_measure_with_mix_equals_the_formed_targets() -> None:
    """Targets formed per column block inside the pass: the errors of forming them whole,
    bit for bit (ragged last block, blocks narrower than a chunk)."""
    rng = np.random.default_rng(11)
    a = _field(11, 50, 333, 3)
    coeffs = rng.normal(size=(12, a.shape[1]))
    mix = rng.normal(size=(7, 12))
    w = rng.normal(size=(50, 7))
    for chunk in (333, 40, 7):
        whole = lowrank.measure(_Field(a, chunk), w, mix @ coeffs, 333)
        parts = lowrank.measure(_Field(a, chunk), w, coeffs, 333, mix=mix)
        for field in ("frame_max", "vertex_max", "frame_sumsq"):
            assert np.array_equal(getattr(whole, field), getattr(parts, field))


@pytest.mark.parametrize(
    ("seed", "tolerance", "max_targets"),
    [(0, 0.02, 20), (1, 2e-3, 24), (2, 5e-4, 12), (3, 1e-2, 40)],
)
def test_bounds_settle_probes_with_the_same_basis(
    monkeypatch, seed: int, tolerance: float, max_targets: int
) -> None:
    """choose_basis with the SVD probes settled by bounds equals measuring every probe,
    bit for bit (weights, targets, errors), and measures no more often."""
    a = _field(seed, 60, 400, 4)
    counts: list[int] = []
    original = lowrank.measure

    def counting(*args, **kw):  # type: ignore[no-untyped-def]
        counts[-1] += args[3] == 400  # full passes (a probe on a few vertices is cheap)
        return original(*args, **kw)

    monkeypatch.setattr(lowrank, "measure", counting)
    results = []
    for use in (False, True):
        monkeypatch.setattr(encode_wpsd._Search, "use_bounds", use)
        counts.append(0)
        results.append(
            encode_wpsd.choose_basis(
                _Field(a, 50), 60, tolerance, strict=False, max_targets=max_targets
            )
        )
    old, new = results
    assert (old.name, old.lower_bound) == (new.name, new.lower_bound)
    for x, y in [(old.weights, new.weights), (old.targets, new.targets)]:
        assert np.array_equal(x, y)
    for field in ("frame_max", "vertex_max", "frame_sumsq"):
        assert np.array_equal(getattr(old.errors, field), getattr(new.errors, field))
    assert counts[1] <= counts[0]


def test_bounds_skip_the_probes_over_the_aim(monkeypatch) -> None:
    """Over the aim at every probed rank (a noisy field, a tight tolerance), the bounds
    settle the bisection: only the candidates at the cap are measured (the SVD once,
    the weighted SVD's iterations), against one more pass per probe without them."""
    a = _field(4, 60, 400, 20)
    counts = []
    original = lowrank.measure

    def counting(*args, **kw):  # type: ignore[no-untyped-def]
        counts[-1] += args[3] == 400  # full passes (a probe on a few vertices is cheap)
        return original(*args, **kw)

    monkeypatch.setattr(lowrank, "measure", counting)
    for use in (False, True):
        monkeypatch.setattr(encode_wpsd._Search, "use_bounds", use)
        counts.append(0)
        encode_wpsd.choose_basis(_Field(a, 50), 60, 1e-3, strict=False, max_targets=32)
    assert counts[0] - counts[1] >= 3, counts  # probes settled without their pass


def _solver(order: np.ndarray) -> tuple[wpsd.WPSDSolver, np.ndarray, np.ndarray]:
    """A 2-control WPSD system whose weight rows repeat in runs of 20 vertices (rings),
    with the vertices permuted by ``order``; (solver, query features, correctives)."""
    rng = np.random.default_rng(3)
    examples = rng.uniform(-1, 1, (6, 2))
    rings = np.repeat(rng.uniform(0, 1, (15, 1)), 20, axis=0)
    weights = np.hstack([rings, 1 - rings])[order]
    correctives = np.concatenate([np.zeros((1, 300, 3)), rng.normal(size=(6, 300, 3))])
    system = wpsd.build(examples, [f"e{k}" for k in range(6)], weights)
    return wpsd.solve(system), rng.uniform(-1, 1, (9, 2)), correctives[:, order]


def test_consecutive_rows_on_views_equal_the_gathered_rows() -> None:
    """Rows of consecutive vertices take the view path; a permutation of the vertices
    breaks the runs and takes the gather path: the same deltas bit for bit, and the same
    into a caller's non-contiguous ``out``."""
    ident = np.arange(300)
    perm = np.random.default_rng(5).permutation(300)
    s1, x1, d1 = _solver(ident)
    s2, x2, d2 = _solver(perm)
    fast = s1.evaluate_deltas(x1, d1)
    slow = s2.evaluate_deltas(x2, d2)
    back = np.empty_like(slow)
    back[:, perm] = slow
    assert np.array_equal(fast, back)
    strided = np.empty((x1.shape[0], 300, 6))[:, :, ::2]
    s1.evaluate_deltas(x1, d1, out=strided)
    assert np.array_equal(fast, strided)


@pytest.fixture(scope="module")
def gaussian_chain(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The issue's Gaussian chain (small): it loses an example, accepted as the bench does."""
    folder = tmp_path_factory.mktemp("chain11c")
    paths = write_case(folder, ChainCase(vertices=1_250, clip_seconds=2.0), kernel="gaussian")
    spec = paths["wpsd"].read_text() + "output:\n  lost_correctives: warn\n"
    paths["wpsd"].write_text(spec, encoding="utf-8")
    return paths


def test_wpsd_bake_bytes_do_not_depend_on_the_thread_count(
    gaussian_chain: dict[str, Path], tmp_path: Path, monkeypatch
) -> None:
    """Small chunks and blocks (many run at once): the same file on 1, 2 and 3 threads,
    with the bounds' shortcut off (every SVD probe measured), and with the cache spilled
    to a file before the verification (spill threshold 0) or kept in memory."""
    monkeypatch.setattr(encode_wpsd, "CHUNK_BYTES", 1 << 18)
    monkeypatch.setattr(lowrank, "BLOCK_BYTES", 1 << 16)
    spills: list[bool] = []
    original = encode_wpsd._ExactWPSD.spill

    def spill(self) -> None:  # type: ignore[no-untyped-def]
        original(self)
        spills.append(self.spilled is not None)

    monkeypatch.setattr(encode_wpsd._ExactWPSD, "spill", spill)
    outputs = []
    runs = [("1", False, 1 << 40), ("1", True, 0), ("2", True, 1 << 40), ("3", True, 0)]
    for threads_, bounds, spill_bytes in runs:
        monkeypatch.setenv("PSDBAKE_THREADS", threads_)
        monkeypatch.setattr(encode_wpsd._Search, "use_bounds", bounds)
        monkeypatch.setattr(encode_wpsd, "SPILL_BYTES", spill_bytes)
        out = tmp_path / f"chain_{threads_}_{bounds}_{spill_bytes}.glb"
        P.bake_file(gaussian_chain["glb"], gaussian_chain["wpsd"], out)
        outputs.append(out.read_bytes())
    assert all(o == outputs[0] for o in outputs[1:])
    assert spills == [False, True, False, True]


def test_spill_gives_back_the_arrays_even_when_writing_fails(monkeypatch) -> None:
    """Read back in order bit for bit; when the file runs out of room after the first
    array, the rest stays in memory and still comes back."""
    from psdbake.bake.encode import spill

    rng = np.random.default_rng(2)
    arrays = [rng.normal(size=(5, n)).astype(np.float32) for n in (7, 1, 30)]
    copies = [a.copy() for a in arrays]
    assert all(np.array_equal(a, b) for a, b in zip(spill.Spill(list(arrays)), copies, strict=True))

    real = spill.tempfile.TemporaryFile

    class Full:
        """A file with room for one array."""

        def __init__(self) -> None:
            self.f, self.writes = real(), 0
            self.name, self.seek, self.readinto = self.f.name, self.f.seek, self.f.readinto
            self.flush, self.close = self.f.flush, self.f.close

        def write(self, data):  # type: ignore[no-untyped-def]
            self.writes += 1
            if self.writes > 1:
                raise OSError(28, "No space left on device")
            return self.f.write(data)

    monkeypatch.setattr(spill.tempfile, "TemporaryFile", Full)
    s = spill.Spill(list(arrays))
    assert all(np.array_equal(a, b) for a, b in zip(s, copies, strict=True))
    s.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_bound_limits_on_the_moved_vertices_equal_the_whole_mesh(seed: int) -> None:
    """The posed bound's per-vertex limits computed on the moved vertices only: the bits
    of posed_lengths over the whole mesh (zeros where nothing moves), and its slabs of
    frames bound a block as the whole block would."""
    from scipy.spatial.transform import Rotation

    from psdbake.bake.encode import posed_bound
    from psdbake.psd.bound import apply_bound
    from psdbake.rig.skinning import posed_lengths

    rng = np.random.default_rng(seed)
    v, j, n, f = 900, 5, 6, 40
    joints = rng.integers(0, j, (v, 3))
    weights = rng.uniform(0, 1, (v, 3))
    weights /= weights.sum(axis=1, keepdims=True)
    lin = Rotation.random(n * j, random_state=seed).as_matrix().reshape(n, j, 3, 3)
    lin *= rng.uniform(0.8, 1.2, (n, j, 1, 1))
    corr = rng.normal(size=(n, v, 3))
    corr[:, rng.uniform(size=v) < 0.4] = 0.0
    lengths = posed_lengths(corr, joints, weights, lin)
    assert np.array_equal(posed_bound._lengths(corr, joints, weights, lin), lengths)
    whole = lengths.max(axis=0)

    frames = Rotation.random(f * j, random_state=seed + 9).as_matrix().reshape(f, j, 3, 3)
    bound = posed_bound.PosedBound(joints, weights, frames, whole)
    verts = np.arange(100, 700)
    block = 3.0 * rng.normal(size=(f, verts.size, 3))
    ref = block.copy()
    b = whole[verts]
    moved = posed_lengths(ref, joints[verts], weights[verts], frames, below=b)
    assert apply_bound(ref, moved, b) > 0  # the bound acts on this block
    old = posed_bound.SLAB_BYTES
    try:
        posed_bound.SLAB_BYTES = 8 * verts.size * 7  # 7 frames a slab: a ragged last one
        bound.apply(verts, block)
    finally:
        posed_bound.SLAB_BYTES = old
    assert np.array_equal(block, ref)
    expect = ((moved > b[None]) & (b[None] > 0)).any(axis=0)
    assert np.array_equal(bound.shortened[verts], expect)


def test_bound_between_the_examples_uses_the_solver_share() -> None:
    """Issue 26: with the frames' features the limit at frame f is b_i (1 + (BETWEEN_FACTOR
    - 1) n_i(x_f)), n from the chunk's solver; without them, the plain b_i."""
    from scipy.spatial.transform import Rotation

    from psdbake.bake.encode import posed_bound
    from psdbake.psd.bound import BETWEEN_FACTOR, BOUND_FACTOR

    rng = np.random.default_rng(4)
    v, j, f = 50, 3, 6
    joints = rng.integers(0, j, (v, 2))
    weights = np.full((v, 2), 0.5)
    frames = Rotation.random(f * j, random_state=4).as_matrix().reshape(f, j, 3, 3)
    limit = np.full(v, 1.0)
    share = np.zeros((f, v))
    share[1] = 1.0  # frame 1 deep between two examples, frame 2 half way out
    share[2] = 0.5

    class Solver:
        def between(self, x: np.ndarray) -> np.ndarray:
            assert x.shape == (f, 2)
            return share

    block = 10.0 * rng.normal(size=(f, v, 3))  # far over every limit
    plain, loose = block.copy(), block.copy()
    posed_bound.PosedBound(joints, weights, frames, limit).apply(np.arange(v), plain)
    bound = posed_bound.PosedBound(joints, weights, frames, limit, np.zeros((f, 2)))
    bound.apply(np.arange(v), loose, Solver())
    lin = np.einsum("vk,fvkab->fvab", weights, frames[:, joints])
    moved = [np.linalg.norm(np.einsum("fvab,fvb->fva", lin, d), axis=2) for d in (plain, loose)]
    cap = BOUND_FACTOR * (1.0 + (BETWEEN_FACTOR - 1.0) * share)
    assert np.all(moved[0] <= BOUND_FACTOR * (1 + 1e-9))
    assert np.all(moved[1] <= cap * (1 + 1e-9))
    # far over: each frame's longest entry ends just above its own limit b_i(x_f)
    top = moved[1].max(axis=1)
    assert np.all(top > cap[:, 0] / BOUND_FACTOR) and np.all(top <= cap[:, 0] * (1 + 1e-9))
    assert np.all(top[1:3] > BOUND_FACTOR)  # beyond what the plain bound allows
    assert np.array_equal(plain[0], loose[0])  # share 0: bit for bit the plain bound
    with pytest.raises(ValueError, match="solver"):
        bound.apply(np.arange(v), block.copy())
