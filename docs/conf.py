"""Sphinx configuration for the jaxwave documentation (MyST Markdown, furo)."""

import re

import jaxwave

project = "jaxwave"
author = "jaxwave developers"
release = jaxwave.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown"}
# results/claims.md is included by study.md; the sensitivity tables are data
exclude_patterns = ["_build", "**/*.csv", "results/*.md", "results/sensitivity/*.md"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = "jaxwave"

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True   # dataclass fields: one description each, from the Attributes section

_BARS = re.compile(r"(?<![|\\\w])\|(?=\S)([^|`]*?\S)\|(?![|\w])")


def _escape_absolute_values(app, what, name, obj, options, lines):
    """Docstrings write |x| for an absolute value, which reST reads as a substitution."""
    lines[:] = [_BARS.sub(r"\\|\1\\|", line) for line in lines]


def setup(app):
    app.connect("autodoc-process-docstring", _escape_absolute_values)
