"""Example third-party mvfm head ``edges``: depth discontinuities (see README.md)."""

__version__ = "0.1.0"
