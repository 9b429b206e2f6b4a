"""The ``joints`` branch of the bake: fit, write, measure, report (called by the pipeline
once the exact deformation is known; see :mod:`psdbake.bake.joints.prepare` for the stages
and :mod:`psdbake.bake.joints.fit` for the model).

Error measures (model units, posed space, against the exact corrected mesh of the spec's
method): per clip, over every sample and every vertex of the mesh, the max and the RMS of
what the file plays (stored float32 weights, reduced float32 channels), and the same for
the live drivers of the metadata (``live_max_error`` / ``live_rms_error``). The bake does
not fail when the error is over the tolerance (helper joints approximate; the morph-target
encoding is the exact one): it warns.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from psdbake import __version__
from psdbake.bake.joints.fit import HelperFit, displacement
from psdbake.bake.joints.live import live_block
from psdbake.bake.joints.prepare import (
    HelperProblem,
    choose_helpers,
    curve_deltas,
    fit_poses,
    frame_deltas,
    helper_input,
    reduce_curves,
    split_scale,
    stored_influences,
    written_weights,
)
from psdbake.bake.write import joints as hw
from psdbake.bake.write import live, metadata
from psdbake.bake.write.document import META_KEY
from psdbake.bake.write.report import BakeReport, ClipReport, ExampleReport
from psdbake.errors import SpecError

if TYPE_CHECKING:  # the pipeline imports this module
    from psdbake.bake.encode.encoding import Encoding
    from psdbake.bake.state import ClipFrames, Prepared, Timer

#: share of the tolerance the helper curve reduction may use
REDUCTION_SHARE = 0.9
#: influences per vertex that engines such as glTFast read (JOINTS_0/WEIGHTS_0 only)
ENGINE_INFLUENCES = 4
#: working memory of the fit per (frame, vertex, axis) value: the residual, the model and
#: the corrective deltas (float64), plus temporaries
FIT_BYTES_PER_VALUE = 40
#: most working memory the helper fit may take
MAX_FIT_BYTES = 3 << 30


def bake_helpers(
    prep: Prepared, frames: list[ClipFrames], enc: Encoding, timer: Timer
) -> BakeReport:
    """Write helper joints for the exact deformation ``enc`` into ``prep.doc``."""
    rig, spec, mesh = prep.rig, prep.spec, prep.rig.mesh
    n_clip = sum(len(f.times) for f in frames)
    frame_count = n_clip + prep.solver.n_examples
    need = FIT_BYTES_PER_VALUE * frame_count * enc.support.size * 3
    if need > MAX_FIT_BYTES:
        raise SpecError(
            f"output.encoding: joints: {enc.support.size} moved vertices x {frame_count} "
            f"frames need about {need / 2**30:.1f} GiB for the helper fit (limit "
            f"{MAX_FIT_BYTES / 2**30:.0f} GiB): lower output.sample_rate, bake fewer "
            "animations, or use morph_targets",
            path=spec.path,
        )
    with timer("helpers"):
        limit = spec.output.max_influences
        problem = helper_input(
            rig, fit_poses(prep, frames), frame_deltas(enc, n_clip), enc.support, n_clip, limit
        )
        if problem.slots < 1:
            raise SpecError(
                f"mesh {mesh.name!r} already uses {limit} influences per vertex "
                "(output.max_influences): "
                "no slot is left for helper joints; use output.encoding: morph_targets",
                path=spec.path,
            )
        fit = choose_helpers(problem, spec.output.helper_joints, prep.tolerance)
    bytes_before = sum(len(b) for b in prep.doc.buffers)
    with timer("targets"):
        nodes, record, fit = _write_rig(prep, fit, problem)
    with timer("curves"):
        clips, stats = _write_clips(prep, fit, problem, frames, nodes)
    with timer("verify"):
        live = _live(prep, fit, problem, frames)
        examples = _example_reports(prep, fit, problem)
    for s, (lmax, lrms) in zip(stats, live, strict=True):
        s.update(live_max_error=lmax, live_rms_error=lrms)
    _store_block(prep, fit, problem, nodes, record)
    report = BakeReport(
        **prep.report_head(),
        targets_added=0,
        total_targets=mesh.target_count,
        bytes_added=sum(len(b) for b in prep.doc.buffers) - bytes_before,
        encoding_error=float(fit.error.max(initial=0.0)),
        max_bake_error=max([c.max_error for c in clips], default=0.0),
        examples=examples,
        clips=clips,
        rebaked=prep.stripped,
        warnings=list(prep.warnings),
        helpers={"count": fit.count, "influences": record["influences"], "clips": stats},
    )
    _warn(report, prep.tolerance)
    return report


def _write_rig(prep, fit: HelperFit, problem: HelperProblem):
    """Nodes, skin and influences; returns the nodes, the strip record and the fit with the
    weights as stored."""
    doc, rig, mesh = prep.doc, prep.rig, prep.rig.mesh
    skin = rig.skin
    nodes = hw.add_helper_nodes(
        doc, skin.joints[fit.parent].tolist(), fit.pivot, prep.spec.output.target_prefix
    )
    shift = np.tile(np.eye(4), (fit.count, 1, 1))
    shift[:, :3, 3] = -fit.pivot
    skin_record = hw.extend_skin(
        doc, skin.index, skin.inverse_binds, nodes, shift @ skin.inverse_binds[fit.parent]
    )
    skin_record["index"] = skin.index
    joints, weights = stored_influences(mesh, fit, problem.support, skin.joint_count)
    table_j, table_w = hw.influence_table(joints, weights)
    prims = hw.write_influences(
        doc, mesh.index, mesh.primitive_ranges, table_j, table_w, skin.joint_count + fit.count
    )
    stored = written_weights(table_j, table_w, problem.support, skin.joint_count, fit.count)
    fit = HelperFit(fit.parent, fit.pivot, fit.rotation, fit.translation, stored, fit.error)
    record = {
        "nodes": nodes,
        "parents": skin.joints[fit.parent].tolist(),
        "skin": skin_record,
        "primitives": prims,
        "influences": int(table_j.shape[1]),
    }
    return nodes, record, fit


def _write_clips(prep, fit: HelperFit, problem: HelperProblem, frames, nodes: list[int]):
    """Reduced helper channels per clip, and the error of what they play."""
    reports, stats = [], []
    budget = REDUCTION_SHARE * prep.tolerance
    vertices = prep.rig.mesh.vertex_count
    offset = 0
    for f in frames:
        rows = slice(offset, offset + len(f.times))
        offset += len(f.times)
        curves = reduce_curves(fit, problem.data, f.times, rows, budget)
        k = curves.kept
        hw.write_channels(
            prep.doc,
            f.clip.index,
            nodes,
            f.times[k],
            curves.translation[k],
            curves.rotation[k],
            curves.scale[k],
        )
        rot, trans = curve_deltas(fit, curves)
        err = _error(problem, fit, rows, rot, trans)
        reports.append(ClipReport(f.clip.name, len(f.times), int(k.size), _max(err), (0.0, 0.0)))
        stats.append(
            {"name": f.clip.name, "max_error": _max(err), "rms_error": _rms(err, vertices)}
        )
    return reports, stats


def _error(problem: HelperProblem, fit: HelperFit, rows: slice, rot, trans) -> np.ndarray:
    disp = displacement(problem.data, fit, rows, rot, trans)
    return np.linalg.norm(disp - problem.data.residual[rows], axis=2)


def _max(err: np.ndarray) -> float:
    return float(err.max(initial=0.0))


def _rms(err: np.ndarray, vertices: int) -> float:
    """RMS over every vertex of the mesh (those off the support have no error)."""
    n = err.shape[0] * vertices
    return float(np.sqrt((err**2).sum() / n)) if n else 0.0


def _example_rows(prep, problem: HelperProblem) -> slice:
    return slice(problem.clip_frames, problem.clip_frames + prep.solver.n_examples)


def _example_transforms(prep, fit: HelperFit, problem: HelperProblem):
    """(N, K, 3, 3) rotations and (N, K, 3) deltas at the example poses (rest: identity)."""
    rows = _example_rows(prep, problem)
    rot, trans = fit.rotation[rows].copy(), fit.translation[rows].copy()
    if prep.solver.rest_index is not None:
        rot[prep.solver.rest_index], trans[prep.solver.rest_index] = np.eye(3), 0.0
    return rot, trans


def _live(prep, fit: HelperFit, problem: HelperProblem, frames) -> list[tuple[float, float]]:
    """Error of the live drivers (PSD blend of the example transforms) per clip."""
    rot, trans = _example_transforms(prep, fit, problem)
    rot, scale = split_scale(rot)
    rv = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(*trans.shape)
    out, offset = [], 0
    for f in frames:
        rows = slice(offset, offset + len(f.times))
        offset += len(f.times)
        c = prep.solver.evaluate(f.features)
        blend = np.einsum("pn,nka->pka", c, rv)
        r = Rotation.from_rotvec(blend.reshape(-1, 3)).as_matrix().reshape(*blend.shape, 3)
        r = r * np.exp(c @ np.log(scale).reshape(len(scale), -1))[..., None, None]
        err = _error(problem, fit, rows, r, np.einsum("pn,nka->pka", c, trans))
        out.append((_max(err), _rms(err, prep.rig.mesh.vertex_count)))
    return out


def _example_reports(prep, fit: HelperFit, problem: HelperProblem) -> list[ExampleReport]:
    """Residual of the helper rig against the sculpt's exact corrected mesh at each example
    (the stored weights with the fitted transforms, which the live drivers give there)."""
    rows = _example_rows(prep, problem)
    err = _error(problem, fit, rows, fit.rotation[rows], fit.translation[rows])
    offset = 0 if prep.solver.rest_index is None else 1
    out = []
    for k, e in enumerate(prep.examples):
        inv = e.inversion
        out.append(
            ExampleReport(
                name=e.name,
                source=e.source,
                residual=_max(err[k + offset]),
                vertices_touched=int(np.any(e.corrective != 0, axis=1).sum()),
                regularized_vertices=0 if inv is None else int(inv.regularized.size),
                worst_condition=None if inv is None else inv.finite_condition,
            )
        )
    return out


def _store_block(prep, fit: HelperFit, problem: HelperProblem, nodes, record: dict) -> None:
    mesh_json = prep.doc.json["meshes"][prep.rig.mesh.index]
    created = "extras" not in mesh_json
    rot, trans = _example_transforms(prep, fit, problem)
    helpers = {
        "nodes": nodes,
        "parents": record["parents"],
        "pivots": fit.pivot.tolist(),
        **live_block(rot, trans),
        "skin": record["skin"],
        "primitives": record["primitives"],
        "influences": record["influences"],
    }
    drivers = live.driver_block(
        prep.solver,
        prep.binding,
        prep.rig,
        np.zeros((prep.solver.n_examples, 0)),
        prep.examples,
    )
    mesh_json.setdefault("extras", {})[META_KEY] = {
        "version": metadata.FORMAT_VERSION,
        "generator": f"psdbake {__version__}",
        "method": prep.spec.solver.method,
        "encoding": "joints",
        "nodes": [
            {"name": prep.doc.json["nodes"][n].get("name") or "", "index": int(n)}
            for n in prep.rig.mesh.nodes
        ],
        "created": {"extras": created},
        "helpers": helpers,
        "drivers": drivers,
    }


def _warn(report: BakeReport, tolerance: float) -> None:
    h = report.helpers or {}
    if h.get("influences", 0) > ENGINE_INFLUENCES:
        report.warnings.append(
            f"mesh {report.mesh!r} now has up to {h['influences']} influences per vertex "
            "(JOINTS_1/WEIGHTS_1): engines that read four (glTFast, some mobile paths) ignore "
            "the second set and lose the helpers there"
        )
    worst = max(h.get("clips", []), key=lambda c: c["max_error"], default=None)
    if worst is not None and worst["max_error"] > tolerance:
        report.warnings.append(
            f"{h['count']} helper joints approximate the exact corrective to within "
            f"{worst['max_error']:.3g} (clip {worst['name']!r}, RMS {worst['rms_error']:.3g}), "
            f"over the tolerance {tolerance:.3g}: set output.helper_joints higher, or use "
            "output.encoding: morph_targets for the exact bake"
        )
