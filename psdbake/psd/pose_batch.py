"""The rotation-vector controls of a pose space computed together (issue 26).

A production rig's ``controls: all`` is one rotvec control per joint (67 on a Mixamo
character); :class:`~psdbake.psd.pose_space.PoseSpace` looping over them paid numpy's
per-call cost C times per evaluation, most of the sample stage. Here the G rotvec controls
are stacked on an axis of their own and every step is the per-control step broadcast over
it, element for element the same arithmetic (so the same bits):

- features: f_c = log(q_c) * scale_c (radians times scale), (P, G, 3);
- squared distances: d_c(a, b) = (scale_c * angle(exp(a_c / scale_c), exp(b_c / scale_c)))^2,
  (P, Q, G), in row blocks whose (rows, Q, G) planes hold at most :data:`BLOCK_ELEMENTS`.

A row of those distances depends only on its own features, the other side's and the
scales (elementwise arithmetic, the same bits in any block and at any position), so
:class:`RotvecGroup` keeps the rows it has computed against each other side: a bake
evaluates the same poses more than once (a clip's samples in each refinement round and
again in the encoder: 3,606 rows, 1,777 distinct, on the issue-26 character).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from psdbake.psd.quaternions import quat_exp, quat_log

#: each (rows, Q, G) plane of one block of the distances holds at most this many float64
#: elements (512 kB: the five planes stay in a core's cache)
BLOCK_ELEMENTS = 1 << 16

#: :class:`RotvecGroup` stops keeping distance rows once it holds this many float64
#: elements (16 MB; the issue-26 character's PSD bake keeps 1.6 M, 12.5 MB, the peak RSS
#: 10 MB over not keeping them, for ~40 ms of CPU)
CACHE_ELEMENTS = 1 << 21


def rotvec_features(values: list[np.ndarray], scales: np.ndarray) -> np.ndarray:
    """Features (P, G, 3) of G rotvec controls: ``values`` G arrays (P, 4) of unit
    quaternions (x, y, z, w) relative to rest, ``scales`` (G,)."""
    return quat_log(np.stack(values, axis=1)) * scales[None, :, None]


def rotvec_sq_distances(fa: np.ndarray, fb: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Per-control squared distances (P, Q, G) between features fa (P, G, 3), fb (Q, G, 3).

    :func:`~psdbake.psd.quaternions.geodesic_angle` (``4 atan2(|qa - s qb|, |qa + s
    qb|)``, ``s`` the sign of ``qa . qb``) with its operations in its order, component by
    component on (rows, Q, G) planes of :data:`BLOCK_ELEMENTS` reused from block to block
    (not on a trailing axis of 4 with (rows, Q, G, 4) temporaries): the same bits, a third
    of the time.
    """
    s = scales[:, None]
    qa = np.ascontiguousarray(np.moveaxis(quat_exp(fa / s), -1, 0))  # (4, P, G)
    qb = np.ascontiguousarray(np.moveaxis(quat_exp(fb / s), -1, 0))[:, None]  # (4, 1, Q, G)
    out = np.empty((fa.shape[0], fb.shape[0], fa.shape[1]))
    rows = max(1, BLOCK_ELEMENTS // max(1, fb.shape[0] * fa.shape[1]))
    planes = [np.empty((min(rows, fa.shape[0]), *out.shape[1:])) for _ in range(5)]
    for start in range(0, fa.shape[0], rows):
        a = qa[:, start : start + rows, None]  # (4, n, 1, G)
        sign, t, minus, plus, sb = (x[: a.shape[1]] for x in planes)
        np.multiply(a[0], qb[0], out=sign)  # qa . qb, summed in np.sum's order
        for i in (1, 2, 3):
            sign += np.multiply(a[i], qb[i], out=t)
        # s = -1 exactly where qa . qb < 0: the dot is never -0 (its w term, a product of
        # two cosines of half angles under pi, is not zero), so its sign bit says it
        np.copysign(1.0, sign, out=sign)
        for i in range(4):  # |qa -+ s qb|^2, summed in np.linalg.norm's order
            np.multiply(sign, qb[i], out=sb)
            for total, op in ((minus, np.subtract), (plus, np.add)):
                if i == 0:
                    np.square(op(a[0], sb, out=total), out=total)
                else:
                    total += np.square(op(a[i], sb, out=t), out=t)
        angle = np.arctan2(np.sqrt(minus, out=minus), np.sqrt(plus, out=plus), out=minus)
        angle *= 4.0
        angle *= scales
        np.square(angle, out=out[start : start + a.shape[1]])
    return out


def validated_together(
    widths: Sequence[int], rotations: Sequence[int], values: Sequence[Any], tolerance: float
) -> list[np.ndarray] | None:
    """Per-control values (P, width) as :meth:`PoseSpace._validate` makes them, checked
    over all controls at once (per control, numpy's per-call cost times 67 controls was
    most of a character's feature pass): float64, (P,) scalars as (P, 1), finite, the
    ``rotations`` (indices) unit within ``tolerance`` and divided by their norm as there
    (the same bits). None when any check fails: the per-control pass names the problem."""
    arrays = [np.asarray(v, dtype=np.float64) for v in values]
    for i, (width, a) in enumerate(zip(widths, arrays, strict=True)):
        if width == 1 and a.ndim == 1:
            arrays[i] = a = a[:, None]
        if a.ndim != 2 or a.shape != (arrays[0].shape[0], width):  # (arrays[0] 2-D by now)
            return None
    # one pass over all of them (two reductions per control were most of this check)
    if arrays and not np.isfinite(np.concatenate(arrays, axis=1)).all():
        return None
    if rotations:
        q = np.stack([arrays[i] for i in rotations], axis=1)  # (P, R, 4)
        norm = np.linalg.norm(q, axis=-1)
        if np.any(np.abs(norm - 1.0) > tolerance):
            return None
        unit = q / norm[..., None]
        for k, i in enumerate(rotations):
            arrays[i] = unit[:, k]
    return arrays


@dataclass(frozen=True)
class RotvecGroup:
    """The rotvec controls of a pose space (``indices``, at least two, else none), their
    ``scales`` and feature ``columns``; ``others`` the controls computed one by one."""

    indices: tuple[int, ...]
    others: tuple[int, ...]
    scales: np.ndarray
    columns: np.ndarray
    #: other side's feature bytes (and whether summed) -> the rows computed against it
    _kept: dict[bytes, _KeptRows] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )
    _lock: threading.Lock = field(
        default_factory=threading.Lock, init=False, repr=False, compare=False
    )
    #: ``columns`` and ``indices`` as slices where each is one ascending run (else lists)
    _cols: slice | list[int] = field(init=False, repr=False, compare=False)
    _controls: slice | list[int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_cols", _span(self.columns))
        object.__setattr__(self, "_controls", _span(self.indices))

    @classmethod
    def of(cls, controls: Sequence[Any], slices: Sequence[slice]) -> RotvecGroup:
        rv = [
            i
            for i, c in enumerate(controls)
            if c.kind == "rotation" and c.parameterization == "rotvec"
        ]
        if len(rv) < 2:
            rv = []
        cols = [k for i in rv for k in range(slices[i].start, slices[i].stop)]
        return cls(
            tuple(rv),
            tuple(i for i in range(len(controls)) if i not in set(rv)),
            np.array([float(controls[i].scale) for i in rv]),
            np.array(cols, dtype=np.intp),
        )

    def features(self, values: list[np.ndarray], out: np.ndarray) -> tuple[int, ...]:
        """Fill the group's columns of ``out`` (P, D) from per-control ``values``; returns
        the controls left to the caller."""
        if self.indices:
            f = rotvec_features([values[i] for i in self.indices], self.scales)
            out[:, self._cols] = f.reshape(f.shape[0], -1)
        return self.others

    def sq_distances(self, a: np.ndarray, b: np.ndarray, out: np.ndarray) -> tuple[int, ...]:
        """Fill the group's controls of ``out`` (P, Q, C) from features a (P, D), b (Q, D);
        returns the controls left to the caller."""
        if self.indices:
            fa, fb = self._grouped(a), self._grouped(b)
            if isinstance(self._controls, slice):  # written in place: no (P, Q, G) temporary
                self._cached(fa, fb, summed=False, into=out[:, :, self._controls])
            else:
                out[:, :, self._controls] = self._cached(fa, fb, summed=False)
        return self.others

    def sq_sums(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """Squared pose distances (P, Q), the sum over controls, when the group holds every
        control (else None): ``(P, Q, C)`` per-control distances ``.sum(axis=-1)`` row by
        row (a reduction over each row's own contiguous C elements: the same bits in any
        block), each distinct row of ``a`` computed once against ``b`` and only its Q sums
        kept (PSD asks for no more)."""
        if not self.indices or self.others:
            return None
        return self._cached(self._grouped(a), self._grouped(b), summed=True)

    def _grouped(self, f: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(f[:, self._cols]).reshape(-1, len(self.indices), 3)

    def _cached(
        self, fa: np.ndarray, fb: np.ndarray, *, summed: bool, into: np.ndarray | None = None
    ) -> np.ndarray:
        """:func:`rotvec_sq_distances` (P, Q, G), or with ``summed`` its sums over G (P,
        Q), each distinct row of ``fa`` computed at most once against this ``fb`` (rows
        are kept until :data:`CACHE_ELEMENTS`); written into ``into`` when given. Never
        a kept array itself (a caller may write into what it gets)."""
        p = fa.shape[0]
        out = into
        if not p:
            fresh = rotvec_sq_distances(fa, fb, self.scales)
            return fresh.sum(axis=-1) if summed else fresh
        shape = (p, fb.shape[0]) if summed else (p, fb.shape[0], fa.shape[1])
        # each row's bytes as one bytes object (a void view: one call, not P)
        keys = fa.reshape(p, -1).view(np.dtype((np.void, fa[0].nbytes)))[:, 0].tolist()
        with self._lock:
            kept = self._kept.setdefault(fb.tobytes() + bytes([summed]), _KeptRows())
            at = [kept.index.get(k, -1) for k in keys]
            todo = [i for i, j in enumerate(at) if j < 0]
            if len(todo) < p:
                out = np.empty(shape) if out is None else out
                kept.gather(at, out)
        if todo:
            first: dict[bytes, int] = {}  # a missing row's bytes -> its row of ``fresh``
            reps: list[int] = []
            which = []
            for i in todo:
                r = first.get(keys[i])
                if r is None:
                    r = first[keys[i]] = len(reps)
                    reps.append(i)
                which.append(r)
            fresh = rotvec_sq_distances(fa[reps], fb, self.scales)
            if summed:
                fresh = fresh.sum(axis=-1)
            with self._lock:
                room = CACHE_ELEMENTS - sum(k.size for k in self._kept.values())
                keep = fresh.size <= room
                if keep:
                    kept.add(first, fresh)
            if out is None and len(reps) == p and not keep:
                out = fresh  # every row new and distinct, and not kept: the answer itself
            else:
                out = np.empty(shape) if out is None else out
                out[todo] = fresh if len(reps) == len(todo) else fresh[which]
        assert out is not None
        return out


def _span(index: Sequence[int] | np.ndarray) -> slice | list[int]:
    """``index`` as a slice when it is one ascending run (a rig's all-rotvec controls: a
    view and a plain copy instead of a gather and a scatter, the same elements), else a
    list."""
    if len(index) and all(int(k) == int(index[0]) + n for n, k in enumerate(index)):
        return slice(int(index[0]), int(index[0]) + len(index))
    return [int(k) for k in index]


class _KeptRows:
    """The distance rows (Q, G) a group computed against one other side, in the blocks
    they were computed in (kept as they are: no copy): ``index`` maps a row of features'
    bytes to ``block << 32 | row``."""

    def __init__(self) -> None:
        self.index: dict[bytes, int] = {}
        self.blocks: list[np.ndarray] = []
        self.size = 0  # float64 elements held

    def gather(self, at: list[int], out: np.ndarray) -> None:
        """``out[i]`` = the kept row coded ``at[i]``, where that is not -1."""
        codes = np.array(at, dtype=np.int64)
        for b in {c >> 32 for c in at if c >= 0}:
            pos = np.flatnonzero((codes >= 0) & (codes >> 32 == b))
            out[pos] = self.blocks[b][codes[pos] & 0xFFFFFFFF]

    def add(self, first: dict[bytes, int], fresh: np.ndarray) -> None:
        """Keep ``fresh`` (a block) for each key of ``first`` not kept yet."""
        b = len(self.blocks) << 32
        self.blocks.append(fresh)
        self.size += fresh.size
        for k, r in first.items():
            self.index.setdefault(k, b | r)
