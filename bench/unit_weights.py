"""``output.weights: unit`` against ``signed``: targets, bytes, weight ranges, and what
Blender plays (``python -m bench.unit_weights``; Blender part only where
``.venv-blender`` exists, see tests/test_blender.py).

Rigs: Fox and CesiumMan (``../shared``; every skin joint a control, DQS sculpts at clip
keys, as tests/test_blender.py bakes them) and the 10k chain rig of fixtures/chain.py (32
examples), each PSD and WPSD with the defaults. Per bake and encoding: targets added,
bytes added to the buffer, the range of every stored weight, the max bake error; for the
sample rigs the max difference between the shape-key values Blender plays at the weights
keys and the channels there.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))


def _bake(src: Path, spec: Path, weights: str, out: Path) -> dict:
    text = spec.read_text()
    variant = spec.with_name(f"{spec.stem}.{weights}.yaml")
    variant.write_text(text + f"output:\n  weights: {weights}\n")
    report = out.with_suffix(".json")
    cmd = [str(ROOT / ".venv/bin/psdbake"), "bake", str(src), str(variant), "-o", str(out)]
    proc = subprocess.run(
        [*cmd, "--report", str(report), "--quiet"], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise SystemExit(f"{variant}: {proc.stderr}")
    return json.loads(report.read_text())


def _blender_gap(baked: Path) -> float | None:
    import test_blender as tb

    if not tb._have_bpy():
        return None
    from psdbake.bake.curves.readback import read_bake
    from psdbake.gltf.document import load

    times = tb._times(baked)
    jobs = baked.with_suffix(".jobs.json")
    jobs.write_text(json.dumps([{"file": str(baked), "clips": tb._tracks(baked, times)}]))
    result = baked.with_suffix(".blender.json")
    tb._run([str(tb.BLENDER_PYTHON), str(tb.PROBE), str(jobs), str(result)])
    played = json.loads(result.read_text())[0]
    view = read_bake(load(baked))
    obj = tb._baked_object(played, view.target_names)
    first = len(obj["shape_keys"]) - len(view.target_names)
    worst = 0.0
    for frame in played["frames"]:
        curves = view.curves_of(frame["clip"])
        want = np.array([c.sample(np.array([frame["time"]]))[0] for c in curves])
        worst = max(
            worst, float(np.abs(np.asarray(frame["values"][obj["name"]][first:]) - want).max())
        )
    return worst


def _split_targets(baked: Path) -> int:
    """Targets a sign split would need: one per target, plus one per target with a
    negative key in any clip (and, not counted, keys at every zero crossing)."""
    from psdbake.bake.curves.readback import read_bake
    from psdbake.gltf.document import load

    view = read_bake(load(baked))
    negative = {c.target for c in view.curves if float(c.values.min()) < 0}
    return len(view.target_names) + len(negative)


def main() -> None:
    import test_blender as tb

    from fixtures.chain import write_case

    tmp = Path(tempfile.mkdtemp(prefix="unit_weights_"))
    cases = {}
    for model in tb.SAMPLE_RIGS:
        for method in ("psd", "wpsd"):
            folder = tmp / f"{model}_{method}"
            folder.mkdir()
            cases[f"{model} {method.upper()}"] = tb._sample_spec(model, method, folder)
    chain = write_case(tmp / "chain")
    cases["chain PSD"] = (chain["glb"], chain["psd"])
    cases["chain WPSD"] = (chain["glb"], chain["wpsd"])
    rows = [
        "| bake | weights | targets | split signs | bytes | stored weights | bake error / tol "
        "| Blender max weight diff |"
    ]
    rows.append("|---|---|---|---|---|---|---|---|")
    for name, (src, spec) in cases.items():
        for weights in ("signed", "unit"):
            out = tmp / f"{name.replace(' ', '_')}.{weights}.glb"
            r = _bake(src, spec, weights, out)
            lo = min(c["weight_range"][0] for c in r["clips"])
            hi = max(c["weight_range"][1] for c in r["clips"])
            t = r["totals"]
            gap = _blender_gap(out) if "chain" not in name else None
            split = _split_targets(out) if weights == "signed" else "-"
            rows.append(
                f"| {name} | {weights} | {t['targets_added']} | {split} | {t['bytes_added']} | "
                f"[{lo:.3g}, {hi:.3g}] | {t['max_bake_error'] / r['tolerance']:.3f} | "
                f"{'-' if gap is None else f'{gap:.3g}'} |"
            )
            print(rows[-1], flush=True)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
