"""The ``extensionsRequired`` rule: never read what is not there.

A glTF file lists in ``extensionsRequired`` the extensions a reader must understand to read
it correctly. psdbake reads geometry, skins and animations itself, so a required extension
is acceptable only when psdbake either decodes it (:mod:`psdbake.gltf.compression`) or it
cannot change what psdbake reads (materials, textures, lights: carried through untouched).
Any other required extension stops every command with exit 2, naming the extension and the
fix, before a single accessor is read: a Draco or meshopt file read as plain glTF gives an
all-zero mesh (accessors without bufferView read as the spec's zeros), the silent wrong read
this module exists to prevent. Extensions only in ``extensionsUsed`` are optional by the
spec (the file is valid without them) and pass through.
"""

from __future__ import annotations

from os import PathLike

from psdbake.errors import GltfError

DRACO = "KHR_draco_mesh_compression"
MESHOPT = "EXT_meshopt_compression"
QUANTIZATION = "KHR_mesh_quantization"

#: decoded on load by psdbake.gltf.compression (extension -> Python package that decodes it)
DECODED = {DRACO: "DracoPy", MESHOPT: "meshopt"}

#: required extensions psdbake reads through without decoding: accessor component types
#: (KHR_mesh_quantization: psdbake reads every component type) or data psdbake never reads
#: and writes back unchanged (materials, textures, lights, instancing transforms, metadata).
PASS_THROUGH = frozenset(
    {
        QUANTIZATION,
        "KHR_texture_transform",
        "KHR_texture_basisu",
        "EXT_texture_webp",
        "EXT_texture_avif",
        "KHR_materials_unlit",
        "KHR_materials_emissive_strength",
        "KHR_materials_clearcoat",
        "KHR_materials_sheen",
        "KHR_materials_transmission",
        "KHR_materials_volume",
        "KHR_materials_ior",
        "KHR_materials_specular",
        "KHR_materials_iridescence",
        "KHR_materials_anisotropy",
        "KHR_materials_dispersion",
        "KHR_materials_diffuse_transmission",
        "KHR_materials_pbrSpecularGlossiness",
        "KHR_materials_variants",
        "KHR_lights_punctual",
        "KHR_xmp_json_ld",
        "EXT_mesh_gpu_instancing",
    }
)


class UnsupportedExtensionError(GltfError):
    """The file requires an extension psdbake does not decode (exit 2).

    ``extensions``: the offending names, in file order. ``gltf``: the file's JSON, so that
    ``inspect`` can still describe the file's structure.
    """

    def __init__(
        self, message: str, *, extensions: list[str], gltf: dict, path: str | PathLike[str]
    ) -> None:
        super().__init__(message, path=path)
        self.extensions = extensions
        self.gltf = gltf


def required(gltf: dict) -> list[str]:
    """``extensionsRequired`` as a list of names (empty when absent or malformed)."""
    names = gltf.get("extensionsRequired", [])
    return [n for n in names if isinstance(n, str)] if isinstance(names, list) else []


def check_required(gltf: dict, path: str | PathLike[str], available: dict[str, bool]) -> None:
    """Raise :class:`UnsupportedExtensionError` for a required extension psdbake cannot read.

    ``available``: for each decoded extension, whether its decoder package imports.
    """
    unknown = [n for n in required(gltf) if n not in PASS_THROUGH and n not in DECODED]
    missing = [n for n in required(gltf) if n in DECODED and not available.get(n, False)]
    if unknown:
        names = ", ".join(unknown)
        fix = (
            "fix: write the file without it (re-export, or decode it with the tool that "
            f"wrote it), then run psdbake on that file; psdbake decodes {', '.join(DECODED)}"
        )
        raise UnsupportedExtensionError(
            f"requires extension {names}, which psdbake does not decode, so its geometry "
            f"cannot be read; {fix}",
            extensions=unknown,
            gltf=gltf,
            path=path,
        )
    if missing:
        packages = " ".join(DECODED[n] for n in missing)
        raise UnsupportedExtensionError(
            f"requires extension {', '.join(missing)}, whose decoder is not installed; "
            f"fix: pip install {packages}",
            extensions=missing,
            gltf=gltf,
            path=path,
        )


def describe(gltf: dict) -> str:
    """One line on a file whose geometry cannot be read: what it holds, from its JSON alone."""
    counts = ", ".join(
        f"{len(gltf.get(k, [])) if isinstance(gltf.get(k), list) else 0} {k}"
        for k in ("meshes", "skins", "animations", "nodes")
    )
    asset = gltf.get("asset", {}) if isinstance(gltf.get("asset"), dict) else {}
    generator = asset.get("generator")
    made = f", generator {generator!r}" if isinstance(generator, str) else ""
    return (
        f"glTF {asset.get('version', '?')}{made}: {counts}; extensionsRequired: "
        f"{', '.join(required(gltf)) or 'none'}; geometry not read"
    )
