"""psdbake.gltf: lossless glTF I/O (raw JSON + buffer bytes) and typed accessor access.

Modules: ``container`` (GLB chunks), ``uris`` (data:/relative URIs), ``packing`` (buffer merge
for save), ``document`` (Document, load, save), ``accessors`` (tables and decoding),
``encoding`` (add_accessor: dense or sparse), ``extensions`` (the extensionsRequired
rule), ``compression`` (Draco / meshopt decode on load, meshopt output), ``references``
(who refers to which accessor or bufferView; removal).
"""

from psdbake.gltf.accessors import (
    COMPONENT_DTYPES,
    TYPE_SIZES,
    buffer_view_bytes,
    read_accessor,
    remove_accessors,
)
from psdbake.gltf.document import WRITERS, Document, load, save, to_glb_bytes
from psdbake.gltf.encoding import add_accessor

__all__ = [
    "COMPONENT_DTYPES",
    "TYPE_SIZES",
    "WRITERS",
    "Document",
    "add_accessor",
    "buffer_view_bytes",
    "load",
    "read_accessor",
    "remove_accessors",
    "save",
    "to_glb_bytes",
]
