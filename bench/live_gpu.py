"""Cost per frame and memory of exact live WPSD on the GPU (``output.live: gpu``) in three.js,
headless Chromium with SwiftShader (a CPU renderer: its vertex stage runs on the CPU's
cores, so the figures are an upper bound of nothing a GPU does; they compare the two paths
on one machine).

    python -m bench.live_gpu [--vertices 30000] [--frames 20] [--repeat 5]

The chain tube of fixtures/chain.py (32 random examples, three bones) at ``--vertices``,
baked as WPSD with ``output.live: gpu``, played by tests/node/three_gpu.html (its
``gpu.bench``): each frame the Sway clip advances, then either runtime/js/three.js's
``attachGpu`` update (the U x N row table on the CPU, uploaded) and the patched draw, or
the baked path (the same file's morph targets and curves, three's own materials). A frame
is timed to a 1-pixel read that waits for the draw; each run's median over ``--frames``,
the two paths alternated ``--repeat`` times (the shared machine's load drifts). Prints per
path the least and the median run, the rows and examples, and the memory per vertex of the
gpu data (file and textures) against the bytes of 2N morph targets.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from browser import Browser, find_chromium, serve_three  # noqa: E402

from fixtures.chain import ChainCase, write_case  # noqa: E402
from psdbake.bake.pipeline import bake_file  # noqa: E402
from psdbake.gltf.document import load  # noqa: E402

NODE = ROOT / "tests/node"


def bake(folder: Path, vertices: int) -> Path:
    paths = write_case(folder, ChainCase(vertices=vertices))
    spec = folder / "gpu.yaml"
    spec.write_text(paths["wpsd"].read_text() + "output:\n  live: gpu\n")
    out = folder / "out.glb"
    bake_file(paths["glb"], spec, out)
    return out


def memory(out: Path) -> dict:
    doc = load(out)
    block = next(
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    )
    gpu = block["gpu"]
    n, v = gpu["example_count"], gpu["vertex_count"]
    k = n - (gpu["rest_index"] >= 0)  # stored a vertex: every example but rest
    acc = doc.json["accessors"]
    per_vertex = (
        sum(
            acc[gpu["accessors"][k]]["count"]
            * {"VEC2": 8, "VEC3": 12}[acc[gpu["accessors"][k]]["type"]]
            for k in ("vertex", "positions", "normals")
            if k in gpu["accessors"]
        )
        / v
    )
    rows = acc[gpu["accessors"]["rows"]]["count"] * 8
    return {
        "baked_targets": block["targets"]["count"],
        "examples": n,
        "stored_examples": k,
        "rows": gpu["row_count"],
        "file_bytes_per_vertex": per_vertex,
        "texture_bytes_per_vertex": 16 * k + 4 * k + 8,  # RGBA32F + RG16F per example, RG32F
        "row_table_bytes": rows,
        "two_n_targets_position_normal": 2 * n * 24,
        "two_n_targets_position_only": 2 * n * 12,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, default=30_000)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    exe = find_chromium()
    if exe is None or not (NODE / "node_modules/three").is_dir():
        sys.exit(
            "needs chromium and tests/node/node_modules (make tests/node/node_modules/.installed)"
        )
    with tempfile.TemporaryDirectory(prefix="psdbake-gpu-bench-") as tmp:
        out = bake(Path(tmp), args.vertices)
        server, url = serve_three("three_gpu.html", out)
        browser = Browser(exe, timeout=600)
        try:
            browser.open(url)
            browser.evaluate(
                "new Promise((ok) => { (function wait() { if (window.gpuReady) ok(true); "
                "else setTimeout(wait, 50); })(); })"
            )
            result: dict = {"memory": memory(out), "load": [os.getloadavg()[0]]}
            runs: dict[str, list[dict]] = {"gpu": [], "baked": []}
            for _ in range(args.repeat):  # alternated: the machine's load drifts
                for mode in runs:
                    runs[mode].append(
                        browser.evaluate(f"gpu.bench({args.frames}, '{mode}', 'Sway')")
                    )
            result["load"].append(os.getloadavg()[0])
            for mode, rs in runs.items():
                frames = sorted(r["frame"] for r in rs)
                result[mode] = {
                    "frame_ms_min": frames[0],
                    "frame_ms_median": frames[len(frames) // 2],
                    "update_ms_median": sorted(r["update"] for r in rs)[len(rs) // 2],
                    "runs": [r["frame"] for r in rs],
                }
        finally:
            browser.close()
            server.shutdown()
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
