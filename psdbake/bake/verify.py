"""The verify stage: the bake's error measured against its contract, and its warnings.

The tolerance (model units) bounds the max vertex error of what was written (float32,
reduced curves) against the exact PSD / WPSD result at every sampled frame; the example
residuals say how far each example's baked result is from its sculpt at its own pose.
A bake that misses the tolerance it was given fails (exit 1) after its report is built.
"""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np

from psdbake.bake import sculpt_checks, sculpts
from psdbake.bake.dilution import lost_correctives, weight_warnings
from psdbake.bake.encode import Encoding
from psdbake.bake.examples import on_support, residual
from psdbake.bake.report import BakeReport, ClipReport, ExampleReport
from psdbake.bake.state import ClipFrames, Prepared
from psdbake.bake.threads import worker_count
from psdbake.errors import BakeFailed
from psdbake.gltf.encoding import nonzero_rows

#: targets beyond which some engines' fixed morph paths drop targets (glTF's minimum of
#: 8 morphed attributes; three.js WebGL1 and older engines)
ENGINE_TARGET_LIMIT = 8


def check_contract(prep: Prepared, enc: Encoding, report: BakeReport) -> None:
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
                rows = enc.targets[k]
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
            sculpts.release_pages(e.sculpt)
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
        report.warnings += weight_warnings(c.name, *c.weight_range)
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
