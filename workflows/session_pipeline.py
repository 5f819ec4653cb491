"""The end-to-end pipeline of one lab session, as one command.

    .venv/bin/python workflows/session_pipeline.py [SESSION] [--store PATH] [--report DIR]

Runs every quasi-static step (ingest, alignment, pull-off, humidity law, report) on SESSION
(default: the committed demo session) into the study store, then prints the headline numbers and
the report's path. The same as ``afmpipe run``; kept here so that the workflows folder holds every
pipeline of the project, each runnable by itself.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from afmpipe.cli import main as afmpipe_main

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", default=str(REPO / "raw_data" / "demo_session"))
    parser.add_argument("--store", default=str(REPO / "processed" / "store.nc"))
    parser.add_argument("--report", default=str(REPO / "processed" / "report"))
    parser.add_argument("--scheduler", help='Dask: "local:N" or a scheduler address')
    args = parser.parse_args(argv)
    cmd = ["run", args.session, "--store", args.store, "--report", args.report]
    if args.scheduler:
        cmd += ["--scheduler", args.scheduler]
    return afmpipe_main(cmd)


if __name__ == "__main__":
    sys.exit(main())
