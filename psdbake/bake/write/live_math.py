"""Steps 1-3 of the drivers (metadata.py) for one control, as KHR_interactivity nodes.

:func:`control_terms` returns what the graph caches per frame for a control (stage 0:
its pose values from ``pointer/get``) and a function that, from those cached values,
builds the control's squared distances ``s^2 d_k^2`` to the N examples in float4 groups
(psdbake.psd.pose_space.Control.sq_distances):

- rotvec: ``d = 2 acos(|q.q_k|)`` (the geodesic angle);
- quaternion: ``|2q - 2q_k|^2`` on the nearer hemisphere, ``4 (2 - 2 |q.q_k|)``;
- swing: the angle between the twist axis turned by q and by the example's swing,
  ``acos(d)`` (q's twist leaves the axis where it is);
- twist: ``|tau - tau_k|`` wrapped to [0, pi], tau = 2 atan2(v.t, w) with w >= 0;
- translation, scalar: per feature column ``(x - x_k)^2``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from psdbake.bake.spec.model import LIVE_GRAPH_KERNELS
from psdbake.bake.write.graph import Graph, Out, Value, vecmat
from psdbake.psd.pose_space import Control
from psdbake.psd.quaternions import quat_exp, rotate_by_rotvec

KERNELS = LIVE_GRAPH_KERNELS
PI = float(np.pi)

Cached = list[tuple[str, Out]]
Terms = Callable[[list[Out]], list[Value]]


def _groups(columns: np.ndarray) -> np.ndarray:
    """(G, 4) lanes of a per-example column, zero-padded."""
    n = columns.shape[0]
    out = np.zeros(-(-n // 4) * 4)
    out[:n] = columns
    return out.reshape(-1, 4)


def _dots(g: Graph, x: Value, vectors: np.ndarray) -> list[Value]:
    """x . v_k for the examples' vectors (N, <=4), four per float4 (vecmat hi + lo)."""
    mat = np.zeros((4, vectors.shape[0]))
    mat[: vectors.shape[1]] = vectors.T
    return vecmat(g, [x], mat)


def _control(c: dict) -> Control:
    return Control(
        c["name"],
        kind=c["kind"],
        parameterization=c.get("parameterization") or "rotvec",  # format 2: absent
        twist_axis=tuple(c["twist_axis"]) if c.get("twist_axis") else "x",
        swing_dims=int(c["swing_dims"]),
        scale=float(c["scale"]),
    )


def _relative(g: Graph, c: dict, node: int) -> Out:
    """q_rel = normalize(conj(q_rest / |q_rest|) normalize(q_local))."""
    rest = np.asarray(c["rest_rotation"], dtype=np.float64)
    rest = rest / np.linalg.norm(rest)
    conj = (-rest[0], -rest[1], -rest[2], rest[3])
    local = Out(g.node("pointer/get", pointer=f"/nodes/{node}/rotation", type=g.type("float4")))
    q = g.op("math/quatMul", a=conj, b=g.fn("normalize", local))
    return _plain(g, g.fn("normalize", q))


def _plain(g: Graph, q: Out) -> Out:
    """A quaternion as a plain float4 (extract4, combine4): Babylon.js keeps a quaternion
    node's value a Quaternion, and its math/transform refuses one (invalid: zeros)."""
    x, y, z, w = g.lanes(q)
    return g.op("math/combine4", a=x, b=y, c=z, d=w)


def control_terms(g: Graph, c: dict, features: np.ndarray, mesh_node: int) -> tuple[Cached, Terms]:
    """(the control's cached values, the builder of its squared-distance groups) for
    control ``c`` of the block with the examples' features (N, dims) of its columns."""
    ctl = _control(c)
    s = ctl.scale
    if c["kind"] != "rotation":
        return _linear_terms(g, c, features, mesh_node, s)
    q = _relative(g, c, int(c["node"]))
    p = ctl.parameterization
    if p in ("rotvec", "quaternion"):
        if p == "rotvec":
            examples = quat_exp(features / s)
        else:
            examples = features / (2.0 * s)

        def near(gets: list[Out]) -> list[Value]:
            out: list[Value] = []
            for d in _dots(g, gets[0], examples):
                a = g.op("math/min", a=g.fn("abs", d), b=(1.0,) * 4)
                if p == "quaternion":  # |2q - 2q_k|^2 = 4 (2 - 2 |q.q_k|) for unit q
                    out.append(g.mul(g.sub((1.0,) * 4, a), (8.0 * s * s,) * 4))
                    continue
                theta = g.mul(g.fn("acos", a), (2.0 * s,) * 4)  # s times the geodesic angle
                out.append(g.mul(theta, theta))
            return out

        return [("float4", q)], near
    return _swing_twist_terms(g, ctl, q, features)


