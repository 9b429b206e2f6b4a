"""An open tube of quads split into triangles: a small closed-around-u, open-ended mesh for
the normal and area-product tests (tests/test_bake_speed.py, tests/test_sparse_free.py)."""

from __future__ import annotations

import numpy as np


def tube(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n n, 3) on the unit cylinder of height 2 (n around, n along) and its
    triangles (2 n (n - 1), 3), each quad split along the same diagonal."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, 1, n))
    p = np.stack([np.cos(u), np.sin(u), v * 2], axis=-1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]
    c, d = idx[1:], np.roll(idx, -1, axis=1)[1:]
    tri = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)]).reshape(-1, 3)
    return p, tri
