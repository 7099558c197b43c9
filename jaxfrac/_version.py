"""The package's version (one place: jaxfrac/__init__.py, io and checkpoints read it here)."""

__version__ = "0.1.0"
