"""Sphinx configuration of bcjax's docs site: `make docs` builds it into build/docs/.

Offline by design: no intersphinx, no remote images or fonts beyond what furo ships. The pages are
Markdown (myst-parser); the API reference is autodoc on the docstrings (Google style, napoleon).
"""

import inspect
import re
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the checkout's bcjax, installed or not

project = "bcjax"
author = "the bcjax developers"
try:
    release = metadata.version("bcjax")
except metadata.PackageNotFoundError:  # a checkout that was never installed
    release = "unknown"
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# MyST: ::: fences, definition lists, and anchors for headings down to ### (links like page.md#section).
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

# autodoc + napoleon: Google-style docstrings; signatures as written, type hints in the description.
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"

html_theme = "furo"
html_title = f"bcjax {release}"
html_static_path = []

# Docstrings are written for help() as much as for this site: they write a norm as |x| and a value's
# docstring may be its type's. Two small fixes at read time, so neither becomes reST markup:
_BARS = re.compile(r"(?<![\\|\w])\|(?=[^\s|])([^|`]*?[^\s|\\])\|(?![\w|])")


def _plain_text_docstrings(app, what, name, obj, options, lines):
    """|x| (a norm) is literal text, not a substitution; a value's type docstring is not its own."""
    if what in ("data", "attribute") and lines:
        inherited = {
            inspect.cleandoc(d).strip()
            for d in (getattr(obj, "__doc__", None), type(obj).__doc__)
            if isinstance(d, str)
        }
        if "\n".join(lines).strip() in inherited:
            lines.clear()
            return
    for i, line in enumerate(lines):
        parts = line.split("``")  # leave inline literals (odd parts) as written
        parts[::2] = [_BARS.sub(r"\\|\1\\|", p) for p in parts[::2]]
        lines[i] = "``".join(parts)


def setup(app):
    app.connect("autodoc-process-docstring", _plain_text_docstrings, priority=100)  # before napoleon (500)
