"""Descriptions of the spec's fields for its JSON Schema (``psdbake schema``).

Editors with YAML schema support (VS Code's YAML extension, JetBrains IDEs) show them on
hover and completion. Kept in one table, apart from the models, so field docs read as a
reference; :func:`psdbake.bake.spec.model.json_schema` fills in every property that has no
``description`` of its own. Defaults are not repeated here: the schema carries them.
"""

from __future__ import annotations

FIELD_DOCS: dict[str, dict[str, str]] = {
    "Spec": {
        "psdbake": "Spec format version; this psdbake reads 1.",
        "mesh": "The mesh to bake, by name or index; all its primitives are baked together.",
        "solver": "How the examples are interpolated (PSD or weighted PSD, kernel, sigma).",
        "controls": "The pose space: joints, translations and morph weights whose values "
        "drive the correctives; 'all' = every joint of the skin (rotvec).",
        "examples": "The example poses and their sculpts (or existing correctives).",
        "output": "What is written: clips that get driver curves, tolerance, target names.",
    },
    "SolverSpec": {
        "method": "psd: one morph target per example, exact; wpsd: pose distance weighted "
        "per vertex by its skin weights, encoded as a low-rank basis.",
        "kernel": "Radial basis function: gaussian (the default of psd and wpsd), wendland "
        "(compact), inverse_multiquadric, inverse_quadratic, linear, cubic, quintic, "
        "thin_plate, multiquadric.",
        "sigma": "Kernel width in pose-space units (radians x scale, not degrees), or auto = "
        "the mean pairwise distance of the example poses, rest included, times 0.5 for gaussian "
        "(wpsd: each weight row's own mean weighted distance times the multiple of 1, 1.5, "
        "2 or 3 with the least leave-one-out error of the examples; the report's "
        "sigma_scale).",
        "regularization": "Ridge lambda added to the kernel matrix diagonal.",
        "polynomial": "Polynomial tail degree; null = the kernel's minimum (0 or 1).",
        "normalize": "none | always | above_one (weights scaled to sum to at most one) | "
        "bounded (absolute weights sum to at most 1.048: no vertex moves further than its "
        "largest example corrective, but not exact at every example); null = none for psd, "
        "above_one for wpsd.",
        "falloff": "auto | none | a fade width in pose-space units: correctives fade "
        "smoothly to zero away from the region the examples cover (exactly 1 at and "
        "between them; per vertex for wpsd).",
        "bound": "wpsd: shorten the corrective, smoothly and only where needed, so that no "
        "vertex moves away from skinning (posed space) further than 1.048 x the largest "
        "corrective any example gave it (the gaussian: up to 1.5 x that between the "
        "examples); null = true for wpsd (not available for psd).",
        "clamp": "Clamp driver weights to [0, 1] (not a cure for overshoot).",
        "rest_example": "Add the rest pose as an example with a zero corrective.",
    },
    "ControlSpec": {
        "joint": "A joint (node name or index): its local rotation relative to its rest rotation.",
        "translation": "A node (name or index): its local translation offset from rest.",
        "morph_weight": "An existing morph target (name or index): its weight.",
        "rotation": "How a joint rotation is measured: rotvec (log map), swing_twist, "
        "swing, twist, quaternion.",
        "twist_axis": "The twist axis for swing/twist, in the joint's rest frame: x, y, z "
        "or [x, y, z]; usually the bone axis psdbake inspect shows.",
        "scale": "Multiplies this control's pose-space distances.",
    },
    "ExampleSpec": {
        "name": "The example's name (unique); its morph target is named after it.",
        "pose": "The pose the sculpt was made at.",
        "sculpt": "The posed mesh as sculpted (.obj .npy .glb .gltf, psdbake's vertex "
        "order), relative to the spec; make it with psdbake pose.",
        "corrective": "Use an existing morph target as the corrective instead of a sculpt.",
    },
    "CorrectiveSpec": {"morph_target": "An existing morph target (name or index)."},
    "PoseSpec": {
        "animation": "Start from this clip (name or index) at 'time' or 'frame'.",
        "time": "Seconds into the clip.",
        "frame": "frame / fps seconds into the clip (not a keyframe index).",
        "fps": "Frames per second for 'frame'.",
        "translations": "Node translations {node: [x, y, z]} (replace the local ones).",
        "morph_weights": "Morph target weights {target: w} at this pose.",
    },
    "JointRotationSpec": {
        "euler_deg": "X, Y, Z angles in degrees (always in that order), applied in 'order'.",
        "order": "The axes in the order applied, about the parent's fixed axes (XYZ: X "
        "first, the Blender/Maya convention).",
        "quaternion": "A unit quaternion [x, y, z, w] (glTF order).",
        "axis": "A rotation axis [x, y, z] (with angle_deg).",
        "angle_deg": "Degrees about 'axis', right-handed.",
    },
    "OutputSpec": {
        "animations": "Clips that get driver curves: all, or a list of names or indices.",
        "sample_rate": "Driver-curve samples per second, plus every keyframe.",
        "tolerance": "Max vertex error of the bake in model units; auto = 1e-4 x the "
        "bind-pose bounding-box diagonal, or 0.1 x the smallest sculpt's largest corrective "
        "when that is smaller.",
        "target_prefix": "Prefix of the morph target names psdbake adds.",
        "sparse": "Sparse accessors for the targets: auto (where smaller), always, never.",
        "max_targets": "wpsd: most targets allowed (with weights: unit, its constant target "
        "counts).",
        "weights": "unit (default): every stored weight and default in [0, 1] (targets "
        "scaled, plus one constant target at weight 1 where a weight is negative), which "
        "Blender and engines that clamp play right; signed: the raw cardinal / basis weights.",
        "compression": "none, or meshopt: a lossless EXT_meshopt_compression GLB (.glb only).",
        "encoding": "morph_targets (exact: targets and driver curves) or joints (helper "
        "joints: plain skinning, an approximation reported per clip).",
        "helper_joints": "joints: how many helper joints; auto = 4, or 16 where that is 10% "
        "more accurate.",
        "max_influences": "joints: most skin influences per vertex, helpers included (4 keeps "
        "JOINTS_0 only, for engines that read one set).",
        "lost_correctives": "WPSD: an example whose baked result misses its sculpt by more "
        "than the tolerance (its vertices are not bound to the controls it moves) fails the "
        "bake (exit 1); 'warn' accepts it with a warning.",
        "live": "off, or interactivity: the live drivers also written as a KHR_interactivity "
        "graph (extensionsUsed only) that sets psdbake's weights from the pose every frame "
        "and starts clip 0 looping; kernels without a polynomial tail. gpu (wpsd): the "
        "exact WPSD tables for a vertex shader (runtime/js/three.js), accessors named from "
        "extras.psdbake.gpu that other loaders ignore.",
        "strict": "true: every warning about the sculpts, the poses or the weights fails the "
        "bake and check (exit 2, nothing written), as --strict does; for build steps.",
    },
}


def describe_schema(schema: dict) -> dict:
    """Fill in ``description`` for every documented property without one (in place)."""
    for name, model in [("Spec", schema), *schema.get("$defs", {}).items()]:
        docs = FIELD_DOCS.get(name, {})
        for field, prop in model.get("properties", {}).items():
            if field in docs and "description" not in prop:
                prop["description"] = docs[field]
    return schema
