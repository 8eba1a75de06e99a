"""Sphinx configuration of the hilbench docs (``make docs``).

Sphinx, as python-can and cantools use: the CLI reference is generated from the parsers
(sphinx-argparse), the settings and the DBC reference from the code (``_ext/hilbench_docs``),
the API from docstrings (autodoc, napoleon); pages are MyST Markdown.
"""

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent))
sys.path.insert(0, str(DOCS / "_ext"))

from hilbench import __version__  # noqa: E402

project = "hilbench"
author = "the hilbench authors"
copyright = "the hilbench authors, MIT licence"
release = version = __version__

extensions = [
    "myst_parser",
    "sphinxarg.ext",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "hilbench_docs",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "generated/*.md"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3
html_theme = "furo"
# Option names stay as typed: no "--" turned into a dash, no curly quotes in help texts.
smartquotes = False
html_title = f"hilbench {release}"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "undoc-members": False}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# Internal links only: a broken reference or a missing page is an error under -W.
nitpick_ignore_regex = [(r"py:.*", r".*")]
