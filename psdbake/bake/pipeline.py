"""The bake: spec + rig + solver core -> new targets, driver curves and metadata.

Stages (each timed for the report): ``load`` (glTF, spec, strip a previous bake),
``examples`` (poses, sculpts pulled back through the skin), ``solve`` (the PSD system),
``sample`` (clip frames -> pose features), ``encode`` (PSD targets, or the WPSD basis),
``targets`` (POSITION/NORMAL/TANGENT deltas written), ``curves`` (reduction, channel
merge), ``verify`` (error of what was written against the exact result, residuals at the
example poses), ``save``.

Error budget: ``tolerance`` (model units) bounds the max vertex error of the baked result
against exact PSD / WPSD at every sampled frame. WPSD spends half of it on the basis when
``output.max_targets`` allows (:mod:`psdbake.bake.encode_wpsd`); the curve reduction gets
what remains (for PSD, all of it, less float32 headroom). The verify stage measures the
error of the curves as written (float32, reduced), max and RMS per clip. Over the
tolerance, an explicit tolerance fails the bake (exit 1); ``tolerance: auto`` bakes the
best encoding within the budget and warns.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psdbake.bake import drivers, helpers_run, metadata, sculpt_checks, write
from psdbake.bake.encode import Encoding, encode_psd, encode_wpsd
from psdbake.bake.examples import (
    NOISE_FLOOR,
    Example,
    residual,
    resolve_examples,
    stacked_correctives,
)
from psdbake.bake.normals import (
    detect_normal_scheme,
    normal_deltas,
    normal_deltas_shared,
    tangent_deltas,
    weld_groups,
)
from psdbake.bake.report import BakeReport, ClipReport, ExampleReport
from psdbake.bake.rigging import BakeRig, PoseSpaceBinding, bind_pose_space, load_rig
from psdbake.bake.spec import Spec, load_spec
from psdbake.bake.threads import fixed_blas_threads, worker_count
from psdbake.errors import BakeFailed, GltfError, InputError, SolveError, SpecError
from psdbake.gltf.compression import decompressed_note, save_compressed
from psdbake.gltf.document import Document, load
from psdbake.psd.solve import IllConditionedWarning, PSDSolver
from psdbake.psd.solve import build as build_psd
from psdbake.psd.solve import solve as solve_psd
from psdbake.rig.clips import Clip, find_clip, sample_clip
from psdbake.rig.mesh import find_mesh

#: tolerance: auto = this fraction of the bind-pose bounding-box diagonal
AUTO_TOLERANCE = 1e-4
#: with the basis over the tolerance (auto), the share the curve reduction still gets
OVER_BUDGET_REDUCTION = 0.05
#: share of the remaining tolerance the curve reduction may use (the rest absorbs float32)
REDUCTION_SHARE = 0.9
#: driver weights outside [-WEIGHT_SLACK, 1 + WEIGHT_SLACK] are reported
WEIGHT_SLACK = 0.5
#: targets beyond which some engines' fixed morph paths drop targets (glTF's minimum of
#: 8 morphed attributes; three.js WebGL1 and older engines)
ENGINE_TARGET_LIMIT = 8
#: share of the tolerance allowed for the chord error between two driver samples
REFINE_SHARE = 0.5
#: at most this many halvings of the sample spacing (30 Hz -> 960 Hz)
REFINE_DEPTH = 5
#: normal deltas share one region when the targets' union of moved vertices is at most
#: this many times the largest target's (else each target gets its own, smaller region)
SHARED_REGION = 2

Stage = Callable[[str], object]


@dataclass
class Prepared:
    """Everything resolved before anything is written (what ``psdbake check`` verifies)."""

    doc: Document
    spec: Spec
    rig: BakeRig
    binding: PoseSpaceBinding
    examples: list[Example]
    solver: PSDSolver
    clips: list[Clip]
    tolerance: float
    stripped: bool
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ClipFrames:
    clip: Clip
    times: np.ndarray
    features: np.ndarray


class _Timer:
    def __init__(self, on_stage: Stage | None) -> None:
        self.seconds: dict[str, float] = {}
        self.on_stage = on_stage

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        if self.on_stage is not None:
            self.on_stage(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def prepare(doc: Document, spec: Spec, timer: _Timer | None = None) -> Prepared:
    """Resolve the rig, the pose space, the examples and the PSD system (no writing)."""
    timer = timer or _Timer(None)
    with timer("load"):
        try:
            mesh_index = find_mesh(doc, spec.mesh)
        except GltfError as exc:
            raise spec.error("mesh", f"{exc.message} in {doc.path}") from None
        stripped = write.strip_bake(doc, mesh_index)
        notes = (
            [
                f"replaced the previous psdbake bake of mesh {mesh_index} ({stripped} "
                "targets with their driver curves); a bake holds every region of a mesh, "
                "so put all its examples in one spec"
            ]
            if stripped
            else []
        )
        if spec.output.compression == "none":
            notes += decompressed_note(doc)
        rig = load_rig(doc, mesh_index)
        binding = bind_pose_space(spec, rig)
        tolerance = (
            AUTO_TOLERANCE * rig.bbox_diagonal()
            if spec.output.tolerance == "auto"
            else float(spec.output.tolerance)
        )
        if not tolerance > 0:
            raise spec.error(
                "output.tolerance", f"mesh {rig.mesh.name!r} has no extent: give a tolerance"
            )
        clips = _selected_clips(spec, rig)
    with timer("examples"):
        examples = resolve_examples(rig, spec, tolerance)
        notes += [n for e in examples for n in e.notes]
        sculpt_checks.check_pose_space(spec, binding, rig, examples)
        notes += sculpt_checks.pose_warnings(rig, spec, examples, tolerance)
    with timer("solve"), _in_spec(spec):
        solver = _solve_psd(spec, binding, rig, examples, notes)
    return Prepared(
        doc, spec, rig, binding, examples, solver, clips, tolerance, bool(stripped), notes
    )


@contextmanager
def _in_spec(spec: Spec) -> Iterator[None]:
    """Name the spec in solver errors (duplicate poses, singular systems, bad options)."""
    try:
        yield
    except (SolveError, InputError) as exc:
        if exc.path is not None:
            raise
        raise SpecError(exc.message, path=spec.path) from None


def _selected_clips(spec: Spec, rig: BakeRig) -> list[Clip]:
    if spec.output.animations == "all":
        return list(rig.clips)
    out: list[Clip] = []
    for i, ref in enumerate(spec.output.animations):
        try:
            clip = find_clip(rig.clips, ref)
        except InputError as exc:
            raise spec.error(f"output.animations[{i}]", exc.message) from None
        if any(c.index == clip.index for c in out):
            raise spec.error(f"output.animations[{i}]", f"animation {clip.name!r} is listed twice")
        out.append(clip)
    return out


def _solve_psd(
    spec: Spec, binding: PoseSpaceBinding, rig: BakeRig, examples: list[Example], notes: list[str]
) -> PSDSolver:
    """The cardinal PSD system over the examples (also the WPSD drivers' live fallback)."""
    s = spec.solver
    features = np.concatenate([binding.features(rig, e.pose) for e in examples])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IllConditionedWarning)
        system = build_psd(
            features,
            [e.name for e in examples],
            space=binding.space,
            kernel=s.kernel,
            sigma=None if s.sigma == "auto" else float(s.sigma),
            degree=s.polynomial,
            ridge=s.regularization,
            include_rest=s.rest_example,
            clamp=s.clamp,
            normalize=s.normalize_mode() if s.method == "psd" else "none",
            falloff=s.falloff,
        )
        solver = solve_psd(system)
    notes += [str(w.message) for w in caught]
    return solver


