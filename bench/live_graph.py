"""Cost per frame of the KHR_interactivity live graph (``output.live: interactivity``) in
Babylon.js 9 (NullEngine), next to runtime/js, at 16 and 64 examples x 4 and 20 controls.

    python -m bench.live_graph [--frames 400]

The blocks are runtime/js/test/synthetic.js's (rotvec controls, Gaussian kernel, the
default falloff with rest share, PSD target map); each is written into a one-triangle
glTF with one node per control and N - 1 morph targets, once with psdbake's graph and once
without, and timed by bench/live_graph.mjs (see there for what one frame is). Prints one
row per cell: graph nodes, the graph's CPU microseconds per frame (with minus without) and
runtime/js's. (Correctness is tests/test_live_graph.py's: at these blocks' random poses the
falloff leaves most weights at 0.)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from psdbake.bake.write.interactivity import build_graph, update_document
from psdbake.gltf.document import Document, save
from psdbake.gltf.encoding import add_accessor

ROOT = Path(__file__).resolve().parent.parent
CELLS = [(16, 4), (64, 4), (16, 20), (64, 20)]


def synthetic_block(n: int, controls: int) -> dict:
    script = (
        "import('./runtime/js/test/synthetic.js').then((m) => "
        f"console.log(JSON.stringify(m.block({n}, {controls}, {1000 * n + controls}))))"
    )
    out = subprocess.run(
        ["node", "-e", script], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def write_pair(block: dict, folder: Path) -> tuple[Path, Path, int]:
    """(file with the graph, file without, graph nodes)."""
    controls = block["drivers"]["controls"]
    m = block["targets"]["count"]
    doc = Document(json={"asset": {"version": "2.0"}, "buffers": []}, buffers=[], path=None)
    doc.json["buffers"] = [{"byteLength": 0}]
    doc.buffers = [bytearray()]
    pos = add_accessor(
        doc, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32), min_max=True
    )
    deltas = np.zeros((3, 3), dtype=np.float32)
    deltas[0, 2] = 0.1
    targets = [{"POSITION": add_accessor(doc, deltas, min_max=True)} for _ in range(m)]
    doc.json["buffers"][0]["byteLength"] = len(doc.buffers[0])
    nodes = [{"name": c["node_name"], "rotation": c["rest_rotation"]} for c in controls]
    nodes.append({"name": "mesh", "mesh": 0})
    block = {**block, "nodes": [len(nodes) - 1]}
    doc.json["nodes"] = nodes
    doc.json["scenes"] = [{"nodes": list(range(len(nodes)))}]
    doc.json["scene"] = 0
    doc.json["meshes"] = [
        {
            "primitives": [{"attributes": {"POSITION": pos}, "targets": targets}],
            "weights": [0.0] * m,
            "extras": {"psdbake": block},
        }
    ]
    without = folder / "without.glb"
    save(doc, without)
    graph = build_graph(block, len(nodes) - 1, [len(nodes) - 1], None)
    update_document(doc.json, graph)
    with_graph = folder / "with.glb"
    save(doc, with_graph)
    return with_graph, without, len(graph["nodes"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=400)
    args = parser.parse_args()
    print("examples  controls  nodes  graph us/frame  runtime/js us/frame")
    with tempfile.TemporaryDirectory() as tmp:
        for n, c in CELLS:
            with_graph, without, count = write_pair(synthetic_block(n, c), Path(tmp))
            out = subprocess.run(
                [
                    "node",
                    str(ROOT / "bench/live_graph.mjs"),
                    str(with_graph),
                    str(without),
                    str(args.frames),
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=True,
            )
            r = json.loads(out.stdout)
            print(f"{n:8d}  {c:8d}  {count:5d}  {r['graphUs']:14.1f}  {r['runtimeUs']:19.2f}")


if __name__ == "__main__":
    main()
