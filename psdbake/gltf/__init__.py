"""psdbake.gltf: lossless glTF I/O (raw JSON + buffer bytes) and typed accessor access.

Modules: ``container`` (GLB chunks), ``uris`` (data:/relative URIs), ``packing`` (buffer merge
for save), ``document`` (Document, load, save), ``accessors`` (decode/encode tables and
functions), ``references`` (who refers to which accessor/bufferView; removal).
"""

from psdbake.gltf.accessors import (
    COMPONENT_DTYPES,
    TYPE_SIZES,
    add_accessor,
    buffer_view_bytes,
    read_accessor,
    remove_accessors,
)
from psdbake.gltf.document import WRITERS, Document, load, save, to_glb_bytes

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
