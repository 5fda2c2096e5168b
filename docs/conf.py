"""Sphinx configuration of the bench's documentation site (`scripts/docs` builds it).

The reference pages (plans, metrics, commands, telemetry columns) are generated at build time
from the code's own declarations by the extension in `_ext/`, so they cannot drift from it.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE / "_ext"), str(HERE.parent)]  # the extension; the bench of this checkout

project = "EHA HIL bench"
author = "the EHA HIL bench's authors"
copyright = "the EHA HIL bench's authors, MIT licence"
extensions = ["myst_parser", "hil_reference"]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_ext", "_templates", "examples"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links, checked by the build
myst_enable_extensions = ["colon_fence"]
html_theme = "furo"
html_title = "EHA HIL bench"
html_show_sphinx = False  # the theme's footer links outside the repository otherwise
html_copy_source = False
html_show_sourcelink = False
nitpicky = True  # a reference that resolves to nothing is a warning, and scripts/docs makes warnings errors
templates_path = ["_templates"]  # page.html: the theme's footer without its links outside the site
html_static_path = ["_static"]
html_css_files = ["hil.css"]
