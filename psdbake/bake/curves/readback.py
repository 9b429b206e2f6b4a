"""Reading a bake back: psdbake's targets and their driver curves, from the file alone.

What ``inspect --curves``, ``plot`` and ``preview`` show. The metadata block
(``mesh.extras.psdbake``, :mod:`psdbake.bake.write.metadata`) says which targets psdbake appended
(``targets.first`` .. ``first + count - 1``) and which weights channels it created or widened
(``channels``: animation and node). A driver curve is one column of such a channel: the
weight of one psdbake target over one clip, for one instancing node, as the channel stores
it (keys in seconds, weights unitless; psdbake writes LINEAR, a widened CUBICSPLINE channel
keeps its interpolation, so :meth:`DriverCurve.sample` goes through the glTF sampler math of
:func:`psdbake.rig.clips.sample_channel`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from psdbake.bake.write.document import META_KEY
from psdbake.bake.write.refs import StaleReference, channel_refs, target_names, version_of
from psdbake.errors import InputError
from psdbake.gltf.document import Document
from psdbake.names import plural
from psdbake.rig.clips import Channel, Clip, read_clips, sample_channel


@dataclass(frozen=True)
class DriverCurve:
    """The weight of psdbake target ``target`` (mesh target index ``target_index``) over
    clip ``clip``, on node ``node``: keys ``times`` (K,) seconds, ``values`` (K,)."""

    target: str
    target_index: int
    clip: str
    clip_index: int
    node: int
    node_name: str
    channel: Channel
    start: float
    duration: float

    @property
    def times(self) -> np.ndarray:
        return self.channel.input

    @property
    def values(self) -> np.ndarray:
        return self.channel.values()[:, self.target_index]

    @property
    def keys(self) -> int:
        return int(self.times.size)

    @property
    def interpolation(self) -> str:
        return self.channel.interpolation

    def peak(self) -> tuple[float, float]:
        """(time, weight) of the largest key (the first one on ties)."""
        k = int(np.argmax(self.values))
        return float(self.times[k]), float(self.values[k])

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Weights (M,) at ``times`` (M,) seconds, per the channel's interpolation."""
        return sample_channel(self.channel, times)[:, self.target_index]


@dataclass(frozen=True)
class BakeView:
    """One baked mesh: the headline of its metadata block and every driver curve."""

    mesh_index: int
    mesh_name: str
    method: str
    generator: str
    kernel: str
    sigma: float
    controls: list[str]
    examples: list[str]  # every example of the pose space, the rest pose included
    rest_index: int | None  # the rest example's index in ``examples`` (None: no rest)
    target_names: list[str]
    first_target: int
    curves: list[DriverCurve]

    def describe(self) -> str:
        """One line: method, examples, kernel and sigma."""
        sculpted = len(self.examples) - (self.rest_index is not None)
        rest = " + rest" if self.rest_index is not None else ""
        return (
            f"{self.method.upper()}, {plural(sculpted, 'example')}{rest}, kernel {self.kernel}, "
            f"sigma {self.sigma:.3g}"
        )

    def clips(self) -> list[str]:
        """Clip names with driver curves, in file order."""
        return list(dict.fromkeys(c.clip for c in self.curves))

    def curves_of(self, clip: str, node: int | None = None) -> list[DriverCurve]:
        """The curves of ``clip`` on ``node`` (default: the first node the clip drives)."""
        mine = [c for c in self.curves if c.clip == clip]
        if node is None and mine:
            node = mine[0].node
        return [c for c in mine if c.node == node]


def _weights_channel(clip: Clip, node: int) -> Channel | None:
    for channel in clip.channels:
        if channel.path == "weights" and channel.node == node:
            return channel
    return None


def _mesh_name(doc: Document, index: int) -> str:
    name = doc.json["meshes"][index].get("name")
    return name if isinstance(name, str) and name else f"mesh_{index}"


