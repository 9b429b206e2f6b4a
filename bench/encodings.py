"""WPSD encodings measured against each other (bench/README.md, "WPSD encodings").

For each rig the exact WPSD field A (F frames x S support vertices: every baked clip
sample, then every example pose) is computed once, exactly as the bake does, and each
candidate encoding with M targets is scored by its max vertex error over all F x S
entries, as a multiple of the bake's tolerance (1e-4 of the bounding-box diagonal):

- ``svd``: truncated SVD of A (least squares; the bake's first candidate);
- ``weighted_svd``: IRLS-reweighted SVD (:mod:`psdbake.bake.encode.lowrank`), the second;
- ``regions``: a separate SVD per region of vertices with the same set of influencing
  controls (EigenSkin-style supports), ranks given greedily to the worst region;
- ``psd+residual``: the N example correctives as targets with least-squares weights per
  frame, plus an SVD of what they leave with M - N more targets;
- ``skin split``: targets w_ij d_ik per control j and example k, driven by the WPSD weights
  of the pure row e_j (C x N targets; the weights as WPSD gives them, and refitted);
- ``bound``: sqrt(tail_M / (F S)), below which no M-target encoding can go.

usage: .venv/bin/python -m bench.encodings [--rigs chain,fixtures] [--out FILE]
       .venv/bin/python -m bench.encodings --live GLB SPEC BAKED   (live drivers' accuracy)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from psdbake.bake import pipeline as P
from psdbake.bake.encode import lowrank
from psdbake.bake.encode import wpsd as encode_wpsd
from psdbake.bake.spec.loader import load_spec
from psdbake.gltf.document import load
from psdbake.psd import wpsd

ROOT = Path(__file__).resolve().parent.parent
RANKS = (8, 16, 32, 48, 64)


class _Captured(Exception):
    pass


def exact_field(glb: Path, spec_path: Path) -> dict:
    """The bake's exact WPSD field and what the candidates need."""
    prep = P.prepare(load(glb), load_spec(spec_path))
    corr = P._solver_correctives(prep.solver, prep.examples, prep.rig.mesh.vertex_count)
    frames = P.clip_frames(prep, np.linalg.norm(corr, axis=2).max(axis=1, initial=0.0))
    got: dict = {}
    original = encode_wpsd.choose_basis

    def capture(exact, n_frames, tolerance, **_):
        got["exact"] = exact
        raise _Captured

    def record(*args, **kwargs):
        got["args"], got["options"] = args, kwargs["solver_options"]
        return original_encode(*args, **kwargs)

    original_encode = P.encode_wpsd
    encode_wpsd.choose_basis, P.encode_wpsd = capture, record
    try:
        P._encode(prep, frames, corr)
    except _Captured:
        pass
    finally:
        encode_wpsd.choose_basis, P.encode_wpsd = original, original_encode
    exact = got["exact"]
    a = np.concatenate([b.astype(np.float64) for _, b in exact], axis=1)
    keep = [k for k in range(corr.shape[0]) if k != prep.solver.rest_index]
    sup = exact.support
    return {
        "A": a,
        "support": sup,
        "d": corr[keep][:, sup].reshape(len(keep), -1),
        "skin": prep.binding.skin_weights(prep.rig)[sup],
        "pure": lambda c: wpsd.solve(
            wpsd.build(
                got["args"][2], got["args"][1], np.eye(c), space=got["args"][0], **got["options"]
            )
        ),
        "frames": exact.frames,
        "corr": corr[:, sup],
        "rest": prep.solver.rest_index,
        "tol": prep.tolerance,
        "V": prep.rig.mesh.vertex_count,
    }


def _max(a: np.ndarray, w: np.ndarray, t: np.ndarray) -> float:
    return float(lowrank.vertex_norms(a - w @ t).max(initial=0.0))


