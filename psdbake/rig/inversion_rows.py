"""The row kernel of :func:`psdbake.rig.inversion.invert_lbs_many`: n 3x4 blends inverted
against n sculpts, structure of arrays, into reused scratch rows.

Every value is computed with the same IEEE operations in the same order as the one-row-
per-entry form it replaces (``tests/reference_inversion.py``): ufuncs are elementwise and
correctly rounded, so stacking three rows into one call, or writing into a scratch row
with ``out=``, changes no bit (numpy's ufuncs do not fuse a multiply and an add). What
it changes is the count: about 60 ufunc calls per block instead of ~150, and the full-row
passes write into scratch rows instead of fresh arrays. On two threads each call releases and
retakes the GIL, and each fresh temporary above malloc's mmap threshold is page-faulted in
(measured on the 500k x 32 bench rig at 8192-vertex chunks: 1M minor faults, 2.8 s of
system time), so both counts set how far a second thread helps.

Layout: ``m`` (12, n) holds ``A[a, b]`` in row ``4 a + b`` (mesh units), ``L`` its 3x3
part; the scratch holds A's rows 0 and 1 twice (rows 12..19 = rows 0..7), so that
``L[k + 1, j]`` for k = 0, 1, 2 is one strided view and each cofactor row one product.
"""

from __future__ import annotations

import numpy as np

#: scratch rows per blend row: m and its first 8 rows again (20), sculpt 3, residual 3,
#: cofactors 9, exact 3, two temporaries of 9 and one of 3, det and its absolute value
SCRATCH_ROWS = 20 + 3 + 3 + 9 + 3 + 9 + 9 + 3 + 2


class Rows:
    """Named views into one (SCRATCH_ROWS, n) float64 scratch array."""

    def __init__(self, scratch: np.ndarray, n: int) -> None:
        flat = scratch[: SCRATCH_ROWS * n].reshape(SCRATCH_ROWS, n)
        self.n = n
        self.md = flat[0:20]  # m, then its rows 0..7 again (:meth:`fill_blends`)
        self.sculpt = flat[20:23]
        self.resid = flat[23:26]
        self.cof = flat[26:35].reshape(3, 3, n)  # cof[a, k] = cofactor (k, a) of L
        self.exact = flat[35:38]
        self.t9 = flat[38:47]
        self.u9 = flat[47:56]
        self.t3 = flat[56:59]
        self.det = flat[59]
        self.absdet = flat[60]

    @property
    def m(self) -> np.ndarray:
        """(12, n) blends."""
        return self.md[:12]

    def fill_blends(self, blends: np.ndarray) -> None:
        """Copy (12, n)-shaped ``blends`` in (any layout) and repeat A's rows 0 and 1."""
        np.copyto(self.m.reshape(blends.shape), blends)
        np.copyto(self.md[12:20], self.md[0:8])

    def lrow(self, r: int) -> np.ndarray:
        """(3, 4, n) view of rows r, r + 1, r + 2 (mod 3) of A, r = 1 or 2."""
        return self.md.reshape(5, 4, self.n)[r : r + 3]


