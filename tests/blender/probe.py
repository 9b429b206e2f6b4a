"""Runs inside Blender's Python (the ``bpy`` module, its own venv): import glTF files with
Blender's importer (default options), play clips at given times, and report what Blender
plays; optionally export each import again (``export_extras``).

usage: python probe.py JOBS.json OUT.json
  JOBS: [{"file": path, "clips": [{"clip": name, "track": Blender's track name,
          "times": [seconds, ...]}], "export": path | ""}, ...]
  OUT:  [{"file", "objects": [{"name", "mesh", "vertices", "shape_keys": [names],
          "slider": [[min, max], ...], "extras_type": type of the mesh's psdbake property}],
          "clips": [names], "fps",
          "frames": [{"clip", "time", "values": {object: [shape key values]},
                      "positions": {object: flat world positions, glTF axes (Y up)}}]}, ...]

Blender is Z up: its importer maps glTF (x, y, z) to (x, -z, y); positions are mapped back.
A clip is played the way the importer leaves it to the user: each datablock's NLA track
named after the clip (``Anim_<index>`` when the glTF animation has no name) becomes its
active action (with the track's slot).
"""

import json
import sys

import bpy
import numpy as np


def _reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _play(clip):
    """Make ``clip`` the active action of every datablock that has a track of that name."""
    holders = list(bpy.data.objects) + [k for k in bpy.data.shape_keys]
    for data in holders:
        ad = getattr(data, "animation_data", None)
        if ad is None:
            continue
        track = next((t for t in ad.nla_tracks if t.name == clip and t.strips), None)
        if track is None:
            if ad.action is not None:
                ad.action_slot = None
            ad.action = None
            continue
        ad.action = track.strips[0].action
        ad.action_slot = track.strips[0].action_slot


def _positions(obj, depsgraph):
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    n = len(me.vertices)
    co = np.empty(n * 3, dtype=np.float64)
    me.vertices.foreach_get("co", co)
    co = co.reshape(n, 3)
    m = np.array(ev.matrix_world)
    world = co @ m[:3, :3].T + m[:3, 3]
    ev.to_mesh_clear()
    return np.stack([world[:, 0], world[:, 2], -world[:, 1]], axis=1).ravel().tolist()


def _objects():
    out = []
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        keys = obj.data.shape_keys
        blocks = list(keys.key_blocks)[1:] if keys else []
        prop = obj.data.get("psdbake")
        out.append(
            {
                "name": obj.name,
                "mesh": obj.data.name,
                "vertices": len(obj.data.vertices),
                "shape_keys": [b.name for b in blocks],
                "slider": [[b.slider_min, b.slider_max] for b in blocks],
                "extras_type": "absent" if prop is None else type(prop).__name__,
            }
        )
    return out


def run(job):
    _reset()
    bpy.ops.import_scene.gltf(filepath=job["file"])
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    result = {"file": job["file"], "objects": _objects(), "fps": fps, "frames": []}
    result["clips"] = sorted(
        {t.name for o in bpy.data.objects if o.animation_data for t in o.animation_data.nla_tracks}
    )
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    for entry in job.get("clips", []):
        clip = entry["clip"]
        _play(entry["track"])
        for t in entry["times"]:
            f = t * fps
            scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
            dg = bpy.context.evaluated_depsgraph_get()
            frame = {"clip": clip, "time": t, "values": {}, "positions": {}}
            for obj in meshes:
                keys = obj.data.shape_keys
                frame["values"][obj.name] = (
                    [b.value for b in list(keys.key_blocks)[1:]] if keys else []
                )
                frame["positions"][obj.name] = _positions(obj, dg)
            result["frames"].append(frame)
    if job.get("export"):
        _play(None)
        bpy.ops.export_scene.gltf(filepath=job["export"], export_format="GLB", export_extras=True)
    return result


def main():
    jobs = json.load(open(sys.argv[1]))
    json.dump([run(job) for job in jobs], open(sys.argv[2], "w"))


if __name__ == "__main__":
    main()
