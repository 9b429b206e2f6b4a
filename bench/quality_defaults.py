"""Solver defaults from evidence: falloff, normalization, kernel and sigma rule on real and
procedural rigs, and the bound on the chain rig (part of ``make quality``).

Rigs: the Khronos skinned sample models of :mod:`quality_real` (Fox, CesiumMan,
RiggedFigure, RiggedSimple; DQS truth; examples at clip keyframes, held-out = the keys
between them, far = other clips + random poses) and the procedural rigs of
:mod:`quality_cases` (elbow, forearm, shoulder, finger, hand; DQS + crease bulge truth) at their
default N. Every configuration of :data:`CANDIDATES` runs on every rig in memory (the
solver core, then morph-then-LBS against the truth).

Per rig: **held** = held-out RMS / LBS held-out RMS; **far** = far RMS / LBS far RMS;
**harmed** = far poses whose RMS or max error is more than 5% above LBS's; **examples** =
RMS at the example poses / LBS there; **bound** = max over held-out and far poses and
vertices of |L_i(x) delta_i(x)| / max_k |e_ik| (e_ik: the posed corrective the sculpt of
example k gave vertex i, L_i(x) the LBS blend at the pose; vertices with correctives
below 1e-5 of the diagonal are floored there). Totals: geometric means over the rigs of a
group, harmed summed.

The chain (``fixtures/chain.py``, 10,050 vertices, 32 random examples, every second frame
of its two clips): per kernel, with the chosen defaults, the number of vertices that move
beyond BOUND_FACTOR times their largest example corrective (+ 1e-5 of the diagonal).
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import quality_real as real
from bench.quality_real import BOUND_FACTOR, ChainRig, Poses
from psdbake.psd.bound import apply_bound, between_limit

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality"
#: vertices whose largest example corrective is below this fraction of the diagonal are
#: compared against this floor (a ratio against rounding noise means nothing)
BOUND_FLOOR = 1e-5


# ------------------------------------------------------------------------ configurations
@dataclass(frozen=True)
class Config:
    """One solver configuration: method, kernel, sigma rule, falloff, normalization."""

    method: str
    kernel: str
    sigma: str = "mean"  # mean | 0.5mean (of the auto sigma, per row for WPSD) | loo (WPSD:
    # the multiple psdbake.psd.wpsd.loo chooses, as the bake's sigma: auto)
    falloff: str = "none"  # none | auto | plain (bench-only: 1 - smoothstep(min r / sigma))
    normalize: str = "none"
    ridge: float = 1e-8
    bound: bool = False  # solver.bound: the posed-space bound of psdbake.psd.bound

    @property
    def label(self) -> str:
        return (
            f"{self.method} {self.kernel} {self.sigma} fo={self.falloff} n={self.normalize}"
            f" l={self.ridge:g}" + (" bound" if self.bound else "")
        )


def _smoothstep_fade(r_min: np.ndarray, radius: float) -> np.ndarray:
    t = np.clip(r_min / radius, 0.0, 1.0)
    return 1.0 - t * t * (3.0 - 2.0 * t)


def predict(rr, cfg: Config, sets: list[Poses], shares: list | None = None) -> list[np.ndarray]:
    """Bind-space correctives (P, V, 3) of ``cfg`` at each pose set; ``shares`` (if given)
    receives per set the bound's between share (P, V) (None: the plain limit)."""
    from psdbake.psd import wpsd
    from psdbake.psd.falloff import rest_metric_for  # PSD's rest metric, as the bake's
    from psdbake.psd.kernels import auto_sigma
    from psdbake.psd.solve import build, solve

    space, names = rr.space(), rr.examples.names
    fx = space.features(rr.examples.values)
    falloff = "none" if cfg.falloff == "plain" else cfg.falloff
    scale = 1.0 if cfg.sigma in ("mean", "loo") else float(cfg.sigma.removesuffix("mean"))
    psd = solve(build(fx, names, space=space, kernel=cfg.kernel, ridge=1e-8))
    mean = auto_sigma(space.distance_matrix(psd.features, psd.features))  # the plain mean
    sigma = mean * scale
    if cfg.method == "psd" and cfg.sigma == "loo":  # as the bake's sigma: auto
        from psdbake.bake.spec.model import AUTO_TOLERANCE
        from psdbake.psd.sigma_loo import choose_sigma
        from psdbake.psd.wpsd.loo import TOLERANCE_SHARE

        limit = TOLERANCE_SHARE * AUTO_TOLERANCE * rr.diag
        sigma = choose_sigma(
            fx, names, rr.correctives, space=space, kernel=cfg.kernel, ridge=cfg.ridge,
            max_offset=limit,
        ).sigma  # fmt: skip
    if cfg.method == "psd":
        solver = solve(
            build(
                fx,
                names,
                space=space,
                kernel=cfg.kernel,
                sigma=sigma,
                ridge=cfg.ridge,
                normalize=cfg.normalize,
                falloff=falloff,
                rest_metric=rest_metric_for("psd", cfg.kernel, rr.correctives, rr.skin_weights),
            )
        )
    else:
        options = dict(kernel=cfg.kernel, ridge=cfg.ridge, normalize=cfg.normalize, falloff=falloff)
        if cfg.sigma == "loo":
            from psdbake.bake.spec.model import AUTO_TOLERANCE
            from psdbake.psd.wpsd.loo import TOLERANCE_SHARE, choose_scale

            limit = TOLERANCE_SHARE * AUTO_TOLERANCE * rr.diag  # as the bake's tolerance: auto
            chosen = choose_scale(
                fx, names, rr.skin_weights, rr.correctives, space=space, max_offset=limit, **options
            )
            scale = chosen.scale
        system = wpsd.build(fx, names, rr.skin_weights, space=space, sigma_scale=scale, **options)
        solver = wpsd.solve(system)
    out, limit, pad = [], posed_limit(rr) if cfg.bound else None, ((1, 0), (0, 0))  # rest: 0
    lengths = np.pad(_moved(rr.examples, rr.correctives[1:]), pad) if cfg.bound else None
    for ps in sets:
        fq = space.features(ps.values)
        d = solver.evaluate_deltas(fq, rr.correctives)
        if cfg.falloff == "plain":
            r = space.distance_matrix(fq, psd.features)
            d *= _smoothstep_fade(r.min(axis=1), mean)[:, None, None]
        share = solver.between(fq) if limit is not None and cfg.method == "wpsd" else None
        if limit is not None:  # looser between the examples, following b_ik (psd.bound)
            follow = None if share is None else solver.interpolate_lengths(fq, lengths)
            apply_bound(d, _moved(ps, d), between_limit(limit, share, follow))
        if shares is not None:
            shares.append(share)
        out.append(d)
    return out


