"""``psdbake inspect`` as rich tables: overview, meshes, primitives, morph targets, psdbake
bakes, skins (joint trees) and animations, drawn from a :class:`~psdbake.app.inspect.Summary`
(the JSON view is the summary itself)."""

from __future__ import annotations

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text
from rich.tree import Tree

from psdbake.app.inspect import JointSummary, MeshSummary, Summary
from psdbake.rig.bones import ClipMotion, JointFrame, describe


def render(summary: Summary, max_skins: int = 8, max_channels: int = 40) -> RenderableType:
    """The human view: overview, meshes, morph targets, skins (joint trees), animations.

    Only the first ``max_skins`` joint trees and ``max_channels`` channels per animation are
    drawn (the JSON has them all)."""
    parts: list[RenderableType] = [_overview(summary)]
    if summary.meshes:
        parts += [_meshes(summary.meshes), _primitives(summary.meshes)]
        morphed = [m for m in summary.meshes if m.morph_targets]
        if morphed:
            parts.append(_morph_targets(morphed))
        baked = [m for m in summary.meshes if m.psdbake]
        if baked:
            parts.append(_bakes(baked))
    parts += _skins(summary, max_skins)
    if summary.animations:
        parts += _animations(summary, max_channels)
    return Group(*parts)


def _seconds(t: float) -> str:
    return f"{t:.3f} s"


def _short(items: list, noun: str, limit: int = 2) -> str:
    return ", ".join(str(x) for x in items) if len(items) <= limit else f"{len(items)} {noun}"


#: joints drawn per skin tree: a terminal draws a 100k-line tree in minutes (rich: 107 s
#: of inspect's 120 s on a 100k-joint skin) and nobody reads it; --json has every joint
MAX_TREE_JOINTS = 200


def _tree(parent: Tree, joints: list[JointSummary], budget: list[int]) -> None:
    """The joints depth first, until ``budget[0]`` joints are drawn (no deeper recursion
    than that: a 100k chain stops at the budget too)."""
    for joint in joints:
        if budget[0] <= 0:
            return
        budget[0] -= 1
        frame = JointFrame(joint.node, joint.rest_rotation, joint.rest_euler_deg, joint.bone_axis)
        label = Text(joint.name)
        label.append(f"  {describe(frame)}", style="dim")
        label.append(f"\n  at bind {_position(joint.world_position)}", style="dim")
        for m in joint.motion:
            label.append(f"\n  {_motion(m)}", style="cyan")
        _tree(parent.add(label), joint.children, budget)


def _position(xyz: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in xyz) + ")"


def _motion(m: dict) -> str:
    """``bends about local (0.936, 0.013, 0.352), 7°-160° in walk`` (rig.bones.ClipMotion)."""
    return ClipMotion(m["clip"], m["axis"], m["low_deg"], m["high_deg"], m["hinge"]).describe()


def _overview(summary: Summary) -> Table:
    overview = Table(title="OVERVIEW", title_justify="left", show_header=False, box=None)
    overview.add_column(style="bold")
    overview.add_column()
    overview.add_row("file", summary.file)
    overview.add_row("format", summary.format)
    for key in ("version", "generator", "copyright"):
        if summary.asset.get(key):
            overview.add_row(key, str(summary.asset[key]))
    overview.add_row("contents", ", ".join(f"{k} {n}" for k, n in summary.counts.items() if n))
    if summary.extensions_used:
        overview.add_row("extensions", ", ".join(summary.extensions_used))
    return overview


def _meshes(meshes: list[MeshSummary]) -> Table:
    table = Table(title="MESHES", title_justify="left")
    for col in ("#", "name", "prims", "vertices", "triangles", "targets", "skin", "nodes"):
        right = col in ("#", "prims", "vertices", "triangles", "targets")
        table.add_column(col, justify="right" if right else "left")
    for m in meshes:
        table.add_row(
            str(m.index),
            m.name,
            str(len(m.primitives)),
            f"{m.vertices:,}",
            f"{m.triangles:,}",
            str(len(m.morph_targets)),
            _skins_cell(m.skins),
            _short(m.nodes, "nodes"),
        )
    return table


def _skins_cell(skins: list[int]) -> str:
    """``skin 0`` (a bare ``0`` under "skins" read like "no skins"), or ``unskinned``."""
    if not skins:
        return "unskinned"
    return ", ".join(f"skin {s}" for s in skins) if len(skins) <= 2 else f"{len(skins)} skins"


