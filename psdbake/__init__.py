"""psdbake: bake pose space deformation into glTF morph targets and driver curves."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("psdbake")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
