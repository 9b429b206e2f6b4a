"""The driver metadata block in ``mesh.extras.psdbake``, and a live evaluator that uses only it.

Block layout (format 1; all numbers plain JSON floats, matrices as nested row lists)::

    {
      "version": 1, "generator": "psdbake 0.1.0", "method": "psd" | "wpsd",
      "wpsd_encoding": "svd" | "weighted_svd",   # WPSD only: the basis the bake chose
      "targets": {"first": F, "count": M, "names": [...]},   # morph targets psdbake appended
      "nodes": [...],            # nodes instancing the mesh (their weights were extended)
      "created": {"extras": bool, "targetNames": bool, "weights": bool},
      "channels": [...],         # weights channels created / widened (see bake.write)
      "drivers": {
        "controls": [{"name", "kind", "parameterization", "twist_axis", "swing_dims",
                      "scale", "columns": [start, stop], "node", "node_name",
                      "rest_rotation": [x, y, z, w], "rest_translation": [x, y, z],
                      "target", "rest_value"}],
        "kernel", "sigma", "degree", "ridge", "clamp", "normalize",
        "falloff": null | {"radii": N, "widths": N,    # psdbake.psd.falloff
                           "rest_share": [a, b], "rest_power": p},
        "examples": [names, rest first], "rest_index": 0 | null,
        "features": N x D, "matrix": N x N (A), "powers": R x D, "poly_matrix": R x N (B),
        "target_weights": N x M,  # E: psdbake's target weights = c(x) E (step 5 below)
        "test_vectors": [{"name", "inputs", "cardinal", "weights"}]  # psdbake.bake.write.live
      }
    }

The format's specification for other runtimes: docs/drivers-format.md (JSON Schema
docs/drivers.schema.json); the JavaScript runtime: runtime/js.

Evaluating the drivers at a pose (what an engine does live, every frame):

1. per control, the value: rotation ``q_rel = q_rest^-1 q_local`` of the node's local
   rotation (x, y, z, w); translation ``t_local - t_rest``; scalar: the morph weight of
   target ``target``;
2. features ``x`` (1 x D) from the values per the control's parameterization
   (:mod:`psdbake.psd.pose_space`), times ``scale``;
3. distances ``r_k`` from ``x`` to each row of ``features`` (per-control geodesic for
   rotations, summed in quadrature), kernel ``phi(r_k)`` with ``sigma``
   (:mod:`psdbake.psd.kernels`);
4. cardinal weights ``c = phi A + p(x / sigma) B`` (``p``: the monomials ``powers``), then
   clamp to [0, 1] if ``clamp``, then normalize per ``normalize``, then times the coverage
   ``f = (1 - prod_k (1 - g((r_k - h_k) / w_k))) * G((rho - a) / (b - a))`` when
   ``falloff`` is given (``h`` = ``radii``, ``w`` = ``widths``, g the C1 smoothstep from 1
   to 0, G = 1 - g; a radius "none" never covers, "all" always does; the example whose
   radius is "none" is rest, ``rho = r_rest / (r_rest + (sum_k r_k^-p)^(-1/p))`` over the
   other examples, 1 when both are 0, ``[a, b]`` = ``rest_share``, ``p`` = ``rest_power``;
   a block without ``rest_share`` has no G factor; :mod:`psdbake.psd.falloff`);
5. target weights ``w = c E``.

For PSD, ``E`` selects each example's own target (exact: the baked curves are step 5
sampled along the clips). For WPSD the targets are a basis of the exact per-vertex result
and row k of ``E`` is the basis coefficients at example k, so live evaluation at new poses
is an approximation (PSD blending of the examples' WPSD shapes); baked clips hold the exact
WPSD coefficients. Row k of ``E`` is the chosen encoding's (``svd`` or ``weighted_svd``)
weights at example k, so live and baked agree exactly at the example poses (three.js,
playing the live weights at the 32 example poses of the chain rig, is within 0.014x the
LBS error of the sculpts). Between and away from the examples the live result is PSD's,
not WPSD's: on the 10k chain rig (wendland) at the clip frames it is 9.8e-3 max / 1.9e-3
RMS from exact WPSD, where the WPSD correction itself is 1.4e-2 / 3.1e-3 and the baked
curves 1.2e-4 / 3.4e-5 (``python -m bench.encodings --live``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake import __version__
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding, relative_rotation
from psdbake.psd.falloff import Falloff
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import PSDSolver

FORMAT_VERSION = 1


def driver_block(
    solver: PSDSolver, binding: PoseSpaceBinding, rig: BakeRig, target_weights: np.ndarray
) -> dict:
    """The ``drivers`` member: ``solver.describe()`` plus the controls' nodes and rests."""
    block = solver.describe()
    controls = []
    described_controls: list[dict] = block["controls"]  # type: ignore[assignment]
    for described, c in zip(described_controls, binding.controls, strict=True):
        entry = dict(described)
        entry["node"] = c.node
        entry["node_name"] = None if c.node is None else rig.skeleton.names[c.node]
        entry["target"] = c.target
        if c.kind == "rotation":
            entry["rest_rotation"] = rig.skeleton.rest_rotation[c.node].tolist()
        if c.kind == "translation":
            entry["rest_translation"] = rig.skeleton.rest_translation[c.node].tolist()
        if c.kind == "scalar":
            entry["rest_value"] = binding.rest_value(rig, c)
        controls.append(entry)
    block["controls"] = controls
    block["target_weights"] = np.asarray(target_weights, dtype=np.float64).tolist()
    return block