def _primitives(meshes: list[MeshSummary]) -> Table:
    prims = Table(title="PRIMITIVES", title_justify="left")
    for col in ("mesh", "#", "mode", "vertices", "material", "attributes"):
        prims.add_column(
            col,
            justify="right" if col in ("#", "vertices") else "left",
            ratio=3 if col == "attributes" else None,
        )
    for m in meshes:
        for p in m.primitives:
            prims.add_row(
                m.name,
                str(p.index),
                p.mode,
                f"{p.vertices:,}",
                p.material or "",
                ", ".join(p.attributes),
            )
    return prims


def _morph_targets(morphed: list[MeshSummary]) -> Table:
    targets = Table(title="MORPH TARGETS", title_justify="left")
    for col in ("mesh", "#", "name", "default", "attributes"):
        targets.add_column(col, justify="right" if col in ("#", "default") else "left")
    for m in morphed:
        for t in m.morph_targets:
            attrs = sorted(
                {
                    a
                    for p in m.primitives
                    for a in (
                        p.target_attributes[t.index] if t.index < len(p.target_attributes) else []
                    )
                }
            )
            targets.add_row(m.name, str(t.index), t.name, f"{t.default_weight:g}", ", ".join(attrs))
    return targets


def _bakes(baked: list[MeshSummary]) -> Table:
    bakes = Table(title="PSDBAKE", title_justify="left")
    for col in ("mesh", "method", "targets", "controls", "examples", "kernel", "sigma", "channels"):
        bakes.add_column(col)
    for m in baked:
        b = m.psdbake
        assert b is not None  # ``baked`` holds the meshes with a psdbake block
        bakes.add_row(
            m.name,
            b["method"] + (f" ({b['wpsd_encoding']})" if b["wpsd_encoding"] else ""),
            f"{b['first_target']}..{b['first_target'] + b['targets'] - 1}",
            _short(b["controls"], "controls", 4),
            _short(b["examples"], "examples", 4),
            b["kernel"],
            f"{b['sigma']:.3g}",
            str(b["channels"]),
        )
    return bakes


def _skins(summary: Summary, max_skins: int) -> list[RenderableType]:
    parts: list[RenderableType] = []
    for s in summary.skins[:max_skins]:
        ibm = "" if s.inverse_bind_matrices else ", no inverseBindMatrices"
        tree = Tree(Text(f"SKIN {s.index} {s.name!r}: {s.joint_count} joints{ibm}", style="bold"))
        budget = [MAX_TREE_JOINTS]
        _tree(tree, s.joints, budget)
        if budget[0] <= 0 and s.joint_count > MAX_TREE_JOINTS:
            more = s.joint_count - MAX_TREE_JOINTS
            tree.add(Text(f"... {more:,} more joints (--json lists every one)", style="dim"))
        parts.append(tree)
    if len(summary.skins) > max_skins:
        hidden = len(summary.skins) - max_skins
        parts.append(Text(f"... {hidden} more skins (--json lists every joint tree)", style="dim"))
    return parts


def _animations(summary: Summary, max_channels: int) -> list[RenderableType]:
    table = Table(title="ANIMATIONS", title_justify="left")
    for col in ("#", "name", "channels", "keyframes", "duration", "interpolation"):
        table.add_column(col, justify="right" if col not in ("name", "interpolation") else "left")
    for a in summary.animations:
        table.add_row(
            str(a.index),
            a.name,
            str(len(a.channels)),
            str(a.keyframes),
            _seconds(a.duration),
            ", ".join(a.interpolations),
        )
    parts: list[RenderableType] = [table]
    for a in summary.animations:
        channels = Table(title=f"ANIMATION {a.index} {a.name!r}", title_justify="left")
        for col in ("node", "path", "interpolation", "keys", "start", "end"):
            channels.add_column(col, justify="right" if col in ("keys", "start", "end") else "left")
        for c in a.channels[:max_channels]:
            channels.add_row(
                c.node,
                c.path,
                c.interpolation,
                str(c.keyframes),
                _seconds(c.start),
                _seconds(c.end),
            )
        if len(a.channels) > max_channels:
            channels.add_row(
                f"... {len(a.channels) - max_channels} more", "", "", "", "", "", style="dim"
            )
        parts.append(channels)
    return parts
