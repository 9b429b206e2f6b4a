"""``output.live: gpu``: the exact WPSD of the bake, factored (:mod:`psdbake.psd.wpsd.live`),
with each example's NORMAL deltas and the bound's per-vertex limits and posed lengths, into the file
(:mod:`psdbake.bake.write.gpu`).

The system is the encoder's (:mod:`psdbake.bake.encode.wpsd`): the same examples, skin
weights and options (``sigma: auto`` the multiple the encoder chose), built once over the
whole mesh instead of per vertex chunk (the rows do not depend on the chunk:
tests/test_psd_wpsd_live.py). Its U unique rows are what a runtime evaluates per frame.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.encode.posed_bound import posed_bound
from psdbake.bake.state import Prepared
from psdbake.bake.targets.normals import normal_deltas, weld_groups
from psdbake.bake.targets.scheme import detect_normal_scheme
from psdbake.bake.targets.stream import PendingScheme
from psdbake.bake.write import gpu, interactivity
from psdbake.errors import BakeFailed
from psdbake.psd import wpsd
from psdbake.psd.wpsd.live import LiveTables, live_tables


def write_live_outputs(
    prep: Prepared,
    block: dict,
    correctives: np.ndarray,
    sigma_scale: float | None,
    scheme: PendingScheme | None,
) -> None:
    """``output.live`` into the document: the graph (``interactivity``, or any previous
    one removed) and, with ``gpu``, ``block["gpu"]`` and its accessors. ``correctives``
    (N', V, 3) in solver order (a WPSD bake's: the spec refuses gpu for PSD)."""
    rig, spec = prep.rig, prep.spec
    interactivity.write_live(prep.doc.json, block, spec, rig.mesh_node, rig.mesh.nodes)
    if spec.output.live != "gpu":
        return
    tables = exact_tables(prep, correctives, sigma_scale)
    bound = posed_bound(prep, [], correctives) if spec.solver.bound_mode() else None
    block["gpu"] = gpu.write_gpu(
        prep.doc,
        tables,
        correctives,
        example_normals(prep, correctives, scheme),
        None if bound is None else bound.limit,
        falloff=tables.radii is not None,
        rest_index=prep.solver.rest_index,
        mesh_index=prep.rig.mesh.index,
        lengths=None if bound is None else bound.lengths,
    )


def exact_tables(prep: Prepared, correctives: np.ndarray, sigma_scale: float | None) -> LiveTables:
    """The bake's WPSD system over every vertex, solved, as tables. The examples must be
    the drivers block's (the solver's, rest included), in its order."""
    options = prep.spec.solver.wpsd_options()
    if options["sigma"] is None and sigma_scale is not None:
        options = {**options, "sigma_scale": sigma_scale}
    start = 0 if prep.solver.rest_index is None else 1
    system = wpsd.build(
        prep.solver.features[start:],
        list(prep.solver.names[start:]),
        prep.binding.skin_weights(prep.rig),
        space=prep.binding.space,
        **options,
    )
    solver = wpsd.solve(system, warn=False)
    if solver.names != prep.solver.names or correctives.shape[0] != solver.n_examples:
        raise BakeFailed(
            "output.live: gpu: the WPSD examples differ from the drivers block's "
            f"({list(solver.names)} vs {list(prep.solver.names)})"
        )
    return live_tables(solver)


def example_normals(
    prep: Prepared, correctives: np.ndarray, scheme: PendingScheme | None
) -> np.ndarray | None:
    """(N', V, 3) each example corrective's NORMAL delta by the mesh's normal recipe (the
    bake's targets' rule), or None when the mesh has no normals."""
    mesh = prep.rig.mesh
    if mesh.normals is None or not mesh.triangles.size:
        return None
    recipe = (
        scheme.result()
        if scheme is not None
        else detect_normal_scheme(mesh.positions, mesh.triangles, mesh.normals)
    )
    groups = weld_groups(mesh.positions) if recipe.weld else None
    out = np.zeros(correctives.shape)
    for k in np.flatnonzero(np.any(correctives != 0.0, axis=(1, 2))):
        # the stored precision first, as the targets' normals follow the stored shape
        shape = correctives[k].astype(np.float32).astype(np.float64)
        out[k] = normal_deltas(mesh.positions, mesh.triangles, shape, recipe, groups=groups)
    return out
