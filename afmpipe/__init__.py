"""afmpipe: AFM pull-off forces against relative humidity, and the humidity law they follow.

The public API for notebooks. Steps take and return :class:`xarray.Dataset` objects; the store
(:mod:`afmpipe.store`) is read and written at the ends.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("afmpipe")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from .errors import AfmpipeError  # noqa: E402
from .humidity import fit_rh_law, fit_store  # noqa: E402
from .ingest import ingest_session, read_session  # noqa: E402
from .manifest import read_manifest  # noqa: E402
from .pipeline import run  # noqa: E402
from .pulloff import extract_pulloff  # noqa: E402
from .report import write_report  # noqa: E402
from .store import open_store, read_group, write_group, write_groups  # noqa: E402

__all__ = [
    "__version__",
    "AfmpipeError",
    "read_manifest",
    "open_store",
    "read_group",
    "write_group",
    "write_groups",
    "fit_rh_law",
    "fit_store",
    "write_report",
    "read_session",
    "ingest_session",
    "extract_pulloff",
    "run",
]