def _view(doc: Document, index: int, block: dict, clips: list[Clip]) -> BakeView:
    nodes = doc.json.get("nodes", [])
    names = target_names(block)
    first = _first_target(doc, index, block, names)
    curves: list[DriverCurve] = []
    try:
        refs = channel_refs(doc.json, block, index)
    except StaleReference as exc:
        raise InputError(
            f"mesh {_mesh_name(doc, index)!r}: psdbake metadata names a weights channel the "
            f"file does not have: {exc}",
            path=doc.path,
        ) from None
    for animation, node, _ in refs:
        clip = clips[animation]
        channel = _weights_channel(clip, node)
        if channel is None or channel.width < first + len(names):
            raise InputError(
                f"mesh {_mesh_name(doc, index)!r}: psdbake metadata lists a weights channel "
                f"of clip {clip.name!r} on node {node} that the file does not have",
                path=doc.path,
            )
        node_name = nodes[node].get("name") or f"node_{node}"
        for m, name in enumerate(names):
            curves.append(
                DriverCurve(
                    name, first + m, clip.name, clip.index, node, str(node_name), channel,
                    clip.start, clip.duration,
                )
            )  # fmt: skip
    drivers = block["drivers"]
    rest = drivers.get("rest_index")
    return BakeView(
        mesh_index=index,
        mesh_name=_mesh_name(doc, index),
        method=str(block["method"]),
        generator=str(block.get("generator", "")),
        kernel=str(drivers["kernel"]),
        sigma=float(drivers["sigma"]),
        controls=[str(c["name"]) for c in drivers["controls"]],
        examples=[str(n) for n in drivers["examples"]],
        rest_index=None if rest is None or int(rest) < 0 else int(rest),
        target_names=names,
        first_target=first,
        curves=curves,
    )


def _first_target(doc: Document, index: int, block: dict, names: list[str]) -> int:
    """Where psdbake's targets start: found by name in ``targetNames`` (format 2; they are
    contiguous, in order), the recorded ``first`` only a hint (format 1: as recorded)."""
    first = int(block["targets"]["first"])
    if version_of(block) < 2:
        return first
    current = doc.json["meshes"][index].get("extras", {}).get("targetNames")
    if not isinstance(current, list) or not names:
        raise InputError(
            f"mesh {_mesh_name(doc, index)!r}: extras.targetNames is gone, so psdbake's "
            f"targets {names} cannot be found",
            path=doc.path,
        )
    if current[first : first + len(names)] == names:
        return first
    starts = [
        i for i in range(len(current) - len(names) + 1) if current[i : i + len(names)] == names
    ]
    if len(starts) != 1:
        raise InputError(
            f"mesh {_mesh_name(doc, index)!r}: psdbake's targets {names} are "
            f"{'not' if not starts else 'more than once'} in extras.targetNames in order",
            path=doc.path,
        )
    return starts[0]


def read_bakes(doc: Document) -> list[BakeView]:
    """Every mesh of ``doc`` that carries a psdbake block, with its driver curves.

    A block that is not psdbake's (missing members) raises :class:`InputError`."""
    clips: list[Clip] | None = None
    views = []
    for index, mesh in enumerate(doc.json.get("meshes", [])):
        extras = mesh.get("extras")
        block = extras.get(META_KEY) if isinstance(extras, dict) else None
        if not isinstance(block, dict):
            continue
        clips = read_clips(doc) if clips is None else clips
        try:
            views.append(_view(doc, index, block, clips))
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise InputError(
                f"mesh {_mesh_name(doc, index)!r}: mesh.extras.{META_KEY} is not a psdbake "
                f"metadata block ({type(error).__name__}: {error})",
                path=doc.path,
            ) from None
    return views


def read_bake(doc: Document) -> BakeView:
    """The one baked mesh of ``doc`` (the first, when several are baked)."""
    views = read_bakes(doc)
    if not views:
        raise InputError(
            f"no psdbake bake in this file (no mesh has extras.{META_KEY}); "
            "bake it first with psdbake bake",
            path=doc.path,
        )
    return views[0]


def curve_rows(doc: Document) -> list[dict[str, Any]]:
    """``inspect --curves``: one row per psdbake target, clip and instancing node.

    Keys: mesh, target, clip, node (names), keys (count), min, max (weights over the keys;
    exact for LINEAR), peak_time (seconds of the first largest key), interpolation."""
    rows = []
    for view in read_bakes(doc):
        for c in view.curves:
            peak_time, _ = c.peak()
            rows.append(
                {
                    "mesh": view.mesh_name,
                    "target": c.target,
                    "clip": c.clip,
                    "node": c.node_name,
                    "keys": c.keys,
                    "min": float(c.values.min()),
                    "max": float(c.values.max()),
                    "peak_time": peak_time,
                    "interpolation": c.interpolation,
                }
            )
    return rows
