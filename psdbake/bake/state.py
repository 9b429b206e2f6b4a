"""What the bake's stages hand each other: the prepared inputs and the sampled clip frames."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from psdbake.bake.examples import Example
from psdbake.bake.rigging import BakeRig, PoseSpaceBinding
from psdbake.bake.spec import Spec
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