def bake_block(
    *,
    method: str,
    first: int,
    names: list[str],
    nodes: list[int],
    created: dict[str, bool],
    channels: list[dict],
    drivers: dict,
    wpsd_encoding: str | None = None,
) -> dict:
    extra = {} if wpsd_encoding is None else {"wpsd_encoding": wpsd_encoding}
    return {
        "version": FORMAT_VERSION,
        "generator": f"psdbake {__version__}",
        "method": method,
        "targets": {"first": first, "count": len(names), "names": list(names)},
        "nodes": list(nodes),
        "created": created,
        "channels": channels,
        "drivers": drivers,
        **extra,
    }


@dataclass(frozen=True)
class DriverEvaluator:
    """Evaluates target weights from pose values using only a metadata ``drivers`` block."""

    space: PoseSpace
    controls: list[dict]
    features: np.ndarray
    kernel: str
    sigma: float
    matrix: np.ndarray
    powers: np.ndarray
    poly_matrix: np.ndarray
    clamp: bool
    normalize: str
    target_weights: np.ndarray
    falloff: Falloff | None = None

    @classmethod
    def from_block(cls, drivers: dict) -> DriverEvaluator:
        controls = drivers["controls"]
        space = PoseSpace(
            [
                Control(
                    c["name"],
                    kind=c["kind"],
                    parameterization=c["parameterization"] or "rotvec",
                    twist_axis=tuple(c["twist_axis"]) if c["twist_axis"] else "x",
                    swing_dims=int(c["swing_dims"]),
                    scale=float(c["scale"]),
                )
                for c in controls
            ]
        )
        n = len(drivers["features"])
        return cls(
            space,
            controls,
            np.asarray(drivers["features"], dtype=np.float64),
            drivers["kernel"],
            float(drivers["sigma"]),
            np.asarray(drivers["matrix"], dtype=np.float64).reshape(n, n),
            np.asarray(drivers["powers"], dtype=np.int64).reshape(-1, space.n_features),
            np.asarray(drivers["poly_matrix"], dtype=np.float64).reshape(-1, n),
            bool(drivers["clamp"]),
            drivers["normalize"],
            np.asarray(drivers["target_weights"], dtype=np.float64).reshape(n, -1),
            Falloff.from_block(drivers.get("falloff")),
        )

    def solver(self) -> PSDSolver:
        """The PSD solver the block describes (what the bake solved; its
        :meth:`~psdbake.psd.solve.PSDSolver.evaluate` is the cardinal weights). Fields the
        evaluation does not read (names, rest index, ridge, condition) are placeholders."""
        n = self.features.shape[0]
        return PSDSolver(
            space=self.space,
            features=self.features,
            names=tuple(str(k) for k in range(n)),
            rest_index=None,
            kernel=self.kernel,
            sigma=self.sigma,
            degree=int(self.powers.sum(axis=1).max()) if self.powers.shape[0] else -1,
            powers=self.powers,
            ridge=0.0,
            matrix=self.matrix,
            poly_matrix=self.poly_matrix,
            condition=float("nan"),
            clamp=self.clamp,
            normalize=self.normalize,
            falloff=self.falloff,
        )

    def cardinal(self, values: list[ArrayLike]) -> np.ndarray:
        """Cardinal weights (P, N) from per-control values (see the module docstring): the
        solver's own evaluation at the values' features."""
        return self.solver().evaluate(self.space.features(values))

    def weights(self, values: list[ArrayLike]) -> np.ndarray:
        """Target weights (P, M) of psdbake's targets."""
        return self.cardinal(values) @ self.target_weights

    def weights_from_locals(
        self,
        rotations: dict[str, ArrayLike] | None = None,
        translations: dict[str, ArrayLike] | None = None,
        morph_weights: ArrayLike | None = None,
    ) -> np.ndarray:
        """Target weights (P, M) from local node rotations (x, y, z, w), translations and the
        mesh's morph weights, keyed by node name; unlisted nodes are at rest."""
        return self.weights(self.values_from_locals(rotations, translations, morph_weights))

    def values_from_inputs(self, inputs: Sequence[ArrayLike]) -> list[ArrayLike]:
        """Per-control values (step 1) from per-control local inputs, in control order:
        rotation (P, 4) the node's local rotation (x, y, z, w), translation (P, 3) its
        local translation, scalar (P,) the morph weight of the control's ``target``. This
        is the form of the test vectors' ``inputs`` (:mod:`psdbake.bake.write.live`) and of the
        JavaScript runtime's ``Driver.inputs`` (runtime/js)."""
        values: list[ArrayLike] = []
        for c, given in zip(self.controls, inputs, strict=True):
            a = np.asarray(given, dtype=np.float64)
            if c["kind"] == "rotation":
                values.append(relative_rotation(np.asarray(c["rest_rotation"]), a.reshape(-1, 4)))
            elif c["kind"] == "translation":
                values.append(a.reshape(-1, 3) - np.asarray(c["rest_translation"]))
            else:
                values.append(a.reshape(-1) - c["rest_value"])
        return values

    def values_from_locals(
        self,
        rotations: dict[str, ArrayLike] | None = None,
        translations: dict[str, ArrayLike] | None = None,
        morph_weights: ArrayLike | None = None,
    ) -> list[ArrayLike]:
        """Per-control values (step 1) from local node TRS, as :meth:`weights_from_locals`."""
        rotations = {k: np.atleast_2d(v) for k, v in (rotations or {}).items()}
        translations = {k: np.atleast_2d(v) for k, v in (translations or {}).items()}
        given = [*rotations.values(), *translations.values()]
        if morph_weights is not None:
            given.append(np.atleast_2d(morph_weights))
        poses = max((np.shape(v)[0] for v in given), default=1)
        values: list[ArrayLike] = []
        for c in self.controls:
            if c["kind"] == "rotation":
                rest = np.asarray(c["rest_rotation"])
                local = np.broadcast_to(rotations.get(c["node_name"], rest), (poses, 4))
                values.append(relative_rotation(rest, local))
            elif c["kind"] == "translation":
                rest = np.asarray(c["rest_translation"])
                local = np.broadcast_to(translations.get(c["node_name"], rest), (poses, 3))
                values.append(local - rest)
            elif morph_weights is None:  # at rest: no offset from the rest weight
                values.append(np.zeros(poses))
            else:
                w = np.broadcast_to(
                    np.atleast_2d(morph_weights), (poses, len(np.atleast_2d(morph_weights)[0]))
                )
                values.append(w[:, c["target"]] - c["rest_value"])
        return values
