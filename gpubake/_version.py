"""The package version, in a module of its own: the modules under ``gpubake`` read it
from here, so that the package's lazy names (``gpubake/__init__.py``) make no import
cycle."""

__version__ = "0.1.0"
