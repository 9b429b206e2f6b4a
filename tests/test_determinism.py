"""Byte-identical bakes across processes, PYTHONHASHSEED and BLAS/OpenMP thread counts.

Each case bakes the same fixture spec in two separate ``psdbake bake`` processes that differ
in PYTHONHASHSEED (0 vs 1) and in OPENBLAS_NUM_THREADS / OMP_NUM_THREADS / MKL_NUM_THREADS
(1 vs 2), run side by side, and compares the output files byte for byte. Before the fix in
:mod:`psdbake.bake.threads` the elbow WPSD bake differed (driver metadata in the last float64
bits: the Gram matrix and its eigenvectors depend on OpenBLAS's thread partition).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from psdbake.bake.threads import BAKE_THREADS, fixed_blas_threads

# Runs the installed command in subprocesses: make test-fast skips this module.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
#: (input, spec, output suffix): one PSD and one WPSD bake, .gltf (JSON + .bin) for one
CASES = [
    ("elbow/elbow.glb", "elbow/elbow.psd.yaml", ".glb"),
    ("elbow/elbow.glb", "elbow/elbow.wpsd.yaml", ".glb"),
    ("finger/finger.glb", "finger/finger.wpsd.yaml", ".gltf"),
]
ENVIRONMENTS = [
    {
        "PYTHONHASHSEED": "0",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    },
    {
        "PYTHONHASHSEED": "1",
        "OPENBLAS_NUM_THREADS": "2",
        "OMP_NUM_THREADS": "2",
        "MKL_NUM_THREADS": "2",
    },
]


def _bake_in_processes(src: Path, spec: Path, outs: list[Path]) -> None:
    procs = []
    for env_extra, out in zip(ENVIRONMENTS, outs, strict=True):
        env = {**os.environ, **env_extra}
        cmd = [
            sys.executable,
            "-m",
            "psdbake",
            "bake",
            str(src),
            str(spec),
            "-o",
            str(out),
            "--quiet",
        ]
        procs.append(
            subprocess.Popen(
                cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        )
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr


@pytest.mark.parametrize(
    ("source", "spec", "suffix"), CASES, ids=[f"{Path(s).stem}" for _, s, _ in CASES]
)
def test_same_bytes_across_processes_seeds_and_threads(
    tmp_path: Path, source: str, spec: str, suffix: str
) -> None:
    src, spec_path = FIXTURES / source, FIXTURES / spec
    if not spec_path.exists():
        pytest.skip(f"fixture spec {spec} not generated")
    outs = [tmp_path / f"run{i}" / f"out{suffix}" for i in range(2)]
    for out in outs:
        out.parent.mkdir()
    _bake_in_processes(src, spec_path, outs)
    files = [sorted(p.name for p in out.parent.iterdir()) for out in outs]
    assert files[0] == files[1]
    for name in files[0]:
        a, b = (out.parent / name for out in outs)
        assert a.read_bytes() == b.read_bytes(), f"{name} differs between the two runs"
    if suffix == ".gltf":
        assert any(re.fullmatch(r"out\.[0-9a-f]{16}\.bin", name) for name in files[0])


def test_bake_pins_blas_threads() -> None:
    """Inside the bake every BLAS pool runs BAKE_THREADS threads, and is restored after."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import numpy  # noqa: F401  (loads numpy's BLAS; fixed_blas_threads loads scipy's)
    import scipy.linalg  # noqa: F401

    def blas_threads() -> list[int]:
        return [
            i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"
        ]

    with threadpoolctl.threadpool_limits(limits=2):
        before = blas_threads()
        with fixed_blas_threads():
            inside = blas_threads()
        after = blas_threads()
    assert before and set(before) == {2}
    assert inside == [BAKE_THREADS] * len(before)
    assert after == before


def test_scipys_blas_is_pinned_without_importing_scipy_linalg() -> None:
    """A bake loads scipy's BLAS library itself (not scipy.linalg, 60-100 ms of imports a
    PSD bake does not use), so a scipy.linalg imported inside the bake is limited too."""
    probe = (
        "import json, sys, numpy, threadpoolctl\n"
        "from psdbake.bake.threads import fixed_blas_threads\n"
        "with fixed_blas_threads():\n"
        "    before = 'scipy.linalg' in sys.modules\n"
        "    import scipy.linalg\n"
        "    scipy.linalg.eigh(numpy.eye(3))\n"
        "    pools = [(i['filepath'], i['num_threads']) for i in threadpoolctl.threadpool_info()\n"
        "             if i['user_api'] == 'blas']\n"
        "print(json.dumps([before, pools]))\n"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    run = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=env
    )
    linalg_first, pools = json.loads(run.stdout)
    assert not linalg_first
    assert any("scipy.libs" in path for path, _ in pools), pools  # scipy's own, not numpy's
    assert len(pools) >= 2 and all(n == BAKE_THREADS for _, n in pools), pools
