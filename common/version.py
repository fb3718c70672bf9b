"""The software version, in the lowest layer so the chair's session log can record it.

This literal is its one home: pyproject.toml reads it (``[tool.setuptools.dynamic]``), so the
installed metadata cannot drift from it. It is a literal rather than
``importlib.metadata.version(...)`` because that import alone costs ~80 ms of ``tandem --help``.
"""

from __future__ import annotations

__version__ = "0.1.0"