def _moved(ps: Poses, deltas: np.ndarray) -> np.ndarray:
    """|L_i(x) delta_i(x)| (P, V): how far each vertex moves from LBS, posed space."""
    return np.linalg.norm(np.einsum("pvab,pvb->pva", ps.blends[..., :3], deltas), axis=2)


def posed_limit(rr) -> np.ndarray:
    """b_i = max_k |L_i(x_k) d_ik| (V,), as :mod:`psdbake.bake.encode.posed_bound` computes it."""
    return _moved(rr.examples, rr.correctives[1:]).max(axis=0)


def posed_errors(ps: Poses, deltas: np.ndarray, diag: float) -> np.ndarray:
    lin = ps.blends[..., :3]
    posed = np.einsum("pvab,pvb->pva", lin, ps.base + deltas) + ps.blends[..., 3]
    return np.linalg.norm(posed - ps.truth, axis=2) / diag


def bound_ratio(ps: Poses, deltas: np.ndarray, bound: np.ndarray, diag: float) -> float:
    """max over poses and vertices of |L_i(x) delta_i(x)| / max_k |posed corrective_ik|."""
    moved = _moved(ps, deltas)
    return float(np.max(moved / np.maximum(bound, BOUND_FLOOR * diag)[None]))


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2)))


def evaluate(rr, cfg: Config) -> dict:
    """held / far / example errors relative to LBS, far poses harmed, bound ratio."""
    from psdbake.errors import PsdbakeError

    row: dict = {"rig": rr.case.name, **cfg.__dict__}
    try:
        sets = [rr.held, rr.far] + ([rr.examples] if rr.examples.blends is not None else [])
        dh, df, *de = predict(rr, cfg, sets)
    except PsdbakeError as exc:
        row["status"] = f"n/a: {exc}"[:120]
        return row
    eh = posed_errors(rr.held, dh, rr.diag)
    ef = posed_errors(rr.far, df, rr.diag)
    ee = posed_errors(rr.examples, de[0], rr.diag) if de else None
    rms_p = np.sqrt(np.mean(ef**2, axis=1))
    lrms_p = np.sqrt(np.mean(rr.far.lbs_err**2, axis=1))
    harmed = (rms_p > 1.05 * lrms_p) | (ef.max(axis=1) > 1.05 * rr.far.lbs_err.max(axis=1))
    bound = None if rr.posed_correctives is None else rr.posed_correctives.max(axis=0)
    row.update(
        status="ok",
        held=_rms(eh) / _rms(rr.held.lbs_err),
        far=_rms(ef) / _rms(rr.far.lbs_err),
        examples=None if ee is None else _rms(ee) / _rms(rr.examples.lbs_err),
        harmed=int(harmed.sum()),
        far_poses=int(rms_p.size),
        worst_far=float(np.max(rms_p / lrms_p)),
        bound=None
        if bound is None
        else max(bound_ratio(rr.far, df, bound, rr.diag), bound_ratio(rr.held, dh, bound, rr.diag)),
    )
    return row