def invert_rows(
    rows: Rows,
    positions: np.ndarray,
    shape: tuple[int, int],
    cond_limit: float,
    floor: float,
    lengths: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Invert the n = E x c blends in ``rows.m`` against ``rows.sculpt``; ``positions``
    (3, E, c) or (3, 1, c) (one bind base for every example), ``shape`` (E, c).

    Returns deltas (3, n) (a view of the scratch: read it before the next call), cond
    (n,) (NaN where the floor let it skip the row), per row the residual the damped
    inverse leaves and the residual left where the delta is zero (else 0), and with
    ``lengths`` the deltas' lengths sqrt((x^2 + y^2) + z^2) (n,) (a scratch view), the
    sum :func:`numpy.linalg.norm` forms along a row.
    """
    n = rows.n
    residual_and_exact(rows, positions, shape)
    x, t = rows.exact, rows.t3
    if floor > 0:
        # The damped inverse never lengthens a delta (f(s) <= 1/s), so a vertex whose
        # exact delta is below the floor ends at zero either way: skip it.
        np.multiply(x, x, out=t)
        np.add(t[0], t[2], out=t[0])
        np.add(t[0], t[1], out=t[0])
        active = ~(t[0] < floor * floor)  # NaN (singular) stays active
        count = int(np.count_nonzero(active))
    else:
        active, count = np.ones(n, dtype=bool), n
    # Gathering rows costs as much as computing them: compact only a sparse active set.
    condition = np.full(n, np.nan)
    if count >= n // 2:
        np.copyto(condition, condition_rows(rows, None, cond_limit), where=active)
    elif count:
        sel = np.flatnonzero(active)
        condition[sel] = condition_rows(rows, sel, cond_limit)
    ok = condition <= cond_limit
    np.copyto(x, 0.0, where=~ok)  # e = L^-1 r = cof(L)^T r / det(L), else 0 for now
    damped = np.zeros(n)
    bad = np.flatnonzero(active & ~ok)
    if bad.size:
        lin = rows.m[:, bad].reshape(3, 4, -1).transpose(2, 0, 1)[:, :, :3]
        r = np.ascontiguousarray(rows.resid[:, bad].T)  # the layout einsum summed before
        d = damped_solve(lin, r, cond_limit)
        x[:, bad] = d.T
        damped[bad] = np.linalg.norm(r - np.einsum("vab,vb->va", lin, d), axis=1)
    zero = np.zeros(n)
    length = None
    if floor > 0 or lengths:
        np.multiply(x, x, out=t)
        np.add(t[0], t[1], out=t[0])
        np.add(t[0], t[2], out=t[0])
        length = np.sqrt(t[0], out=t[0])
    if floor > 0:
        assert length is not None
        below = length < floor
        below |= np.isnan(condition)
        np.copyto(x, 0.0, where=below)
        np.copyto(length, 0.0, where=below)
        r2 = rows.resid[:, below]
        np.multiply(r2, r2, out=r2)
        zero[below] = np.sqrt((r2[0] + r2[1]) + r2[2])
    return x, condition, damped, zero, length if lengths else None


def condition_rows(rows: Rows, sel: np.ndarray | None, cond_limit: float) -> np.ndarray:
    """2-norm condition numbers of the 3x3 parts L of the blends (all rows, or ``sel``).

    A batched SVD is the slow part of inverting a skin, so it is kept for the few vertices
    that need it. The Frobenius condition ``||L||_F ||cof L||_F / |det L|`` bounds cond_2
    from above (cond_2 <= cond_F <= 3 cond_2); where it is within ``cond_limit`` the exact
    cond_2 = sqrt(l_max / l_min) comes from the closed-form eigenvalues of the symmetric
    L^T L (:func:`closed_form_condition`), accurate there because l_max / l_min <=
    cond_limit^2. The others get the SVD.
    """
    bound = frobenius_bound(rows, sel)
    within = np.isfinite(bound) & (bound <= cond_limit)
    cond = np.full(bound.shape, np.inf)
    easy = np.flatnonzero(within)
    base = np.arange(rows.n) if sel is None else sel
    m9 = rows.m.reshape(3, 4, rows.n)[:, :3]
    if easy.size == rows.n:  # every row (sel is None): no gather
        lin, det = m9, rows.det
    elif easy.size:
        lin, det = m9[:, :, base[easy]], rows.det[base[easy]]
    if easy.size:
        cond[easy] = closed_form_condition(lin, det)
    hard = np.flatnonzero(~within)
    if hard.size:
        at = base[hard]
        sv = np.linalg.svd(m9[:, :, at].transpose(2, 0, 1), compute_uv=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond[hard] = np.where(sv[:, 2] > 0, sv[:, 0] / sv[:, 2], np.inf)
    return cond


def frobenius_bound(rows: Rows, sel: np.ndarray | None) -> np.ndarray:
    """``||L||_F ||cof L||_F / |det L|`` (>= cond_2 L) per row, or on rows ``sel``; each
    sum of squares added from its first entry on (L row by row, cof row by row), as
    Python's ``sum`` adds them."""
    m9 = rows.m.reshape(3, 4, rows.n)[:, :3]
    cof, det = rows.cof, rows.det
    if sel is not None:
        m9, cof, det = m9[:, :, sel], cof[:, :, sel], det[sel]
    k = det.shape[0]
    sq = rows.t9[:, :k].reshape(3, 3, k)
    sc = rows.u9[:, :k].reshape(3, 3, k)
    absdet = rows.absdet[:k]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        np.multiply(m9, m9, out=sq)
        np.multiply(cof, cof, out=sc)
        for f in (sq.reshape(9, k), sc.reshape(9, k)):
            for i in range(1, 9):
                np.add(f[0], f[i], out=f[0])
            np.sqrt(f[0], out=f[0])
        fro = sq.reshape(9, k)[0]
        np.multiply(fro, sc.reshape(9, k)[0], out=fro)
        np.abs(det, out=absdet)
        np.divide(fro, absdet, out=fro)
    return fro


#: the Gram matrix entries the closed form reads: (0, 0) (1, 1) (2, 2) (0, 1) (0, 2) (1, 2)
_GRAM_I = np.array([0, 1, 2, 0, 0, 1])
_GRAM_J = np.array([0, 1, 2, 1, 2, 2])


def closed_form_condition(lin: np.ndarray, det: np.ndarray) -> np.ndarray:
    """cond_2 = sqrt(l_max / l_min) from the closed-form eigenvalues of A = L^T L (Smith
    1961), l_min = det(L)^2 / (l_max l_mid) to avoid cancellation; ``lin`` (3, 3, k) holds
    L[a, b], ``det`` (k,). Each value is formed as the one-expression-per-entry code it
    replaced formed it (its sums started from Python's 0, which turns -0.0 into +0.0), in
    about 40 ufunc calls instead of 80."""
    g = lin[:, _GRAM_I] * lin[:, _GRAM_J]  # (3 k, 6, n): L[k, i] L[k, j]
    a = g[0] + 0.0
    a += g[1]
    a += g[2]  # a[0:3] the diagonal, a[3:6] = A01, A02, A12 (A is symmetric bit for bit)
    q = ((a[0] + a[1]) + a[2]) / 3.0
    sq = a[3:6] * a[3:6]
    off = (sq[0] + sq[1]) + sq[2]
    d = a[0:3] - q
    dd = d * d
    p = np.sqrt((((dd[0] + dd[1]) + dd[2]) + 2.0 * off) / 6.0)
    inv = 1.0 / np.where(p > 0, p, 1.0)
    b00, b11, b22 = d * inv
    b01, b02, b12 = a[3:6] * inv
    det_b = (
        b00 * (b11 * b22 - b12 * b12)
        - b01 * (b01 * b22 - b12 * b02)
        + b02 * (b01 * b12 - b11 * b02)
    )
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    angles = np.stack([phi, phi + 4.0 * np.pi / 3.0])
    lam = q + (2.0 * p) * np.cos(angles)  # l_max, l_mid where p > 0
    l_max, l_mid = np.where(p > 0, lam, q)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(l_max / (det**2 / (l_max * l_mid)))


def damped_solve(lin: np.ndarray, resid: np.ndarray, cond_limit: float) -> np.ndarray:
    """``L^+ r`` with the damped pseudo-inverse of :func:`psdbake.rig.inversion.invert_lbs`."""
    u, sig, vt = np.linalg.svd(lin)
    s_floor = sig[:, :1] / cond_limit
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(sig >= s_floor, 1.0 / sig, sig / s_floor**2)
    f = np.where((sig > 0) & np.isfinite(f), f, 0.0)
    coeff = np.einsum("vba,vb->va", u, resid) * f  # U^T r scaled by f(s)
    return np.einsum("vab,va->vb", vt, coeff)  # V coeff


def residual_and_exact(rows: Rows, positions: np.ndarray, shape: tuple[int, int]) -> None:
    """Fill ``resid`` = s - A [p; 1], ``cof`` (``cof[a, k]``: component k of the cross
    product of L's columns a + 1 and a + 2, as ``numpy.cross`` orders its terms), ``det``
    and ``exact`` = cof(L)^T r / det(L) (mesh units). ``positions`` (3, E, c) or
    (3, 1, c), ``shape`` (E, c)."""
    a3 = rows.m.reshape(3, 4, *shape)  # a3[a, b] = A[a, b]
    r, t = rows.resid.reshape(3, *shape), rows.t3.reshape(3, *shape)
    # r = s - (((A0 p0 + A2 p2) + A1 p1) + A3), the einsum order of the (n, 3, 4) form
    np.multiply(a3[:, 0], positions[0], out=r)
    np.multiply(a3[:, 2], positions[2], out=t)
    np.add(r, t, out=r)
    np.multiply(a3[:, 1], positions[1], out=t)
    np.add(r, t, out=r)
    np.add(r, a3[:, 3], out=r)
    np.subtract(rows.sculpt.reshape(3, *shape), r, out=r)
    # cof[a][k] = L[k+1, a+1] L[k+2, a+2] - L[k+2, a+1] L[k+1, a+2] (indices mod 3)
    t = rows.t3
    for a in range(3):
        j1, j2 = (a + 1) % 3, (a + 2) % 3
        np.multiply(rows.lrow(1)[:, j1], rows.lrow(2)[:, j2], out=rows.cof[a])
        np.multiply(rows.lrow(2)[:, j1], rows.lrow(1)[:, j2], out=t)
        np.subtract(rows.cof[a], t, out=rows.cof[a])
    m, cof, det, r = rows.m, rows.cof, rows.det, rows.resid
    # det = (L00 cof00 + L10 cof01) + L20 cof02
    np.multiply(m[0], cof[0, 0], out=det)
    np.multiply(m[4], cof[0, 1], out=t[0])
    np.add(det, t[0], out=det)
    np.multiply(m[8], cof[0, 2], out=t[0])
    np.add(det, t[0], out=det)
    x = rows.exact  # x[a] = ((cof[a][0] r0 + cof[a][1] r1) + cof[a][2] r2) / det
    np.multiply(cof[:, 0], r[0], out=x)
    np.multiply(cof[:, 1], r[1], out=t)
    np.add(x, t, out=x)
    np.multiply(cof[:, 2], r[2], out=t)
    np.add(x, t, out=x)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(x, det, out=x)
