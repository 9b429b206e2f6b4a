"""Probe (not part of ``make bench``): what a compiled per-vertex kernel would buy the
bake's skin inversion, the largest stage of the 500k PSD bake.

One pass per 3x3 blend in numba (residual, cofactors, determinant, the exact delta in the
same summation order as :func:`psdbake.rig.inversion._invert_rows`, and the closed-form
condition number) against that numpy function on 1M random blends. numba is not a
psdbake dependency: run it from a venv that has numba, numpy and psdbake's own
dependencies, from the repository root: ``python -m bench.numba_probe``.
"""

import time

import numba
import numpy as np

from psdbake.rig.inversion import _invert_rows


@numba.njit(cache=False, fastmath=False)
def invert(m, sculpt, pos, out, cond):
    n = m.shape[1]
    for i in range(n):
        a00, a01, a02, t0 = m[0, i], m[1, i], m[2, i], m[3, i]
        a10, a11, a12, t1 = m[4, i], m[5, i], m[6, i], m[7, i]
        a20, a21, a22, t2 = m[8, i], m[9, i], m[10, i], m[11, i]
        x, y, z = pos[0, i], pos[1, i], pos[2, i]
        r0 = sculpt[0, i] - (((a00 * x + a02 * z) + a01 * y) + t0)
        r1 = sculpt[1, i] - (((a10 * x + a12 * z) + a11 * y) + t1)
        r2 = sculpt[2, i] - (((a20 * x + a22 * z) + a21 * y) + t2)
        c00 = a11 * a22 - a21 * a12
        c01 = a21 * a02 - a01 * a22
        c02 = a01 * a12 - a11 * a02
        c10 = a12 * a20 - a22 * a10
        c11 = a22 * a00 - a02 * a20
        c12 = a02 * a10 - a12 * a00
        c20 = a10 * a21 - a20 * a11
        c21 = a20 * a01 - a00 * a21
        c22 = a00 * a11 - a10 * a01
        det = a00 * c00 + a10 * c01 + a20 * c02
        out[0, i] = (c00 * r0 + c01 * r1 + c02 * r2) / det
        out[1, i] = (c10 * r0 + c11 * r1 + c12 * r2) / det
        out[2, i] = (c20 * r0 + c21 * r1 + c22 * r2) / det
        # cond_2 from the eigenvalues of A^T A (closed-form symmetric 3x3)
        b00 = a00 * a00 + a10 * a10 + a20 * a20
        b11 = a01 * a01 + a11 * a11 + a21 * a21
        b22 = a02 * a02 + a12 * a12 + a22 * a22
        b01 = a00 * a01 + a10 * a11 + a20 * a21
        b02 = a00 * a02 + a10 * a12 + a20 * a22
        b12 = a01 * a02 + a11 * a12 + a21 * a22
        q = (b00 + b11 + b22) / 3.0
        p1 = b01 * b01 + b02 * b02 + b12 * b12
        p2 = (b00 - q) ** 2 + (b11 - q) ** 2 + (b22 - q) ** 2 + 2 * p1
        p = np.sqrt(p2 / 6.0)
        if p == 0.0:
            cond[i] = 1.0
            continue
        d00 = (b00 - q) / p
        d11 = (b11 - q) / p
        d22 = (b22 - q) / p
        d01 = b01 / p
        d02 = b02 / p
        d12 = b12 / p
        r = (
            d00 * (d11 * d22 - d12 * d12)
            - d01 * (d01 * d22 - d12 * d02)
            + d02 * (d01 * d12 - d11 * d02)
        ) / 2.0
        r = min(1.0, max(-1.0, r))
        phi = np.arccos(r) / 3.0
        e1 = q + 2 * p * np.cos(phi)
        e3 = q + 2 * p * np.cos(phi + 2 * np.pi / 3)
        cond[i] = np.sqrt(e1 / max(e3, 1e-300))


def main() -> None:
    rng = np.random.default_rng(0)
    n = 1_000_000
    A = np.eye(3)[None] + 0.2 * rng.normal(size=(n, 3, 3))
    m = np.zeros((12, n))
    for a in range(3):
        for b in range(3):
            m[4 * a + b] = A[:, a, b]
        m[4 * a + 3] = rng.normal(size=n)
    pos = rng.normal(size=(3, n))
    sculpt = rng.normal(size=(3, n))
    out = np.empty((3, n))
    cond = np.empty(n)
    invert(m[:, :10], sculpt[:, :10], pos[:, :10], out[:, :10], cond[:10])  # compile
    for run in (1, 2):  # the first numba call after compiling still pays page faults
        t = time.perf_counter()
        invert(m, sculpt, pos, out, cond)
        tn = time.perf_counter() - t
        t = time.perf_counter()
        d, c, *_ = _invert_rows(m, sculpt, pos, 1e12, 0.0)
        tp = time.perf_counter() - t
        same = np.nanmax(np.abs(d - out))
        rel = np.nanmax(np.abs(c - cond) / c)
        print(
            f"run {run}, 1M blends: numba {tn:.3f} s, numpy _invert_rows {tp:.3f} s "
            f"({tp / tn:.1f}x); max |delta difference| {same:.2e}, cond relative {rel:.2e}"
        )


if __name__ == "__main__":
    main()
