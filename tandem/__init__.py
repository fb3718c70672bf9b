"""Tandem: learned shared control for powered wheelchairs.

Installed, every part is a subpackage of ``tandem`` (``tandem.common``, ``tandem.map_tools``,
``tandem.chair_runtime``, ``tandem.analysis``, ``tandem.webui``, ``tandem.console``), so the
distribution puts nothing under a generic top-level name such as ``console`` or ``webui``
(names other packages on the index use: installing one of them beside Tandem overwrote
``console/cli.py``). The wheel maps the repository's top-level folders into this package with
setuptools' ``package-dir``. In a source checkout the folders stay where they are, and this
package also looks for its subpackages one level up, so ``import tandem.console`` works from the
checkout without installing it.
"""

from __future__ import annotations

from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parent.parent
if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "chair_runtime" / "__init__.py").is_file():
    __path__.append(str(_CHECKOUT))  # noqa: F821 — a package's own search path
