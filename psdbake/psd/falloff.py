"""Falloff: correctives fade to zero away from the region the examples cover.

The seed asks for ``delta -> 0 away from the data, with a selectable falloff width``. An RBF
interpolant alone does not do it: between examples it is exact, but a pose outside the
examples' hull gets whatever the kernel extrapolates (a Gaussian system with wide sigma
rings, a compact kernel switches off abruptly). The falloff multiplies the (normalized)
cardinal weights by a *coverage* ``f(x)`` in [0, 1]:

    h_k     = second-smallest r(x_k, x_l), l != k       the example's own radius: the distance
                                                        to its second-nearest other example
                                                        (rest included), pose-space units
    t_k(x)  = (r(x, x_k) - h_k) / w_k                   w_k: the fade width
    g(t)    = 1 for t <= 0,  1 - 3t^2 + 2t^3 on [0, 1],  0 for t >= 1     (C1 smoothstep)
    f(x)    = 1 - prod_k (1 - g(t_k(x)))

* **Exactly 1 at every example** and on the ball of radius h_k around it: there
  ``t_k <= 0`` so one factor of the product is 0 (times the rest share below, which is 1
  wherever the pose is nearer an example than rest). Held-out poses between two neighbouring
  examples lie in those balls, so the falloff costs nothing where the examples speak (the
  plain fade ``1 - smoothstep(min_k r_k / sigma)`` is 1 only *at* the examples and already
  discounts the poses between them).
* **0 beyond h_k + w_k of every example**: the mesh falls back to plain skinning there.
* **C1**: g is C1 (zero slope at both ends), r(x, x_k) is smooth except at x = x_k, where
  g is flat, and a product of C1 functions is C1; so driver curves stay smooth. (The
  geodesic rotation distance also has a kink at 180 degrees, its cut locus.) A min over
  examples (the "nearest example" fade) is only C0 on the set equidistant to two
  examples; the product is the smooth union of the balls.
* **Why the second-nearest**: examples taken from a clip come in near-pairs (a cycle
  passes a pose twice, a turning point samples one pose on both sides). With the nearest
  neighbour such a pair gets a tiny radius and the held-out key at the turn is left
  uncovered (measured on RiggedSimple: held-out error 0.63x LBS with the nearest, 0.000x
  with the second-nearest, the same as with no falloff).
* **Monotone in the data**: adding an example only adds a factor <= 1, so coverage never
  drops.

The rest example is a neighbour but covers nothing (:func:`exclude_rest`).

**Rest share.** The coverage is multiplied by s_rest(x), a fade on how much nearer the
pose is to rest than to any sculpted example:

    rho(x)    = r_0 / (r_0 + r_near)              r_0 = r(x, rest), r_near = (sum_k r_k^-p)^(-1/p)
                                                  over the sculpted examples (smooth minimum,
                                                  p = REST_POWER)
    s_rest(x) = G((rho - a) / (b - a))            G the C1 smoothstep from 0 to 1,
                                                  (a, b) = REST_SHARE = (0.35, 0.55)

rho is 1 at every example (r_near = 0), so s_rest = 1 there and wherever the pose is nearer
an example than rest by 1.22x or more; 0 where it is nearer rest by 1.86x or more. Why: rest
is an example too (its corrective is zero), but a wide kernel still hands a pose near rest
most of the sculpted correctives when the pose leaves rest in a direction no example took.
Measured on Fox, PSD: its Survey poses (standing, looking around) are 0.66-0.98 from rest and
1.54-2.63 from the nearest gait example, inside that example's coverage ball (at 0.86-0.93
of its h_k), and the cardinal weights there still sum to 0.79 (median) of gait
correctives: 79 of 91 far poses harmed. With the rest share: none, and the held-out error
on the real rigs is unchanged (docs/defaults.md). On the segment from rest to an example,
rho is the fraction of the way (r_0 = s D, r_near = (1 - s) D): the corrective is zero over
the first 35% of the way and fully on from 55%, the part near rest where the corrective an
interpolant gives is small anyway.

**The rest share's metric** (issue 26; PSD's Gaussian, :data:`REST_METRIC_FOR`). On a
67-joint character an idle pose sways every joint a few degrees, so in the RBF's metric
(every control alike) it is as far from rest as a gait example, though the joints the gait
correctives depend on (the legs) sit near rest. So rho's r_0 and r_near are measured in

    r_a(x, y) = sqrt(sum_c a_c d_c(x, y)^2)      a_c = max(m_c / max_c m_c, floor)
    m_c       = sum_k sum_i |d_ik| w_ic           (:func:`rest_metric_weights`)

d_c the control's own distance, d_ik example k's corrective at vertex i, w_ic the skin
weight of vertex i on control c's joint (a scalar control, which moves no joint, counts
every vertex: w_ic = 1, so a_c = 1): each control counts by how much of the sculpted
correction sits on the vertices it moves. The RBF (kernel, sigma, the coverage balls h_k)
keeps its own metric. rho stays exactly 1 at every example (r_near = 0 there, and 0 / 0
reads as 1), whatever the weights; the floor keeps r_a a metric, so a pose that moves
only controls no corrective sits on still leaves rest. Measured on the character: its
idle keys' rho drops from up to 0.563 to 0.292, the held-out gait keys' rises from 0.590
to 0.642 or more (docs/defaults.md).

Widths. ``auto``: w_k = AUTO_WIDTH_RATIO * h_k, so each example's influence reaches zero
at twice h_k, its distance to its second-nearest other example (:func:`own_radii`; the
nearest when only one is in reach): a scale each example sets for itself, so dense
clusters fade quickly and sparse examples reach far. A number is one width in pose-space
units for every example. ``none`` turns the falloff off (f = 1).

How the anchors do it. Unreal's Pose Driver gives each target a radius and a falloff
curve (linear, gaussian, exponential...) on the distance to that target, then normalizes:
a pose outside every radius keeps the normalized weights of whatever is nearest (the
"saturation" Lewis objects to). weightDriver and Maya's Pose Interpolator likewise fade
each pose by its own distance ("radius" / "falloff" per pose) and offer to clamp negative
weights; none of them keeps exactness between poses *and* fades outside. Here the radius
h_k comes from the examples (a plateau, not a cone), and the fade sits on top of an exact
interpolant instead of replacing it.

WPSD. Each vertex row i has its own metric r_i (see :mod:`psdbake.psd.wpsd`), so it gets
its own radii h_ik and coverage f_i(x): a vertex bound to the elbow does not fade because
the shoulder moved. Examples at distance 0 in a row's metric (indistinguishable for it) do
not count as neighbours; a row that tells no examples apart is never faded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from psdbake.errors import InputError

#: fade width / own radius for ``falloff: auto`` (docs/defaults.md has the evidence)
AUTO_WIDTH_RATIO = 1.0
#: rest share rho = r_0 / (r_0 + r_near) over which the correctives fade in: 0 below
#: REST_SHARE[0] (the pose is nearer rest than the nearest example by 1.86x or more), 1 above
#: REST_SHARE[1] (nearer an example by 1.22x or more); docs/defaults.md has the evidence
REST_SHARE = (0.35, 0.55)
#: exponent of the smooth minimum r_near = (sum_k r_k^-p)^(-1/p) (C-infinity, and within
#: 2^(-1/32) = 0.978 of the plain minimum when two examples are equally near, 0.91 for
#: 21); docs/defaults.md: p = 8 let 38 Fox far poses be harmed with PSD gaussian, 32 lets 7
REST_POWER = 32.0
DEFAULT_REST_SHARE = (*REST_SHARE, REST_POWER)
#: the rest share's joint-weighted metric (:func:`rest_metric_weights`, issue 26,
#: docs/defaults.md "Far poses", round 3): control weights a_c = max(m_c / max m, floor),
#: m_c the sum over examples and vertices of |d_ik|^power times the skin weight on c
REST_METRIC_POWER = 1.0
REST_METRIC_FLOOR = 0.05
#: (method, kernel) -> the rest share (a, b) in that metric, for the pairs whose bakes
#: measure it there (the others keep the RBF's own metric and KERNEL_FALLOFF's share, chosen
#: in it; so does a PSD system built without the weights, e.g. a WPSD bake's live fallback)
REST_METRIC_SHARE: dict[tuple[str, str], tuple[float, float]] = {("psd", "gaussian"): (0.43, 0.62)}
REST_METRIC_FOR = frozenset(REST_METRIC_SHARE)
#: the spec's default ``solver.falloff`` (docs/defaults.md has the evidence)
DEFAULT_FALLOFF: Literal["auto", "none"] = "auto"
#: (method, kernel) -> (auto width ratio, rest share (a, b)) where they differ from
#: AUTO_WIDTH_RATIO / REST_SHARE (issue 26, docs/defaults.md "Far poses"): the Gaussian's
#: wider sigma reaches poses nearer rest than any example, so its correctives fade in
#: later on the way from rest; WPSD's Gaussian also fades out faster past its examples
#: (width 0.65 h_k since issue 26's bound between the examples: 0.5 left Fox 0.031x LBS
#: held-out, 0.75 harmed 6 of the character's far keys; docs/defaults.md).
#: With the joint-weighted metric, PSD's Gaussian fades over REST_METRIC_SHARE instead
KERNEL_FALLOFF: dict[tuple[str, str], tuple[float, tuple[float, float]]] = {
    ("psd", "gaussian"): (AUTO_WIDTH_RATIO, (0.45, 0.6)),
    ("wpsd", "gaussian"): (0.65, (0.45, 0.65)),
}


@dataclass(frozen=True)
class FalloffRule:
    """``falloff`` resolved: ``ratio`` (auto: width = ratio * h_k) or ``width`` (absolute),
    and the rest share (a, b, p) of :func:`rest_share_fade`."""

    ratio: float | None = None
    width: float | None = None
    rest_share: tuple[float, float, float] = DEFAULT_REST_SHARE

    @property
    def active(self) -> bool:
        return self.ratio is not None or self.width is not None

    def widths(self, radii: np.ndarray) -> np.ndarray:
        """Fade widths for own radii ``radii`` (any shape, inf where a row sees nothing)."""
        if self.width is not None:
            return np.full_like(radii, self.width, dtype=np.float64)
        return np.asarray(radii, dtype=np.float64) * float(self.ratio or 0.0)


NO_FALLOFF = FalloffRule()


def parse_falloff(
    value: str | float | None,
    method: str = "psd",
    kernel: str | None = None,
    *,
    weighted: bool = False,
) -> FalloffRule:
    """``auto`` | ``none`` | a positive width in pose-space units (None means none).

    ``method`` and ``kernel`` pick the rest share and the auto width ratio
    (:data:`KERNEL_FALLOFF`; ``kernel`` None: the plain defaults); ``weighted``: the rest
    share is measured in the joint-weighted metric (:data:`REST_METRIC_SHARE`'s share)."""
    if value is None or value == "none":
        return NO_FALLOFF
    key = (method, kernel or "")
    ratio, share = KERNEL_FALLOFF.get(key, (AUTO_WIDTH_RATIO, REST_SHARE))
    if weighted:
        share = REST_METRIC_SHARE.get(key, share)
    rest = (*share, REST_POWER)
    if value == "auto":
        return FalloffRule(ratio=ratio, rest_share=rest)
    if isinstance(value, str):
        raise InputError(f"falloff must be auto, none or a positive number, got {value!r}")
    w = float(value)
    if not np.isfinite(w) or w <= 0.0:
        raise InputError(f"falloff width must be a positive finite number, got {value!r}")
    return FalloffRule(width=w, rest_share=rest)


def own_radii(distances: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """h_k: distance from each example to its second-nearest other one (the nearest when
    only one is in reach), (..., N, N) -> (..., N).

    Distances <= ``tolerance`` (the diagonal, examples a WPSD row cannot tell apart) are
    ignored; an example with no other example in reach gets inf.
    """
    d = np.asarray(distances, dtype=np.float64)
    d = np.where(d > tolerance, d, np.inf)
    if d.shape[-1] < 2:
        return d.min(axis=-1)
    two = np.partition(d, 1, axis=-1)[..., :2]
    return np.where(np.isfinite(two[..., 1]), two[..., 1], two[..., 0])


def coverage(
    r: np.ndarray,
    radii: np.ndarray,
    widths: np.ndarray,
    rest_share: tuple[float, float, float] | None = DEFAULT_REST_SHARE,
    rest_r: np.ndarray | None = None,
) -> np.ndarray:
    """f = (1 - prod_k (1 - g((r_k - h_k) / w_k))) * s_rest over the last axis.

    ``rest_share`` (a, b, p) of :func:`rest_share_fade`; None: no rest share (files baked
    before it existed). ``rest_r`` (..., P, N): the distances the rest share measures
    (the joint-weighted metric of :func:`weighted_distances`); None: ``r`` itself.

    ``r`` (..., P, N) query-to-example distances, ``radii`` / ``widths`` broadcastable to
    (..., 1, N). Returns (..., P). Radius +inf: the example covers everything (a WPSD row
    that tells no examples apart); -inf: it covers nothing (the rest example), and marks the
    column :func:`rest_share_fade` measures against.
    """
    h = np.asarray(radii, dtype=np.float64)
    w = np.asarray(widths, dtype=np.float64)
    finite = np.isfinite(h)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(finite, (r - np.where(finite, h, 0.0)) / np.where(finite, w, 1.0), -1.0)
    rest = h == -np.inf
    t = np.where(rest, 1.0, t)  # an example that covers nothing (the rest pose)
    t = np.clip(t, 0.0, 1.0)
    outside = t * t * (3.0 - 2.0 * t)  # 1 - g(t)
    f = 1.0 - np.prod(outside, axis=-1)
    if rest_share is not None and np.any(rest):
        rr = r if rest_r is None else rest_r
        f *= rest_share_fade(rr, np.broadcast_to(rest, rr.shape), *rest_share)
    return f


def _smooth_min(r: np.ndarray, mask: np.ndarray, power: float) -> np.ndarray:
    """(sum_k r_k^-p)^(-1/p) over the columns ``mask`` leaves in (C-infinity where every
    r_k > 0, 0 when one is 0, inf when none is left), computed as m (sum (m / r_k)^p)^(-1/p)
    with m the plain minimum, so nothing overflows."""
    big = np.where(mask, r, np.inf)
    m = big.min(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(mask, np.where(m[..., None] > 0, m[..., None] / big, 1.0), 0.0)
        s = (q**power).sum(axis=-1)
        out = np.where(m > 0, m * s ** (-1.0 / power), m)
    return np.where(np.isfinite(m), out, np.inf)


def rest_share_fade(
    r: np.ndarray, rest: np.ndarray, a: float, b: float, power: float
) -> np.ndarray:
    """s_rest = G((rho - a) / (b - a)), rho = r_0 / (r_0 + r_near): 0 where the pose is
    clearly nearer rest than any sculpted example, 1 where it is not (see the module doc).

    ``r`` (..., P, N) distances, ``rest`` (..., P, N) bool marking the rest column (one per
    row), (a, b) the share range of the fade, p the smooth minimum's exponent. r_near is
    the smooth minimum over the other examples; 0 / 0 (a metric that sees
    neither, a WPSD row at rest) is rho = 1: no fade.
    """
    r0 = np.where(rest, r, 0.0).sum(axis=-1)
    near = _smooth_min(r, ~rest, power)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = r0 + near
        rho = np.where(total > 0, r0 / np.where(total > 0, total, 1.0), 1.0)
    rho = np.where(np.isinf(near), 0.0, rho)  # no sculpted example at all: nothing to keep
    t = np.clip((rho - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class Falloff:
    """Resolved falloff of one example set: own radii h (N,), widths w (N,), the rest
    share fade (a, b, p) (None in files baked before it existed: no rest share) and the
    rest share's per-control metric weights (C,) (None: the RBF's own metric)."""

    radii: np.ndarray
    widths: np.ndarray
    rest_share: tuple[float, float, float] | None = DEFAULT_REST_SHARE
    rest_metric: np.ndarray | None = None

    @classmethod
    def build(
        cls,
        rule: FalloffRule,
        distances: np.ndarray,
        rest_index: int | None = None,
        rest_metric: np.ndarray | None = None,
    ) -> Falloff | None:
        if not rule.active:
            return None
        h = own_radii(distances)
        w = rule.widths(h)
        metric = None if rest_metric is None else np.asarray(rest_metric, dtype=np.float64)
        return cls(*exclude_rest(h, w, rest_index), rule.rest_share, metric)

    def __call__(self, r: np.ndarray, control_sq: np.ndarray | None = None) -> np.ndarray:
        """Coverage (P,) from query-to-example distances r (P, N); ``control_sq`` (P, N, C)
        the per-control squared distances r is the root of the sum of (needed when the
        rest share has its own metric)."""
        rest_r = None
        if self.rest_metric is not None and self.rest_share is not None:
            if control_sq is None:
                raise ValueError("a weighted rest share needs the per-control distances")
            rest_r = weighted_distances(control_sq, self.rest_metric)
        return coverage(r, self.radii, self.widths, self.rest_share, rest_r)

    def describe(self) -> dict[str, Any]:
        """JSON-ready: radii as numbers, "all" (+inf: covers everything) or "none" (-inf:
        covers nothing, the rest example); widths as numbers (1 where unused); the rest
        share fade as ``rest_share: [a, b]`` and ``rest_power: p``, its metric weights
        (when set) as ``rest_metric: [a_c]``."""

        def enc(v: float) -> float | str:
            return float(v) if np.isfinite(v) else ("all" if v > 0 else "none")

        out: dict[str, Any] = {
            "radii": [enc(v) for v in self.radii],
            "widths": [float(v) if np.isfinite(v) else 1.0 for v in self.widths],
        }
        if self.rest_share is not None:
            out["rest_share"] = [self.rest_share[0], self.rest_share[1]]
            out["rest_power"] = self.rest_share[2]
            if self.rest_metric is not None:
                out["rest_metric"] = [float(v) for v in self.rest_metric]
        return out

    @classmethod
    def from_block(cls, block: dict | None, controls: int | None = None) -> Falloff | None:
        """The falloff a metadata block describes (:meth:`describe`'s form); ``controls``
        (C) checks ``rest_metric``'s length. A bad ``rest_metric``: :class:`InputError`."""
        if not block:
            return None
        dec = {"all": np.inf, "none": -np.inf}
        radii = [dec[v] if isinstance(v, str) else float(v) for v in block["radii"]]
        share = block.get("rest_share")
        rest = (
            None
            if share is None
            else (float(share[0]), float(share[1]), float(block["rest_power"]))
        )
        metric = block.get("rest_metric")
        weights = None if metric is None or rest is None else check_rest_metric(metric, controls)
        return cls(np.asarray(radii), np.asarray(block["widths"], dtype=np.float64), rest, weights)


def check_rest_metric(value: object, controls: int | None = None) -> np.ndarray:
    """``drivers.falloff.rest_metric`` as (C,) weights a_c / max_c a_c, or
    :class:`InputError`: a list of finite numbers > 0, one per control when ``controls`` is
    given. Why > 0: a control of weight 0 lets an example that moves only it sit at rest in
    the metric, and the fade jumps from 1 at it to well below 1 beside it. Why divided by
    the largest: rho is homogeneous of degree 0 in the weights, so the fade is unchanged
    (psdbake writes max 1, divided by 1.0: the same bits), and a file's 1e308 cannot
    overflow the squared sums."""
    what = "drivers.falloff.rest_metric"
    if not isinstance(value, list | tuple) or not value:
        raise InputError(f"{what} must be a non-empty list of numbers, got {value!r:.80}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise InputError(f"{what} must hold numbers only, got {value!r:.80}")
    a = np.asarray(value, dtype=np.float64)
    if controls is not None and a.size != controls:
        raise InputError(f"{what} has {a.size} weights for {controls} controls")
    if not np.all(np.isfinite(a)) or not np.all(a > 0.0):
        raise InputError(f"{what} must be finite weights > 0, got {value!r:.80}")
    return a / a.max()


def weighted_distances(control_sq: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """r_a = sqrt(sum_c a_c d_c^2): (..., C) per-control squared distances -> (...)."""
    return np.sqrt(np.asarray(control_sq, dtype=np.float64) @ np.asarray(weights, dtype=float))


def rest_metric_for(
    method: str, kernel: str, correctives: np.ndarray, skin_weights: np.ndarray
) -> np.ndarray | None:
    """The rest metric's weights a bake of ``method`` with ``kernel`` measures the rest
    share in (:func:`rest_metric_weights`), or None: the RBF's own metric."""
    if not uses_rest_metric(method, kernel):
        return None
    return rest_metric_weights(correctives, skin_weights)


def uses_rest_metric(method: str, kernel: str) -> bool:
    """Whether a bake of ``method`` with ``kernel`` measures its rest share in the
    joint-weighted metric (:data:`REST_METRIC_FOR`): the one rule the bake, the bench and
    the tests share."""
    return (method, kernel) in REST_METRIC_FOR


def rest_metric_weights(
    correctives: np.ndarray, skin_weights: np.ndarray, floor: float | None = None
) -> np.ndarray:
    """a_c = max(m_c / max_c m_c, floor), m_c = sum_k sum_i |d_ik|^q w_ic: each control's
    share of the sculpted correctives (d (N, V, 3), model units; w (V, C) the skin weight
    of vertex i on control c's joint), q = REST_METRIC_POWER; see the module doc. A rig
    whose correctives touch no control's vertices gets all 1 (the plain metric)."""
    d = np.asarray(correctives, dtype=np.float64)
    size = np.sqrt(np.einsum("kij,kij->ki", d, d)) ** REST_METRIC_POWER  # (N, V)
    m = size.sum(axis=0) @ np.asarray(skin_weights, dtype=np.float64)  # (C,)
    top = float(m.max()) if m.size else 0.0
    if not top > 0.0:
        return np.ones(m.shape)
    return np.maximum(m / top, REST_METRIC_FLOOR if floor is None else floor)


def exclude_rest(
    radii: np.ndarray, widths: np.ndarray, rest_index: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """The rest example is a neighbour (it bounds the others' radii) but covers nothing.

    Its corrective is zero, so exactness there does not need f = 1; and its own radius,
    the distance to the nearest sculpted example, is often the largest of all (a walk
    cycle never passes through rest), so letting it cover would keep every pose between
    rest and the examples corrected: exactly the poses (standing, idling) where a
    corrective extrapolated from the gait does harm.
    """
    if rest_index is None:
        return radii, widths
    h, w = radii.copy(), np.where(np.isfinite(widths), widths, 1.0)
    h[..., rest_index] = -np.inf
    return h, w