def _solver_correctives(solver: PSDSolver, examples: list[Example], vertices: int) -> np.ndarray:
    """(N, V, 3) correctives in solver order (rest first when present, zeros): the block
    the examples' correctives already live in when its layout is that (no copy)."""
    offset = 0 if solver.rest_index is None else 1
    block = stacked_correctives(examples)
    if block is not None and offset == 1 and block.shape == (solver.n_examples, vertices, 3):
        return block
    out = np.zeros((solver.n_examples, vertices, 3))
    for k, e in enumerate(examples):
        out[k + offset] = e.corrective
    return out


def _largest_moves(correctives: np.ndarray, block: int = 65536) -> np.ndarray:
    """max_i |d_ki| per example of (N, V, 3) correctives, in vertex blocks; sqrt of the
    largest squared length, which is the largest length bit for bit (sqrt is monotonic
    and correctly rounded), with the squares summed in ``np.linalg.norm``'s order."""
    out = np.zeros(correctives.shape[0])
    for s in range(0, correctives.shape[1], block):
        c = correctives[:, s : s + block]
        sq = (c[..., 0] * c[..., 0] + c[..., 1] * c[..., 1]) + c[..., 2] * c[..., 2]
        out = np.maximum(out, sq.max(axis=1, initial=0.0))
    return np.sqrt(out)


