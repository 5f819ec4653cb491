"""The shared core: what both ``afmpipe`` and ``impact`` build on, cheap to import.

:mod:`~afmpipe.core.errors` (the data errors), :mod:`~afmpipe.core.units` (one pint registry),
:mod:`~afmpipe.core.constants`, :mod:`~afmpipe.core.materials`, :mod:`~afmpipe.core.store`
(DataTree I/O, atomic write, provenance, group paths), :mod:`~afmpipe.core.lock` (the store's writer
lock, portable), :mod:`~afmpipe.core.cluster` (Dask) and :mod:`~afmpipe.core.console` (exit codes, the
CLI runner, progress bars).

Importing this package imports none of its modules; ``impact`` may import this package and
nothing else of ``afmpipe`` (``tests/test_layering.py`` guards the rule).
"""

from __future__ import annotations

#: The version of both packages, defined here once: pyproject.toml reads it (``[tool.setuptools.dynamic]``,
#: without importing the package), the wheel's metadata carries it, and ``afmpipe --version``,
#: ``impact --version`` and the store's provenance print it. PEP 440; ``.devN`` until a release is cut
#: (CHANGELOG.md: the "Unreleased" section).
__version__ = "0.3.0.dev0"

__all__ = ["__version__"]
