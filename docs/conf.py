"""Sphinx configuration of the clhf_exact documentation.

Build: ``sphinx-build -W --keep-going -b html docs docs/_build/html`` (warnings are errors).

Three steps of this file do work beyond settings:

- the notebooks live in ``notebooks/`` (the test suite executes them there); they are copied into
  ``docs/notebooks/`` (generated, git-ignored) before the build so the toctree of ``notebooks.md`` can include them;
- :func:`escape_bars` keeps docstrings' ``|x|`` (absolute values, set sizes |𝒯|) from being read as RST substitutions;
- :func:`check_api_coverage` fails the build (a warning, an error under ``-W``) when a public module of the package is
  on no page of ``docs/api/``, or is on two.
"""

from __future__ import annotations

import filecmp
import importlib
import pkgutil
import re
import shutil
import sys
from importlib import metadata
from pathlib import Path
from types import ModuleType

from docutils import nodes
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

DOCS = Path(__file__).resolve().parent
REPOSITORY = DOCS.parent
LOGGER = logging.getLogger("clhf_exact.docs")

project = "clhf_exact"
author = "The clhf_exact authors"
release = metadata.version("clhf-exact")
version = release
copyright = "the clhf_exact authors (MIT licence)"

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax", "sphinx.ext.viewcode", "myst_nb"]
# The notebooks are stored without outputs and executed by the test suite (tests/test_notebooks.py); the site
# renders them as stored.
nb_execution_mode = "off"
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
# jupyter_execute: where myst-nb writes notebooks beside the output folder (inside docs/ for `-b html docs docs/_x`).
exclude_patterns = ["_build", "jupyter_execute", "**.ipynb_checkpoints"]

autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
# The argument aliases render by name (and link to their definition) instead of as the unions they stand for.
autodoc_type_aliases = {
    "PolicyLike": "clhf_exact.engine.aliases.PolicyLike",
    "CostsLike": "clhf_exact.costs.CostsLike",
    "ThresholdsLike": "clhf_exact.costs.ThresholdsLike",
    "MemoryBudget": "clhf_exact.budget.MemoryBudget",
}
# Gymnasium's and torch's docstrings are not ours (and not valid RST everywhere): an undocumented override shows none.
autodoc_inherit_docstrings = False
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# "Attributes:" sections become :ivar: fields of the class, not a second description of each dataclass field.
napoleon_use_ivar = True
# Docstrings name shapes and arrays in prose; unresolved cross-references are not errors.
nitpicky = False
suppress_warnings = ["myst.header"]

html_theme = "sphinx_rtd_theme"
html_title = f"clhf_exact {release}"
html_show_sourcelink = False


# --- The notebooks: copied from notebooks/ (their home, where the tests run them) into the source tree. ---------

NOTEBOOK_SOURCE = REPOSITORY / "notebooks"
NOTEBOOK_COPY = DOCS / "notebooks"


def copy_notebooks() -> None:
    """Mirror ``notebooks/*.ipynb`` into ``docs/notebooks/``; an unchanged notebook keeps its copy (and its mtime, so
    an incremental build does not re-read it), a removed one loses it."""
    NOTEBOOK_COPY.mkdir(exist_ok=True)
    sources = {path.name: path for path in NOTEBOOK_SOURCE.glob("*.ipynb")}
    for stale in NOTEBOOK_COPY.glob("*.ipynb"):
        if stale.name not in sources:
            stale.unlink()
    for name, path in sources.items():
        target = NOTEBOOK_COPY / name
        if not target.exists() or not filecmp.cmp(path, target, shallow=False):
            shutil.copy2(path, target)


copy_notebooks()


# --- |x| in docstrings: absolute values and set sizes, never RST substitutions. ----------------------------------

#: Inline literals and interpreted text (roles such as :math:`|x|`): their content is not RST-parsed, so not escaped.
_BACKTICKED = re.compile(r"(``.+?``|`[^`]*`)")


def _escape_line(line: str) -> str:
    parts = _BACKTICKED.split(line)
    for index in range(0, len(parts), 2):
        parts[index] = parts[index].replace("|", r"\|")
        # RST ends inline markup only before a space or punctuation: ``dual``(η) needs an escaped empty space.
        first = parts[index][:1]
        if index and first and (first.isalnum() or first in "([{"):
            parts[index] = "\\ " + parts[index]
    return "".join(parts)


