"""The driver metadata block in ``mesh.extras.psdbake``, and a live evaluator that uses only it.

Block layout (format 2; plain JSON numbers, strings, booleans, objects and arrays of one
type, matrices as nested row lists; no ``null`` anywhere, so that Blender custom properties,
Babylon.js metadata and three.js ``userData`` keep it)::

    {
      "version": 2, "generator": "psdbake 0.1.0", "method": "psd" | "wpsd",
      "wpsd_encoding": "svd" | "weighted_svd",   # WPSD only: the basis the bake chose
      "weights": "unit" | "signed",              # output.weights (bake.encode.unit)
      "targets": {"first": F, "count": M, "names": [...],   # morph targets psdbake appended
                  "constant": name | ""},        # unit: the constant target (weight 1)
      "unit": {"low": [a_k], "span": [s_k]},     # unit only, per signed target: target k
                                                 # is s_k d_k, played at (w_k - a_k) / s_k
      "nodes": [{"name", "index"}],  # nodes instancing the mesh (their weights were extended)
      "created": {"extras": bool, "targetNames": bool, "weights": bool},
      "channels": [{"animation", "animation_name", "node", "node_name", "created",
                    "targets_before", ...}],    # weights channels created / widened
      "drivers": {
        "controls": [{"name", "kind", "swing_dims", "scale", "columns": [start, stop],
                      rotation: "parameterization", "twist_axis", "node", "node_name",
                      "rest_rotation": [x, y, z, w]; translation: "node", "node_name",
                      "rest_translation": [x, y, z]; scalar: "target", "rest_value"}],
        "kernel", "sigma", "degree" (-1: no polynomial), "ridge", "clamp", "normalize",
        "falloff": {"radii": N numbers, "radius_modes": N of "radius" | "all" | "none",
                    "widths": N, "rest_share": [a, b], "rest_power": p,
                    "rest_metric": C},  # absent: none; rest_metric absent: unweighted
        "examples": [names, rest first], "rest_index": 0 | -1 (no rest example),
        "features": N x D, "matrix": N x N (A), "powers": R x D, "poly_matrix": R x N (B),
        "target_weights": N x M,  # E: psdbake's target weights = c(x) E + o (step 5 below)
        "target_offset": M,        # o
        "test_vectors": [{"name", "inputs", "cardinal", "weights"}]  # psdbake.bake.write.live
      }
    }

The format's specification for other runtimes: docs/drivers-format.md (JSON Schema
docs/drivers.schema.json); the JavaScript runtime: runtime/js.

Names are the references; every ``index``, ``node``, ``animation`` and ``targets.first`` is
a hint, used when the object there still has the name (:mod:`psdbake.bake.write.refs`).
Booleans may come back as 0/1 and ints as floats: read loosely. Format 1 (still read):
``nodes`` a list of indices; channels by index only; ``null`` for a control's absent
``node``/``target``/``parameterization``/``twist_axis``, for ``falloff`` and ``rest_index``;
falloff ``radii`` mixing numbers with "all"/"none"; ``degree`` null; no ``weights``,
``constant`` or ``target_offset`` (signed, o = 0).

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
   to 0, G = 1 - g; a radius mode "none" never covers, "all" always does; the example
   whose mode is "none" is rest, ``rho = r_rest / (r_rest + (sum_k r_k^-p)^(-1/p))`` over
   the other examples, 1 when both are 0, ``[a, b]`` = ``rest_share``, ``p`` =
   ``rest_power``; with ``rest_metric`` (C weights a_c) rho's distances are
   ``sqrt(sum_c a_c d_c^2)`` of the per-control distances d_c of step 3 instead of
   ``r_k``; a block without ``rest_share`` has no G factor;
   :mod:`psdbake.psd.falloff`);
5. target weights ``w = c E + o``, not clamped (with ``weights: unit`` they lie in [0, 1]
   at every baked frame; at other poses they may leave it, and clamping would change the
   deformation: :mod:`psdbake.bake.encode.unit`).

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

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from psdbake import __version__
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding, relative_rotation
from psdbake.bake.write.refs import flag
from psdbake.psd.falloff import Falloff
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import PSDSolver

FORMAT_VERSION = 2


def driver_block(
    solver: PSDSolver,
    binding: PoseSpaceBinding,
    rig: BakeRig,
    target_weights: np.ndarray,
    target_offset: np.ndarray | None = None,
) -> dict:
    """The ``drivers`` member (format 2): ``solver.describe()`` plus the controls' nodes and
    rests, without ``null``s (see the module docstring)."""
    block = v2_drivers(solver.describe())
    controls = []
    for entry, c in zip(block["controls"], binding.controls, strict=True):
        if c.node is not None:
            entry["node"] = int(c.node)
            entry["node_name"] = rig.skeleton.names[c.node] or ""
        if c.target is not None:
            entry["target"] = int(c.target)
        if c.kind == "rotation":
            entry["rest_rotation"] = rig.skeleton.rest_rotation[c.node].tolist()
        if c.kind == "translation":
            entry["rest_translation"] = rig.skeleton.rest_translation[c.node].tolist()
        if c.kind == "scalar":
            entry["rest_value"] = float(binding.rest_value(rig, c))
        controls.append(entry)
    block["controls"] = controls
    e = np.asarray(target_weights, dtype=np.float64)
    block["target_weights"] = e.tolist()
    o = np.zeros(e.shape[1]) if target_offset is None else np.asarray(target_offset, dtype=float)
    block["target_offset"] = [float(v) for v in o]
    return block


def v2_drivers(described: dict) -> dict:
    """``PSDSolver.describe()`` in format 2: absent members instead of ``null``, falloff
    radii as numbers with their modes, ``rest_index`` -1 and ``degree`` -1 for none."""
    block = {k: v for k, v in described.items() if v is not None}
    block["controls"] = [
        {k: v for k, v in c.items() if v is not None} for c in described["controls"]
    ]
    block["rest_index"] = -1 if described["rest_index"] is None else int(described["rest_index"])
    block["degree"] = -1 if described.get("degree") is None else int(described["degree"])
    falloff = described.get("falloff")
    if falloff is not None:
        radii = falloff["radii"]
        block["falloff"] = {
            **falloff,
            "radii": [0.0 if isinstance(r, str) else float(r) for r in radii],
            "radius_modes": [r if isinstance(r, str) else "radius" for r in radii],
        }
    return block


def v1_falloff(block: dict | None) -> dict | None:
    """A format-2 falloff back in the solver's form (radii "all" / "none" among numbers)."""
    if not block:
        return None
    modes = block.get("radius_modes")
    if modes is None:
        return block
    radii = [r if m == "radius" else m for r, m in zip(block["radii"], modes, strict=True)]
    return {**block, "radii": radii}


