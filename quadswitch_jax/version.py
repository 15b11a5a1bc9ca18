"""The package's version, in a module that imports nothing (the root and the layers read it from here)."""

__version__ = "0.1.0"
