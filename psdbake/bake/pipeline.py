"""The bake: spec + rig + solver core -> new targets, driver curves and metadata.

Stages (each timed for the report), in the order they run: ``load`` (glTF, spec, strip a
previous bake), ``examples`` (poses, sculpts pulled back through the skin), ``solve`` (the
PSD system), ``sample`` (clip frames -> pose features), ``encode`` (PSD targets, or the WPSD
basis), ``verify`` (first part: the residuals at the example poses, before any output
buffer is held), ``targets`` (POSITION/NORMAL/TANGENT deltas written), ``curves`` (reduction,
channel merge), ``verify`` (second part: the error as written, per clip: the contract),
``output.live``, ``save``.

Error budget: ``tolerance`` (model units) bounds the max vertex error of the baked result
against exact PSD / WPSD at every sampled frame. WPSD spends half of it on the basis when
``output.max_targets`` allows (:mod:`psdbake.bake.encode.wpsd`); the curve reduction gets
what remains (for PSD, all of it, less float32 headroom). The verify stage measures the
error of the curves as written (float32, reduced), max and RMS per clip. Over the
tolerance, an explicit tolerance fails the bake (exit 1); ``tolerance: auto`` bakes the
best encoding within the budget and warns.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from psdbake.bake.curves import drivers
from psdbake.bake.curves.frames import clip_frames, largest_moves, selected_clips
from psdbake.bake.encode.encoding import Encoding
from psdbake.bake.encode.posed_bound import posed_bound
from psdbake.bake.encode.psd import encode_psd
from psdbake.bake.encode.psd_system import solve_psd_system
from psdbake.bake.encode.unit import basis_cap, written
from psdbake.bake.encode.wpsd import encode_wpsd
from psdbake.bake.encode.wpsd_scale import wpsd_options
from psdbake.bake.examples import angle_checks, pose_checks
from psdbake.bake.examples.correctives import (
    Example,
    auto_tolerance,
    nothing_to_bake,
    release_correctives,
    resolve_examples,
    stacked_correctives,
)
from psdbake.bake.gpu.assemble import write_live_outputs
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.spec.model import AUTO_TOLERANCE, Spec
from psdbake.bake.spec.rigging import bind_pose_space, load_rig
from psdbake.bake.spec.strict import enforce as enforce_strict
from psdbake.bake.state import ClipFrames, Prepared, Stage, Timer
from psdbake.bake.targets.stream import PendingScheme, detect_soon, write_targets
from psdbake.bake.threads import fixed_blas_threads
from psdbake.bake.verify import (
    ReportedFailure,
    check_contract,
    clip_errors,
    clip_warnings,
    collect_warnings,
    example_reports,
    weak_correctives,
    weight_range,
)
from psdbake.bake.write import document as write
from psdbake.bake.write import live, metadata
from psdbake.bake.write.report import BakeReport, ClipReport
from psdbake.errors import GltfError, InputError, SolveError, SpecError
from psdbake.files import Transaction
from psdbake.gltf.compression import decompressed_note, save_compressed
from psdbake.gltf.document import Document, load
from psdbake.psd.solve import PSDSolver
from psdbake.rig.clips import Clip
from psdbake.rig.mesh import find_mesh

#: with the basis over the tolerance (auto), the share the curve reduction still gets
OVER_BUDGET_REDUCTION = 0.05
#: share of the remaining tolerance the curve reduction may use (the rest absorbs float32)
REDUCTION_SHARE = 0.9


def prepare(doc: Document, spec: Spec, timer: Timer | None = None) -> Prepared:
    """Resolve the rig, the pose space, the examples and the PSD system (no writing)."""
    timer = timer or Timer(None)
    with timer("load"):
        try:
            mesh_index = find_mesh(doc, spec.mesh)
        except GltfError as exc:
            raise spec.error("mesh", f"{exc.message} in {doc.path}") from None
        stripped = write.strip_bake(doc, mesh_index)
        replaced = (
            f"replaced the previous psdbake bake of mesh {mesh_index} ({stripped} targets "
            "with their driver curves); a bake holds every region of a mesh, so put all its "
            "examples in one spec"
        )
        notes = [replaced] if stripped else []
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
        clips = selected_clips(spec, rig)
    with timer("examples"):
        moves = np.zeros(rig.mesh.vertex_count)  # the pose checks' sample, from the pass
        examples = resolve_examples(rig, spec, tolerance, moves)
        notes += [n for e in examples for n in e.notes]
        pose_checks.check_pose_space(spec, binding, rig, examples)
        notes += angle_checks.unit_hints(spec, binding)
        notes += pose_checks.pose_warnings(rig, spec, examples, tolerance, moves)
        if spec.output.tolerance == "auto":  # the bake's: scaled to what the sculpts correct
            tolerance = auto_tolerance(tolerance, examples)
    with timer("solve"), _in_spec(spec):
        solver = solve_psd_system(spec, binding, rig, examples, notes, tolerance)
    with timer("examples"):  # the angle check, after the solve's duplicate-pose errors
        angle_checks.check_angles(rig, spec, binding, examples, tolerance)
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


def _encode(
    prep: Prepared, frames: list[ClipFrames], correctives: np.ndarray
) -> tuple[Encoding, int | None, float | None]:
    """The encoding, (WPSD with solver.bound) how many vertices the bound shortened, and
    (WPSD with sigma: auto) the kernel-scale multiple leave-one-out chose."""
    clip_features = (
        np.concatenate([f.features for f in frames])
        if frames
        else np.zeros((0, prep.binding.space.n_features))
    )
    s = prep.spec.solver
    if s.method == "psd":
        return encode_psd(prep.solver, correctives, clip_features), None, None
    example_features = prep.solver.features
    names = list(prep.solver.names)
    start = 0 if prep.solver.rest_index is None else 1
    skin_weights = prep.binding.skin_weights(prep.rig)
    options, scale = wpsd_options(prep, correctives, skin_weights)
    encoded = np.concatenate([clip_features, example_features])
    # the shader of output.live: gpu evaluates the plain limit b_i: so does its bake
    between = None if prep.spec.output.live == "gpu" else encoded
    bound = posed_bound(prep, frames, correctives, between) if s.bound_mode() else None
    enc = encode_wpsd(
        prep.binding.space,
        names[start:],
        example_features[start:],
        correctives,
        skin_weights,
        encoded,
        clip_features.shape[0],
        tolerance=prep.tolerance,
        strict=prep.spec.output.tolerance != "auto",
        max_targets=basis_cap(prep.spec),
        reserved=prep.spec.output.max_targets - basis_cap(prep.spec),
        solver_options=options,
        bound=None if bound is None else bound.apply,
    )
    return enc, None if bound is None else bound.vertices_shortened, scale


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
    # largest move per target, one target at a time (no (M, S, 3) square held)
    scale = np.array([np.sqrt((t**2).sum(axis=1)).max() for t in enc.targets])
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
        # span: the kept keys, the curve as written (what inspect --curves reads back)
        span, signed = weight_range(w[kept]), w if enc.unit is None else enc.unit.signed(w)
        reports.append(ClipReport(f.clip.name, len(f.times), len(kept), 0.0, span, 0.0))
        reports[-1].signed_range = weight_range(signed)
    # A clip outside output.animations that animates this mesh's weights must still write
    # every target: the new ones hold their default there (the rest pose).
    selected = {c.index for c in prep.clips}
    for clip in prep.rig.clips:
        if clip.index not in selected:
            animated = [
                n
                for n in mesh.nodes
                if write.find_weights_channel(prep.doc, clip.index, n) is not None
            ]
            widen(clip, animated, np.array([clip.start]), enc.defaults[None, :n_targets])
    write.drop_unused_accessors(prep.doc, dead)
    return records, reports, baked


def bake_document(prep: Prepared, timer: Timer | None = None) -> BakeReport:
    """Write the bake into ``prep.doc`` (in memory) and return the report."""
    # the normal scheme needs only the bind mesh: detected beside the stages before targets
    with detect_soon(prep, enabled=prep.spec.output.encoding != "joints") as scheme:
        return _bake_stages(prep, timer or Timer(None), scheme)


def _bake_stages(prep: Prepared, timer: Timer, scheme: PendingScheme | None) -> BakeReport:
    """The stages after :func:`prepare`: sample, encode, verify, targets, curves."""
    rig, spec, mesh = prep.rig, prep.spec, prep.rig.mesh
    correctives = _solver_correctives(prep.solver, prep.examples, mesh.vertex_count)
    with timer("sample"):
        example_scale = largest_moves(correctives)
        frames = clip_frames(prep, example_scale)
    with timer("encode"), _in_spec(spec):
        enc, bounded, sigma_scale = _encode(prep, frames, correctives)
    if enc.targets.shape[0] == 0 or not enc.support.size:
        raise nothing_to_bake(spec, prep.tolerance)
    if spec.output.encoding == "joints":  # helper joints instead of targets (scipy.spatial)
        from psdbake.bake.joints import run as joints  # here: a PSD bake imports none of it

        report = joints.bake_helpers(prep, frames, enc, timer)
        report.bounded_vertices, report.sigma_scale = bounded, sigma_scale
        _kernel_used(report, enc)
        return report
    if spec.solver.method == "psd":  # enc.targets holds every non-zero corrective row
        prep.examples = release_correctives(prep.examples)
        correctives = correctives[:0].copy()  # frees the (1 + N, V, 3) block: 400 MB at 500k x 32
    enc, names = written(prep, enc)
    n_targets = len(names)
    with timer("verify"):  # the example residuals first: no output buffer is held yet
        examples_report = example_reports(prep, enc)
    bytes_before = sum(len(b) for b in prep.doc.buffers)
    with timer("targets"):
        first = write_targets(prep, enc, names, sparse=spec.output.sparse, pending=scheme)
        created = write.extend_target_lists(
            prep.doc, mesh.index, mesh.nodes, mesh.target_names, names, enc.defaults
        )
    with timer("curves"):
        records, clip_reports, baked_weights = _write_curves(prep, enc, frames)
    with timer("verify"):
        clip_errors(enc, baked_weights, clip_reports, frames)
    drivers_meta = live.driver_block(
        prep.solver, prep.binding, rig, enc.mixing, prep.examples, enc.defaults
    )
    block = metadata.bake_block(
        method=spec.solver.method,
        first=first,
        names=names,
        nodes=mesh.nodes,
        node_names=[prep.doc.json["nodes"][n].get("name") or "" for n in mesh.nodes],
        created=created,
        channels=records,
        drivers=drivers_meta,
        wpsd_encoding=None if spec.solver.method == "psd" else enc.name,
        weights=spec.output.weights,
        constant=names[-1] if enc.unit is not None and enc.unit.constant else "",
        unit=None if enc.unit is None else (enc.unit.low, enc.unit.span),
    )
    prep.doc.json["meshes"][mesh.index].setdefault("extras", {})[write.META_KEY] = block
    write_live_outputs(prep, block, correctives, sigma_scale, scheme)
    report = BakeReport(
        **prep.report_head(),
        targets_added=n_targets,
        weights=spec.output.weights,
        constant_target=enc.unit is not None and enc.unit.constant,
        total_targets=mesh.target_count + n_targets,
        bytes_added=sum(len(b) for b in prep.doc.buffers) - bytes_before,
        encoding_error=enc.exact_error,
        encoding_bound=enc.lower_bound,
        wpsd_encoding=None if spec.solver.method == "psd" else enc.name,
        bounded_vertices=bounded,
        sigma_scale=sigma_scale,
        max_bake_error=max([c.max_error for c in clip_reports], default=0.0),
        examples=examples_report,
        clips=clip_reports,
        rebaked=prep.stripped,
        warnings=list(prep.warnings),
    )
    _kernel_used(report, enc)
    collect_warnings(prep, report)
    check_contract(prep, enc, report)  # dead correctives warned (check's order), then weak
    report.warnings += weak_correctives(prep, enc.frame_weights, frames)
    return report


def _kernel_used(report: BakeReport, enc: Encoding) -> None:
    """WPSD: the report's sigma and condition are the rows' (the largest width, the
    highest condition number) with their ranges, not the PSD system's (report.py)."""
    if enc.sigma_range is not None and enc.condition_range is not None:
        report.sigma, report.condition = enc.sigma_range[1], enc.condition_range[1]
        report.sigma_range, report.condition_range = enc.sigma_range, enc.condition_range
    if enc.condition_note is not None:
        report.warnings.append(enc.condition_note)


