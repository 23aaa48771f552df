"""Sphinx configuration of the reference documentation.

Build from the repository root, warnings as errors (what CI runs)::

    sphinx-build -W -b html -c docs . build/docs

The source directory is the repository root so that the pages in docs/, README.md, the
notebooks and benchmarks/README.md keep the relative links they have on GitHub; only the files of
``include_patterns`` are read. The notebooks are executed by the build and rendered
with their outputs (myst-nb). The API reference (docs/api/) is generated from the docstrings (autodoc and
autosummary, Google style through napoleon) into the ignored folder "generated" beside it.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import eelume  # noqa: E402

if TYPE_CHECKING:
    from sphinx.application import Sphinx

project = "eelume-tpic"
author = "the eelume-tpic developers"
copyright = "the eelume-tpic developers"
release = eelume.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_nb",
]

root_doc = "docs/index.md".removesuffix(".md")  # the document name of docs/index.md
include_patterns = [
    "README.md",
    "CHANGELOG.md",
    "docs/*.md",
    "docs/api/**",
    "docs/results/**/*.md",
    "docs/results/*.md",
    "notebooks/*.ipynb",
    "benchmarks/README.md",
]
exclude_patterns = ["build", ".venv", "**/.ipynb_checkpoints"]
# .rst first: autosummary writes its stubs (reStructuredText) with the first suffix
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
# docs/results/actuators_notes.md (written by the actuator study) starts at H2
suppress_warnings = ["myst.header"]

# MyST: GitHub-flavoured Markdown as the pages are written (tables, ``$`` left alone); headings
# get anchors so that ``page.md#section`` links resolve.
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3
# the notebooks are executed by the build (in a temporary directory: nothing is written beside
# them), so the pages show their outputs; an error in a cell fails the build
nb_execution_mode = "force"
nb_execution_in_temp = True
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True

autosummary_generate = True
autosummary_imported_members = False
# each object documented once, where it is defined (a package's __all__ re-exports it)
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
napoleon_google_docstring = True
napoleon_numpy_docstring = False

html_theme = "alabaster"
html_title = f"eelume-tpic {release}"


# The docstrings write formulas in plain text, where |s| is an absolute value, not
# reStructuredText's substitution: escape every bar outside ``literals``, grid-table rows and
# simple tables (whose columns are aligned).
_LITERAL = re.compile(r"(``.*?``)")
_TABLE_BORDER = re.compile(r"^\s*=+(\s+=+)+\s*$")


def _escape_bars(line: str) -> str:
    if line.lstrip().startswith(("|", "+")):
        return line
    parts = _LITERAL.split(line)
    return "".join(p if p.startswith("``") else p.replace("|", r"\|") for p in parts)


def _plain_formulas(
    app: Sphinx, what: str, name: str, obj: object, options: object, lines: list[str]
) -> None:
    out, last_column = [], None  # in a simple table: where its last column starts
    for k, line in enumerate(lines):
        if _TABLE_BORDER.match(line):
            closing = last_column is not None and (k + 1 == len(lines) or not lines[k + 1].strip())
            last_column = None if closing else line.rstrip().rindex(" ") + 1
            out.append(line)
        elif last_column is None:
            out.append(_escape_bars(line))
        else:  # only the last column may change width
            out.append(line[:last_column] + _escape_bars(line[last_column:]))
    lines[:] = out


def setup(app: Sphinx) -> None:
    """Sphinx's hook: the docstring filter above."""
    app.connect("autodoc-process-docstring", _plain_formulas)