def chain_bound(chain: ChainRig, cfg: Config) -> dict:
    """Worst |L delta| / (largest posed corrective) over every clip frame and vertex, and
    far / LBS error, for one configuration; "beyond": vertices over BOUND_FACTOR x their
    limit at the frame (psdbake.psd.bound.between_limit), "beyond_plain": x b_i."""
    bound = chain.posed_correctives.max(axis=0)
    worst, err2, lbs2 = 0.0, 0.0, 0.0
    beyond, plain = np.zeros(bound.shape, dtype=bool), np.zeros(bound.shape, dtype=bool)
    for ps in chain.far_chunks():
        shares: list = []
        (d,) = predict(chain, cfg, [ps], shares)
        moved = np.linalg.norm(np.einsum("pvab,pvb->pva", ps.blends[..., :3], d), axis=2)
        ratio = moved / np.maximum(bound, BOUND_FLOOR * chain.diag)[None]
        worst = max(worst, float(ratio.max()))
        lim = between_limit(bound, shares[0]) if cfg.bound else bound[None]
        beyond |= (moved > BOUND_FACTOR * lim + BOUND_FLOOR * chain.diag).any(axis=0)
        plain |= (moved > BOUND_FACTOR * bound[None] + BOUND_FLOOR * chain.diag).any(axis=0)
        e = posed_errors(ps, d, chain.diag)
        err2 += float(np.sum(e**2))
        lbs2 += float(np.sum(ps.lbs_err**2))
    out = {"bound": worst, "far": float(np.sqrt(err2 / lbs2)), "beyond": int(beyond.sum())}
    return {**out, "beyond_plain": int(plain.sum())}


# ------------------------------------------------------------------- procedural adapter
class ProcRig:
    """A procedural rig of :mod:`quality_cases` at its default N, shaped like a RealRig."""

    def __init__(self, data) -> None:
        from psdbake.rig.skinning import apply_blend

        n = data.case.n_default
        self.case, self.diag, self._data = data.case, data.diag, data
        names, _, self.correctives, _ = data.examples(n)
        self.examples = data.pose_set(data.case.examples(n))
        self.examples.names = names
        self.held, self.far = data.held, data.far
        self.skin_weights = data.skin_weights
        lbs = np.stack(
            [
                apply_blend(b, p)
                for b, p in zip(self.examples.blends, self.examples.base, strict=True)
            ]
        )
        sculpt = self.examples.truth.astype(np.float32).astype(np.float64)
        self.posed_correctives = np.linalg.norm(sculpt - lbs, axis=2)

    def space(self):
        return self._data.space("rotvec")


# ------------------------------------------------------------------------- candidates
def candidates() -> list[Config]:
    out = []
    for kernel in ("gaussian", "wendland", "inverse_multiquadric"):
        for sigma in ("0.5mean", "mean", "1.5mean", "2mean"):
            for falloff in ("none", "plain", "auto"):
                for normalize in ("none", "bounded"):
                    out.append(Config("psd", kernel, sigma, falloff, normalize))
                for normalize in ("above_one", "always", "bounded"):
                    out.append(Config("wpsd", kernel, sigma, falloff, normalize))
                    if falloff == "auto" and normalize != "always":
                        out.append(Config("wpsd", kernel, sigma, falloff, normalize, bound=True))
        # the multiple chosen by leave-one-out (psdbake.psd.sigma_loo, PSD's sigma: auto)
        out.append(Config("psd", kernel, "loo", "auto", "none"))
        # the scale chosen by leave-one-out (psdbake.psd.wpsd.loo, WPSD's sigma: auto)
        for normalize in ("above_one", "bounded"):
            out.append(Config("wpsd", kernel, "loo", "auto", normalize, bound=True))
    out.append(Config("wpsd", "wendland", "3mean", "auto", "above_one", bound=True))
    return out


