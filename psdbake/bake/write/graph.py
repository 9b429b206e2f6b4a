"""A small writer of KHR_interactivity behaviour graphs (the glTF JSON layout).

A graph is ``{types, variables, events, declarations, nodes}``; a node is
``{declaration, configuration?, values?, flows?}`` where an input value is either a
literal ``{"type": t, "value": [...]}`` or a connection ``{"node": i, "socket": name}``
and an output flow is ``{"node": i, "socket": "in"}``. Types are declared once per
signature, declarations once per operation. Matrices (float4x4) are column-major, as
glTF's, and ``math/transform`` is ``b @ a`` (the matrix times the column vector).

Only data nodes are built through :meth:`Graph.op`; flow nodes through :meth:`Graph.node`
with :meth:`Graph.flow` linking them. No numbers are folded: what is written is what runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SIGNATURES = {1: "float", 2: "float2", 3: "float3", 4: "float4", 16: "float4x4"}


@dataclass(frozen=True)
class Ref:
    """A reference literal (type ``ref``): a JSON pointer to a glTF object."""

    pointer: str


@dataclass(frozen=True)
class Out:
    """An output value socket of a node."""

    node: int
    socket: str = "value"


Value = Out | Ref | float | int | bool | Sequence[float] | np.ndarray


class Graph:
    """A KHR_interactivity graph under construction (:meth:`to_json`)."""

    def __init__(self) -> None:
        self.types: list[str] = []
        self.declarations: list[str] = []
        self.nodes: list[dict] = []
        self.variables: list[dict] = []

    def type(self, signature: str) -> int:
        """The index of the type ``signature`` (declared on first use)."""
        if signature not in self.types:
            self.types.append(signature)
        return self.types.index(signature)

    def _declaration(self, op: str) -> int:
        if op not in self.declarations:
            self.declarations.append(op)
        return self.declarations.index(op)

    def literal(self, v: Value) -> dict:
        """The JSON of an input value: a connection or a typed literal."""
        if isinstance(v, Out):
            return {"node": v.node, "socket": v.socket}
        if isinstance(v, Ref):
            return {"type": self.type("ref"), "value": [v.pointer]}
        if isinstance(v, bool):
            return {"type": self.type("bool"), "value": [v]}
        if isinstance(v, int):
            return {"type": self.type("int"), "value": [v]}
        if isinstance(v, float):
            return {"type": self.type("float"), "value": [float(v)]}
        flat = [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]
        return {"type": self.type(SIGNATURES[len(flat)]), "value": flat}

    def node(self, op: str, values: dict[str, Value] | None = None, **config: object) -> int:
        """Append a node of operation ``op`` (configuration values as keyword arguments,
        each stored as ``{"value": [...]}``); returns its index."""
        entry: dict = {"declaration": self._declaration(op)}
        if config:
            entry["configuration"] = {
                k: {"value": list(v) if isinstance(v, list | tuple) else [v]}
                for k, v in config.items()
            }
        if values:
            entry["values"] = {k: self.literal(v) for k, v in values.items()}
        self.nodes.append(entry)
        return len(self.nodes) - 1

    def op(self, op: str, **values: Value) -> Out:
        """A data node's ``value`` output (``math/...`` with inputs ``a``, ``b``, ``c``)."""
        return Out(self.node(op, values))

    def flow(self, src: int, dst: int, socket: str = "out") -> None:
        """Connect ``src``'s output flow ``socket`` to ``dst``'s input flow ``in``."""
        self.nodes[src].setdefault("flows", {})[socket] = {"node": dst, "socket": "in"}

    def variable(self, signature: str, value: Sequence[float]) -> int:
        """A new variable of type ``signature`` with an initial value; returns its index."""
        self.variables.append({"type": self.type(signature), "value": [float(x) for x in value]})
        return len(self.variables) - 1

    def get(self, variable: int) -> Out:
        """A ``variable/get`` of ``variable``."""
        return Out(self.node("variable/get", variable=variable))

    def set(self, assignments: dict[int, Value]) -> int:
        """One ``variable/set`` node assigning every variable in ``assignments``."""
        return self.node(
            "variable/set",
            {str(k): v for k, v in assignments.items()},
            variables=list(assignments),
        )

    # -- data helpers: each one node ------------------------------------------------------

    def add(self, a: Value, b: Value) -> Out:
        return self.op("math/add", a=a, b=b)

    def sub(self, a: Value, b: Value) -> Out:
        return self.op("math/sub", a=a, b=b)

    def mul(self, a: Value, b: Value) -> Out:
        return self.op("math/mul", a=a, b=b)

    def div(self, a: Value, b: Value) -> Out:
        return self.op("math/div", a=a, b=b)

    def fn(self, name: str, a: Value) -> Out:
        """A unary ``math/<name>`` (component-wise on vectors)."""
        return self.op(f"math/{name}", a=a)

    def select(self, condition: Value, a: Value, b: Value) -> Out:
        """``condition ? a : b``."""
        return self.op("math/select", condition=condition, a=a, b=b)

    def broadcast4(self, x: Value) -> Out:
        """The float4 (x, x, x, x)."""
        return self.op("math/combine4", a=x, b=x, c=x, d=x)

    def lanes(self, v: Value) -> list[Out]:
        """The four components of a float4 (one ``math/extract4``)."""
        n = self.node("math/extract4", {"a": v})
        return [Out(n, str(i)) for i in range(4)]

    def sum(self, values: Sequence[Value]) -> Value:
        """A balanced tree of additions (the same depth for every term)."""
        items = list(values)
        while len(items) > 1:
            items = [
                self.add(items[i], items[i + 1]) if i + 1 < len(items) else items[i]
                for i in range(0, len(items), 2)
            ]
        return items[0]

    def to_json(self) -> dict:
        """The graph's JSON (one member of ``KHR_interactivity.graphs``)."""
        out = {
            "types": [{"signature": s} for s in self.types],
            "variables": self.variables,
            "declarations": [{"op": op} for op in self.declarations],
            "nodes": self.nodes,
        }
        return {k: v for k, v in out.items() if v}  # no empty lists (the schema's minItems)


