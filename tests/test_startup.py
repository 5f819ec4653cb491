"""Start-up: ``afmpipe --help`` and ``impact --help`` import none of the heavy libraries.

Importing numba costs 0.3-0.5 s, scipy and xarray (with pandas) a few tenths more: a user asking for
help waits for none of them. The check is on ``sys.modules`` in a fresh interpreter, not on a time
(the machine's load would make a timed test flaky); ``afmpipe bench pulloff --help`` is checked too,
because the compiled pull-off kernels are reached from the benchmark's module.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Libraries a ``--help`` must not import.
HEAVY = ("numba", "scipy", "xarray", "pandas", "matplotlib", "netCDF4", "afmformats", "llvmlite")

_PROBE = """
import json, sys
sys.argv = {argv!r}
from {package}.cli import main
try:
    main()
except SystemExit:
    pass
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)), file=sys.stderr)
"""


def _heavy_imports(package: str, args: list[str]) -> list[str]:
    """The heavy libraries imported by ``package``'s command line run with ``args`` (fresh process)."""
    code = _PROBE.format(argv=[package, *args], package=package, heavy=HEAVY)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "usage:" in proc.stdout, proc.stdout + proc.stderr  # the help was printed
    return json.loads(proc.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize(("package", "args"), [
    ("afmpipe", ["--help"]),
    ("afmpipe", ["bench", "--help"]),
    ("afmpipe", ["bench", "pulloff", "--help"]),
    ("impact", ["--help"]),
])
def test_help_imports_no_heavy_library(package, args):
    assert _heavy_imports(package, args) == []


def test_probe_sees_an_import():
    """The probe itself can fail: a command that imports numpy is seen to."""
    code = _PROBE.format(argv=["afmpipe", "--help"], package="afmpipe", heavy=("numpy", "argparse"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "argparse" in json.loads(proc.stderr.strip().splitlines()[-1])