def _clip_frames(prep: Prepared, scale: np.ndarray) -> list[ClipFrames]:
    """Sample times per clip: keyframes + the sample-rate grid, refined where needed.

    Engines interpolate the weights linearly between keys, but c(x(t)) is curved, so a
    30 Hz grid alone bounds the error only *at* the samples. Between two samples the chord
    error is measured at the midpoint (vertex units: sum_k |c_k - lerp_k| * scale_k, the
    PSD cardinal weights weighting each example's largest displacement) and the midpoint
    is added where it exceeds the tolerance share, up to REFINE_DEPTH halvings.
    """
    out = []
    limit = REFINE_SHARE * prep.tolerance
    for clip in prep.clips:
        times = drivers.sample_times(
            clip.keyframe_times(), clip.start, clip.duration, prep.spec.output.sample_rate
        )
        times = _with_step_edges(clip, times)
        weights = prep.solver.evaluate(_features_at(prep, clip, times))
        for _ in range(REFINE_DEPTH):
            mid = 0.5 * (times[:-1] + times[1:])
            mid32 = mid.astype(np.float32).astype(np.float64)
            usable = (mid32 > times[:-1]) & (mid32 < times[1:])
            if not usable.any():
                break
            w_mid = prep.solver.evaluate(_features_at(prep, clip, mid32[usable]))
            chord = 0.5 * (weights[:-1][usable] + weights[1:][usable])
            bad = np.abs(w_mid - chord) @ scale > limit
            if not bad.any():
                break
            times = np.concatenate([times, mid32[usable][bad]])
            weights = np.concatenate([weights, w_mid[bad]])
            order = np.argsort(times, kind="stable")
            times, weights = times[order], weights[order]
        out.append(ClipFrames(clip, times, _features_at(prep, clip, times)))
    return out


def _with_step_edges(clip: Clip, times: np.ndarray) -> np.ndarray:
    """Add the float32 time just before every STEP key, so driver curves jump where the
    pose does (within one float32 step), as :func:`channels.merge_weights` makes existing
    STEP weights do; a LINEAR curve between two samples would otherwise ramp across it."""
    edges = [c.input[1:] for c in clip.channels if c.interpolation == "STEP"]
    if not edges:
        return times
    keys = np.unique(np.concatenate(edges)).astype(np.float32)
    before = np.nextafter(keys, np.float32(-np.inf)).astype(np.float64)
    return np.unique(np.concatenate([times, before[before >= times[0]]]))


def _features_at(prep: Prepared, clip: Clip, times: np.ndarray) -> np.ndarray:
    return prep.binding.features(prep.rig, sample_clip(prep.rig.skeleton, clip, times))


def _encode(prep: Prepared, frames: list[ClipFrames], correctives: np.ndarray) -> Encoding:
    clip_features = (
        np.concatenate([f.features for f in frames])
        if frames
        else np.zeros((0, prep.binding.space.n_features))
    )
    s = prep.spec.solver
    if s.method == "psd":
        return encode_psd(prep.solver, correctives, clip_features)
    example_features = prep.solver.features
    names = list(prep.solver.names)
    start = 0 if prep.solver.rest_index is None else 1
    # sigma auto: WPSD takes each weight row's own mean pairwise distance in its weighted
    # metric (a global sigma leaves vertices bound to one control near-singular).
    options = dict(
        kernel=s.kernel,
        sigma=None if s.sigma == "auto" else float(s.sigma),
        degree=s.polynomial,
        ridge=s.regularization,
        include_rest=s.rest_example,
        clamp=s.clamp,
        normalize=s.normalize_mode(),
        falloff=s.falloff,
    )
    return encode_wpsd(
        prep.binding.space,
        names[start:],
        example_features[start:],
        correctives,
        prep.binding.skin_weights(prep.rig),
        np.concatenate([clip_features, example_features]),
        clip_features.shape[0],
        tolerance=prep.tolerance,
        strict=prep.spec.output.tolerance != "auto",
        max_targets=prep.spec.output.max_targets,
        solver_options=options,
    )


