"""Driver curves: sampling times, key reduction, and merging into ``weights`` channels.

Pure numpy, no glTF. The bake samples each corrective's driver weight c_k(x(t)) along a clip,
reduces the keys within a vertex-error tolerance, and writes one ``weights`` channel per node
that uses the mesh. When a clip already animates that mesh's weights, the existing channel
is widened with the new targets' columns so that it plays exactly as before.

glTF 2.0 animation rules followed here
--------------------------------------
* Sampler input: float32 seconds, ``t[0] >= 0``, strictly increasing.
* A ``weights`` output holds keyframes x targets values (row-major: all targets of key 0,
  then key 1, ...). This module keeps them as (K, M) arrays; for CUBICSPLINE as (K, 3, M)
  with ``[:, 0]`` in-tangents a_k, ``[:, 1]`` values v_k, ``[:, 2]`` out-tangents b_k, which
  is exactly the spec's flat layout reshaped.
* Outside ``[t_0, t_{K-1}]`` the first / last value holds (clamping).
* LINEAR: ``v = (1 - s) v_k + s v_{k+1}``, ``s = (t - t_k) / (t_{k+1} - t_k)``.
* STEP: ``v = v_k`` for ``t_k <= t < t_{k+1}``.
* CUBICSPLINE: with ``t_d = t_{k+1} - t_k`` and tangents in units per second,
  ``v = (2s^3 - 3s^2 + 1) v_k + t_d (s^3 - 2s^2 + s) b_k + (-2s^3 + 3s^2) v_{k+1}
  + t_d (s^3 - s^2) a_{k+1}``. The first key's in-tangent and the last key's out-tangent
  have no effect.

Weights are dimensionless; times are seconds; CUBICSPLINE tangents are weight per second.
Programming errors (shapes, unsorted times, non-finite values) raise ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Interpolation = Literal["LINEAR", "STEP", "CUBICSPLINE"]
INTERPOLATIONS: tuple[Interpolation, ...] = ("LINEAR", "STEP", "CUBICSPLINE")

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


# ============================================================================ channels


@dataclass(frozen=True)
class ExistingChannel:
    """A ``weights`` channel as stored: ``times`` (K0,) seconds, ``values`` (K0, M0) for
    LINEAR / STEP or (K0, 3, M0) for CUBICSPLINE (in-tangent, value, out-tangent per key)."""

    times: NDArray[np.floating]
    values: NDArray[np.floating]
    interpolation: Interpolation = "LINEAR"

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {self.interpolation!r}")
        t = np.asarray(self.times)
        v = np.asarray(self.values)
        want_ndim = 3 if self.interpolation == "CUBICSPLINE" else 2
        if t.ndim != 1 or len(t) == 0 or v.ndim != want_ndim or len(v) != len(t):
            raise ValueError(
                f"{self.interpolation} channel needs times (K,) and values "
                f"{'(K, 3, M)' if want_ndim == 3 else '(K, M)'}, got {t.shape}, {v.shape}"
            )
        if want_ndim == 3 and v.shape[1] != 3:
            raise ValueError(f"CUBICSPLINE values must be (K, 3, M), got {v.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("channel times and values must be finite")
        if np.any(np.diff(t.astype(F32)) <= 0):
            raise ValueError("channel times must be strictly increasing as float32")

    @property
    def n_targets(self) -> int:
        return int(np.asarray(self.values).shape[-1])


@dataclass(frozen=True)
class MergedChannel:
    """A widened ``weights`` channel, ready for accessors (float32).

    ``values`` has ``n_existing`` + new columns, shaped (K, M) or (K, 3, M) per
    ``interpolation``. ``original_keys``: indices into ``times`` of the existing channel's own
    keys (empty when there was none); ``original_interpolation`` is None then. Both are what
    :func:`narrow` needs to undo the widening, so a re-bake must persist them (psdbake's
    metadata block) next to the channel.
    """

    times: NDArray[np.float32]
    values: NDArray[np.float32]
    interpolation: Interpolation
    original_keys: NDArray[np.int64]
    n_existing: int
    original_interpolation: Interpolation | None

    def as_channel(self) -> ExistingChannel:
        """The merged channel as a sampleable :class:`ExistingChannel`."""
        return ExistingChannel(self.times, self.values, self.interpolation)


def sample_existing(ch: ExistingChannel, t: ArrayLike) -> NDArray[np.float64]:
    """Channel values at times ``t`` (seconds) per the glTF rules above. (N, M0) float64.

    At a key time the key's own value is returned exactly (s = 0 makes every other term an
    exact zero).
    """
    return _sample(ch, np.asarray(t, dtype=np.float64).reshape(-1), derivative=False)


def sample_existing_derivative(ch: ExistingChannel, t: ArrayLike) -> NDArray[np.float64]:
    """d/dt of the channel at ``t`` (weight per second), (N, M0) float64.

    Right-hand derivative at key times (the segment that starts there); 0 outside the key
    range and everywhere for STEP; the segment slope for LINEAR; the Hermite derivative for
    CUBICSPLINE (equal to the key's out-tangent at a key time).
    """
    return _sample(ch, np.asarray(t, dtype=np.float64).reshape(-1), derivative=True)


def merge_weights(
    existing: ExistingChannel | None,
    new_times: ArrayLike,
    new_values: ArrayLike,
    n_existing_targets: int,
    default_existing: ArrayLike,
) -> MergedChannel:
    """Widen a mesh's ``weights`` channel with new targets' LINEAR driver curves.

    ``new_times`` (K,) / ``new_values`` (K, M1) are the reduced driver keys (rounded to float32
    here; the new curves are the LINEAR curves through the rounded keys, clamped outside).
    The merged channel's first M0 = ``n_existing_targets`` columns play exactly what the file
    played before (up to float32 rounding of values inserted between original keys, ~6e-8
    relative), its last M1 columns play the new curves, and the existing keys' stored floats
    come through bit for bit at ``original_keys``:

    * ``existing is None``: LINEAR at ``new_times``; the M0 columns hold ``default_existing``
      (the node's, else the mesh's, default weights), which is what the mesh showed.
    * LINEAR: at the union of times; existing columns linearly interpolated at new-only
      times (a point on a segment leaves the segment's line unchanged), new columns at
      existing-only times likewise.
    * STEP: output LINEAR. For every original key t_k (k >= 1) whose value differs from the
      previous key's, a key is added at the float32 just below t_k holding the previous
      value, so the LINEAR channel steps within one float32 ulp of time (no float32 time lies
      strictly inside): the standard exact conversion.
    * CUBICSPLINE: output CUBICSPLINE. Existing segments are split at new times: the key
      gets the cubic's value and derivative there as value and both tangents (per second),
      which is the same cubic on both halves. New columns are LINEAR curves written as
      Hermite segments whose tangents are the segment slopes (a Hermite cubic with both end
      tangents equal to the secant slope is that straight line); slope 0 outside the new
      keys' range. Clamping is kept: keys added before the first / after the last original
      key hold its value with zero tangents, and when the first key's in-tangent (last
      key's out-tangent), inert until now, is non-zero, a guard key one float32 step outside
      holds the value, confining that tangent's effect to one ulp of time.
    """
    nt, nv, default = _merge_inputs(new_times, new_values, n_existing_targets, default_existing)
    m0 = len(default)
    if existing is None:
        values = np.hstack([np.broadcast_to(default.astype(F32), (len(nt), m0)), nv])
        return MergedChannel(nt, values, "LINEAR", np.zeros(0, np.int64), m0, None)
    if existing.n_targets != m0:
        raise ValueError(f"existing channel has {existing.n_targets} targets, expected {m0}")
    et = np.asarray(existing.times, dtype=np.float64).astype(F32)
    ev = np.asarray(existing.values, dtype=np.float64).astype(F32)
    exact = ExistingChannel(et, ev, existing.interpolation)
    if existing.interpolation in ("LINEAR", "STEP"):
        return _merge_linear(exact, nt, nv)
    return _merge_cubic(exact, nt, nv)


def _merge_inputs(
    new_times: ArrayLike, new_values: ArrayLike, m0: int, default_existing: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New keys as float32 (times, values) and the existing columns' defaults, checked."""
    nt = np.asarray(new_times, dtype=np.float64).reshape(-1).astype(F32)
    nv = np.asarray(new_values, dtype=np.float64)
    if nv.ndim != 2 or len(nv) != len(nt) or len(nt) == 0:
        raise ValueError(f"need new_times (K,) and new_values (K, M1), got {nt.shape}, {nv.shape}")
    if not (np.all(np.isfinite(nt)) and np.all(np.isfinite(nv))):
        raise ValueError("new times and values must be finite")
    if np.any(np.diff(nt) <= 0):
        raise ValueError("new_times must be strictly increasing as float32")
    default = np.asarray(default_existing, dtype=np.float64).reshape(-1)
    if default.shape != (int(m0),) or not np.all(np.isfinite(default)):
        raise ValueError(f"default_existing must be finite with shape ({int(m0)},)")
    return nt, nv.astype(F32), default


def _merge_linear(exact: ExistingChannel, nt: np.ndarray, nv: np.ndarray) -> MergedChannel:
    """LINEAR or STEP existing channel (float32 keys) widened; the output is LINEAR, with
    a guard key one float32 step before every STEP change."""
    et, ev = exact.times, exact.values
    extra = np.zeros(0, F32)
    if exact.interpolation == "STEP":
        changes = np.flatnonzero(np.any(ev[1:] != ev[:-1], axis=1)) + 1
        extra = np.nextafter(et[changes], F32(-np.inf))
    times = np.union1d(np.union1d(et, nt), extra)
    original = np.searchsorted(times, et).astype(np.int64)
    old_cols = sample_existing(exact, times).astype(F32)
    old_cols[original] = ev  # bit for bit, not merely "equal after rounding"
    new_cols = sample_existing(ExistingChannel(nt, nv, "LINEAR"), times).astype(F32)
    new_cols[np.searchsorted(times, nt)] = nv
    values = np.hstack([old_cols, new_cols])
    return MergedChannel(times, values, "LINEAR", original, ev.shape[1], exact.interpolation)


def _merge_cubic(exact: ExistingChannel, nt: np.ndarray, nv: np.ndarray) -> MergedChannel:
    """CUBICSPLINE existing channel (float32 keys) split at the new times (see
    :func:`merge_weights`); the new columns are straight Hermite segments."""
    et, ev = exact.times, exact.values
    m0 = ev.shape[2]
    guards = []
    if nt[0] < et[0] and np.any(ev[0, 0] != 0):
        guards.append(np.nextafter(et[0], F32(-np.inf)))
    if nt[-1] > et[-1] and np.any(ev[-1, 2] != 0):
        guards.append(np.nextafter(et[-1], F32(np.inf)))
    times = np.union1d(np.union1d(et, nt), np.asarray(guards, dtype=F32))
    original = np.searchsorted(times, et).astype(np.int64)
    tt = times.astype(np.float64)

    old = np.zeros((len(times), 3, m0), dtype=F32)
    inside = (tt > et[0]) & (tt < et[-1])
    slope = sample_existing_derivative(exact, tt)
    # Outside the original range: the clamped value with zero tangents. Inside: the cubic's
    # value and derivative (in == out, the curve is C1 at a split point).
    old[:, 1] = sample_existing(exact, tt)
    old[inside, 0] = slope[inside]
    old[inside, 2] = slope[inside]
    old[original] = ev

    new = np.zeros((len(times), 3, nv.shape[1]), dtype=F32)
    new[:, 1] = sample_existing(ExistingChannel(nt, nv, "LINEAR"), tt)
    new[np.searchsorted(times, nt), 1] = nv
    seg_slope = np.diff(nv.astype(np.float64), axis=0) / np.diff(nt.astype(np.float64))[:, None]
    # In-slope: the new segment just left of the time; out-slope: just right of it.
    j_in = np.searchsorted(nt, times, side="left") - 1
    j_out = np.searchsorted(nt, times, side="right") - 1
    n_seg = len(nt) - 1
    for j, slot in ((j_in, 0), (j_out, 2)):
        ok = (j >= 0) & (j < n_seg)
        new[ok, slot] = seg_slope[j[ok]]
    values = np.concatenate([old, new], axis=2)
    return MergedChannel(times, values, "CUBICSPLINE", original, m0, "CUBICSPLINE")


def narrow(merged: MergedChannel) -> ExistingChannel | None:
    """Undo :func:`merge_weights`: the original channel, bit for bit in float32.

    Rows ``original_keys``, the first ``n_existing`` columns, the original interpolation.
    None when the merge had no existing channel (the whole channel was psdbake's).
    """
    if merged.original_interpolation is None:
        return None
    rows = np.asarray(merged.original_keys, dtype=np.int64)
    values = np.asarray(merged.values)[rows, ..., : merged.n_existing]
    return ExistingChannel(
        np.asarray(merged.times)[rows].copy(), values.copy(), merged.original_interpolation
    )


# ============================================================================ internals


def _sample(
    ch: ExistingChannel, t: NDArray[np.float64], *, derivative: bool
) -> NDArray[np.float64]:
    times = np.asarray(ch.times, dtype=np.float64)
    vals = np.asarray(ch.values, dtype=np.float64)
    cubic = ch.interpolation == "CUBICSPLINE"
    v = vals[:, 1] if cubic else vals
    n_keys = len(times)
    # k: last key with t_k <= t (-1 before the first key).
    k = np.searchsorted(times, t, side="right") - 1
    inner = (k >= 0) & (k < n_keys - 1)
    # Clamped / STEP value: the key at max(k, 0).
    out = np.zeros((len(t), v.shape[1])) if derivative else v[np.maximum(k, 0)].copy()
    if ch.interpolation == "STEP" or not inner.any():
        return out
    ki = k[inner]
    td = (times[ki + 1] - times[ki])[:, None]
    s = (t[inner, None] - times[ki, None]) / td
    v0, v1 = v[ki], v[ki + 1]
    if not cubic:
        out[inner] = (v1 - v0) / td if derivative else (1 - s) * v0 + s * v1
        return out
    b0, a1 = vals[ki, 2], vals[ki + 1, 0]
    s2, s3 = s * s, s * s * s
    if derivative:
        out[inner] = (
            (6 * s2 - 6 * s) * v0
            + td * (3 * s2 - 4 * s + 1) * b0
            + (6 * s - 6 * s2) * v1
            + td * (3 * s2 - 2 * s) * a1
        ) / td
    else:
        out[inner] = (
            (2 * s3 - 3 * s2 + 1) * v0
            + td * (s3 - 2 * s2 + s) * b0
            + (3 * s2 - 2 * s3) * v1
            + td * (s3 - s2) * a1
        )
    return out
