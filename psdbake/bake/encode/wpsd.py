"""WPSD in plain morph targets: a low-rank encoding of the exact field, chosen per bake.

The exact per-frame WPSD correctives ``A`` (F frames x 3S values; S = the vertices any
example moves; frames = every sample of every baked clip, then every example pose) are
factored as ``A ~ W T``: M targets T and per-frame weights W (the baked curves). Two
encodings are measured against each other (:mod:`psdbake.bake.encode.lowrank`):

- ``svd``: the truncated SVD (least squares; the basis of the Gram matrix over frames);
- ``weighted_svd``: an IRLS-reweighted SVD that trades RMS for a lower *max* vertex error
  (on the 10k chain rig: 1.6 to 3x lower max error at the same number of targets).

Budget. ``output.max_targets`` caps M; the basis may spend ``BASIS_SHARE`` of the tolerance
(the curve reduction gets the rest: targets are what engines and files pay for, keys are
cheap). The smallest M within the budget is searched (bisection, every step measured
exactly on the max vertex error over all frames), starting from the spectrum's bounds:
no encoding with M targets beats ``sqrt(tail_M / (F S))`` and the SVD never exceeds
``sqrt(tail_M)``. With an explicit tolerance that the lower bound says is out of reach at
the budget, the bake stops right after the Gram pass, naming the error achievable and the
budget that would do. With ``tolerance: auto`` it never stops: the best encoding at the
budget is baked and its error reported.

Columns are rescaled so each weight curve peaks at magnitude 1 (artist-readable weights).
Memory: the Gram matrix F^2, the coefficients K x 3S (K <= max_targets + SUBSPACE_EXTRA)
and the exact correctives (float32 cache when they fit ``CACHE_BYTES``; once the basis is
chosen a large cache moves to an unnamed temporary file until the verification has read
it, so the targets stage does not run beside it).

Cores: the exact chunks (the WPSD evaluation and the posed bound) run on
``PSDBAKE_THREADS`` threads, and every pass over the field splits its column blocks across
them; each chunk and block is computed alone and combined in a fixed order, so the bytes
do not depend on the thread count.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from psdbake.bake.encode import lowrank
from psdbake.bake.encode.encoding import Encoding, empty_encoding, support_of
from psdbake.bake.encode.spill import Spill
from psdbake.bake.threads import ThreadBuffers, ordered_map
from psdbake.errors import BakeFailed
from psdbake.psd import wpsd
from psdbake.psd.pose_space import PoseSpace

#: bytes of exact WPSD correctives kept in memory between passes, as float32 (rounding 6e-8
#: relative, far below any tolerance); larger ones are recomputed every pass
CACHE_BYTES = 3 << 30
#: bytes of one vertex chunk of exact correctives (float64 while it is computed)
CHUNK_BYTES = 128 << 20
#: a float32 cache above this many bytes moves to a temporary file once the basis is
#: chosen (only the verification reads it again; the stages in between need the memory)
SPILL_BYTES = 256 << 20
#: work space of the WPSD evaluation of one chunk: temporaries this small (a few MB) are
#: reused by the allocator rather than page-faulted in for every chunk (the rows, their
#: products and pieces are computed one by one whatever it is: the same bits)
SOLVER_CHUNK_BYTES = 16 << 20
#: an SVD probe the bounds do not settle is first measured on this share of the support
#: vertices (at least PROBE_MIN), those with the largest residual energy
PROBE_SHARE = 0.01
PROBE_MIN = 256
#: share of the tolerance the basis may use (the curve reduction gets the rest)
BASIS_SHARE = 0.8
#: extra singular directions the weighted SVD may draw on beyond the rank it fits
SUBSPACE_EXTRA = 32
#: at most this many weighted-SVD ranks are tried in the search below the SVD's rank
WEIGHTED_PROBES = 4


class _ExactWPSD:
    """Exact WPSD correctives (F, 3 |chunk|) over vertex chunks, cached when they fit.

    Chunks not in the cache are computed on :func:`~psdbake.bake.threads.worker_count`
    threads (each chunk's systems are built on the calling thread, in order, so warnings
    come in chunk order) and yielded in chunk order: every chunk is computed the same way
    on any thread count, so the bytes do not depend on it.
    """

    def __init__(
        self,
        build: Callable[[np.ndarray], wpsd.WPSDSolver],
        frames: np.ndarray,
        correctives: np.ndarray,
        support: np.ndarray,
        bound: Callable[[np.ndarray, np.ndarray, wpsd.WPSDSolver], None] | None = None,
        workers: int | None = None,
    ) -> None:
        self.build, self.frames, self.support, self.bound = build, frames, support, bound
        self.correctives, self.workers = correctives, workers
        per_vertex = frames.shape[0] * 3 * 8
        size = max(1, CHUNK_BYTES // per_vertex)
        self.chunks = [support[i : i + size] for i in range(0, support.size, size)]
        total = support.size * per_vertex // 2  # float32
        self.cache: list[np.ndarray] | None = [] if total <= CACHE_BYTES else None
        self.spilled: Spill | None = None  # the cache, moved to a file by spill()

    def spill(self) -> None:
        """Move a complete float32 cache larger than ``SPILL_BYTES`` to a temporary file
        in the background (:class:`~psdbake.bake.encode.spill.Spill`), read back chunk by chunk
        by later passes: the same values, out of memory while the stages between the
        encoding and the verification run."""
        if self.cache is None or len(self.cache) < len(self.chunks):
            return
        if sum(b.nbytes for b in self.cache) <= SPILL_BYTES:
            return
        self.spilled, self.cache = Spill(self.cache), None

    def _compute(
        self, job: tuple[np.ndarray, wpsd.WPSDSolver], out: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(block float64 (F, 3 |verts|) (in ``out`` if given), its float32 copy for the
        cache or None)."""
        verts, solver = job
        block = solver.evaluate_deltas(self.frames, self.correctives[:, verts], out=out)
        if self.bound is not None:
            self.bound(verts, block, solver)
        block = block.reshape(self.frames.shape[0], -1)
        return block, None if self.cache is None else block.astype(np.float32)

    def gram_parts(self) -> Iterator[np.ndarray]:
        """``b @ b.T`` (F, F) of every chunk's float64 block, in chunk order: the first
        pass, which fills the cache. The blocks are computed into per-thread buffers
        reused from chunk to chunk, and their Gram parts on the worker threads too."""
        if self.spilled is not None or (self.cache is not None and len(self.cache) > 0):
            for _, block in self:
                b = block.astype(np.float64, copy=False)
                yield b @ b.T
            return
        buffers = ThreadBuffers()
        n_frames = self.frames.shape[0]

        def one(job: tuple[np.ndarray, wpsd.WPSDSolver]) -> tuple[np.ndarray, np.ndarray | None]:
            verts, solver = job
            out = buffers.get((n_frames, verts.size, 3), np.float64)
            block, small = self._compute(job, out)
            return block @ block.T, small

        jobs = ((verts, self.build(verts)) for verts in self.chunks)
        for part, small in ordered_map(one, jobs, self.workers, ahead=1):
            if self.cache is not None and small is not None:
                self.cache.append(small)
            yield part

    def __iter__(self) -> Iterator[tuple[slice, np.ndarray]]:
        """(columns, block (F, 3 |chunk|)): float64 when just computed, float32 from the
        cache; callers cast as their accuracy needs."""
        if self.spilled is not None:
            yield from self._read_spilled()
            return
        cached = 0 if self.cache is None else len(self.cache)
        jobs = ((verts, self.build(verts)) for verts in self.chunks[cached:])
        fresh = ordered_map(self._compute, jobs, self.workers, ahead=1)
        start = 0
        for i, verts in enumerate(self.chunks):
            if self.cache is not None and i < cached:
                block = self.cache[i]
            else:
                block, small = next(fresh)
                if self.cache is not None and small is not None:
                    self.cache.append(small)
            yield slice(3 * start, 3 * (start + verts.size)), block
            start += verts.size

    def _read_spilled(self) -> Iterator[tuple[slice, np.ndarray]]:
        assert self.spilled is not None
        start = 0
        for verts, block in zip(self.chunks, self.spilled, strict=True):
            yield slice(3 * start, 3 * (start + verts.size)), block
            start += verts.size


