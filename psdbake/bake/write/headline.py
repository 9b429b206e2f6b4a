"""The headline of a bake's ``mesh.extras.psdbake`` block: what ``psdbake inspect`` shows.

Apart from :mod:`psdbake.bake.write.metadata` (which writes the block and evaluates its drivers):
that module needs the spec models (pydantic) and the solver core (scipy), and ``inspect``
reads only a few plain JSON fields (block layout: :mod:`psdbake.bake.write.metadata`).
"""

from __future__ import annotations

from typing import Any


def headline(block: object) -> dict[str, Any] | None:
    """The headline of a ``mesh.extras.psdbake`` block (what ``inspect`` shows), or None
    when the block is not one this module wrote."""
    if not isinstance(block, dict):
        return None
    try:
        drivers = block["drivers"]
        return {
            "method": str(block["method"]),
            "wpsd_encoding": block.get("wpsd_encoding"),
            "weights": str(block.get("weights", "signed")),
            "generator": str(block.get("generator", "")),
            "first_target": int(block["targets"]["first"]),
            "targets": int(block["targets"]["count"]),
            "controls": [str(c["name"]) for c in drivers["controls"]],
            "examples": [str(n) for n in drivers["examples"]],
            "kernel": str(drivers["kernel"]),
            "sigma": float(drivers["sigma"]),
            "channels": len(block.get("channels", [])),
        }
    except (KeyError, TypeError, ValueError):
        return None  # someone else's "psdbake" extras: not ours to describe