def spec_default(method: str, kernel: str | None = None) -> Config:
    """The defaults of ``psdbake.bake.spec.model.SolverSpec`` (the one place they live)."""
    from psdbake.bake.spec.model import SolverSpec
    from psdbake.psd.kernels import kernel_info

    s = SolverSpec(method=method, kernel=kernel) if kernel else SolverSpec(method=method)
    from psdbake.psd.sigma_loo import LOO_KERNELS

    psd_scale = kernel_info(s.kernel).auto_scale
    sigma = "mean" if psd_scale == 1.0 else f"{psd_scale:g}mean"
    if method == "wpsd" or s.kernel in LOO_KERNELS:
        sigma = "loo"
    return Config(
        method, kernel or s.kernel, sigma, str(s.falloff), s.normalize_mode(), bound=s.bound_mode()
    )


def _geo(values: list[float]) -> float | None:
    v = [x for x in values if x is not None and np.isfinite(x) and x > 0]
    return float(np.exp(np.mean(np.log(v)))) if v else None


def totals(rows: list[dict]) -> dict:
    ok = [r for r in rows if r.get("status") == "ok"]
    if not ok or len(ok) < len(rows):
        return {"held": None, "far": None, "harmed": None, "failed": len(rows) - len(ok)}
    return {
        "held": _geo([r["held"] for r in ok]),
        "far": _geo([r["far"] for r in ok]),
        "harmed": sum(r["harmed"] for r in ok),
        "far_poses": sum(r["far_poses"] for r in ok),
        "examples": max((r["examples"] or 0.0) for r in ok),
        "bound": max((r["bound"] or 0.0) for r in ok),
        "failed": 0,
    }