def _columns(blocks: _ExactWPSD, verts: np.ndarray) -> Iterator[tuple[slice, np.ndarray]]:
    """The columns of sorted support positions ``verts`` from every block, as blocks of
    the sub-field (columns renumbered 0 .. 3 |verts|)."""
    for cols, block in blocks:
        v0, v1 = cols.start // 3, cols.stop // 3
        lo, hi = np.searchsorted(verts, [v0, v1])
        if lo < hi:
            local = (3 * (verts[lo:hi] - v0)[:, None] + np.arange(3)).reshape(-1)
            yield slice(3 * int(lo), 3 * int(hi)), block[:, local]


@dataclass(frozen=True)
class Basis:
    """A chosen factorization: ``weights`` (F, M), ``targets`` (M, 3S), its measured
    errors, the encoding's name and the spectrum's lower bound at M."""

    name: str
    weights: np.ndarray
    targets: np.ndarray
    errors: lowrank.Errors
    lower_bound: float


class _Search:
    """Measured candidates by (name, rank), memoized: each measurement is a pass."""

    #: decide SVD probes from :func:`lowrank.svd_bounds` where they settle it (tests turn
    #: it off to compare with measuring every probe)
    use_bounds = True

    def __init__(
        self,
        exact: _ExactWPSD,
        spec: lowrank.Spectrum,
        coeffs: np.ndarray,
        norms: np.ndarray | None = None,
    ) -> None:
        self.exact, self.spec, self.coeffs, self.norms = exact, spec, coeffs, norms
        self.n_vertices = coeffs.shape[1] // 3
        self.found: dict[tuple[str, int], tuple[np.ndarray, np.ndarray, lowrank.Errors]] = {}

    def svd(self, rank: int) -> tuple[np.ndarray, np.ndarray, lowrank.Errors]:
        if ("svd", rank) not in self.found:
            u, t = self.spec.vectors[:, :rank], self.coeffs[:rank]
            self.found["svd", rank] = (
                u,
                np.eye(rank, self.coeffs.shape[0]),
                lowrank.measure(self.exact, u, t, self.n_vertices),
            )
        return self.found["svd", rank]

    def svd_within(self, rank: int, budget: float) -> bool:
        """Whether the measured max error of svd(rank) is within ``budget``: from the
        bounds when they settle it, else from the vertices most likely over it (the
        ``PROBE_SHARE`` with the largest residual energy, measured alone: a vertex's
        errors do not depend on the others) when one of them is over it, else measured
        in full. The same answer as measuring, without most of a pass."""
        if self.use_bounds and self.norms is not None and ("svd", rank) not in self.found:
            n_frames = self.spec.vectors.shape[0]
            low, high, dev = lowrank.svd_vertex_bounds(self.norms, self.coeffs, rank, n_frames)
            rel = 1e-6  # as in lowrank.svd_bounds
            if low.max(initial=0.0) * (1 - rel) > budget:
                return False
            if high.max(initial=0.0) * (1 + rel) <= budget:
                return True
            cache = getattr(self.exact, "cache", None)  # only a field held in memory
            if cache is not None and len(cache) == len(self.exact.chunks):
                k = min(high.size, max(PROBE_MIN, int(PROBE_SHARE * high.size)))
                verts = np.sort(np.argpartition(high, high.size - k)[high.size - k :])
                cols = (3 * verts[:, None] + np.arange(3)).reshape(-1)
                u, t = self.spec.vectors[:, :rank], self.coeffs[:rank, cols]
                part = lowrank.measure(_columns(self.exact, verts), u, t, verts.size)
                if (part.vertex_max * (1 - rel) - dev[verts]).max(initial=0.0) > budget:
                    return False
        return self.svd(rank)[2].max <= budget

    def weighted_within(self, rank: int, budget: float) -> bool:
        return self.weighted(rank)[2].max <= budget

    def weighted(self, rank: int) -> tuple[np.ndarray, np.ndarray, lowrank.Errors]:
        if ("weighted_svd", rank) not in self.found:
            k = min(self.coeffs.shape[0], rank + SUBSPACE_EXTRA)
            self.found["weighted_svd", rank] = lowrank.weighted_svd(
                self.exact, self.spec, self.coeffs[:k], rank
            )
        return self.found["weighted_svd", rank]

    def smallest(
        self, within: Callable[[int, float], bool], lo: int, hi: int, budget: float, probes: int
    ) -> int:
        """Smallest rank in (lo, hi] within ``budget`` (hi if none is measured to be),
        assuming the error falls with the rank; at most ``probes`` measurements."""
        while hi - lo > 1 and probes > 0:
            mid = (lo + hi) // 2
            probes -= 1
            if within(mid, budget):
                hi = mid
            else:
                lo = mid
        return hi


