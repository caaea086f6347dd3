"""The installed distribution's version, for the root package and for every report that records it."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("jaxavoid")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