def bake_block(
    *,
    method: str,
    first: int,
    names: list[str],
    nodes: list[int],
    node_names: list[str],
    created: dict[str, bool],
    channels: list[dict],
    drivers: dict,
    wpsd_encoding: str | None = None,
    weights: str = "signed",
    constant: str = "",
    unit: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """The whole block (format 2). ``channels``: the records of :mod:`psdbake.bake.write`,
    which name their animation and node."""
    extra: dict = {} if wpsd_encoding is None else {"wpsd_encoding": wpsd_encoding}
    if unit is not None:
        extra["unit"] = {"low": [float(v) for v in unit[0]], "span": [float(v) for v in unit[1]]}
    return {
        "version": FORMAT_VERSION,
        "generator": f"psdbake {__version__}",
        "method": method,
        "weights": weights,
        "targets": {
            "first": first,
            "count": len(names),
            "names": list(names),
            "constant": constant,
        },
        "nodes": [{"name": n, "index": int(i)} for i, n in zip(nodes, node_names, strict=True)],
        "created": created,
        "channels": channels,
        "drivers": drivers,
        **extra,
    }


def signed_weights(block: dict, weights: ArrayLike) -> np.ndarray:
    """The signed (cardinal / basis) weights (P, N) that a bake's stored target weights
    (P, M) play: ``w_k = s_k u_k + a_k u_constant`` for a unit bake, as given otherwise."""
    u = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    unit = block.get("unit")
    if str(block.get("weights", "signed")) != "unit" or not isinstance(unit, dict):
        return u
    low, span = np.asarray(unit["low"], dtype=float), np.asarray(unit["span"], dtype=float)
    held = u[:, low.size] if u.shape[1] > low.size else np.ones(u.shape[0])
    return u[:, : low.size] * span + held[:, None] * low


def stored_weights(block: dict, signed: ArrayLike) -> np.ndarray:
    """The inverse of :func:`signed_weights`: what a bake stores for signed weights (P, N)."""
    w = np.atleast_2d(np.asarray(signed, dtype=np.float64))
    unit = block.get("unit")
    if str(block.get("weights", "signed")) != "unit" or not isinstance(unit, dict):
        return w
    low, span = np.asarray(unit["low"], dtype=float), np.asarray(unit["span"], dtype=float)
    u = (w - low) / span
    if int(block["targets"]["count"]) > low.size:  # the constant target
        u = np.concatenate([u, np.ones((u.shape[0], 1))], axis=1)
    return u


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
    target_offset: np.ndarray | None = None

    @classmethod
    def from_block(cls, drivers: dict) -> DriverEvaluator:
        controls = drivers["controls"]
        space = PoseSpace(
            [
                Control(
                    c["name"],
                    kind=c["kind"],
                    parameterization=c.get("parameterization") or "rotvec",
                    twist_axis=tuple(c["twist_axis"]) if c.get("twist_axis") else "x",
                    swing_dims=int(c["swing_dims"]),
                    scale=float(c["scale"]),
                )
                for c in controls
            ]
        )
        n = len(drivers["features"])
        offset = drivers.get("target_offset")
        return cls(
            space,
            controls,
            np.asarray(drivers["features"], dtype=np.float64),
            drivers["kernel"],
            float(drivers["sigma"]),
            np.asarray(drivers["matrix"], dtype=np.float64).reshape(n, n),
            np.asarray(drivers["powers"], dtype=np.int64).reshape(-1, space.n_features),
            np.asarray(drivers["poly_matrix"], dtype=np.float64).reshape(-1, n),
            flag(drivers["clamp"]),
            drivers["normalize"],
            np.asarray(drivers["target_weights"], dtype=np.float64).reshape(n, -1),
            Falloff.from_block(v1_falloff(drivers.get("falloff")), space.n_controls),
            None if offset is None else np.asarray(offset, dtype=np.float64),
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
        """Target weights (P, M) of psdbake's targets: ``c E + o`` (not clamped)."""
        w = self.cardinal(values) @ self.target_weights
        return w if self.target_offset is None else w + self.target_offset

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
        arrays = [np.asarray(given, dtype=np.float64) for given in inputs]
        turns = _rotations_together(self.controls, arrays)
        for c, a in zip(self.controls, arrays, strict=True):
            if c["kind"] == "rotation":
                values.append(
                    next(turns)
                    if turns is not None
                    else relative_rotation(np.asarray(c["rest_rotation"]), a.reshape(-1, 4))
                )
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
            node = str(c.get("node_name", ""))
            if c["kind"] == "rotation":
                rest = np.asarray(c["rest_rotation"])
                local = np.broadcast_to(rotations.get(node, rest), (poses, 4))
                values.append(relative_rotation(rest, local))
            elif c["kind"] == "translation":
                rest = np.asarray(c["rest_translation"])
                local = np.broadcast_to(translations.get(node, rest), (poses, 3))
                values.append(local - rest)
            elif morph_weights is None:  # at rest: no offset from the rest weight
                values.append(np.zeros(poses))
            else:
                w = np.broadcast_to(
                    np.atleast_2d(morph_weights), (poses, len(np.atleast_2d(morph_weights)[0]))
                )
                values.append(w[:, int(c["target"])] - float(c["rest_value"]))
        return values


def _rotations_together(controls: list[dict], arrays: list[np.ndarray]) -> Iterator | None:
    """Every rotation control's value at once when their inputs have one pose count (one
    product over all controls, row for row the per-control one: the same bits), else
    None (then per control)."""
    picked = [a for c, a in zip(controls, arrays, strict=True) if c["kind"] == "rotation"]
    if len(picked) < 2 or len({a.size for a in picked}) != 1:
        return None
    rest = np.array([c["rest_rotation"] for c in controls if c["kind"] == "rotation"])
    q = relative_rotation(rest[None], np.stack([a.reshape(-1, 4) for a in picked], axis=1))
    return iter(q[:, i] for i in range(len(picked)))