# --------------------------------------------------------------------------- files


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_file(input_path: Path, spec_path: Path, *, strict: bool = False) -> Prepared:
    """Validate the spec against the file (up to the solve, and the clips); writes nothing."""
    spec = load_spec(spec_path)
    prep = prepare(load(input_path), spec)
    prep.warnings += clip_warnings(prep)  # what bake warns from the clips, check warns too
    enforce_strict(prep.warnings, spec, strict)
    return prep


def bake_file(
    input_path: Path,
    spec_path: Path,
    output_path: Path,
    *,
    force: bool = False,
    on_stage: Stage | None = None,
    transaction: Transaction | None = None,
    strict: bool = False,
) -> BakeReport:
    """Bake ``input_path`` with ``spec_path`` into ``output_path`` (written atomically).

    With ``transaction`` the output's files are only staged in it (the caller commits them
    with its report and depfile); without, they are committed here. ``strict``: as check."""
    input_path, spec_path, output_path = Path(input_path), Path(spec_path), Path(output_path)
    if _same_file(input_path, output_path) and not force:
        raise InputError("output is the input file; pass --force to overwrite it", path=output_path)
    if output_path.suffix.lower() not in (".glb", ".gltf"):
        raise InputError("output must end in .glb or .gltf", path=output_path)
    timer = Timer(on_stage)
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
    enforce_strict(report.warnings, spec, strict)
    with timer("save"), Transaction(GltfError) as own:
        tx = own if transaction is None else transaction
        save_compressed(prep.doc, output_path, spec.output.compression, transaction=tx)
        if transaction is None:
            own.commit()
    report.seconds = dict(timer.seconds)
    report.input, report.spec, report.output = str(input_path), str(spec_path), str(output_path)
    report.read_files = (  # as given (symlinks kept): what a build system knows them by
        [str(p) for p in doc.resources]
        + [str(spec_path)]
        + [e.source for e in prep.examples if e.sculpt is not None]
    )
    return report
