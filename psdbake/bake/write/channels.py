"""``weights`` channels: sampling what a file holds, widening it exactly, narrowing it back.

Pure numpy, no glTF. The bake writes one ``weights`` channel per node that uses the mesh.
When a clip already animates that mesh's weights, the existing channel is widened with the
new targets' columns (:func:`merge_weights`) so that it plays exactly as before, and a
re-bake narrows it back bit for bit (:func:`narrow`).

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

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Interpolation = Literal["LINEAR", "STEP", "CUBICSPLINE"]
INTERPOLATIONS: tuple[Interpolation, ...] = ("LINEAR", "STEP", "CUBICSPLINE")

F32 = np.float32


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
