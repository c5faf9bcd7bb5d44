"""Wrinkle Studio: realistic facial wrinkles from sketchy drawings (Kim et al., CGF 2015)."""

__version__ = "0.1.0"