def _blocks(matrix: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    """The nonzero 4x4 blocks of ``matrix`` (zero-padded to multiples of 4) by (K, J)."""
    rows, cols = -(-matrix.shape[0] // 4) * 4, -(-matrix.shape[1] // 4) * 4
    padded = np.zeros((rows, cols))
    padded[: matrix.shape[0], : matrix.shape[1]] = matrix
    out = {}
    for k in range(rows // 4):
        for j in range(cols // 4):
            block = padded[4 * k : 4 * k + 4, 4 * j : 4 * j + 4]
            if np.any(block != 0):
                out[(k, j)] = block
    return out


def vecmat(g: Graph, x: list[Value], matrix: np.ndarray) -> list[Value]:
    """``y = x @ matrix`` for x in float4 groups: per nonzero block one ``math/transform``
    of the float32 part and one of the float32 rest. Block (K, J) as a column-major
    float4x4 ``m`` with ``m[4 j + i] = B[j, i]`` is ``B`` row-major, and ``m @ x_K`` is
    ``x_K @ B``."""
    n_out = -(-matrix.shape[1] // 4)
    terms: list[list[Value]] = [[] for _ in range(n_out)]
    for (k, j), block in _blocks(matrix).items():
        hi = block.astype(np.float32).astype(np.float64)
        lo = (block - hi).astype(np.float32).astype(np.float64)
        terms[j].append(g.op("math/transform", a=x[k], b=hi.ravel()))
        if np.any(lo != 0):
            terms[j].append(g.op("math/transform", a=x[k], b=lo.ravel()))
    zero = (0.0, 0.0, 0.0, 0.0)
    return [g.sum(t) if t else zero for t in terms]