def choose_basis(
    exact: _ExactWPSD,
    n_frames: int,
    tolerance: float,
    *,
    strict: bool,
    max_targets: int,
    reserved: int = 0,
) -> Basis:
    """The encoding with the fewest targets within the budget (module docstring);
    ``reserved``: targets of ``output.max_targets`` kept for the unit constant target
    (said in the messages)."""
    n_vertices = exact.support.size
    spec = lowrank.spectrum(exact, n_frames, n_vertices)
    cap = max(1, min(max_targets, spec.numeric_rank))
    aim = BASIS_SHARE * tolerance
    if strict and spec.lower_bound(cap) > aim:
        raise BakeFailed(_out_of_reach(spec, cap, tolerance, None, reserved))
    k = min(spec.values.size, cap + SUBSPACE_EXTRA)
    norms = np.zeros(n_vertices)
    coeffs = lowrank.coefficients(exact, spec.vectors[:, :k], 3 * n_vertices, norms)
    search = _Search(exact, spec, coeffs, norms)
    floor = max(0, spec.rank_for(aim, upper=False) - 1)  # no encoding meets aim at <= floor
    top = min(cap, max(1, spec.rank_for(aim, upper=True)))
    rank = search.smallest(search.svd_within, min(floor, top - 1), top, aim, probes=64)
    while not search.svd_within(rank, aim) and rank < cap:  # eigenvalue rounding at the bound
        rank += 1
    candidates = [("svd", rank)]
    if search.svd_within(rank, aim):
        if rank - 1 > floor:  # can the weighted SVD do with fewer targets?
            r_w = search.smallest(search.weighted_within, floor, rank, aim, probes=WEIGHTED_PROBES)
            if r_w < rank and search.weighted(r_w)[2].max <= aim:
                candidates.append(("weighted_svd", r_w))
    elif search.weighted(cap)[2].max > aim:  # over the aim at the budget either way: the
        candidates.append(("weighted_svd", cap))  # best there (the error falls with the rank)
    else:  # the SVD is over the aim at the budget: the weighted SVD's smallest rank
        r_w = search.smallest(search.weighted_within, floor, cap, aim, probes=WEIGHTED_PROBES)
        candidates.append(("weighted_svd", r_w))
    measured = {c: (search.svd if c[0] == "svd" else search.weighted)(c[1]) for c in candidates}
    # fewest targets first, then the lowest measured max error
    name, rank = min(candidates, key=lambda c: (c[1], measured[c][2].max))
    weights, r_mat, errors = search.found[name, rank]
    if strict and errors.max > aim:
        raise BakeFailed(_out_of_reach(spec, cap, tolerance, errors.max, reserved))
    targets = r_mat @ search.coeffs[: r_mat.shape[1]]
    return Basis(name, weights, targets, errors, spec.lower_bound(rank))


