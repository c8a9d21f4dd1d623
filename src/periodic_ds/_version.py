"""The library version (one place, read by the package and by model files)."""

__version__ = "0.3.0"
