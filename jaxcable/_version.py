"""The installed package version (base layer: importable from every module)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("jaxcable")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"
