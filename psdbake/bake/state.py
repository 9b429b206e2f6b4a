"""What the bake's stages hand each other: the prepared inputs and the sampled clip frames,
and the timer that measures each stage."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from psdbake.bake.examples.correctives import Example
from psdbake.bake.spec.model import Spec
from psdbake.bake.spec.rigging import BakeRig, PoseSpaceBinding
from psdbake.gltf.document import Document
from psdbake.psd.solve import PSDSolver
from psdbake.rig.clips import Clip


@dataclass
class Prepared:
    """Everything resolved before anything is written (what ``psdbake check`` verifies)."""

    doc: Document
    spec: Spec
    rig: BakeRig
    binding: PoseSpaceBinding
    examples: list[Example]
    solver: PSDSolver
    clips: list[Clip]
    tolerance: float
    stripped: bool
    warnings: list[str] = field(default_factory=list)

    def report_head(self) -> dict[str, Any]:
        """The report fields every bake shares, whatever it writes (targets or joints)."""
        return {
            "method": self.spec.solver.method,
            "mesh": self.rig.mesh.name,
            "vertices": self.rig.mesh.vertex_count,
            "tolerance": self.tolerance,
            "sigma": self.solver.sigma,
            "kernel": self.solver.kernel,
            "condition": self.solver.condition,
        }


@dataclass(frozen=True)
class ClipFrames:
    clip: Clip
    times: np.ndarray
    features: np.ndarray


Stage = Callable[[str], object]


class Timer:
    """Seconds spent per stage (``timer(name)`` is a context that adds to ``seconds[name]``;
    ``on_stage(name)`` is told as each stage starts: the CLI's progress line)."""

    def __init__(self, on_stage: Stage | None) -> None:
        self.seconds: dict[str, float] = {}
        self.on_stage = on_stage

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        if self.on_stage is not None:
            self.on_stage(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start
