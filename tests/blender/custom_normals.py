"""Blender side of tests/test_normals_blender.py: a tube with custom split normals, a
sculpt of it, and Blender's own normals of that sculpt (run in the Blender venv:
``python custom_normals.py OUT_DIR TILT_DEG``).

The tube (16 around x 25 rings, open ends, Z up) gets custom per-vertex normals: the
radial normal tilted by TILT_DEG towards +Z (an authored softening no recipe reproduces).
The sculpt bends the upper half about the X axis by up to 60 degrees and bulges the
middle ring outwards. Blender keeps custom normals in each corner's fan space, so they
turn with the surface when the mesh deforms: the shape key's evaluated corner normals are
what Blender shows for the sculpt (the truth here).

Writes OUT_DIR/tube.glb (the base mesh, its custom normals as NORMAL, the sculpt as a
shape key with its NORMAL delta, Y up) and OUT_DIR/truth.npz: ``base`` (V, 3) and
``sculpt`` (V, 3) positions, ``normals`` (V, 3) Blender's evaluated normals of the
sculpt, all in Blender vertex order and converted to glTF's Y up (x, z, -y).
"""

from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np

AROUND, RINGS, RADIUS, LENGTH = 16, 25, 0.3, 2.0


def tube() -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    a = np.linspace(0.0, 2.0 * np.pi, AROUND, endpoint=False)
    z = np.linspace(-0.5 * LENGTH, 0.5 * LENGTH, RINGS)
    verts = np.stack(
        [
            np.tile(RADIUS * np.cos(a), RINGS),
            np.tile(RADIUS * np.sin(a), RINGS),
            np.repeat(z, AROUND),
        ],
        axis=1,
    )
    faces = []
    for r in range(RINGS - 1):
        for s in range(AROUND):
            i, j = r * AROUND + s, r * AROUND + (s + 1) % AROUND
            faces.append((i, j, j + AROUND, i + AROUND))
    return verts, faces


def sculpt(verts: np.ndarray) -> np.ndarray:
    """Bend z > 0 about the X axis (angle grows to 60 degrees at the top), bulge at z = 0."""
    out = verts.copy()
    z = verts[:, 2]
    bulge = 1.0 + 0.15 * np.exp(-((z / 0.25) ** 2))
    out[:, :2] *= bulge[:, None]
    up = z > 0
    ang = np.radians(60.0) * (z[up] / (0.5 * LENGTH)) ** 2
    y, zz = out[up, 1], out[up, 2]
    out[up, 1] = y * np.cos(ang) - zz * np.sin(ang)
    out[up, 2] = y * np.sin(ang) + zz * np.cos(ang)
    return out


def main() -> None:
    out, tilt = Path(sys.argv[-2]), float(sys.argv[-1])
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    verts, faces = tube()
    mesh = bpy.data.meshes.new("tube")
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.shade_smooth()  # from_pydata's faces are flat: fan spaces would be face normals
    mesh.update()
    radial = verts * np.array([1.0, 1.0, 0.0])
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    t = np.radians(tilt)
    custom = np.cos(t) * radial + np.sin(t) * np.array([0.0, 0.0, 1.0])
    mesh.normals_split_custom_set_from_vertices(custom.tolist())
    obj = bpy.data.objects.new("tube", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="sculpt")
    shaped = sculpt(verts)
    key.data.foreach_set("co", shaped.ravel())
    key.value = 1.0
    mesh.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph).to_mesh()
    corner = np.zeros((len(evaluated.loops), 3))
    evaluated.corner_normals.foreach_get("vector", corner.ravel())
    vert_of = np.zeros(len(evaluated.loops), dtype=np.int64)
    evaluated.loops.foreach_get("vertex_index", vert_of)
    normals = np.zeros((len(verts), 3))
    np.add.at(normals, vert_of, corner)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    obj.evaluated_get(depsgraph).to_mesh_clear()
    key.value = 0.0
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.export_scene.gltf(
        filepath=str(out / "tube.glb"),
        export_format="GLB",
        use_selection=True,
        export_normals=True,
        export_morph=True,
        export_morph_normal=True,
        export_texcoords=False,
        export_materials="NONE",
    )

    def y_up(v: np.ndarray) -> np.ndarray:
        return np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)

    np.savez(out / "truth.npz", base=y_up(verts), sculpt=y_up(shaped), normals=y_up(normals))


if __name__ == "__main__":
    main()
