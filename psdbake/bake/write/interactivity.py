"""``output.live: interactivity``: the drivers block as a KHR_interactivity graph.

The graph evaluates steps 1-5 of :mod:`psdbake.bake.write.metadata` every frame
(``event/onTick``) and sets psdbake's morph weights one element at a time
(``pointer/set`` on ``/nodes/{n}/weights/{i}``, the node's weights: the mesh's left the
Object Model), so any KHR_interactivity viewer drives the correctives live without code.
The extension is in ``extensionsUsed`` only: a viewer without it plays the baked curves.
A file with a graph does not autoplay its animations, so ``event/onStart`` starts clip 0
looping (``animation/start`` to ``math/Inf``).

Layout (the cost is in the graph's node pulls, not the arithmetic):

- examples in float4 lanes: ``G = ceil(N / 4)`` groups; per control one dot product with
  four examples at once is one ``math/transform`` (float4 by float4x4);
- results cached in variables, in stages chained by the flow: the per-control pose
  values, then the distances ``r`` (G float4), then the kernel ``phi`` (G float4), then
  the weights (``ceil(M / 4)`` float4, already normalized and faded), then the setters,
  so nothing is evaluated twice in a frame;
- matrices split into a float32 part and the float32 rest (``hi + lo``): engines hold
  float4x4 in float32 (Babylon.js's Matrix), which alone would cost ~1e-7 relative per
  coefficient; the split leaves ~1e-14.

Exact to the reference except for two rewritten angles (the same value, not the same
bits): the geodesic angle ``2 acos(|a.b|)`` and the swing angle ``acos(a.b)`` of unit
vectors, off by at most ~1e-8 rad at coincident poses (acos near 1), where every supported
kernel is flat (phi'(0) = 0). Supported: rotation (every
parameterization), translation and scalar controls; the kernels without a polynomial tail
(gaussian, wendland, inverse_quadratic, inverse_multiquadric); clamp, every normalize
mode and the falloff. Other blocks raise :class:`UnsupportedLive`.
"""

from __future__ import annotations

import numpy as np

from psdbake.bake.spec.model import Spec
from psdbake.bake.write.graph import Graph, Out, Ref, Value, vecmat
from psdbake.bake.write.live_math import KERNELS, control_terms

EXTENSION = "KHR_interactivity"


class UnsupportedLive(ValueError):
    """The drivers block uses something the graph does not evaluate."""


def check_supported(drivers: dict) -> None:
    """Raise :class:`UnsupportedLive` naming what the graph cannot evaluate."""
    if drivers["kernel"] not in KERNELS:
        raise UnsupportedLive(
            f"kernel {drivers['kernel']!r} (KHR_interactivity graphs evaluate "
            f"{', '.join(KERNELS)}: kernels without a polynomial tail)"
        )
    if len(drivers["powers"]) > 0:
        raise UnsupportedLive("a polynomial tail (solver.polynomial: null or -1 for the graph)")


def _kernel(g: Graph, name: str, r: Value, sigma: float) -> Out:
    """phi(r / sigma) component-wise (psdbake.psd.kernels)."""
    rho = g.div(r, (sigma,) * 4)
    rho2 = g.mul(rho, rho)
    one = (1.0,) * 4
    if name == "gaussian":
        return g.fn("exp", g.mul(rho2, (-0.5,) * 4))
    if name == "inverse_multiquadric":
        return g.div(one, g.fn("sqrt", g.add(one, rho2)))
    if name == "inverse_quadratic":
        return g.div(one, g.add(one, rho2))
    t = g.op("math/max", a=g.sub(one, rho), b=(0.0,) * 4)  # wendland
    t2 = g.mul(t, t)
    return g.mul(g.mul(t2, t2), g.add(g.mul(rho, (4.0,) * 4), one))


def _dot_groups(g: Graph, groups: list[Value], vectors: np.ndarray) -> Value:
    """sum_k x_k v_k over float4 groups (v zero-padded to 4 G)."""
    padded = np.zeros(4 * len(groups))
    padded[: len(vectors)] = vectors
    return g.sum([g.op("math/dot", a=x, b=padded[4 * i : 4 * i + 4]) for i, x in enumerate(groups)])


