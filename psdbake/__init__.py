"""psdbake: bake pose space deformation into glTF morph targets and driver curves.

The public API for scripts and other tools (imported lazily, so ``import psdbake`` and
``psdbake --version`` stay fast)::

    import psdbake
    report = psdbake.bake_file("body.glb", "body.psd.yaml", "body_psd.glb")
    report.to_json()                      # what --report writes
    psdbake.check_file("body.glb", "body.psd.yaml")   # validate; writes nothing
    doc = psdbake.load("body.glb")         # the lossless glTF document
    psdbake.save(doc, "copy.glb")
    spec = psdbake.load_spec("body.psd.yaml")          # the typed spec models

Errors a user can cause are :class:`psdbake.errors.PsdbakeError` (``exit_code`` 2 for bad
input, 1 for a bake that missed its contract).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

#: public name -> the module that defines it
_API = {
    "bake_file": "psdbake.bake.pipeline",
    "check_file": "psdbake.bake.pipeline",
    "load": "psdbake.gltf.document",
    "save": "psdbake.gltf.document",
    "Document": "psdbake.gltf.document",
    "load_spec": "psdbake.bake.spec.loader",
    "Spec": "psdbake.bake.spec.model",
    "PsdbakeError": "psdbake.errors",
}


def __getattr__(name: str) -> Any:
    if name == "__version__":
        return _version()
    if name in _API:
        return getattr(import_module(_API[name]), name)
    raise AttributeError(f"module 'psdbake' has no attribute {name!r}")


def _version() -> str:
    # Looked up on first use: importlib.metadata is slow to import, and every ``psdbake``
    # command imports this package first.
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        # the METADATA file's "Version:" header, read without importlib.metadata's email
        # parser (~15 ms to import on every bake, for the generator string)
        dist = distribution("psdbake")
        # an .egg-info (a setuptools develop install, or one on sys.path first, as a source
        # tree's is under `python -m psdbake`) has PKG-INFO, not METADATA: the same headers
        text = dist.read_text("METADATA") or dist.read_text("PKG-INFO") or ""
    except PackageNotFoundError:  # running from a source tree that is not installed
        text = ""
    found = [line[8:].strip() for line in text.splitlines() if line.startswith("Version:")]
    value = found[0] if found else "0.0.0+unknown"
    globals()["__version__"] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API, "__version__"})


__all__ = ["__version__", *_API]
