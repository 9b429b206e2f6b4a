"""``psdbake preview``: one self-contained HTML page that plays a bake in three.js.

The page (templates and code in ``psdbake/app/assets``) holds everything it needs inline:
three.js (vendored, MIT; see ``assets/README.md``), the page's code, the bake's summary and
driver curves as JSON, and the glTF geometry as base64 GLB. A Content-Security-Policy
forbids every fetch except ``data:`` and ``blob:``, so the page opens from a file:// URL
with no network.

Geometry only: materials, textures, images and samplers are dropped from the embedded GLB
(the page draws its own materials: grey for LBS, the corrective colour map for the bake), so
external image files are never needed. The original (LBS only) mesh is ``--original IN.glb``
when given (the same mesh index, same vertex count), else the baked file again with
psdbake's targets held at weight 0.
"""

from __future__ import annotations

import base64
import copy
import html
import json
import re
from importlib import resources
from pathlib import Path

from psdbake import __version__
from psdbake.app.plot import load_report, report_clip
from psdbake.bake.curves.readback import BakeView, read_bake
from psdbake.errors import InputError
from psdbake.gltf.document import Document, load, to_glb_bytes

ASSETS = (
    "preview.html",
    "preview.css",
    "preview.js",
    "preview-live.js",
    "preview-ui.js",
    "three.preview.min.js",
    "psdbake-runtime.js",
)
_DROPPED = ("materials", "textures", "images", "samplers")
_SLOT = re.compile(r"\{\{([A-Z_]+)\}\}")


def _asset(name: str) -> str:
    return resources.files("psdbake.app").joinpath("assets", name).read_text(encoding="utf-8")


def geometry_glb(doc: Document) -> bytes:
    """``doc`` as GLB bytes without materials, textures, images or samplers (one buffer)."""
    gltf = copy.deepcopy(doc.json)
    for key in _DROPPED:
        gltf.pop(key, None)
    for mesh in gltf.get("meshes", []):
        for prim in mesh.get("primitives", []):
            prim.pop("material", None)
    for key in ("extensionsUsed", "extensionsRequired"):
        kept = [
            e for e in gltf.get(key, []) if not e.startswith(("KHR_materials_", "KHR_texture_"))
        ]
        if kept:
            gltf[key] = kept
        else:
            gltf.pop(key, None)
    return to_glb_bytes(Document(json=gltf, buffers=doc.buffers, path=None, repack=doc.repack))


def _summary_rows(view: BakeView, report: dict | None, file: Path) -> list[list[str]]:
    rows = [
        ["file", file.name],
        ["mesh", f"{view.mesh_name} (mesh {view.mesh_index})"],
        ["method", view.method.upper()],
        ["kernel", f"{view.kernel}, sigma {view.sigma:.4g}"],
        ["controls", ", ".join(view.controls)],
        ["examples", ", ".join(n for k, n in enumerate(view.examples) if k != view.rest_index)],
        ["rest example", "yes" if view.rest_index is not None else "no"],
        ["targets", f"{len(view.target_names)} (from index {view.first_target})"],
        ["generator", view.generator],
    ]
    if report is not None:
        totals = report.get("totals", {})
        rows.append(["tolerance", f"{report['tolerance']:.3g} model units"])
        if "max_bake_error" in totals:
            rows.append(["max bake error", f"{totals['max_bake_error']:.3g}"])
    return rows


def page_data(view: BakeView, file: Path, report: dict | None, original: Path | None) -> dict:
    """The JSON the page reads: summary rows, per-clip errors and the driver curves."""
    clips = []
    for name in view.clips():
        curves = view.curves_of(name)
        times = [float(t) for c in curves for t in (c.times[0], c.times[-1])]
        clips.append(
            {
                "name": name,
                "animation": curves[0].clip_index,
                "start": min(times),
                "end": max(times),
                "curves": [
                    {"times": c.times.tolist(), "values": c.values.tolist()} for c in curves
                ],
            }
        )
    errors = None
    if report is not None:
        tol = float(report["tolerance"])
        rows = []
        for entry in report.get("clips", []):
            full = report_clip(report, entry.get("name")) or entry
            rows.append(
                [
                    str(full["name"]),
                    f"{full['keys']}/{full['samples']}",
                    f"{full['max_error']:.3g}",
                    f"{100 * full['max_error'] / tol:.0f}%" if tol > 0 else "",
                ]
            )
        errors = {"tolerance": tol, "rows": rows}
    return {
        "title": f"psdbake preview: {file.name}",
        "file": file.name,
        "original": None if original is None else original.name,
        "mesh": view.mesh_index,
        "first": view.first_target,
        "targets": view.target_names,
        "summary": _summary_rows(view, report, file),
        "clipErrors": errors,
        "clips": clips,
    }


