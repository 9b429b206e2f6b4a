"""The verify stage: the bake's error measured against its contract, and its warnings.

The tolerance (model units) bounds the max vertex error of what was written (float32,
reduced curves) against the exact PSD / WPSD result at every sampled frame; the example
residuals say how far each example's baked result is from its sculpt at its own pose.
A bake that misses the tolerance it was given fails (exit 1) after its report is built.

Also the warnings about what the clips make of the examples (:func:`clip_warnings`, which
``check`` runs too): driver weights far outside [0, 1], correctives no clip drives, and
correctives the clips barely play (:func:`weak_correctives`: a PSD example whose weight
never exceeds :data:`WEAK_WEIGHT`, with the controls that dilute it: every control the
example does not pose still counts in its pose-space distance, so where the clips move
such a control the example drifts away from every frame). And :func:`lost_correctives`,
the WPSD example whose corrective the bake cannot reproduce at its own pose, with the
vertices and joints that cause it.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from psdbake.bake.curves.frames import clip_frames, largest_moves
from psdbake.bake.encode.encoding import Encoding
from psdbake.bake.examples.correctives import Example, on_support, residual
from psdbake.bake.examples.pose_checks import spec_line
from psdbake.bake.sculpts.formats import release_pages
from psdbake.bake.spec.model import Spec
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.bake.state import ClipFrames, Prepared
from psdbake.bake.threads import worker_count
from psdbake.bake.write.report import BakeReport, ClipReport, ExampleReport
from psdbake.errors import BakeFailed
from psdbake.gltf.encoding import nonzero_rows
from psdbake.names import plural

#: targets beyond which some engines' fixed morph paths drop targets (glTF's minimum of
#: 8 morphed attributes; three.js WebGL1 and older engines)
ENGINE_TARGET_LIMIT = 8


def check_contract(prep: Prepared, enc: Encoding, report: BakeReport) -> None:
    """Dead correctives warned; lost WPSD correctives (unless accepted) and a bake error
    over the tolerance fail with the report attached (:class:`ReportedFailure`)."""
    spec = prep.spec
    if spec.solver.method == "psd":
        signed = enc.frame_weights if enc.unit is None else enc.unit.signed(enc.frame_weights)
        report.warnings += dead_correctives(
            [e.name for e in prep.examples], signed, len(prep.clips)
        )
    lost = []
    if report.method == "wpsd":
        # a basis over the tolerance (auto, budget-bound) misses the examples by its own
        # error, already reported and warned: only what exceeds that is a lost corrective
        over = enc.exact_error if enc.exact_error > prep.tolerance else 0.0
        lost = lost_correctives(prep, report, prep.tolerance + over)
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


def clip_errors(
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


def weight_range(w: np.ndarray) -> tuple[float, float]:
    """(min, max) of weights as stored (float32): given the kept keys, the figures that
    ``inspect --curves`` reads back from the file (a LINEAR curve's extremes are keys)."""
    stored = np.asarray(w, dtype=np.float32)
    return (float(stored.min(initial=0.0)), float(stored.max(initial=0.0)))


def example_reports(prep: Prepared, enc: Encoding) -> list[ExampleReport]:
    """Residual at each example's pose of the baked targets (float32) driven by the
    example's exact target weights, against the sculpt. The examples are independent and
    each is computed the same way on any thread: :func:`worker_count` threads take them."""
    mesh = prep.rig.mesh
    stored = enc.targets.astype(np.float32).astype(np.float64)
    offset = 0 if prep.solver.rest_index is None else 1
    # one (V, 3) delta per thread: off the support it stays zero, the support rows are
    # written for every example (a fresh array each time was 12 MB of page faults at 500k)
    local = threading.local()

    def one(k: int) -> ExampleReport:
        e = prep.examples[k]
        if e.corrective is None:  # released by the PSD bake: target k holds its rows
            touched = np.zeros(mesh.vertex_count, dtype=bool)
            touched[enc.support] = nonzero_rows(enc.targets[k])
            if e.sculpt is None:  # a morph-target example: its own pose is the reference
                rows = enc.targets[k] if enc.unit is None else enc.targets[k] / enc.unit.span[k]
                e = replace(e, corrective=on_support(mesh.vertex_count, enc.support, rows))
        else:
            touched = nonzero_rows(e.corrective)
        delta = getattr(local, "delta", None)
        if delta is None:
            delta = local.delta = np.zeros((mesh.vertex_count, 3))
        moved = touched.copy()
        if enc.support.size:  # the delta is zero off the support
            part = np.tensordot(enc.example_weights[k + offset], stored, axes=1)
            delta[enc.support] = part
            moved[enc.support] |= nonzero_rows(part)
        inv = e.inversion
        distance = residual(prep.rig, e, delta, moved)
        if e.sculpt is not None:  # its last reader: drop its mapped pages again
            release_pages(e.sculpt)
        return ExampleReport(
            name=e.name,
            source=e.source,
            residual=distance,
            vertices_touched=int(touched.sum()),
            regularized_vertices=0 if inv is None else int(inv.regularized.size),
            worst_condition=None if inv is None else inv.finite_condition,
        )

    workers = worker_count()
    if workers > 1 and len(prep.examples) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(one, range(len(prep.examples))))
    return [one(k) for k in range(len(prep.examples))]


