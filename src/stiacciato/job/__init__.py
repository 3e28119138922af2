"""A job folder -> plain data (`Job`)."""

from .loader import load

__all__ = ["load"]