def _normalizer(g: Graph, mode: str, total: Value, abs_total: Value | None) -> Value:
    """The factor the cardinal weights are multiplied by (psdbake.psd.solve)."""
    if mode == "none":
        return 1.0
    if mode == "bounded":
        assert abs_total is not None
        u = g.sub(abs_total, 1.0)
        band = 0.05  # psdbake.psd.solve.BOUND_BAND
        quad = g.add(1.0, g.div(g.mul(u, u), 4 * band))
        m = g.select(
            g.op("math/le", a=u, b=0.0),
            1.0,
            g.select(g.op("math/lt", a=u, b=2 * band), quad, g.sub(abs_total, band)),
        )
        return g.div(1.0, m)
    ok = g.op("math/gt", a=g.fn("abs", total), b=1e-12)
    if mode == "above_one":
        ok = g.op("math/gt", a=total, b=1.0)  # implies |total| > 1e-12
    return g.select(ok, g.div(1.0, total), 1.0)


def _radius_modes(falloff: dict) -> list:
    """Per example its radius, or "all" / "none" (format 1 mixes them in ``radii``;
    format 2 has numbers there and the modes in ``radius_modes``)."""
    modes = falloff.get("radius_modes")
    if modes is None:
        return list(falloff["radii"])
    return [r if m == "radius" else m for r, m in zip(falloff["radii"], modes, strict=True)]


def _coverage(
    g: Graph, falloff: dict, r: list[Value], n: int, r_rest: list[Value] | None = None
) -> Value:
    """psdbake.psd.falloff.coverage: 1 - prod_k smoothstep-down((r_k - h_k) / w_k), times
    the rest-share fade (measured on ``r_rest`` when given: ``rest_metric``)."""
    slope, offset = np.zeros(4 * len(r)), np.ones(4 * len(r))  # padding: g = 1 (neutral)
    radii = _radius_modes(falloff)
    for k in range(n):
        h = radii[k]
        if h == "all":
            slope[k], offset[k] = 0.0, -1.0
        elif h == "none":
            slope[k], offset[k] = 0.0, 1.0
        else:
            slope[k], offset[k] = 1.0 / falloff["widths"][k], -float(h) / falloff["widths"][k]
    prod: Value | None = None
    for i, x in enumerate(r):
        t = g.fn("saturate", g.add(g.mul(x, slope[4 * i : 4 * i + 4]), offset[4 * i : 4 * i + 4]))
        s = g.mul(g.mul(t, t), g.sub((3.0,) * 4, g.mul(t, (2.0,) * 4)))
        prod = s if prod is None else g.mul(prod, s)
    assert prod is not None  # r has at least one group
    lanes = g.lanes(prod)
    f = g.sub(1.0, g.mul(g.mul(lanes[0], lanes[1]), g.mul(lanes[2], lanes[3])))
    rest = [k for k in range(n) if radii[k] == "none"]
    if falloff.get("rest_share") is None or not rest:
        return f
    return g.mul(f, _rest_share(g, falloff, r if r_rest is None else r_rest, n, rest))


def _rest_share(g: Graph, falloff: dict, r: list[Value], n: int, rest: list[int]) -> Value:
    """psdbake.psd.falloff.rest_share_fade: G((rho - a) / (b - a))."""
    big = 1e300
    is_rest = np.zeros(4 * len(r))
    is_rest[rest] = 1.0
    hide = np.where(is_rest > 0, big, 0.0)
    hide[n:] = big
    r0 = _dot_groups(g, r, is_rest[:n])
    lanes = [lane for i, x in enumerate(r) for lane in g.lanes(g.add(x, hide[4 * i : 4 * i + 4]))]
    m = lanes[0]
    for lane in lanes[1:]:
        m = g.op("math/min", a=m, b=lane)
    p = float(falloff["rest_power"])
    mm = g.broadcast4(m)
    terms: list[Value] = [
        g.op("math/pow", a=g.div(mm, g.add(x, hide[4 * i : 4 * i + 4])), b=(p,) * 4)
        for i, x in enumerate(r)
    ]
    s = _dot_groups(g, terms, np.ones(4 * len(r)))
    near = g.select(g.op("math/gt", a=m, b=0.0), g.mul(m, g.op("math/pow", a=s, b=-1.0 / p)), m)
    total = g.add(r0, near)
    rho = g.select(g.op("math/gt", a=total, b=0.0), g.div(r0, total), 1.0)
    a, b = (float(v) for v in falloff["rest_share"])
    t = g.fn("saturate", g.div(g.sub(rho, a), b - a))
    return g.mul(g.mul(t, t), g.sub(3.0, g.mul(t, 2.0)))


def _stage(g: Graph, signature: str, values: list[Value], chain: list[int]) -> list[Out]:
    """Cache ``values`` in new variables with one ``variable/set`` (appended to the flow
    ``chain``); returns their ``variable/get`` outputs."""
    size = {"float": 1, "float4": 4}[signature]
    variables = [g.variable(signature, [0.0] * size) for _ in values]
    chain.append(g.set(dict(zip(variables, values, strict=True))))
    return [g.get(v) for v in variables]