def _target_data(prep: Prepared, enc: Encoding, names: list[str]) -> list[write.TargetData]:
    """Full-mesh POSITION deltas plus NORMAL/TANGENT deltas recomputed like the mesh's."""
    mesh = prep.rig.mesh
    scheme = None
    if mesh.normals is not None and mesh.triangles.size:
        scheme = detect_normal_scheme(mesh.positions, mesh.triangles, mesh.normals)
        if not scheme.reproduces:
            prep.warnings.append(
                f"the mesh's normals match no standard recipe (closest: {scheme.weighting}"
                f"{', welded' if scheme.weld else ''}, max {scheme.max_angle_deg:.2g} deg off);"
                " normal deltas carry the shape change onto them"
            )
    groups = weld_groups(mesh.positions) if scheme is not None and scheme.weld else None
    positions = np.zeros((len(names), mesh.vertex_count, 3))
    for m in range(len(names)):  # one target at a time: no second full-size copy
        # What is stored is float32: normals follow the stored shape, not the float64 one.
        positions[m, enc.support] = enc.targets[m].astype(np.float32)
    shared = None
    moved = np.any(positions != 0, axis=2)  # (M, V)
    union = int(moved.any(axis=0).sum())
    if scheme is not None and union <= SHARED_REGION * max(moved.sum(axis=1).max(initial=0), 1):
        # the targets share most of their support (a WPSD basis, or examples that all move
        # the same region): one region, one incidence matrix, the targets on both cores
        shared = normal_deltas_shared(
            mesh.positions,
            mesh.triangles,
            positions,
            scheme,
            groups=groups,
            workers=worker_count(),
        )
    out = []
    for m, name in enumerate(names):
        attrs = {"POSITION": positions[m]}
        if scheme is not None:
            dn = (
                shared[m]
                if shared is not None
                else normal_deltas(
                    mesh.positions, mesh.triangles, positions[m], scheme, groups=groups
                )
            )
            attrs["NORMAL"] = dn
            if mesh.tangents is not None and mesh.normals is not None:
                attrs["TANGENT"] = tangent_deltas(mesh.normals, mesh.tangents, dn)
        out.append(write.TargetData(name, attrs))
    return out


