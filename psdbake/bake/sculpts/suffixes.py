"""The sculpt and posed-mesh file formats by suffix: what each is, which way it goes.

No numpy here: ``psdbake --help`` builds ``pose -o``'s help from :func:`writable_suffixes`
at startup. The readers and writers are :data:`psdbake.bake.sculpts.formats.FORMATS`, built from
this table.
"""

from __future__ import annotations

#: lower-cased suffix -> (description, readable, writable), in the order messages list them
SUFFIXES: dict[str, tuple[str, bool, bool]] = {
    ".obj": ("Wavefront OBJ", True, True),
    ".npy": ("NumPy float array (V, 3)", True, True),
    ".glb": ("binary glTF", True, True),
    ".gltf": ("glTF (read only)", True, False),
}


def readable_suffixes() -> list[str]:
    """Extensions ``read_positions`` accepts."""
    return [s for s, (_, reads, _) in SUFFIXES.items() if reads]


def writable_suffixes() -> list[str]:
    """Extensions ``write_posed`` accepts."""
    return [s for s, (_, _, writes) in SUFFIXES.items() if writes]
