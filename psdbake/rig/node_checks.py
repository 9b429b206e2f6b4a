"""Checks on the node forest that the skeleton is read through, linear in the node count:
each node's depth (breadth-first from the roots, once per node) and finite rest transforms
(JSON's ``1e999`` reads as infinity).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from psdbake.errors import GltfError
from psdbake.gltf.document import Document


def node_name(node: dict, index: int) -> str:
    name = node.get("name") if isinstance(node, dict) else None
    return name if isinstance(name, str) and name else f"node_{index}"


def depths(nodes: list, parents: np.ndarray) -> np.ndarray:
    """Depth of every node, -1 for nodes on a cycle: breadth-first from the roots over the
    children lists, each node visited once (O(N) for any shape; a level-by-level scan of
    the parents array was O(N x depth), minutes for a 100k chain)."""
    depth = [-1] * len(nodes)
    queue = deque(np.flatnonzero(parents == -1).tolist())
    for root in queue:
        depth[root] = 0
    while queue:  # a loop over nodes (the hierarchy), not vertices
        i = queue.popleft()
        for c in nodes[i].get("children", []):
            if depth[c] < 0:
                depth[c] = depth[i] + 1
                queue.append(c)
    return np.asarray(depth, dtype=np.int64)


def check_finite_rest(
    doc: Document,
    nodes: list,
    trans: np.ndarray,
    rot: np.ndarray,
    scale: np.ndarray,
    matrices: dict[int, np.ndarray],
) -> None:
    """A node's TRS or matrix with NaN or infinity (JSON's ``1e999`` reads as inf) is a
    GltfError naming the node and the field."""
    fields = {"translation": trans, "rotation": rot, "scale": scale}
    for key, values in fields.items():
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if bad.size:
            i = int(bad[0])
            raise GltfError(
                f"node {node_name(nodes[i], i)!r} ({i}) has a {key} that is not finite",
                path=doc.path,
            )
    for i, m in matrices.items():
        if not np.isfinite(m).all():
            raise GltfError(
                f"node {node_name(nodes[i], i)!r} ({i}) has a matrix that is not finite",
                path=doc.path,
            )
