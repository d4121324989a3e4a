"""The library version, in one place (read by the CLIs and the exported files)."""

__version__ = "0.1.0"