def _weights(
    g: Graph, d: dict, phi: list[Out], r: list[Out], chain: list[int], r_rest: list[Out] | None
) -> list[Out]:
    """Steps 4-5: psdbake's target weights in float4 groups, cached (``r_rest``: the rest
    share's distances, None: ``r``)."""
    n = len(d["features"])
    a = np.asarray(d["matrix"], dtype=np.float64).reshape(n, n)
    e = np.asarray(d["target_weights"], dtype=np.float64).reshape(n, -1)
    mode = d["normalize"]
    abs_total: Value | None = None
    if d["clamp"] or mode == "bounded":  # the cardinal weights themselves are needed
        c = vecmat(g, list(phi), a)
        if d["clamp"]:
            c = [g.op("math/clamp", a=x, b=(0.0,) * 4, c=(1.0,) * 4) for x in c]
        cards = _stage(g, "float4", c, chain)
        ones = np.ones(4 * len(cards))
        total = _dot_groups(g, list(cards), ones)
        if mode == "bounded":
            abs_total = _dot_groups(g, [g.fn("abs", x) for x in cards], ones)
        raw = vecmat(g, list(cards), e)
    else:  # c E = phi (A E): one product; sum(c) = phi . (A 1)
        total = _dot_groups(g, list(phi), a.sum(axis=1))
        raw = vecmat(g, list(phi), a @ e)
    factor = _normalizer(g, mode, total, abs_total)
    if d.get("falloff") is not None:
        cov = _coverage(g, d["falloff"], list(r), n, None if r_rest is None else list(r_rest))
        factor = cov if isinstance(factor, float) else g.mul(factor, cov)
    if not isinstance(factor, float):
        (scale,) = _stage(g, "float", [factor], chain)
        wide = g.broadcast4(scale)
        raw = [g.mul(x, wide) for x in raw]
    offset = np.zeros(4 * len(raw))  # format 2: w = c E + o (the unit encoding's offset)
    offset[: e.shape[1]] = d.get("target_offset", np.zeros(e.shape[1]))
    for j in np.flatnonzero(np.any(offset.reshape(-1, 4) != 0, axis=1)):
        raw[j] = g.add(raw[j], offset[4 * j : 4 * j + 4])
    return _stage(g, "float4", raw, chain)


def build_graph(block: dict, mesh_node: int, nodes: list[int], clip: int | None) -> dict:
    """The KHR_interactivity graph of a drivers block: every frame the weights of
    psdbake's targets (``block["targets"]``) on every node in ``nodes``; the control
    inputs of scalar controls from ``mesh_node``'s weights; clip ``clip`` started at load
    (looping), when given."""
    d = block["drivers"]
    check_supported(d)
    g = Graph()
    features = np.asarray(d["features"], dtype=np.float64)
    chain = [g.node("event/onTick")]
    cached, builders = [], []
    for c in d["controls"]:
        lo, hi = c["columns"]
        values, terms = control_terms(g, c, features[:, lo:hi], mesh_node)
        cached.append(values)
        builders.append(terms)
    gets = _stage(g, "float4", [v for values in cached for _, v in values], chain)
    metric = (d.get("falloff") or {}).get("rest_metric")
    sq: list[Value] | None = None
    sq_rest: list[Value] | None = None  # the rest share's joint-weighted metric
    offset = 0
    for ci, (values, terms) in enumerate(zip(cached, builders, strict=True)):
        parts = terms(gets[offset : offset + len(values)])
        offset += len(values)
        sq = parts if sq is None else [g.add(x, y) for x, y in zip(sq, parts, strict=True)]
        if metric is not None:
            w: list[Value] = [g.mul(x, (float(metric[ci]),) * 4) for x in parts]
            sq_rest = (
                w if sq_rest is None else [g.add(x, y) for x, y in zip(sq_rest, w, strict=True)]
            )
    assert sq is not None
    r = _stage(g, "float4", [g.fn("sqrt", x) for x in sq], chain)
    r_rest = (
        None if sq_rest is None else _stage(g, "float4", [g.fn("sqrt", x) for x in sq_rest], chain)
    )
    phi = _stage(g, "float4", [_kernel(g, d["kernel"], x, float(d["sigma"])) for x in r], chain)
    weights = _weights(g, d, phi, r, chain, r_rest)
    first, count = int(block["targets"]["first"]), int(block["targets"]["count"])
    lanes = [lane for w in weights for lane in g.lanes(w)]
    for n in nodes:
        for m in range(count):
            pointer = f"/nodes/{n}/weights/{first + m}"
            node = g.node("pointer/set", {"value": lanes[m]}, pointer=pointer, type=g.type("float"))
            chain.append(node)
    for src, dst in zip(chain, chain[1:], strict=False):
        g.flow(src, dst)
    if clip is not None:
        start = g.node("event/onStart")
        inf = g.op("math/Inf")
        play = g.node(
            "animation/start",
            {
                "animation": Ref(f"/animations/{clip}"),
                "startTime": 0.0,
                "endTime": inf,
                "speed": 1.0,
            },
        )
        g.flow(start, play)
    graph = g.to_json()
    graph["extras"] = {"psdbake": {"generator": "psdbake", "mesh_node": mesh_node}}
    return graph


