"""psdbake: bake pose space deformation into glTF morph targets and driver curves."""

__all__ = ["__version__"]


def __getattr__(name: str) -> str:
    # The version is looked up on first use: importlib.metadata is slow to import, and
    # every ``psdbake`` command imports this package first.
    if name != "__version__":
        raise AttributeError(f"module 'psdbake' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("psdbake")
    except PackageNotFoundError:  # running from a source tree that is not installed
        value = "0.0.0+unknown"
    globals()["__version__"] = value
    return value
