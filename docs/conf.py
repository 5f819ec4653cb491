"""Sphinx configuration of the afmpipe + impact documentation (``make docs``: warnings are errors).

The manifest reference, the store schema, the CLI reference and the tutorial's output are generated
from the code when the build starts (``_ext/afmdocs.py``); the Markdown pages (``impact_model.md``,
``impact_speed.md``, ``references.md``) are read as they are through myst-parser, so they stay
readable on GitHub and in the site alike.
"""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent))
sys.path.insert(0, str(DOCS / "_ext"))

from afmpipe.core import __version__  # noqa: E402

project = "afmpipe + impact"
author = "the afmpipe developers"
copyright = "the afmpipe developers, MIT licence"  # noqa: A001 -- Sphinx's name
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax copied into the site: equations render without a network
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "afmdocs",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "generated/*.rst"]  # the generated pages are included by their hosts
templates_path = []

# --- API reference: autosummary writes one page per public name, numpydoc renders the docstrings
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": False}
autodoc_typehints = "none"  # the numpydoc Parameters sections say it, with units
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# --- Markdown (the existing pages)
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# --- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"afmpipe + impact {version}"
html_theme_options = {
    "navigation_depth": 3,
    "show_toc_level": 2,
    "navbar_align": "left",
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_static_path = []
html_show_sourcelink = False
