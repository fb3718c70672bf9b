"""The ``tandem`` command and its applications."""

from __future__ import annotations

from tandem.common.version import __version__

__all__ = ["__version__"]