def _swing_twist_terms(
    g: Graph, ctl: Control, q: Out, features: np.ndarray
) -> tuple[Cached, Terms]:
    s, p, t = ctl.scale, ctl.parameterization, np.asarray(ctl.axis, dtype=np.float64)
    cached: Cached = []
    has_swing, has_twist = p in ("swing", "swing_twist"), p in ("twist", "swing_twist")
    if has_swing:
        turned = g.op(
            "math/quatMul", a=g.op("math/quatMul", a=q, b=(*t, 0.0)), b=g.fn("quatConjugate", q)
        )
        cached.append(("float4", _plain(g, turned)))
        n = ctl.swing_dims
        axes = rotate_by_rotvec(ctl._swing_vector(features[:, :n] / s), ctl.axis)
    if has_twist:
        vt = g.op("math/dot", a=q, b=(*t, 0.0))
        w = g.lanes(q)[3]
        sign = g.select(g.op("math/lt", a=w, b=0.0), -1.0, 1.0)
        tau = g.mul(g.op("math/atan2", a=g.mul(vt, sign), b=g.mul(w, sign)), 2.0)
        cached.append(("float4", g.broadcast4(tau)))
        taus = _groups(features[:, -1] / s)

    def terms(gets: list[Out]) -> list[Value]:
        total: list[Value] = []
        if has_swing:
            for d in _dots(g, gets[0], axes):
                angle = g.fn("acos", g.op("math/clamp", a=d, b=(-1.0,) * 4, c=(1.0,) * 4))
                total.append(g.mul(angle, angle))
        if has_twist:
            tau4 = gets[-1]
            for i, lane in enumerate(taus):
                x = g.add(g.sub(tau4, lane), (PI,) * 4)
                m = g.sub(x, g.mul(g.fn("floor", g.div(x, (2 * PI,) * 4)), (2 * PI,) * 4))
                d = g.fn("abs", g.sub(m, (PI,) * 4))
                sq = g.mul(d, d)
                if has_swing:
                    total[i] = g.add(total[i], sq)
                else:
                    total.append(sq)
        return [g.mul(x, (s * s,) * 4) for x in total]

    return cached, terms


def _linear_terms(
    g: Graph, c: dict, features: np.ndarray, mesh_node: int, s: float
) -> tuple[Cached, Terms]:
    """Translation (x - x_k per axis) and scalar (morph weight) controls."""
    if c["kind"] == "translation":
        local = Out(
            g.node(
                "pointer/get", pointer=f"/nodes/{int(c['node'])}/translation", type=g.type("float3")
            )
        )
        split = g.node("math/extract3", {"a": local})
        parts = [Out(split, str(i)) for i in range(3)]
        rest = [float(v) for v in c["rest_translation"]]
    else:
        pointer = f"/nodes/{mesh_node}/weights/{int(c['target'])}"
        parts = [Out(g.node("pointer/get", pointer=pointer, type=g.type("float")))]
        rest = [float(c["rest_value"])]
    cached: Cached = [
        ("float4", g.broadcast4(g.mul(g.sub(x, r), s))) for x, r in zip(parts, rest, strict=True)
    ]

    def terms(gets: list[Out]) -> list[Value]:
        total: list[Value] = []
        for j, x in enumerate(gets):
            for i, lane in enumerate(_groups(features[:, j])):
                diff = g.sub(x, lane)
                sq = g.mul(diff, diff)
                if j == 0:
                    total.append(sq)
                else:
                    total[i] = g.add(total[i], sq)
        return total

    return cached, terms
