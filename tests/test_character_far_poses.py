"""The production-style character's far poses with the PSD defaults (issue 26's goal "no far
pose harmed (> 5% worse than LBS) on any rig").

``bench/make_character.py``'s 67-joint character (corrections 5e-5 of the diagonal, 17 gait
examples) baked by the installed command with the PSD defaults, played back as an engine
does and measured as ``bench.character_quality`` measures it: against DQS, no key of the
five far clips (Idle, Jump, Wave, Crouch, Turn) more than 5% worse than LBS in RMS or max
vertex error, and the held-out gait keys within 0.1x LBS. With PSD's Gaussian rest share
measured in the RBF's own metric (before the joint-weighted rest metric, 0.45-0.6), 46 far
keys (44 Idle, 2 Turn) were harmed (docs/defaults.md). The drivers block carries the
metric's weights (``drivers.falloff.rest_metric``), heaviest on the legs the gait
correctives sit on.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

EXE = Path(sys.executable).parent / "psdbake"


def test_psd_defaults_harm_no_far_pose_of_the_character(tmp_path: Path) -> None:
    from bench import character_quality as cq
    from bench import make_character
    from fixtures.truth import load_rig
    from psdbake.gltf.document import load

    paths = make_character.write_case(tmp_path / "character")
    out = tmp_path / "out.glb"
    run = subprocess.run(
        [str(EXE), "bake", str(paths["glb"]), str(paths["psd"]), "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    original, baked = load_rig(paths["glb"]), load_rig(out)
    sets = cq.pose_sets(original)
    far = cq.errors(original, baked, sets["far"])
    held = cq.errors(original, baked, sets["held-out"])
    assert len(sets["far"]) > 200  # every key of the five far clips
    assert far["harmed"] == 0, far
    assert far["ratio"] <= 1.0 + 1e-3, far  # the far clips fade to LBS, never past it
    assert held["ratio"] <= 0.1, held  # the goal between the examples
    doc = load(out)
    (block,) = [
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    ]
    weights = dict(
        zip([c["name"] for c in block["drivers"]["controls"]],
            block["drivers"]["falloff"]["rest_metric"], strict=True)
    )  # fmt: skip
    assert max(weights, key=weights.__getitem__) in ("LeftUpLeg", "RightUpLeg")
    assert weights["Hips"] < 0.1 and weights["Head"] < 0.1  # they sway in Idle
