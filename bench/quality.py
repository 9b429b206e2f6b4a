"""Deformation quality: LBS alone vs PSD vs WPSD on held-out and far poses (``make quality``).

For each procedural rig (``bench/quality_rigs.py``: elbow, candy-wrapper forearm, shoulder,
three-joint finger, four-finger hand) the true deformation is dual-quaternion skinning plus
the crease bulge of ``fixtures/truth.py``. N example sculpts are sampled from the truth;
each is pulled back through the skin (``psdbake.rig.skinning.invert_lbs``) to a bind-space
corrective; the solver core (``psdbake.psd``) predicts the corrective at

* **held-out** poses: between the examples (the motion the examples sample), and
* **far** poses: another motion (other axes / other joints), where a corrective must do
  no harm: error no worse than LBS alone,

then the mesh is posed morph-then-LBS and compared with the truth. Errors are vertex
distances relative to the bind-pose bounding-box diagonal: RMS over every vertex of every
pose of the set, and the max.

Sweeps: kernels x sigma rules x rotation parameterizations x numbers of examples N.
WPSD runs with two sigma bases: ``row`` (the core's default: per skin-weight row mean
pairwise weighted distance) and ``global`` (one sigma for all rows, the PSD auto sigma:
what ``psdbake bake`` passes).

Bake path: one configuration per rig is baked by ``psdbake.bake.pipeline.bake_file`` from
sculpt files and a spec written to ``bench/out/quality/``, read back with psdbake's rig
layer and posed morph-then-skin at the ``Quality`` clip's key times (the held-out and far
poses), and compared with the in-memory result of the same configuration.

Then :mod:`quality_defaults`: falloff, normalization, kernel and sigma candidates on the
Khronos sample rigs (skipped when ``../shared`` is absent) and on these rigs, and the bound
on the chain rig (``bench/out/quality/defaults.md`` / ``defaults.json``).

Outputs: ``bench/out/quality/results.json`` (every configuration), ``tables.md`` (the
tables bench/README.md and bench/HISTORY.md quote), plots in ``bench/plots/``
(matplotlib optional).
Run: ``.venv/bin/python -m bench.quality [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bench import quality_rigs as qr
from bench.quality_bake import bake_check
from bench.quality_cases import CASES
from bench.quality_plots import plot_driver_weights, plot_error_vs_n
from bench.quality_sweep import RigData, sweep
from bench.quality_tables import tables

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality"
PLOTS = ROOT / "bench" / "plots"


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="gaussian/wendland, auto sigma, rotvec, default N only"
    )
    parser.add_argument("--no-bake", action="store_true", help="skip the bake path")
    parser.add_argument("--rigs", nargs="*", default=None, help="subset of rigs")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    datas: dict[str, RigData] = {}
    glbs: dict[str, Path] = {}
    for make in CASES:
        case = make()
        if args.rigs and case.name not in args.rigs:
            continue
        poses = [{}] + [p for _, p in case.held_out] + [p for _, p in case.far]
        glbs[case.name] = qr.write_rig(case.name, poses, OUT)
        data = RigData(case, glbs[case.name])
        datas[case.name] = data
        t1 = time.perf_counter()
        rs = sweep(data, args.quick)
        rows += rs
        print(
            f"{case.name}: {data.vertices} vertices, {len(rs)} configurations, "
            f"{time.perf_counter() - t1:.1f} s",
            flush=True,
        )
    bakes = []
    if not args.no_bake:
        for name, data in datas.items():
            for method in data.case.bake_methods:
                b = bake_check(data, glbs[name], method)
                bakes.append(b)
                print(
                    f"bake {name} {method}: max |baked - in-memory| = {b['max_diff']:.3g} "
                    f"(tolerance {b['tolerance']:.3g}), {b['targets']} targets, "
                    f"{b['seconds']:.1f} s",
                    flush=True,
                )
    text = tables(rows, bakes, datas)
    (OUT / "tables.md").write_text(text + "\n", encoding="utf-8")
    with open(OUT / "results.json", "w", encoding="utf-8") as fh:
        json.dump(
            {
                "rows": rows,
                "bakes": bakes,
                "cases": {
                    n: {
                        "note": d.case.note,
                        "vertices": d.vertices,
                        "held_out": d.held.names,
                        "far": d.far.names,
                        "diag": d.diag,
                    }
                    for n, d in datas.items()
                },
            },
            fh,
            indent=1,
            default=float,
        )
    print(text)
    # falloff, normalization and the defaults on the real rigs and the chain
    from bench import quality_defaults

    print(quality_defaults.run(datas, quick=args.quick), flush=True)
    if not args.quick and len(datas) == len(CASES):
        for p in (plot_error_vs_n(rows, datas), plot_driver_weights(datas)):
            if p is not None:
                print(f"wrote {p.relative_to(ROOT)}")
    print(
        f"results: {(OUT / 'results.json').relative_to(ROOT)}, tables: "
        f"{(OUT / 'tables.md').relative_to(ROOT)}; {time.perf_counter() - t0:.1f} s total"
    )


if __name__ == "__main__":
    main()