def _out_of_reach(
    spec: lowrank.Spectrum, cap: int, tolerance: float, measured: float | None, reserved: int
) -> str:
    need_lo = spec.rank_for(BASIS_SHARE * tolerance, upper=False)
    need_hi = spec.rank_for(BASIS_SHARE * tolerance, upper=True)
    unit = f", {reserved} of them the constant target of output.weights: unit" if reserved else ""
    at_cap = (
        f"{measured:.3g} measured"
        if measured is not None
        else f"at least {spec.lower_bound(cap):.3g} (spectrum bound)"
    )
    return (
        f"WPSD cannot stay within output.tolerance {tolerance:.3g} with at most "
        f"{cap + reserved} targets (output.max_targets{unit}): the error achievable there is "
        f"{at_cap}; the tolerance needs between {max(need_lo, cap + 1) + reserved} and "
        f"{max(need_hi, cap + 1) + reserved} "
        "targets (spectrum bounds); raise output.max_targets, or use tolerance: auto "
        "(bakes the best encoding within the budget and reports its error), or method: psd"
    )


class _Ranges:
    """The (smallest, largest) row sigma and row condition number over every chunk's
    solver (chunks are solved on worker threads, some more than once: min/max do not
    care), and the worst chunk's ill-conditioning warning (reported by the bake, never a
    Python warning: ``warnings`` is not thread-safe and would print a source line)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.sigma: tuple[float, float] | None = None
        self.condition: tuple[float, float] | None = None
        self.note: tuple[float, str] | None = None

    def add(self, solver: wpsd.WPSDSolver) -> None:
        with self._lock:
            self.sigma = _widen(self.sigma, solver.sigma_range)
            self.condition = _widen(self.condition, solver.condition_range)
            worst, note = solver.condition_range[1], solver.condition_note
            if note is not None and (self.note is None or worst > self.note[0]):
                self.note = (worst, note)


def _widen(a: tuple[float, float] | None, b: tuple[float, float]) -> tuple[float, float]:
    return b if a is None else (min(a[0], b[0]), max(a[1], b[1]))


def encode_wpsd(
    space: PoseSpace,
    names: list[str],
    example_features: np.ndarray,
    correctives: np.ndarray,
    skin_weights: np.ndarray,
    frames: np.ndarray,
    n_clip_frames: int,
    *,
    tolerance: float,
    strict: bool,
    max_targets: int,
    solver_options: dict,
    bound: Callable[[np.ndarray, np.ndarray, wpsd.WPSDSolver], None] | None = None,
    reserved: int = 0,
):
    """Encoding of exact WPSD (see the module docstring).

    ``example_features`` (N, D) without rest (the solver adds it per ``solver_options``);
    ``correctives`` (N', V, 3) in solver order (rest row included when the solver has one);
    ``frames`` (F, D): clip samples first (``n_clip_frames``), then the example poses in
    solver order. ``tolerance`` (model units) bounds basis + curves; ``strict``: fail
    (explicit tolerance) rather than bake the best within ``max_targets`` (auto).
    ``bound(verts, block, solver)``: applied in place to every chunk (F, |verts|, 3) of
    exact correctives as it is computed, with the chunk's solver (its rows' falloff balls;
    the posed bound, :mod:`psdbake.bake.encode.posed_bound`).
    """
    support = support_of(correctives)
    n_frames = frames.shape[0]
    if support.size == 0:  # no example moves anything: nothing to encode
        return empty_encoding(correctives.shape[0], n_frames)

    ranges = _Ranges()

    def build(verts: np.ndarray) -> wpsd.WPSDSolver:
        weights = skin_weights[verts]
        system = wpsd.build(example_features, names, weights, space=space, **solver_options)
        solver = wpsd.solve(system, chunk_bytes=SOLVER_CHUNK_BYTES, warn=False)
        ranges.add(solver)
        return solver

    exact = _ExactWPSD(build, frames, correctives, support, bound)
    basis = choose_basis(
        exact, n_frames, tolerance, strict=strict, max_targets=max_targets, reserved=reserved
    )
    exact.spill()
    scale = np.abs(basis.weights).max(axis=0)
    scale[scale == 0] = 1.0
    weights = basis.weights / scale
    targets = basis.targets * scale[:, None]

    def error_of(w: np.ndarray) -> lowrank.Errors:
        return lowrank.measure(exact, w, targets, support.size)

    example_weights = weights[n_clip_frames:]
    return Encoding(
        support=support,
        targets=targets.reshape(-1, support.size, 3),
        frame_weights=weights,
        example_weights=example_weights,
        mixing=example_weights,  # live drivers: c(x) times the basis coefficients at the examples
        exact_error=basis.errors.max,
        error_of=error_of,
        name=basis.name,
        lower_bound=basis.lower_bound,
        sigma_range=ranges.sigma,
        condition_range=ranges.condition,
        condition_note=None if ranges.note is None else ranges.note[1],
    )
