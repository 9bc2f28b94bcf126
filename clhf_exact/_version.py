"""The package's version, from one source: ``pyproject.toml``, read from the installed distribution's metadata.

A module of its own, below every other, so that the modules that record the version (saved files, provenance, the
CLI) need not import the package root.
"""

from importlib import metadata

try:
    __version__ = metadata.version("clhf-exact")
except metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