def escape_bars(app, what, name, obj, options, lines: list[str]) -> None:
    """Escape ``|`` in a docstring outside inline literals, literal blocks, doctests and RST grid tables.

    Our docstrings use ``|x|`` for absolute values and set sizes and never use substitutions; unescaped, docutils
    reads ``|S×A×S|`` as an undefined substitution (and a line starting with ``|`` as a line block). Inline markup
    directly followed by a letter or an opening bracket (a literal ``dual`` then ``(η, P)`` with no space) gets the
    escaped space RST needs there.
    """
    literal_indent: int | None = None  # inside a literal block: the indentation of the line that opened it
    opens_literal, previous_indent = False, 0
    in_table = in_doctest = False
    for index, line in enumerate(lines):
        stripped = line.strip()
        indent = len(line) - len(line.lstrip())
        if literal_indent is not None:
            if not stripped or indent > literal_indent:
                continue
            literal_indent = None
        if opens_literal and stripped:
            opens_literal = False
            if indent > previous_indent:
                literal_indent = previous_indent
                continue
        if not stripped:
            in_table = in_doctest = False
            continue
        if stripped.startswith(("+-", "+=")):
            in_table = True
        if stripped.startswith(">>>"):
            in_doctest = True
        if not (in_table or in_doctest):
            lines[index] = _escape_line(line)
        if stripped.endswith("::"):
            opens_literal, previous_indent = True, indent


# --- Every public module on exactly one API page. --------------------------------------------------------------

_AUTOMODULE = re.compile(r"^\.\. automodule:: (\S+)", re.MULTILINE)


def public_modules() -> list[str]:
    """``clhf_exact`` and every module under it whose dotted name has no part starting with ``_``."""
    package = importlib.import_module("clhf_exact")
    names = ["clhf_exact"]
    for info in pkgutil.walk_packages(package.__path__, prefix="clhf_exact."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def check_api_coverage(app) -> None:
    """Warn (an error under ``-W``) for a public module on no API page or on more than one."""
    pages: dict[str, list[str]] = {}
    for page in sorted((DOCS / "api").glob("*.md")):
        for module in _AUTOMODULE.findall(page.read_text(encoding="utf-8")):
            pages.setdefault(module, []).append(page.name)
    for module in public_modules():
        found = pages.pop(module, [])
        if not found:
            LOGGER.warning(f"API reference: module {module} is on no page of docs/api/; add an automodule for it")
        elif len(found) > 1:
            LOGGER.warning(f"API reference: module {module} is on {len(found)} pages ({', '.join(found)}); keep one")
    for module, found in pages.items():
        LOGGER.warning(f"API reference: docs/api/{found[0]} documents {module}, which is not a public module")


# --- The flat surface of a package: where each re-exported name is documented. ---------------------------------


class ReExports(SphinxDirective):
    """``.. clhf-reexports:: package``: a list of the package's ``__all__``, each linked to the object's home module
    (documented there once, so the package page does not describe it a second time)."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        name = self.arguments[0]
        package = importlib.import_module(name)
        lines = []
        for member in package.__all__:
            target = getattr(package, member)
            if isinstance(target, ModuleType):
                lines.append(f"- ``{name}.{member}``: the module :mod:`{target.__name__}`")
                continue
            home = _home(name, member, target)
            lines.append(f"- ``{name}.{member}``: :py:obj:`{home}.{member}`" if home else f"- ``{name}.{member}``")
        return self.parse_text_to_nodes("\n".join(lines))


def _home(package: str, member: str, target: object) -> str | None:
    """The module under ``package`` that defines ``member`` (for constants, which carry no ``__module__``: the loaded
    module that holds the same object and assigns the name at its top level)."""
    home = getattr(target, "__module__", None)
    if isinstance(home, str) and home.startswith(package + "."):
        return home
    holders = [
        module
        for module_name, module in list(sys.modules.items())
        if module_name.startswith(package + ".") and getattr(module, member, None) is target
    ]
    defining = re.compile(rf"^{re.escape(member)}\s*[:=]", re.MULTILINE)
    for module in holders:
        source = getattr(module, "__file__", None)
        if source and defining.search(Path(source).read_text(encoding="utf-8")):
            return module.__name__
    return None


def setup(app):
    app.add_directive("clhf-reexports", ReExports)
    # After napoleon (priority 500), so its "Attributes:" fields are escaped too.
    app.connect("autodoc-process-docstring", escape_bars, priority=600)
    app.connect("builder-inited", check_api_coverage)
    return {"parallel_read_safe": True}