def _f(v, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def summary_table(results: dict[str, dict[str, list[dict]]], configs: list[Config]) -> str:
    """One line per configuration: totals on the real rigs and on the procedural rigs."""
    lines = [
        "| configuration | real held/LBS | real far/LBS | real harmed | proc held/LBS | "
        "proc far/LBS | proc harmed | max examples/LBS | max bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cfg in configs:
        tr = totals(results["real"][cfg.label]) if results["real"] else {}
        tp = totals(results["proc"][cfg.label]) if results["proc"] else {}
        ex = max((t.get("examples") or 0.0) for t in (tr, tp))
        bd = max((t.get("bound") or 0.0) for t in (tr, tp))
        lines.append(
            f"| {cfg.label} | {_f(tr.get('held'))} | {_f(tr.get('far'))} | "
            f"{tr.get('harmed', 'n/a')}/{tr.get('far_poses', '-')} | {_f(tp.get('held'))} | "
            f"{_f(tp.get('far'))} | {tp.get('harmed', 'n/a')}/{tp.get('far_poses', '-')} | "
            f"{_f(ex)} | {_f(bd, 2)} |"
        )
    return "\n".join(lines)


def per_rig_table(rows: list[dict]) -> str:
    if not rows:
        return "(no rigs)"
    lines = [
        "| rig | held/LBS | far/LBS | far harmed | worst far pose/LBS | examples/LBS | bound |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.get("status") != "ok":
            lines.append(f"| {r['rig']} | {r.get('status')} | | | | | |")
            continue
        lines.append(
            f"| {r['rig']} | {_f(r['held'])} | {_f(r['far'])} | {r['harmed']}/{r['far_poses']} "
            f"| {_f(r['worst_far'], 2)} | {_f(r['examples'])} | {_f(r['bound'], 2)} |"
        )
    t = totals(rows)
    lines.append(
        f"| **total** (geo. mean) | {_f(t['held'])} | {_f(t['far'])} | "
        f"{t['harmed']}/{t.get('far_poses')} | | {_f(t.get('examples'))} | "
        f"{_f(t.get('bound'), 2)} |"
    )
    return "\n".join(lines)


def run(proc_datas: dict | None = None, quick: bool = False, chain: bool = True) -> str:
    """Every candidate on every rig, the defaults' per-rig tables, the chain bound."""
    t0 = time.perf_counter()
    warnings.simplefilter("ignore")
    reals, absent = [], ""
    if real.available():
        reals = [real.RealRig(c) for c in real.CASES]
    else:  # said in the tables too: a run without them reads like a full one otherwise
        absent = f"**{real.SAMPLES} is absent: real rigs skipped** (run from /work/<tree>)"
        print(f"quality_defaults: {absent}", flush=True)
    procs = [ProcRig(d) for d in (proc_datas or {}).values()]
    defaults = [spec_default("psd"), spec_default("wpsd")]
    configs = defaults if quick else candidates()
    configs = list(dict.fromkeys(defaults + configs))
    results: dict[str, dict[str, list[dict]]] = {"real": {}, "proc": {}}
    for cfg in configs:
        if reals:
            results["real"][cfg.label] = [evaluate(r, cfg) for r in reals]
        if procs:
            results["proc"][cfg.label] = [evaluate(r, cfg) for r in procs]
    print(f"quality_defaults: {len(configs)} configurations, {time.perf_counter() - t0:.1f} s")
    parts = ["## Solver defaults: every candidate (totals)", "", summary_table(results, configs)]
    parts = ([absent, ""] if absent else []) + parts
    for cfg in defaults:
        rows = results["real"].get(cfg.label, []) + results["proc"].get(cfg.label, [])
        parts += ["", f"## Defaults, {cfg.method.upper()}: {cfg.label}", "", per_rig_table(rows)]
    if reals:
        from bench.quality_limits import table

        parts += ["", "## What any solver could reach (real rigs; / LBS)", ""]
        parts += [table(reals, posed_limit)]
    chains = []
    if chain:
        t1 = time.perf_counter()
        ch = ChainRig(OUT / "chain", frame_step=2)
        for kernel in ("gaussian", "wendland", "inverse_multiquadric"):
            for method in ("psd", "wpsd"):
                cfg = spec_default(method, kernel)
                chains.append({"config": cfg.label, **chain_bound(ch, cfg)})
        # the contrast: Gaussian WPSD with above_one (the failure), no falloff
        for cfg in (
            Config("wpsd", "gaussian", "mean", "none", "above_one"),
            Config("wpsd", "gaussian", "mean", "auto", "above_one"),
            Config("wpsd", "gaussian", "mean", "none", "above_one", bound=True),
            Config("wpsd", "gaussian", "1.5mean", "auto", "above_one", bound=True),
        ):
            chains.append({"config": cfg.label, **chain_bound(ch, cfg)})
        parts += [
            "",
            f"## Chain rig ({ch.rig.mesh.vertex_count} vertices, {ch.frames.frames} clip "
            f"frames): the bound, defaults with each kernel",
            "",
            "| configuration | far/LBS | worst |L delta| / max_k |e_k| | vertices beyond "
            "(own limit) | beyond 1.05 max_k |e_k| |",
            "|---|---|---|---|---|",
            *[
                f"| {c['config']} | {c['far']:.3f} | {c['bound']:.2f} | {c['beyond']} | "
                f"{c['beyond_plain']} |"
                for c in chains
            ],
        ]
        print(f"quality_defaults: chain {time.perf_counter() - t1:.1f} s")
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "defaults.json", "w", encoding="utf-8") as fh:
        json.dump({"results": results, "chain": chains}, fh, indent=1, default=float)
    text = "\n".join(parts)
    (OUT / "defaults.md").write_text(text + "\n", encoding="utf-8")
    return text


def main(argv: list[str] | None = None) -> None:
    import argparse

    from bench import quality_rigs as qr
    from bench.quality_cases import CASES
    from bench.quality_sweep import RigData

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the defaults only")
    parser.add_argument("--no-chain", action="store_true")
    args = parser.parse_args(argv)
    datas = {}
    for make in CASES:
        case = make()
        poses = [{}] + [p for _, p in case.held_out] + [p for _, p in case.far]
        glb = qr.write_rig(case.name, poses, OUT)
        datas[case.name] = RigData(case, glb)
    print(run(datas, quick=args.quick, chain=not args.no_chain))


if __name__ == "__main__":
    main()
