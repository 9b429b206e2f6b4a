"""Issue 29, costs: linear algorithms on big skeletons, long clips and big OBJ files,
through the installed command under the 4 GiB cap (:mod:`tests.hostile`).

Goals (issue 29): ``inspect`` on a 100k-joint skin under 5 s, a 100k-deep chain bakes
under 30 s (and in bounded memory); measured as the child's CPU time (user + system, from
``wait4``), which a busy machine does not inflate the way it does wall time.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.hostile import (
    assert_ok,
    assert_refused,
    deep_chain,
    elbow_asset,
    long_clip,
    run,
    skin_tree,
)

pytestmark = pytest.mark.slow


def test_inspect_a_100k_joint_skin_stays_linear(tmp_path: Path) -> None:
    asset = skin_tree(tmp_path / "skin", 100_000)
    probe = run("inspect", asset.gltf, timeout=60)
    assert_ok(probe)
    # A guard on linearity, not the speed goal (5 s, a measured figure in the notes): the
    # quadratic joint frames took 82 s at 20k joints; CPU time, not wall, under any load.
    assert probe.cpu_seconds < 15.0, probe.cpu_seconds
    assert "99,800 more joints (--json lists every one)" in probe.stdout


def test_a_100k_deep_chain_bakes_in_linear_time(tmp_path: Path) -> None:
    asset = deep_chain(tmp_path / "chain", 100_000)
    probe = asset.bake(tmp_path / "o.glb", timeout=120)
    assert_ok(probe)
    # A guard on linearity, not the speed goal (30 s): the walk up one level at a time was
    # nodes x depth (> 120 s here).
    assert probe.cpu_seconds < 60.0, probe.cpu_seconds
    # The clip's pose sampled 64 MiB at a time (bake/curves/frames.py): 357 MB peak, where
    # its 184 frames of 100k nodes at once peaked at 1.7 GB.
    assert probe.rss_mb < 600, probe.rss_mb


def test_a_clip_past_the_frame_limit_is_refused(tmp_path: Path) -> None:
    from psdbake.bake.curves.frames import MAX_CLIP_FRAMES

    asset = elbow_asset(tmp_path / "clip")
    long_clip(asset, MAX_CLIP_FRAMES + 1)
    probe = asset.bake(tmp_path / "o.glb", timeout=60)
    assert_refused(
        probe, "animation 'Flex'", f"{MAX_CLIP_FRAMES + 1:,} frames", file=str(asset.gltf)
    )


_OBJ_PEAK = """
import resource, sys
from psdbake.bake.sculpts.formats import read_sculpt
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
sculpt = read_sculpt(sys.argv[1])
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(len(sculpt.positions), len(sculpt.edges), (after - before) / 1024)
"""


def test_obj_reading_is_linear_and_lean(tmp_path: Path) -> None:
    """A 300k-vertex, 600k-triangle OBJ (about 24 MB): the reader's peak growth stays
    within its stated cost (24 B/vertex + 16 B/corner while reading + 16 B/edge, plus the
    edge pass's temporaries: about 3 x 16 B per corner), well under the file's size x 5."""
    n = 300_000
    path = tmp_path / "big.obj"
    rows = 500
    with open(path, "w") as fh:
        for s in range(0, n, rows):
            fh.write(
                "".join(f"v {i * 1e-3:.6f} {i % 7 * 0.1:.6f} 0.5\n" for i in range(s, s + rows))
            )
        for s in range(0, 2 * n, rows):
            fh.write(
                "".join(
                    f"f {k % n + 1}/{k % n + 1} {(k + 1) % n + 1}/1 {(k + 2) % n + 1}/2\n"
                    for k in range(s, s + rows)
                )
            )
    size_mb = path.stat().st_size / 2**20
    done = subprocess.run(
        [sys.executable, "-c", _OBJ_PEAK, str(path)], capture_output=True, text=True, check=True
    )
    vertices, edges, grown_mb = done.stdout.split()
    assert int(vertices) == n and int(edges) == 6 * n
    stated = (24 * n + 16 * 6 * n + 16 * 6 * n + 3 * 16 * 6 * n) / 2**20
    assert float(grown_mb) < stated, (grown_mb, stated, size_mb)
    assert float(grown_mb) < 5 * size_mb


def test_a_clip_sampled_in_chunks_gives_the_same_features(monkeypatch) -> None:
    """features_at in chunks of 3 frames (a 100k-node scene's chunk is 8): the same bits as
    the whole clip at once."""
    from psdbake.bake.curves import frames
    from psdbake.bake.pipeline import prepare
    from psdbake.bake.spec.loader import load_spec
    from psdbake.gltf.document import load

    elbow = Path(__file__).resolve().parent.parent / "fixtures" / "elbow"
    prep = prepare(load(elbow / "elbow.glb"), load_spec(elbow / "elbow.psd.yaml"))
    clip = prep.clips[0]
    times = np.linspace(clip.start, clip.start + clip.duration, 50)
    whole = frames.features_at(prep, clip, times)
    monkeypatch.setattr(frames, "POSE_CHUNK_BYTES", 80 * prep.rig.skeleton.node_count * 3)
    chunked = frames.features_at(prep, clip, times)
    assert whole.shape[0] == 50
    np.testing.assert_array_equal(chunked, whole)
