"""Issue 26: the candy-wrapper forearm of ``make quality`` with Gaussian WPSD defaults.

Between its examples (+-75, +-150 deg of twist) the bind-space correctives grow much faster
than the posed ones (the LBS inverse), and the Gaussian's cardinal functions overshoot
there while staying under the bound's looser limit b_i (1 + (F - 1) n). The limit that
follows the interpolated posed lengths (:func:`psdbake.psd.bound.between_limit`) holds
them; these tests fail with it turned off.
"""

from __future__ import annotations

import numpy as np
import pytest

import psdbake.psd.bound as bound_module


@pytest.fixture(scope="module")
def forearm(tmp_path_factory):
    from bench import quality_rigs as qr
    from bench.quality_cases import CASES
    from bench.quality_defaults import ProcRig
    from bench.quality_sweep import RigData

    case = next(make() for make in CASES if make.__name__ == "_forearm")
    poses = [{}] + [p for _, p in case.held_out] + [p for _, p in case.far]
    glb = qr.write_rig(case.name, poses, tmp_path_factory.mktemp("forearm"))
    return ProcRig(RigData(case, glb))


def _held_far(rig) -> tuple[float, float, int]:
    from bench.quality_defaults import evaluate, spec_default

    row = evaluate(rig, spec_default("wpsd"))
    assert row["status"] == "ok", row
    return row["held"], row["far"], row["harmed"]


def test_forearm_held_out_with_the_length_limit(forearm, monkeypatch) -> None:
    from bench import quality_defaults

    held, far, harmed = _held_far(forearm)
    print(f"forearm WPSD defaults: held {held:.4f}, far {far:.4f}, harmed {harmed}")
    assert held < 0.6  # measured 0.570 (wendland's default before round 2: 0.600)
    assert far <= 1.0 + 1e-9 and harmed == 0

    def looser_only(limit, share, lengths=None):  # the limit as before: lengths ignored
        return bound_module.between_limit(limit, share)

    monkeypatch.setattr(quality_defaults, "between_limit", looser_only)
    off, _, _ = _held_far(forearm)
    print(f"without the length limit: held {off:.4f}")
    assert off > 0.7  # measured 0.774


def test_posed_bound_follows_the_interpolated_lengths_deep_between() -> None:
    """The bake's bound (bake.encode.posed_bound): with the examples' posed lengths, a frame
    deep between the examples is held to BOUND_FACTOR max(F l, s b_i), l from the chunk
    solver; a frame outside every ball keeps the looser limit bit for bit."""
    from scipy.spatial.transform import Rotation

    from psdbake.bake.encode import posed_bound
    from psdbake.psd.bound import BOUND_FACTOR, LENGTH_FACTOR, LENGTH_FLOOR

    rng = np.random.default_rng(3)
    v, j, f, n = 40, 3, 4, 3
    joints = rng.integers(0, j, (v, 2))
    weights = np.full((v, 2), 0.5)
    frames = Rotation.random(f * j, random_state=3).as_matrix().reshape(f, j, 3, 3)
    lengths = np.zeros((n, v))
    lengths[1:] = rng.uniform(0.5, 1.0, (n - 1, v))
    limit = lengths.max(axis=0)
    share = np.zeros((f, v))
    share[1:] = 1.0
    follow = np.tile(rng.uniform(0.0, 0.4, v), (f, 1))

    class Solver:
        def between(self, x: np.ndarray) -> np.ndarray:
            return share

        def interpolate_lengths(self, x: np.ndarray, b: np.ndarray) -> np.ndarray:
            assert np.array_equal(b, lengths)
            return follow

    block = 0.9 * rng.normal(size=(f, v, 3))
    old, new = block.copy(), block.copy()
    posed_bound.PosedBound(joints, weights, frames, limit, np.zeros((f, 2))).apply(
        np.arange(v), old, Solver()
    )
    bound = posed_bound.PosedBound(joints, weights, frames, limit, np.zeros((f, 2)), lengths)
    bound.apply(np.arange(v), new, Solver())
    lin = np.einsum("vk,fvkab->fvab", weights, frames[:, joints])
    moved = np.linalg.norm(np.einsum("fvab,fvb->fva", lin, new), axis=2)
    cap = BOUND_FACTOR * np.maximum(LENGTH_FACTOR * follow, LENGTH_FLOOR * limit)
    assert np.all(moved[1:] <= cap[1:] * (1 + 1e-9))
    assert np.array_equal(new[0], old[0])  # share 0: the looser limit, bit for bit
    assert not np.array_equal(new[1:], old[1:])  # the length limit acted