def runtime_script() -> str:
    """``assets/psdbake-runtime.js`` (a copy of runtime/js/index.js, an ES module) as a
    classic script defining ``window.psdbakeRuntime``: the page is one file with inline
    classic scripts (see ``assets/README.md``), so the ``export`` keywords go."""
    text = _asset("psdbake-runtime.js")
    text = re.sub(r"^export \{[^}]*\};\n", "", text, flags=re.MULTILINE)
    text = re.sub(r"^export (?=(?:const|function|class) )", "", text, flags=re.MULTILINE)
    names = "createDriver, parseBlock, selfTest, evaluate, findBlocks, SUPPORTED_VERSIONS"
    return (
        f"window.psdbakeRuntime = (() => {{\n'use strict';\n{text}\nreturn {{ {names} }};\n}})();\n"
    )


def _script_safe(text: str) -> str:
    """Text that cannot close its <script> element early."""
    return text.replace("</", "<\\/")


def render_page(data: dict, baked_glb: bytes, original_glb: bytes | None) -> str:
    """The HTML text (see the module docstring)."""
    slots = {
        "TITLE": html.escape(data["title"]),
        "GENERATOR": html.escape(f"psdbake {__version__}"),
        "STYLE": _asset("preview.css"),
        "DATA": _script_safe(json.dumps(data, separators=(",", ":"), allow_nan=False)),
        "GLB_BAKED": base64.b64encode(baked_glb).decode("ascii"),
        "GLB_ORIGINAL": base64.b64encode(original_glb).decode("ascii") if original_glb else "",
        "THREE": _script_safe(_asset("three.preview.min.js")),
        "APP": _script_safe(
            "\n".join(
                [
                    runtime_script(),
                    _asset("preview.js"),
                    _asset("preview-live.js"),
                    _asset("preview-ui.js"),
                ]
            )
        ),
    }
    # one pass over the template: inserted text is never scanned for slots again
    return _SLOT.sub(lambda m: slots[m.group(1)], _asset("preview.html"))


def _check_original(doc: Document, view: BakeView, baked: Document) -> None:
    from psdbake.rig.mesh import read_mesh

    meshes = doc.json.get("meshes", [])
    if view.mesh_index >= len(meshes):
        raise InputError(
            f"--original has {len(meshes)} meshes; the bake is mesh {view.mesh_index}",
            path=doc.path,
        )
    want = read_mesh(baked, view.mesh_index).vertex_count
    have = read_mesh(doc, view.mesh_index).vertex_count
    if have != want:
        raise InputError(
            f"--original mesh {view.mesh_index} has {have} vertices, the baked mesh "
            f"{view.mesh_name!r} has {want}: not the bake's input",
            path=doc.path,
        )


def write_preview(
    file: Path, out: Path, original: Path | None = None, report_path: Path | None = None
) -> Path:
    """Write the preview page of ``file`` (a baked glTF) to ``out`` (.html), atomically."""
    file, out = Path(file), Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InputError("preview output must end in .html", path=out)
    doc = load(file)
    view = read_bake(doc)
    original_doc = None if original is None else load(original)
    if original_doc is not None:
        _check_original(original_doc, view, doc)
    report = None if report_path is None else load_report(report_path)
    if report is not None and report.get("mesh") != view.mesh_name:
        raise InputError(
            f"the report is for mesh {report.get('mesh')!r}, the file's bake is mesh "
            f"{view.mesh_name!r}",
            path=report_path,
        )
    text = render_page(
        page_data(view, file, report, original),
        geometry_glb(doc),
        None if original_doc is None else geometry_glb(original_doc),
    )
    _write_text(out, text)
    return out


def _write_text(path: Path, text: str) -> None:
    if not path.parent.is_dir():
        raise InputError(f"output folder '{path.parent}' does not exist", path=path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror}", path=path) from None
    finally:
        tmp.unlink(missing_ok=True)
