"""PSD's ``sigma: auto`` by leave-one-out (psdbake.psd.sigma_loo) and the per-kernel falloff."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from psdbake.psd.falloff import DEFAULT_REST_SHARE, KERNEL_FALLOFF, REST_POWER, parse_falloff
from psdbake.psd.sigma_loo import SIGMA_MULTIPLES, choose_sigma, loo_score
from psdbake.psd.solve import build, solve


def _case(n: int, v: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Examples (n, 2) in a Euclidean space and correctives (n + 1, v, 3), rest first."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, 2))
    d = np.concatenate([np.zeros((1, v, 3)), rng.normal(size=(n, v, 3))])
    return x, d


@settings(max_examples=15, deadline=None)
@given(n=st.integers(3, 7), seed=st.integers(0, 10_000), scale=st.sampled_from([0.3, 0.6, 1.0]))
@example(n=3, seed=0, scale=1.0)
def test_rippa_error_equals_refits(n: int, seed: int, scale: float) -> None:
    """E = sum_k |fit without k at x_k - d_k|^2, each refit an explicit build + solve."""
    x, d = _case(n, 4, seed)
    names = [f"e{k}" for k in range(n)]
    system = build(x, names, kernel="gaussian", sigma=scale, ridge=1e-10)
    e, _, _ = loo_score(system.lhs, n + 1, system.ridge, d.reshape(n + 1, -1))
    feats = np.concatenate([np.zeros((1, 2)), x])  # solver order: rest first
    want = 0.0
    for k in range(n + 1):
        keep = [j for j in range(n + 1) if j != k]
        sub = solve(
            build(feats[keep], [f"p{j}" for j in keep], kernel="gaussian", sigma=scale,
                  ridge=1e-10, include_rest=False),
            warn=False,
        )  # fmt: skip
        fit = sub.evaluate(feats[k : k + 1], raw=True) @ d[keep].reshape(n, -1)
        want += float(np.sum((fit - d[k].reshape(1, -1)) ** 2))
    assert e == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_the_least_qualifying_score_wins() -> None:
    x, d = _case(6, 20, 3)
    names = [f"e{k}" for k in range(6)]
    c = choose_sigma(x, names, d, kernel="gaussian", ridge=1e-8)
    assert c.multiples == SIGMA_MULTIPLES
    assert c.scores[c.multiples.index(c.multiple)] == min(c.scores)
    solver = solve(build(x, names, kernel="gaussian", ridge=1e-8))  # the fixed rule
    assert c.sigma == pytest.approx(c.multiple * solver.sigma, rel=1e-12)


def test_a_smooth_field_takes_a_wider_kernel_than_a_flipping_one() -> None:
    """Correctives linear in the pose are best predicted wide; alternating signs narrow."""
    x = np.linspace(0.2, 2.0, 8)[:, None]
    names = [f"e{k}" for k in range(8)]
    smooth = np.zeros((9, 1, 3))
    smooth[1:, 0, 0] = x[:, 0]
    flip = np.zeros((9, 1, 3))
    flip[1:, 0, 0] = np.where(np.arange(8) % 2 == 0, 1.0, -1.0)
    wide = choose_sigma(x, names, smooth, kernel="gaussian", ridge=1e-8)
    narrow = choose_sigma(x, names, flip, kernel="gaussian", ridge=1e-8)
    assert narrow.multiple < wide.multiple, (narrow, wide)


def test_guards_keep_the_fixed_multiple() -> None:
    x, d = _case(6, 20, 5)
    names = [f"e{k}" for k in range(6)]
    assert choose_sigma(x, names, d, kernel="gaussian", ridge=1e-8, max_offset=0.0).multiple == 1.0
    # not a leave-one-out kernel, or nothing sculpted: the fixed rule
    assert choose_sigma(x, names, d, kernel="wendland").multiple == 1.0
    assert choose_sigma(x, names, np.zeros_like(d), kernel="gaussian").multiple == 1.0


def test_falloff_defaults_per_method_and_kernel() -> None:
    psd_g, wpsd_g = KERNEL_FALLOFF[("psd", "gaussian")], KERNEL_FALLOFF[("wpsd", "gaussian")]
    rule = parse_falloff("auto", "wpsd", "gaussian")
    assert rule.ratio == wpsd_g[0] and rule.rest_share == (*wpsd_g[1], REST_POWER)
    assert parse_falloff("auto", "wpsd", "wendland").rest_share == DEFAULT_REST_SHARE
    assert parse_falloff(0.3, "psd", "gaussian").rest_share == (*psd_g[1], REST_POWER)
    x, _ = _case(5, 1, 1)
    names = [f"e{k}" for k in range(5)]
    for kernel, share in (("gaussian", psd_g[1]), ("wendland", DEFAULT_REST_SHARE[:2])):
        block = solve(build(x, names, kernel=kernel, falloff="auto")).describe()["falloff"]
        assert block["rest_share"] == list(share)  # what the runtimes and the live graph read


def test_live_wpsd_tables_carry_the_kernels_rest_share() -> None:
    """The GPU tables evaluate the falloff the bake used (psd.wpsd.live, bake/write/gpu)."""
    from psdbake.psd import wpsd
    from psdbake.psd.wpsd.live import live_tables

    x, _ = _case(5, 1, 2)
    w = np.full((4, 2), 0.5)
    for kernel in ("gaussian", "wendland"):
        system = wpsd.build(x, [f"e{k}" for k in range(5)], w, kernel=kernel, falloff="auto")
        share = parse_falloff("auto", "wpsd", kernel).rest_share
        assert live_tables(wpsd.solve(system)).rest_share == share
    assert share == DEFAULT_REST_SHARE  # wendland: the plain default
