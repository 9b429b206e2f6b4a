"""Driver curves: sampling times and key reduction within a vertex-error tolerance.

Pure numpy, no glTF. The bake samples each corrective's driver weight c_k(x(t)) along a
clip (:func:`sample_times`: every keyframe plus a regular grid, float32-representable) and
reduces the keys of the LINEAR curve within a tolerance in model units
(:func:`reduce_keys`). Writing the curves into ``weights`` channels, and widening channels
that already animate the mesh, is :mod:`psdbake.bake.write.channels`.

Weights are dimensionless; times are seconds. Programming errors (shapes, unsorted times,
non-finite values) raise ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

F32 = np.float32


# ============================================================================ sampling times


def sample_times(
    keyframe_times: ArrayLike,
    start: float,
    end: float,
    sample_rate: float,
    *,
    min_gap: float = 1e-5,
) -> NDArray[np.float64]:
    """Times (seconds) at which to sample the driver curves of one clip.

    The sorted union of every keyframe time of the clip in ``[start, end]`` and the uniform
    grid ``start + i / sample_rate`` (``end`` included). Every value is float32-representable
    (rounded once here), so what is sampled is exactly what the file will store, and the
    result is strictly increasing as float32. Keyframe times are kept as their distinct
    float32 values, even when closer than ``min_gap``: two keys one float32 step apart are how
    files encode a jump, and sampling both keeps it. A grid time closer than ``min_gap``
    (seconds) to a keyframe time is dropped in favour of the keyframe; the last grid point
    before ``end`` is dropped when closer than ``min_gap`` to ``end``. Returns (K,) float64.
    """
    if not (np.isfinite(start) and np.isfinite(end) and start <= end):
        raise ValueError(f"need finite start <= end, got {start}, {end}")
    if not (np.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample_rate must be a positive number of Hz, got {sample_rate}")
    keys = np.asarray(keyframe_times, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(keys)):
        raise ValueError("keyframe times must be finite")
    lo, hi = float(F32(start)), float(F32(end))
    keys = np.unique(keys.astype(F32)).astype(np.float64)
    keys = keys[(keys >= lo) & (keys <= hi)]

    # Uniform grid, then `end` itself; ceil(... - 1e-9) avoids a duplicate of `end` when the
    # span is a whole number of periods.
    n = max(int(np.ceil((end - start) * sample_rate - 1e-9)), 0)
    grid = start + np.arange(n, dtype=np.float64) / sample_rate
    grid = np.unique(np.append(grid, end).astype(F32)).astype(np.float64)
    if len(grid) > 1 and grid[-1] - grid[-2] < min_gap:
        grid = np.delete(grid, -2)  # `end` wins over a grid point just before it
    if len(keys):
        # Distance to the nearest keyframe time.
        j = np.searchsorted(keys, grid)
        left = np.abs(grid - keys[np.clip(j - 1, 0, len(keys) - 1)])
        right = np.abs(keys[np.clip(j, 0, len(keys) - 1)] - grid)
        grid = grid[np.minimum(left, right) >= min_gap]
    # Both parts are float32 values: np.unique of their union is strictly increasing in f32.
    return np.unique(np.concatenate([keys, grid]).astype(F32)).astype(np.float64)


# ============================================================================ key reduction


def reduce_keys(
    times: ArrayLike,
    values: ArrayLike,
    error_scale: ArrayLike,
    tolerance: float,
    *,
    keep: ArrayLike | None = None,
    stored_dtype: type[np.floating] | None = np.float32,
) -> NDArray[np.int64]:
    """Indices of the keys to keep so the LINEAR curve stays within ``tolerance``.

    Error of a candidate segment between kept keys i < j at an original sample s (i < s < j):
    ``e_s = sum_m |v[s, m] - l_m(t_s)| * error_scale[m]``, with l the straight line through
    the kept keys. With ``error_scale[m]`` = the largest vertex displacement of target m
    (model units), ``e_s`` bounds the vertex error at t_s (triangle inequality), so
    ``tolerance`` is in model units.

    Guarantee: at every original sample time, the error of the reduced curve is
    ``<= tolerance``. The kept keys' own values are exact, up to their storage rounding
    (at most 2^-24 relative for float32). Between samples nothing is claimed (the samples are
    all that is known about the true curve). The first and last keys, and keys with
    ``keep=True``, are always kept. With ``stored_dtype`` (default float32) the line is built
    from the kept keys' times and values rounded to that type, so the bound describes the
    curve the file will hold; ``None`` uses the values as given. Pass float32-representable
    times (as :func:`sample_times` returns) so that kept keys sit exactly at their samples.

    Greedy forward scan: from each kept key, the segment end is pushed forward by doubling
    the span until a check fails, then bisection; each candidate is checked vectorised over
    its interior samples and targets. Cost O(L log L * M) per kept segment of L samples; the
    result is valid (every accepted segment was checked), not necessarily the fewest keys.
    With ``tolerance=0`` the kept keys are exactly the first, the last, and those not
    collinear with their two neighbours (for data on which the line evaluates exactly, such
    as integers; the check is monotone then, so the greedy runs are maximal). Returns sorted
    (n,) int64 indices.
    """
    t, v, scale, forced = _reduce_inputs(times, values, error_scale, tolerance, keep)
    if len(t) <= 2:
        return np.arange(len(t), dtype=np.int64)
    if stored_dtype is not None:
        ts = t.astype(stored_dtype).astype(np.float64)
        vs = v.astype(stored_dtype).astype(np.float64)
    else:
        ts, vs = t, v
    if np.any(np.diff(ts) <= 0):
        raise ValueError("times must be strictly increasing (after the storage cast)")

    def fits(i: int, j: int) -> bool:
        if j <= i + 1:
            return True
        ti, tj, tt = ts[i], ts[j], t[i + 1 : j, None]
        # Weighted form of the line: exact whenever the data are (integers, dyadics), and
        # equal to the engines' (1 - s) v_i + s v_j up to rounding.
        line = (vs[i] * (tj - tt) + vs[j] * (tt - ti)) / (tj - ti)
        return bool(np.max(np.abs(v[i + 1 : j] - line) @ scale) <= tolerance)

    return _greedy_scan(fits, forced)


def _reduce_inputs(
    times: ArrayLike,
    values: ArrayLike,
    error_scale: ArrayLike,
    tolerance: float,
    keep: ArrayLike | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``reduce_keys`` arguments as float64 arrays, checked, and the forced-key mask (first
    and last keys always)."""
    t = np.asarray(times, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    scale = np.asarray(error_scale, dtype=np.float64)
    if t.ndim != 1 or v.ndim != 2 or len(v) != len(t):
        raise ValueError(f"need times (K,) and values (K, M), got {t.shape}, {v.shape}")
    if scale.shape != (v.shape[1],) or not np.all(np.isfinite(scale)) or np.any(scale < 0):
        raise ValueError(f"error_scale must be finite, >= 0, shape ({v.shape[1]},)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise ValueError("times and values must be finite")
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    forced = np.zeros(len(t), dtype=bool)
    if keep is not None:
        forced[:] = np.asarray(keep, dtype=bool).reshape(len(t))
    if len(t):
        forced[0] = forced[-1] = True
    return t, v, scale, forced


def _greedy_scan(fits: Callable[[int, int], bool], forced: np.ndarray) -> NDArray[np.int64]:
    """Kept key indices: from each kept key, the farthest end ``j`` (up to the next forced
    key) with ``fits(i, j)``, found by doubling the span until a check fails, then bisection."""
    k_count = len(forced)
    forced_idx = np.flatnonzero(forced)
    kept = [0]
    i = 0
    while i < k_count - 1:
        limit = int(forced_idx[np.searchsorted(forced_idx, i, side="right")])
        good, bad = i + 1, None
        dist = 1
        while good < limit:  # probe i+2, i+4, i+8, ... up to the next forced key
            dist *= 2
            probe = min(i + dist, limit)
            if not fits(i, probe):
                bad = probe
                break
            good = probe
        if bad is not None:
            while bad - good > 1:  # bisection between a fitting end and a failing one
                mid = (good + bad) // 2
                if fits(i, mid):
                    good = mid
                else:
                    bad = mid
        kept.append(good)
        i = good
    return np.asarray(kept, dtype=np.int64)
