"""Sphinx configuration of the toolkit's manual (``make docs``; ``make test`` builds it too).

The source folder is the repository root (``sphinx-build -c docs . docs/_build/html``), limited by
``include_patterns`` to ``docs/`` and the Markdown files of ``reports/``, so a manual page and a report
link each other by the same relative path that works when the files are read in the repository.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sphinxarg.ext  # noqa: E402
from docutils import nodes  # noqa: E402
from sphinx.ext.napoleon.docstring import GoogleDocstring  # noqa: E402
from sphinx.util.nodes import make_refnode  # noqa: E402

from chore_eval import __version__  # noqa: E402

project = "CHORE toolkit"
author = "the CHORE toolkit authors"
copyright = "the CHORE toolkit authors, Apache-2.0"
release = version = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinxarg.ext",
]

root_doc = "docs/index"
include_patterns = ["docs/**", "reports/*.md", "reports/**/*.md"]
exclude_patterns = ["docs/_build", "docs/_build/**", ".venv", "work-data", "**/.ipynb_checkpoints"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
templates_path = ["docs/_templates"]

# MyST: GitHub-style heading anchors (`page.md#a-heading`), as the front-page test checks them.
myst_heading_anchors = 4
myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
suppress_warnings = [
    # MyST asks every domain to resolve a link; sphinx-argparse's domain cannot and says so.
    "myst.domains",
    # Generated report files (diagnostics tables) have no heading of their own.
    "toc.no_title",
]

# API reference, from the docstrings: one page per package of the toolkit (`_write_api_pages`, below),
# one section per module.
autodoc_default_options = {"members": True, "ignore-module-all": True}
autodoc_member_order = "bysource"
add_module_names = False
# Functions and classes stay out of the navigation tree: with them the theme's sidebar, built for every
# page, was most of the build's time.
toc_object_entries = False
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
napoleon_google_docstring = True
napoleon_numpy_docstring = True

# Broken cross-references are errors (with -W), except to the third-party libraries' types: their
# inventories are not fetched (the build runs without a network).
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|torch|scipy|trimesh|open3d|o3d|pandas|pd|argparse|pathlib|collections|typing"
               r"|concurrent|multiprocessing|ray|matplotlib|PIL|cv2|fcpw|pykdtree|packaging|yaml)(\..*)?"),
]

nitpick_ignore = [
    # Names the annotations use as imported (``from pathlib import Path``): the standard library's and
    # torch's types, which without inventories cannot be linked.
    ("py:class", "Path"),
    ("py:class", "Module"),
    ("py:class", "Tensor"),
    ("py:class", "EntryPoint"),
    ("py:class", "importlib.metadata.EntryPoint"),
    # Type aliases and type variables, which autodoc renders by name.
    ("py:class", "chore_eval.geometry.camera.Array"),
    ("py:class", "CommandRunner"),
    ("py:class", "chore_eval.fitting.rescue.Fit"),
]
nitpick_ignore_regex += [
    (r"py:class", r".*\._[A-Za-z].*"),  # private helper classes in annotations
    (r"py:class", r"'.*"),  # a fragment of a quoted annotation
]

# Option names keep their two hyphens ("--gt", not an en dash).
smartquotes = False

html_theme = "furo"
html_title = f"CHORE toolkit {release}"
html_static_path: list[str] = []
html_show_sourcelink = False


API_PACKAGES = ("chore_eval", "preprocessing", "baselines")
API_DIR = ROOT / "docs" / "api"


def _api_groups() -> dict[str, list[str]]:
    """``{page: [module, ...]}``: the modules of each sub-package of ``chore_eval`` (``chore_eval.body``,
    ...), and of ``preprocessing`` and ``baselines`` whole, each module after its package."""
    groups: dict[str, list[str]] = {}
    for top in API_PACKAGES:
        package = importlib.import_module(top)
        names = [top] + [m.name for m in pkgutil.walk_packages(package.__path__, top + ".")]
        for name in names:
            if any(part.startswith("_") for part in name.split(".")):
                continue
            parts = name.split(".")
            page = ".".join(parts[:2]) if top == "chore_eval" and len(parts) > 1 else top
            groups.setdefault(page, []).append(name)
    return groups


def _write_api_pages() -> None:
    """Write ``docs/api/<package>.rst`` (ignored by git), changing a file only when its text changes so
    that a rebuild reads only what changed."""
    API_DIR.mkdir(exist_ok=True)
    pages = _api_groups()
    for page, modules in pages.items():
        lines = [f"``{page}``", "=" * (len(page) + 4), ""]
        for name in modules:
            if name != page:
                lines += [f"``{name}``", "-" * (len(name) + 4), ""]
            lines += [f".. automodule:: {name}", ""]
        text = "\n".join(lines)
        path = API_DIR / f"{page}.rst"
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
    for stale in API_DIR.glob("*.rst"):
        if stale.stem not in pages:
            stale.unlink()


_write_api_pages()


def _prose_attribute_docstring(self) -> list[str]:
    """The toolkit's ``#:`` comments are prose: napoleon would read "Words (more words): text" as a type."""
    return self._consume_to_end()


GoogleDocstring._parse_attribute_docstring = _prose_attribute_docstring


def _resolve_by_suffix(app, env, node, contnode):
    """A docstring names an object of another module by its short name (``:func:`fit_view```), or by the
    package that re-exports it: link it when exactly one documented object fits, so only names that
    match nothing, or more than one thing, stay broken."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    objects = env.get_domain("py").objects
    matches = sorted({name for name in objects if name.endswith("." + target)})
    if not matches and "." in target:  # a package's name for an object of one of its modules
        package, _, member = target.rpartition(".")
        matches = sorted({name for name in objects
                          if name.startswith(package + ".") and name.endswith("." + member)})
    if len(matches) != 1:
        return None
    entry = objects[matches[0]]
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, matches[0])


def _plain_help(items, markdown_help, settings=None):
    """sphinx-argparse parses each option's help as reStructuredText; the help strings are plain text
    (``--help`` prints them as they are), so show them as written: a ``g_...`` is not a link target."""
    rendered = []
    for element in items:
        if isinstance(element, str) and element.startswith("Default: ``") and element.endswith("``"):
            value = element[len("Default: ``"):-2]
            rendered.append(nodes.paragraph("", "", nodes.Text("Default: "), nodes.literal(value, value)))
        elif isinstance(element, str):
            rendered += [nodes.paragraph(block, block) for block in element.split("\n\n") if block.strip()]
        elif isinstance(element, nodes.definition):
            rendered += element
    return rendered


sphinxarg.ext.render_list = _plain_help


def _reports_as_orphans(app, docname, source):
    """A report's generated tables (``report.md``, ``targets.md``, ...) are pages a README links to, not
    chapters: mark them orphan, so they stay out of the navigation and need no toctree, without
    touching the files ``make demo`` must write byte for byte."""
    name = docname.rsplit("/", 1)[-1]
    if docname.startswith("reports/") and name not in ("README", "HISTORY"):
        source[0] = "---\norphan: true\n---\n" + source[0]


def setup(app):
    app.connect("missing-reference", _resolve_by_suffix)
    app.connect("source-read", _reports_as_orphans)