def update_document(doc_json: dict, graph: dict | None) -> None:
    """Replace psdbake's KHR_interactivity graph (one a previous bake wrote) by ``graph``,
    or remove it (``None``). The extension goes into ``extensionsUsed``, never
    ``extensionsRequired``. A file whose graph is not psdbake's is refused
    (:class:`UnsupportedLive`): glTF runs one graph, and it is the user's."""
    ext = doc_json.get("extensions", {}).get(EXTENSION)
    if ext is not None:
        graphs = ext.get("graphs", [])
        ours = len(graphs) == 1 and "psdbake" in (graphs[0].get("extras") or {})
        if not ours:
            if graph is None:
                return
            raise UnsupportedLive("the file already has a KHR_interactivity graph of its own")
        del doc_json["extensions"][EXTENSION]
        if not doc_json["extensions"]:
            del doc_json["extensions"]
        used = [u for u in doc_json.get("extensionsUsed", []) if u != EXTENSION]
        if used:
            doc_json["extensionsUsed"] = used
        else:
            doc_json.pop("extensionsUsed", None)
    if graph is None:
        return
    doc_json.setdefault("extensions", {})[EXTENSION] = {"graphs": [graph], "graph": 0}
    used = doc_json.setdefault("extensionsUsed", [])
    if EXTENSION not in used:
        used.append(EXTENSION)


def strip_live(doc_json: dict) -> None:
    """Take psdbake's graph and its live copies of clips out of the file (a re-bake
    writes them again when asked)."""
    update_document(doc_json, None)
    animations = doc_json.get("animations", [])
    kept = [
        a
        for a in animations
        if "live_copy_of" not in ((a.get("extras") or {}).get("psdbake") or {})
    ]
    if len(kept) != len(animations):
        if kept:
            doc_json["animations"] = kept
        else:
            del doc_json["animations"]


def live_copy(doc_json: dict, clip: int, nodes: list[int]) -> int | None:
    """Append a copy of animation ``clip`` without the weights channels of ``nodes`` (the
    samplers and accessors shared, so a few hundred bytes of JSON) and return its index,
    or None when nothing would be left. The graph plays the copy: the weights are the
    graph's, and Babylon.js stops (and disposes) a running animation whose channel the
    graph's ``pointer/set`` writes. Viewers without KHR_interactivity list the copy as
    one more clip; clip ``clip`` itself keeps the baked curves."""
    source = doc_json["animations"][clip]
    channels = [
        ch
        for ch in source["channels"]
        if not (ch["target"].get("path") == "weights" and ch["target"].get("node") in nodes)
    ]
    if not channels:
        return None
    used = sorted({ch["sampler"] for ch in channels})
    remap = {old: new for new, old in enumerate(used)}
    copy = {
        "name": f"{source.get('name', f'animation_{clip}')} (live drivers)",
        "channels": [{**ch, "sampler": remap[ch["sampler"]]} for ch in channels],
        "samplers": [dict(source["samplers"][k]) for k in used],
        "extras": {"psdbake": {"live_copy_of": clip}},
    }
    doc_json["animations"].append(copy)
    return len(doc_json["animations"]) - 1


def write_live(doc_json: dict, block: dict, spec: Spec, mesh_node: int, nodes: list[int]) -> None:
    """The bake's ``output.live``: psdbake's graph written (``interactivity``) or any
    previous one removed (``off``); a block the graph cannot evaluate is the spec's error
    on ``output.live``, raised before anything is saved."""
    live = spec.output.live
    strip_live(doc_json)
    if live != "interactivity":
        return
    try:
        check_supported(block["drivers"])  # before the file is changed
        clip = live_copy(doc_json, 0, nodes) if doc_json.get("animations") else None
        update_document(doc_json, build_graph(block, mesh_node, nodes, clip))
    except UnsupportedLive as exc:
        raise spec.error("output.live", f"interactivity cannot evaluate {exc}") from None