def collect_warnings(prep: Prepared, report: BakeReport) -> None:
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
        report.warnings += weight_warnings(c.name, *(c.signed_range or c.weight_range))
    if report.max_bake_error > prep.tolerance:  # only with tolerance: auto (else it fails)
        worst = max(report.clips, key=lambda c: c.max_error)
        report.warnings.append(
            f"the baked result is {report.max_bake_error:.3g} from exact "
            f"{report.method.upper()} (clip {worst.name!r}, RMS {worst.rms_error:.3g}), over "
            f"the tolerance ({prep.tolerance:.3g}, auto) with "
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


def dead_correctives(names: Sequence[str], frame_weights: np.ndarray, clips: int) -> list[str]:
    """PSD targets whose driver weight stays at most 1e-9 over every clip frame."""
    if clips == 0 or frame_weights.size == 0:
        return []
    peak = np.abs(frame_weights).max(axis=0)
    return [
        f"example {n!r}: no clip drives its corrective (driver weight at most {p:.2g}); it "
        "plays only where live drivers evaluate the pose. Is its pose one the clips reach?"
        for n, p in zip(names, peak, strict=True)
        if p <= 1e-9
    ]


#: why an example's corrective is lost, by the normalization in effect. With ``bounded`` the
#: weights give up exactness where examples nearly coincide in a vertex's weighted metric:
#: measured on the 100k Gaussian chain, exact WPSD missed example ex_27 by 4.1e-4 with it,
#: by 2.0e-6 with above_one and by 2e-10 with wendland and above_one (bench/HISTORY.md)
LOST_BECAUSE = {
    "bounded": "normalize: bounded gives up exactness at examples that nearly coincide in a "
    "vertex's weighted metric (the likely cause); kernel: wendland keeps it, "
    "as does normalize: above_one (solver.bound still holds every vertex within its largest "
    "corrective, but far poses may get worse),",
}
LOST_OTHERWISE = "its vertices have no skin weight on the controls it moves; add controls,"


# ----------------------------------------------------------------------------- clips
#: an example whose driver weight stays under this over every baked clip frame is warned
WEAK_WEIGHT = 0.1
#: ... unless it stays under this (then it is dead, warned apart)
DEAD_WEIGHT = 1e-9
#: controls named per warning
NAMED = 4
#: PSD driver weights outside [-WEIGHT_SLACK, 1 + WEIGHT_SLACK] are reported
WEIGHT_SLACK = 0.5


def weak_correctives(
    prep: Prepared, frame_weights: np.ndarray, frames: Sequence[ClipFrames]
) -> list[str]:
    """Warnings for weak PSD correctives: ``frame_weights`` (F, K) per clip frame (the
    ``frames`` concatenated) and example (spec order). None for WPSD (its frame weights
    weigh a basis, not examples)."""
    if prep.spec.solver.method != "psd" or frame_weights.size == 0 or not frames:
        return []
    rig, binding, examples = prep.rig, prep.binding, prep.examples
    features = np.concatenate([f.features for f in frames])
    clip_of_frame = [f.clip.name for f in frames for _ in f.times]
    peak_frame = np.argmax(frame_weights, axis=0)
    peak = frame_weights[peak_frame, np.arange(frame_weights.shape[1])]
    clips = ", ".join(dict.fromkeys(clip_of_frame))
    slices = binding.space.slices
    names = [c.name for c in binding.controls]
    notes = []
    for k, e in enumerate(examples):
        if not DEAD_WEIGHT < peak[k] < WEAK_WEIGHT:
            continue
        own = binding.features(rig, e.pose)[0]
        at = features[peak_frame[k]]
        posed = [c for c, sl in enumerate(slices) if np.abs(own[sl]).max(initial=0.0) > 1e-9]
        away = np.array([float(np.linalg.norm(at[sl] - own[sl])) for sl in slices])
        others = [c for c in np.argsort(-away, kind="stable") if c not in posed and away[c] > 0]
        mine = ", ".join(names[c] for c in posed) or "none"
        if others:
            listed = ", ".join(names[c] for c in others[:NAMED])
            more = f" and {plural(len(others) - NAMED, 'more')}" if len(others) > NAMED else ""
            why = (
                f"the controls {listed}{more}, which its pose leaves at rest, are away from "
                f"it there and dilute it: list only the controls its sculpt depends on "
                f"({mine}), or add examples where those move"
            )
        else:
            why = "the clips never come near its pose: is it a pose they reach?"
        notes.append(
            f"example {e.name!r}: its corrective peaks at a weight of {peak[k]:.3g} over the "
            f"baked clips ({clips}), under {WEAK_WEIGHT:g}: {why}"
        )
    return notes


def weight_warnings(clip: str, lo: float, hi: float) -> list[str]:
    """A PSD clip whose driver weights leave [-WEIGHT_SLACK, 1 + WEIGHT_SLACK]."""
    if lo >= -WEIGHT_SLACK and hi <= 1 + WEIGHT_SLACK:
        return []
    return [
        f"clip {clip!r}: driver weights reach [{lo:.3g}, {hi:.3g}], far outside [0, 1]: "
        "examples close together for this sigma ring between them; consider solver.clamp, "
        "examples farther apart, or a different sigma"
    ]


def clip_warnings(prep: Prepared) -> list[str]:
    """What the bake warns about the examples from the clips (weights far outside [0, 1],
    dead and weak PSD correctives), for ``check``: the clips sampled as the bake samples
    them, the PSD weights at those frames (exact: the bake's figures are the reduced keys',
    within its tolerance)."""
    if prep.spec.solver.method != "psd" or not prep.clips:
        return []
    rest = [np.zeros(1)] if prep.solver.rest_index is not None else []
    # each example's largest move, the bake's bits (largest_moves works row by row)
    moves = [largest_moves(e.corrective[None]) for e in prep.examples if e.corrective is not None]
    frames = clip_frames(prep, np.concatenate(rest + moves))
    keep = [k for k in range(prep.solver.n_examples) if k != prep.solver.rest_index]
    weights = prep.solver.evaluate(np.concatenate([f.features for f in frames]))[:, keep]
    out, start = [], 0
    for f in frames:
        w = weights[start : start + len(f.times)]
        start += len(f.times)
        out += weight_warnings(f.clip.name, float(w.min(initial=0.0)), float(w.max(initial=0.0)))
    names = [e.name for e in prep.examples]
    out += dead_correctives(names, weights, len(prep.clips))
    return out + weak_correctives(prep, weights, frames)


# ----------------------------------------------------------------------------- WPSD
#: a vertex "sees" an example's pose through a control whose skin weight there exceeds this
SEEN_WEIGHT = 1e-3
#: joints named per lost-corrective message
NAMED_JOINTS = 3


def lost_correctives(prep: Prepared, report: BakeReport, tolerance: float) -> list[str]:
    """WPSD examples whose baked result misses the sculpt by more than ``tolerance``, with
    the cause and the fix that applies.

    WPSD measures each vertex's distance to an example over the controls that skin it
    (:meth:`~psdbake.bake.rigging.PoseSpaceBinding.skin_weights`). A sculpted vertex with
    no weight (under :data:`SEEN_WEIGHT`) on any control the example's pose moves sees that
    pose as the rest pose, so its corrective is lost there: the message counts those
    vertices and names the joints they are skinned to (most weight first, with the summed
    skin weight, in vertices, that each carries). When every
    sculpted vertex sees the pose, the normalization is the likely cause
    (:data:`LOST_BECAUSE`). With ``output.lost_correctives:
    warn`` set, the message does not suggest setting it."""
    spec, rig, binding = prep.spec, prep.rig, prep.binding
    weights = None
    out = []
    for k, e in enumerate(report.examples):
        if e.residual <= tolerance:
            continue
        if weights is None:
            weights = binding.skin_weights(rig)
        blind = _blind(rig, binding, prep.examples[k], weights)
        out.append(lost_message(spec, k, e.name, e.residual, tolerance, blind))
    return out


def lost_message(
    spec: Spec,
    k: int,
    name: str,
    residual: float,
    tolerance: float,
    blind: tuple[int, int, str, str] | None,
) -> str:
    """The message for example ``k`` (see :func:`lost_correctives`); ``blind`` as
    :func:`_blind` gives it."""
    head = (
        f"{spec_line(spec, k)}: example {name!r}: WPSD loses its corrective (the baked "
        f"mesh is {residual:.3g} from the sculpt at its pose, tolerance {tolerance:.3g})"
    )
    if blind is None:
        why = LOST_BECAUSE.get(spec.solver.normalize_mode(), LOST_OTHERWISE)
        fix = f"{why} use method: psd"
    else:
        count, moved, joints, posed = blind
        fix = (
            f"{count} of its {moved} sculpted vertices are skinned to {joints}, not to "
            f"the controls its pose moves ({posed}), so WPSD sees them at rest in this "
            f"example; keep the sculpt to vertices that {posed} skins, or use method: psd"
        )
    if spec.output.lost_correctives == "fail":
        fix += ", or accept it with output.lost_correctives: warn"
    return f"{head}: {fix}"


def _blind(
    rig: BakeRig, binding: PoseSpaceBinding, example: Example, weights: np.ndarray
) -> tuple[int, int, str, str] | None:
    """(blind vertex count, sculpted vertex count, "node_8 (381), ...", posed controls)
    for an example whose sculpted vertices do not see its pose, else None."""
    if example.corrective is None:
        return None
    moved = np.flatnonzero(np.any(example.corrective != 0.0, axis=1))
    own = binding.features(rig, example.pose)[0]
    posed = [
        c for c, sl in enumerate(binding.space.slices) if np.abs(own[sl]).max(initial=0.0) > 1e-9
    ]
    if not moved.size or not posed:
        return None
    seen = weights[moved][:, np.asarray(posed, dtype=np.int64)].sum(axis=1)
    blind = moved[seen <= SEEN_WEIGHT]
    mesh = rig.mesh
    if not blind.size or mesh.joints is None or mesh.weights is None:
        return None
    carried = np.zeros(len(rig.skin.joints))
    np.add.at(carried, mesh.joints[blind].ravel(), mesh.weights[blind].ravel())
    order = [j for j in np.argsort(-carried, kind="stable") if carried[j] > 0]
    names = rig.skeleton.names
    top = [f"{names[int(rig.skin.joints[j])]} ({carried[j]:.0f})" for j in order[:NAMED_JOINTS]]
    more = (
        f" and {plural(len(order) - NAMED_JOINTS, 'more joint')}"
        if len(order) > NAMED_JOINTS
        else ""
    )
    controls = ", ".join(binding.controls[c].name for c in posed)
    return int(blind.size), int(moved.size), ", ".join(top) + more, controls