def _ls(a: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(t.T, a.T, rcond=None)[0].T


def candidates(f: dict) -> dict[str, dict[int, float]]:
    a, tol = f["A"], f["tol"]
    blocks = [(slice(0, a.shape[1]), a)]
    n_frames, s = a.shape[0], a.shape[1] // 3
    spec = lowrank.spectrum(blocks, n_frames, s)
    ranks = [r for r in RANKS if r <= spec.numeric_rank] or [spec.numeric_rank]
    coeffs = lowrank.coefficients(blocks, spec.vectors[:, : max(ranks) + 32], a.shape[1])
    out: dict[str, dict[int, float]] = {k: {} for k in ("bound", "svd", "weighted_svd")}
    out |= {"regions": {}, "psd+residual": {}}
    for r in ranks:
        out["bound"][r] = spec.lower_bound(r) / tol
        out["svd"][r] = _max(a, spec.vectors[:, :r], coeffs[:r]) / tol
        out["weighted_svd"][r] = (
            lowrank.weighted_svd(blocks, spec, coeffs[: r + 32], r)[2].max / tol
        )
    out["regions"] = {r: e / tol for r, e in _regions(a, f["skin"], ranks).items()}
    d = f["d"]
    w = _ls(a, d)
    res = a - w @ d
    u = np.linalg.svd(res, full_matrices=False)[0]
    for r in ranks:
        if r >= d.shape[0]:
            uu = u[:, : r - d.shape[0]]
            out["psd+residual"][r] = _max(res, uu, uu.T @ res) / tol
    out["skin split (WPSD weights)"], out["skin split (refitted)"] = _skin_split(f)

    def svd_err(r: int) -> float:
        u = spec.vectors[:, :r]
        return _max(a, u, u.T @ a)

    def weighted_err(r: int) -> float:
        k = min(spec.values.size, r + 32)
        c = lowrank.coefficients(blocks, spec.vectors[:, :k], a.shape[1])
        return lowrank.weighted_svd(blocks, spec, c, r)[2].max

    out["needed"] = {
        "svd": _needed(svd_err, tol, spec),
        "weighted_svd": _needed(weighted_err, tol, spec),
        "bound": spec.rank_for(tol, upper=False),
    }
    return out


def _needed(err, tol: float, spec: lowrank.Spectrum) -> int:
    lo, hi = max(0, spec.rank_for(tol, upper=False) - 1), spec.rank_for(0.5 * tol, upper=True)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if err(mid) <= tol else (mid, hi)
    return hi


def _regions(a: np.ndarray, skin: np.ndarray, ranks: list[int]) -> dict[int, float]:
    key = (skin > 1e-6) @ (1 << np.arange(skin.shape[1]))
    regions = []
    for k in np.unique(key):
        cols = (3 * np.flatnonzero(key == k)[:, None] + np.arange(3)).ravel()
        ar = a[:, cols]
        u = np.linalg.svd(ar, full_matrices=False)[0]
        errs = [_max(ar, u[:, :r], u[:, :r].T @ ar) for r in range(max(ranks) + 1)]
        regions.append(errs)
    out = {}
    for m in ranks:
        given = [0] * len(regions)
        for _ in range(m):  # one more target to the region that is worst now
            worst = int(np.argmax([e[g] for e, g in zip(regions, given, strict=True)]))
            given[worst] = min(given[worst] + 1, len(regions[worst]) - 1)
        out[m] = max(e[g] for e, g in zip(regions, given, strict=True))
    return out


def _skin_split(f: dict) -> tuple[dict[int, float], dict[int, float]]:
    a, skin, tol = f["A"], f["skin"], f["tol"]
    c = skin.shape[1]
    pure = f["pure"](c)
    cw = pure.evaluate_weights(f["frames"])  # (F, C, N)
    keep = [k for k in range(cw.shape[2]) if k != f["rest"]]
    corr = f["corr"][keep]  # (N, S, 3)
    targets = (skin.T[:, None, :, None] * corr[None]).reshape(c * len(keep), -1)
    weights = cw[:, :, keep].reshape(a.shape[0], -1)
    m = targets.shape[0]
    return {m: _max(a, weights, targets) / tol}, {m: _max(a, _ls(a, targets), targets) / tol}


def live_accuracy(glb: Path, spec_path: Path, baked: Path) -> list[str]:
    """Per clip of ``baked``: max / RMS vertex error against exact WPSD at the clip's keys of
    the baked curves, of the live drivers (DriverEvaluator from extras.psdbake) and of no
    corrective at all (the size of the exact field), over the vertices the bake moves."""
    from psdbake.bake.write.metadata import DriverEvaluator
    from psdbake.rig.clips import read_clips, sample_clip
    from psdbake.rig.mesh import read_mesh

    prep = P.prepare(load(glb), load_spec(spec_path))
    corr = P._solver_correctives(prep.solver, prep.examples, prep.rig.mesh.vertex_count)
    from psdbake.bake.encode.wpsd_scale import wpsd_options

    rest = int(prep.solver.rest_index is not None)
    skin = prep.binding.skin_weights(prep.rig)
    options, _ = wpsd_options(prep, corr, skin)  # what the bake solved, sigma: auto resolved
    solver = wpsd.solve(
        wpsd.build(
            prep.solver.features[rest:],
            list(prep.solver.names[rest:]),
            skin,
            space=prep.binding.space,
            **options,
        )
    )
    sup = np.flatnonzero(np.any(corr != 0, axis=(0, 2)))
    doc = load(baked)
    mesh = read_mesh(doc, prep.rig.mesh.index)
    block = doc.json["meshes"][mesh.index]["extras"]["psdbake"]
    first = block["targets"]["first"]
    targets = np.stack([t["POSITION"] for t in mesh.targets[first:]])[:, sup]
    live = DriverEvaluator.from_block(block["drivers"])
    names = prep.rig.skeleton.names
    out = []
    for clip in read_clips(doc):
        times = np.unique(np.concatenate([c.input for c in clip.channels if c.path != "weights"]))
        pose = sample_clip(prep.rig.skeleton, clip, times)
        exact = solver.evaluate_deltas(prep.binding.features(prep.rig, pose), corr)[:, sup]
        rot = {names[c["node"]]: pose.rotation[:, c["node"]] for c in block["drivers"]["controls"]}
        w_live = live.weights_from_locals(rotations=rot)
        w_baked = pose.weights[mesh.nodes[0]][:, first:]
        cells = []
        for w in (w_baked, w_live, np.zeros_like(w_live)):
            e = np.linalg.norm(exact - np.einsum("tm,mvi->tvi", w, targets), axis=2)
            cells.append(f"{e.max():.3g} / {np.sqrt((e**2).mean()):.3g}")
        out.append(f"| {clip.name} | {len(times)} | " + " | ".join(cells) + " |")
    return out


def rigs(which: set[str], tmp: Path) -> list[tuple[str, Path, Path]]:
    out = []
    if "chain" in which:
        from fixtures.chain import ChainCase, write_case

        for kernel in ("wendland", "gaussian"):
            paths = write_case(tmp / kernel, ChainCase(vertices=10_050), kernel=kernel)
            out.append((f"chain 10k {kernel}", paths["glb"], paths["wpsd"]))
    if "fixtures" in which:
        for name in ("elbow", "finger"):
            d = ROOT / "fixtures" / name
            out.append((name, d / f"{name}.glb", d / f"{name}.wpsd.yaml"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rigs", default="chain,fixtures")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "encodings.md")
    ap.add_argument("--live", nargs=3, type=Path, metavar=("GLB", "SPEC", "BAKED"))
    args = ap.parse_args()
    if args.live:
        print("| clip | keys | baked max / RMS | live max / RMS | no corrective max / RMS |")
        print("|---|---|---|---|---|")
        print("\n".join(live_accuracy(*args.live)))
        return
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, glb, spec in rigs(set(args.rigs.split(",")), Path(tmp)):
            f = exact_field(glb, spec)
            res = candidates(f)
            n = f["d"].shape[0]
            head = (
                f"### {name}: {f['V']} vertices, {f['A'].shape[1] // 3} moved, "
                f"{f['A'].shape[0]} frames, {n} examples, tolerance {f['tol']:.3g}; "
                f"targets for max error <= tolerance: svd {res['needed']['svd']}, "
                f"weighted_svd {res['needed']['weighted_svd']}, "
                f"bound >= {res['needed']['bound']}"
            )
            ranks = sorted({r for k, v in res.items() if k != "needed" for r in v})
            lines += [head, "", "| encoding | " + " | ".join(f"M={r}" for r in ranks) + " |"]
            lines.append("|---" * (len(ranks) + 1) + "|")
            for k, v in res.items():
                if k != "needed":
                    cells = [f"{v[r]:.3g}" if r in v else "" for r in ranks]
                    lines.append(f"| {k} | " + " | ".join(cells) + " |")
            lines.append("")
            print("\n".join(lines[-len(res) - 4 :]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