def _lerp_keys(times: np.ndarray, kept: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The stored (float32) LINEAR curves through the kept keys, at every sample time."""
    kt = times[kept].astype(np.float32).astype(np.float64)
    kv = values[kept].astype(np.float32).astype(np.float64)
    t = times.astype(np.float32).astype(np.float64)
    return (
        np.stack([np.interp(t, kt, kv[:, m]) for m in range(values.shape[1])], axis=1)
        if values.shape[1]
        else np.zeros((len(times), 0))
    )


def _write_curves(
    prep: Prepared, enc: Encoding, frames: list[ClipFrames]
) -> tuple[list[dict], list[ClipReport], list[np.ndarray]]:
    """Reduce each clip's target weights and merge them into its weights channels.

    Returns the channel records for the metadata, per-clip reports (errors filled in by
    the verify stage) and the baked (reduced, float32) weights at every sample.
    """
    mesh = prep.rig.mesh
    n_targets = enc.targets.shape[0]
    scale = np.sqrt((enc.targets**2).sum(axis=2)).max(axis=1)  # largest move per target
    budget = REDUCTION_SHARE * max(
        prep.tolerance - enc.exact_error, OVER_BUDGET_REDUCTION * prep.tolerance
    )
    records: list[dict] = []
    dead: list[int] = []

    def widen(clip: Clip, nodes: list[int], times: np.ndarray, values: np.ndarray) -> None:
        for node in nodes:
            default = prep.rig.skeleton.default_weights.get(node, mesh.default_weights)
            record, previous = write.widen_channel(
                prep.doc,
                clip.index,
                node,
                times,
                values,
                mesh.target_count,
                np.asarray(default, dtype=np.float64),
            )
            records.append(record)
            dead.extend(previous)

    reports, baked = [], []
    offset = 0
    for f in frames:
        w = enc.frame_weights[offset : offset + len(f.times)]
        offset += len(f.times)
        kept = drivers.reduce_keys(f.times, w, scale, budget)
        baked.append(_lerp_keys(f.times, kept, w))
        widen(f.clip, mesh.nodes, f.times[kept], w[kept])
        reports.append(ClipReport(f.clip.name, len(f.times), len(kept), 0.0, _weight_range(w), 0.0))
    # A clip outside output.animations that animates this mesh's weights must still write
    # every target: the new ones hold 0 there (their default).
    selected = {c.index for c in prep.clips}
    for clip in prep.rig.clips:
        if clip.index not in selected:
            animated = [
                n
                for n in mesh.nodes
                if write.find_weights_channel(prep.doc, clip.index, n) is not None
            ]
            widen(clip, animated, np.array([clip.start]), np.zeros((1, n_targets)))
    write.drop_unused_accessors(prep.doc, dead)
    return records, reports, baked


def bake_document(prep: Prepared, timer: _Timer | None = None) -> BakeReport:
    """Write the bake into ``prep.doc`` (in memory) and return the report."""
    timer = timer or _Timer(None)
    rig, spec = prep.rig, prep.spec
    mesh = rig.mesh
    correctives = _solver_correctives(prep.solver, prep.examples, mesh.vertex_count)
    with timer("sample"):
        example_scale = _largest_moves(correctives)
        frames = _clip_frames(prep, example_scale)
    with timer("encode"), _in_spec(spec):
        enc = _encode(prep, frames, correctives)
    n_targets = enc.targets.shape[0]
    if n_targets == 0 or not enc.support.size:
        raise SpecError(
            "no example moves any vertex (every corrective is below the noise "
            f"floor, {NOISE_FLOOR * prep.tolerance:.3g} model units): nothing "
            "to bake; are the sculpts the posed mesh itself?",
            path=spec.path,
        )
    if spec.output.encoding == "joints":  # helper joints instead of targets
        return helpers_run.bake_helpers(prep, frames, enc, timer)
    if spec.solver.method == "psd":
        names = [
            f"{spec.output.target_prefix}{n}"
            for k, n in enumerate(prep.solver.names)
            if k != prep.solver.rest_index
        ]
    else:
        names = [f"{spec.output.target_prefix}basis_{m}" for m in range(n_targets)]
    bytes_before = sum(len(b) for b in prep.doc.buffers)
    with timer("targets"):
        targets = _target_data(prep, enc, names)
        first = write.add_targets(
            prep.doc, mesh.index, mesh.primitive_ranges, targets, sparse=spec.output.sparse
        )
        created = write.extend_target_lists(
            prep.doc, mesh.index, mesh.nodes, mesh.target_names, names
        )
    with timer("curves"):
        records, clip_reports, baked_weights = _write_curves(prep, enc, frames)
    with timer("verify"):
        _clip_errors(enc, baked_weights, clip_reports, frames)
        example_reports = _example_reports(prep, enc)
    drivers_meta = metadata.driver_block(prep.solver, prep.binding, rig, enc.mixing)
    block = metadata.bake_block(
        method=spec.solver.method,
        first=first,
        names=names,
        nodes=mesh.nodes,
        created=created,
        channels=records,
        drivers=drivers_meta,
        wpsd_encoding=None if spec.solver.method == "psd" else enc.name,
    )
    prep.doc.json["meshes"][mesh.index].setdefault("extras", {})[write.META_KEY] = block
    report = BakeReport(
        method=spec.solver.method,
        mesh=mesh.name,
        vertices=mesh.vertex_count,
        tolerance=prep.tolerance,
        sigma=prep.solver.sigma,
        kernel=prep.solver.kernel,
        condition=prep.solver.condition,
        targets_added=n_targets,
        total_targets=mesh.target_count + n_targets,
        bytes_added=sum(len(b) for b in prep.doc.buffers) - bytes_before,
        encoding_error=enc.exact_error,
        encoding_bound=enc.lower_bound,
        wpsd_encoding=None if spec.solver.method == "psd" else enc.name,
        max_bake_error=max([c.max_error for c in clip_reports], default=0.0),
        examples=example_reports,
        clips=clip_reports,
        rebaked=prep.stripped,
        warnings=list(prep.warnings),
    )
    _collect_warnings(prep, report)
    _check_contract(prep, enc, report)
    return report


def _check_contract(prep: Prepared, enc: Encoding, report: BakeReport) -> None:
    """Dead correctives warned; lost WPSD correctives (unless accepted) and a bake error
    over the tolerance fail with the report attached (:class:`ReportedFailure`)."""
    spec = prep.spec
    if spec.solver.method == "psd":
        report.warnings += sculpt_checks.dead_correctives(
            [e.name for e in prep.examples], enc.frame_weights, len(prep.clips)
        )
    lost = []
    if report.method == "wpsd":
        # a basis over the tolerance (auto, budget-bound) misses the examples by its own
        # error, already reported and warned: only what exceeds that is a lost corrective
        over = enc.exact_error if enc.exact_error > prep.tolerance else 0.0
        lost = sculpt_checks.lost_correctives(report, prep.tolerance + over, spec)
    report.warnings += lost
    if lost and spec.output.lost_correctives == "fail":
        more = f" (and {len(lost) - 1} more examples)" if len(lost) > 1 else ""
        raise ReportedFailure(f"{lost[0]}{more}", report)
    if report.max_bake_error > prep.tolerance and spec.output.tolerance != "auto":
        raise ReportedFailure(
            f"baked result is {report.max_bake_error:.3g} from exact "
            f"{spec.solver.method.upper()}, over the tolerance "
            f"{prep.tolerance:.3g}",
            report,
        )


class ReportedFailure(BakeFailed):
    """A failed bake (exit 1) that still has its report (``report.error`` says why), so
    ``--report`` and ``--json`` can explain the failure."""

    def __init__(self, message: str, report: BakeReport) -> None:
        super().__init__(message)
        self.report = report
        report.ok, report.error = False, message


def _clip_errors(
    enc: Encoding, baked: list[np.ndarray], reports: list[ClipReport], frames: list[ClipFrames]
) -> None:
    """Per clip: max vertex error (and per frame) and RMS vertex error over its samples and
    the support vertices (the vertices any example moves), of the baked curves against
    exact."""
    if not baked:
        return
    errors = enc.error_of(np.concatenate(baked))
    offset, count = 0, max(enc.support.size, 1)
    for report, f in zip(reports, frames, strict=True):
        part = slice(offset, offset + report.samples)
        report.max_error = float(errors.frame_max[part].max(initial=0.0))
        report.frame_times, report.frame_errors = f.times.tolist(), errors.frame_max[part].tolist()
        report.rms_error = float(np.sqrt(errors.frame_sumsq[part].sum() / (report.samples * count)))
        offset += report.samples


def _weight_range(w: np.ndarray) -> tuple[float, float]:
    return (float(w.min(initial=0.0)), float(w.max(initial=0.0)))


def _example_reports(prep: Prepared, enc: Encoding) -> list[ExampleReport]:
    """Residual at each example's pose of the baked targets (float32) driven by the
    example's exact target weights, against the sculpt. The examples are independent and
    each is computed the same way on any thread: :func:`worker_count` threads take them."""
    mesh = prep.rig.mesh
    stored = enc.targets.astype(np.float32).astype(np.float64)
    offset = 0 if prep.solver.rest_index is None else 1

    def one(k: int) -> ExampleReport:
        e = prep.examples[k]
        delta = np.zeros((mesh.vertex_count, 3))
        if enc.support.size:
            delta[enc.support] = np.tensordot(enc.example_weights[k + offset], stored, axes=1)
        inv = e.inversion
        return ExampleReport(
            name=e.name,
            source=e.source,
            residual=residual(prep.rig, e, delta),
            vertices_touched=int(np.any(e.corrective != 0, axis=1).sum()),
            regularized_vertices=0 if inv is None else int(inv.regularized.size),
            worst_condition=None
            if inv is None
            else float(np.max(inv.condition[np.isfinite(inv.condition)], initial=1.0)),
        )

    workers = worker_count()
    if workers > 1 and len(prep.examples) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(one, range(len(prep.examples))))
    return [one(k) for k in range(len(prep.examples))]


def _collect_warnings(prep: Prepared, report: BakeReport) -> None:
    for e in report.examples:
        if e.regularized_vertices:
            report.warnings.append(
                f"example {e.name!r}: {e.regularized_vertices} vertices have a near-singular "
                f"skin blend (worst condition {e.worst_condition:.3g}); their corrective was "
                "regularized"
            )
        if e.residual > prep.tolerance and report.method == "psd":
            report.warnings.append(
                f"example {e.name!r}: the baked mesh is {e.residual:.3g} from the sculpt at "
                f"its pose (tolerance {prep.tolerance:.3g}); see the inversion warnings"
            )
    for c in report.clips if report.method == "psd" else ():  # wpsd weights are a basis
        lo, hi = c.weight_range
        if lo < -WEIGHT_SLACK or hi > 1 + WEIGHT_SLACK:
            report.warnings.append(
                f"clip {c.name!r}: driver weights reach [{lo:.3g}, {hi:.3g}], far outside "
                "[0, 1]: examples close together for this sigma ring between them; consider "
                "solver.clamp, examples farther apart, or a different sigma"
            )
    if report.max_bake_error > prep.tolerance:  # only with tolerance: auto (else it fails)
        worst = max(report.clips, key=lambda c: c.max_error)
        report.warnings.append(
            f"the baked result is {report.max_bake_error:.3g} from exact "
            f"{report.method.upper()} (clip {worst.name!r}, RMS {worst.rms_error:.3g}), over "
            f"1e-4 of the bounding-box diagonal ({prep.tolerance:.3g}) with "
            f"{report.targets_added} targets (output.max_targets "
            f"{prep.spec.output.max_targets}; no encoding with as many targets does better "
            f"than {report.encoding_bound:.3g}): raise output.max_targets"
        )
    if report.total_targets > ENGINE_TARGET_LIMIT:
        report.warnings.append(
            f"mesh {report.mesh!r} now has {report.total_targets} morph targets; engines "
            f"limited to {ENGINE_TARGET_LIMIT} active targets (the glTF minimum, WebGL1 "
            "paths) may drop some; three.js (WebGL2) and Babylon.js have no fixed cap"
        )


# --------------------------------------------------------------------------- files


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_file(input_path: Path, spec_path: Path) -> Prepared:
    """Validate the spec against the file (everything up to the solve); writes nothing."""
    spec = load_spec(spec_path)
    return prepare(load(input_path), spec)


def bake_file(
    input_path: Path,
    spec_path: Path,
    output_path: Path,
    *,
    force: bool = False,
    on_stage: Stage | None = None,
) -> BakeReport:
    """Bake ``input_path`` with ``spec_path`` into ``output_path`` (written atomically)."""
    input_path, spec_path, output_path = Path(input_path), Path(spec_path), Path(output_path)
    if _same_file(input_path, output_path) and not force:
        raise InputError("output is the input file; pass --force to overwrite it", path=output_path)
    if output_path.suffix.lower() not in (".glb", ".gltf"):
        raise InputError("output must end in .glb or .gltf", path=output_path)
    timer = _Timer(on_stage)
    with timer("load"):
        spec = load_spec(spec_path)
        if spec.output.compression == "meshopt" and output_path.suffix.lower() != ".glb":
            raise spec.error("output.compression", "meshopt needs a .glb output")
        doc = load(input_path)
    with fixed_blas_threads():  # the same bytes whatever the BLAS thread count
        prep = prepare(doc, spec, timer)
        try:
            report = bake_document(prep, timer)
        except ReportedFailure as failure:
            failure.report.seconds = dict(timer.seconds)
            failure.report.input, failure.report.spec = str(input_path), str(spec_path)
            raise
    with timer("save"):
        save_compressed(prep.doc, output_path, spec.output.compression)
    report.seconds = dict(timer.seconds)
    report.input, report.spec, report.output = str(input_path), str(spec_path), str(output_path)
    report.read_files = (
        [str(p) for p in doc.resources]
        + [str(spec_path)]
        + [e.source for e in prep.examples if e.sculpt is not None]
    )
    return report
