"""``output.weights: unit``: the same deformation with every stored weight in [0, 1].

Blender's glTF importer clamps shape key values to a slider range set from the default
weights and each curve's first key, Unity can clamp blend shape weights, and many engines'
tools assume [0, 1]. A PSD cardinal weight overshoots (-0.58 .. 1.17 on CesiumMan) and a
WPSD basis weight is signed (-1 .. 1), so the signed encoding plays wrong there.

The map (exact, affine). Target k with weights ``w_k`` over every sampled frame (clip
samples and example poses) in ``[a_k, b_k]``, ``a_k = min(0, min w_k)``,
``b_k = max(1, max w_k)``, span ``s_k = b_k - a_k``::

    sum_k w_k d_k = sum_k u_k (s_k d_k) + 1 * (sum_k a_k d_k),   u_k = (w_k - a_k) / s_k

so target k is stored scaled by ``s_k`` and played at ``u_k`` in [0, 1], and one constant
target ``C = sum_k a_k d_k`` is played at weight 1 (default weight and every key). A target
whose weights already lie in [0, 1] keeps ``a_k = 0, s_k = 1`` (unchanged); no constant
target is added when every ``a_k`` is 0. The rest pose (signed weight 0, the default) is
``u_k = -a_k / s_k``, the new default weight, so a viewer without animation shows the rest
mesh. Being affine, the map commutes with LINEAR interpolation: the curves reduced in ``u``
are the same curves as reduced in ``w`` (the vertex error of a weight error ``e`` in ``u``
is ``e s_k |d_k|``, and the reduction is given those scaled targets).

Cost: N + 1 targets against N (versus 2N for splitting every target into a positive and a
negative one, which is also not exact under LINEAR interpolation across a sign change).

NORMAL/TANGENT deltas follow linearly (:mod:`psdbake.bake.targets`): target k's normal
delta is ``s_k`` times that of ``d_k``, the constant's is ``sum_k a_k`` times theirs, so the
played normals are those of the signed bake.

Live drivers (:mod:`psdbake.bake.metadata`): ``u = c(x) E' + o`` with ``E' = E / s`` and
``o = -a / s`` (the constant: a zero column of ``E'`` and offset 1). At poses outside the
sampled frames ``u`` may leave [0, 1] (as ``w`` leaves [a, b]); the evaluator does not
clamp: exactness needs only the affine map, and a clamp would change the deformation.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from psdbake.bake.encode import lowrank
from psdbake.bake.encode.encoding import Encoding, UnitMap
from psdbake.bake.spec.model import Spec
from psdbake.bake.state import Prepared


def unit_range(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(a, s)``: per target (columns of ``weights`` (F, M)) ``a = min(0, min w)`` and the
    span ``s = max(1, max w) - a``."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape[0] == 0:
        return np.zeros(w.shape[1]), np.ones(w.shape[1])
    low = np.minimum(0.0, w.min(axis=0))
    return low, np.maximum(1.0, w.max(axis=0)) - low


def to_unit(enc: Encoding) -> tuple[Encoding, UnitMap]:
    """The unit encoding of ``enc`` (see the module docstring) and its map."""
    low, span = unit_range(np.concatenate([enc.frame_weights, enc.example_weights]))
    constant = bool(np.any(low < 0))
    unit = UnitMap(low, span, constant)
    targets = enc.targets * span[:, None, None]
    if constant:  # C = sum_k a_k d_k, one target at a time (no (M, S, 3) temporary)
        c = np.zeros(enc.targets.shape[1:])
        for k in np.flatnonzero(low):
            c += low[k] * enc.targets[k]
        targets = np.concatenate([targets, c[None]])

    def mapped(w: np.ndarray) -> np.ndarray:
        u = np.clip((w - low) / span, 0.0, 1.0)  # the clip only removes float rounding
        return np.concatenate([u, np.ones((u.shape[0], 1))], axis=1) if constant else u

    mixing = enc.mixing / span
    if constant:
        mixing = np.concatenate([mixing, np.zeros((mixing.shape[0], 1))], axis=1)
    error_of = enc.error_of

    def unit_error_of(u: np.ndarray) -> lowrank.Errors:
        return error_of(unit.signed(u))

    return (
        replace(
            enc,
            targets=targets,
            frame_weights=mapped(enc.frame_weights),
            example_weights=mapped(enc.example_weights),
            mixing=mixing,
            error_of=unit_error_of,
            offset=unit.offset,
            unit=unit,
        ),
        unit,
    )


def basis_cap(spec: Spec) -> int:
    """The WPSD basis' most targets: ``output.max_targets``, less the constant target that
    ``output.weights: unit`` may add (:mod:`psdbake.bake.encode.unit`; at least 1)."""
    unit = spec.output.weights == "unit" and spec.output.encoding == "morph_targets"
    return max(1, spec.output.max_targets - unit)


def constant_name(prefix: str, names: list[str]) -> str:
    """The unit encoding's constant target: ``{prefix}offset``, unless an example took it."""
    name = f"{prefix}offset"
    while name in names:
        name += "_"
    return name


def written(prep: Prepared, enc: Encoding) -> tuple[Encoding, list[str]]:
    """The encoding as written (``output.weights``: unit maps it, this module) and
    its target names: ``{prefix}{example}`` (PSD) or ``{prefix}basis_{m}`` (WPSD), then the
    unit constant target's."""
    spec = prep.spec
    prefix = spec.output.target_prefix
    if spec.solver.method == "psd":
        rest = prep.solver.rest_index
        names = [f"{prefix}{n}" for k, n in enumerate(prep.solver.names) if k != rest]
    else:
        names = [f"{prefix}basis_{m}" for m in range(enc.targets.shape[0])]
    if spec.output.weights == "unit":
        enc = to_unit(enc)[0]
        if enc.unit is not None and enc.unit.constant:
            names.append(constant_name(prefix, names))
    return enc, names
