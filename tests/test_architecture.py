"""The package boundaries of ARCHITECTURE.md: the library (``chore_eval``) imports neither the
``preprocessing`` pipeline nor the ``baselines`` built on it, and finds methods through entry points;
inside the library every import, function-level ones included, points down the floors and no packages
import each other in a circle."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest

import chore_eval
from chore_eval import methods as methods_module
from chore_eval.common import plugins

LIBRARY = Path(chore_eval.__file__).parent
REPO = LIBRARY.parent
UPPER_PACKAGES = ("preprocessing", "baselines")
#: A string that names a module of an upper package ("baselines.methods", "preprocessing.cli:main").
_MODULE_NAME = re.compile(rf"^({'|'.join(UPPER_PACKAGES)})(\.\w+)*(:\w+)?$")


def _upper_references(path: Path, base: Path = REPO) -> list[str]:
    """Imports of, and code strings naming, an upper package in one library module."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and _MODULE_NAME.match(node.value):
            names = [node.value]
        found += [f"{path.relative_to(base)}:{node.lineno}: {name}" for name in names
                  if name.split(".")[0].split(":")[0] in UPPER_PACKAGES]
    return found


def test_library_source_names_no_upper_package():
    offenders = [ref for path in sorted(LIBRARY.rglob("*.py")) for ref in _upper_references(path)]
    assert offenders == []


def test_the_checker_sees_imports_and_module_strings(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text('import baselines.methods\nfrom preprocessing.cli import main\n'
                   'PLUGIN = "baselines.methods"\n"""A docstring about preprocessing is fine."""\n')
    refs = _upper_references(bad, tmp_path)
    assert [r.split(": ")[1] for r in refs] == ["baselines.methods", "preprocessing.cli", "baselines.methods"]


@pytest.mark.slow
def test_importing_every_library_module_loads_no_upper_package():
    code = (
        "import importlib, pkgutil, sys\n"
        "import chore_eval\n"
        "for info in pkgutil.walk_packages(chore_eval.__path__, 'chore_eval.'):\n"
        "    importlib.import_module(info.name)\n"
        f"loaded = sorted(m for m in sys.modules if m.split('.')[0] in {UPPER_PACKAGES!r})\n"
        "print(','.join(loaded))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, check=True)
    assert out.stdout.strip() == ""


# ---- the floors inside the library --------------------------------------------------------------------

#: The packages of ``chore_eval`` from the lowest floor to the highest (ARCHITECTURE.md, "Floors"): a
#: module may import its own package and any lower floor, never a higher one. ``chore_eval`` is the root
#: package itself (``__version__``), ``demo`` the module ``chore_eval/demo.py``.
FLOORS = ("chore_eval", "common", "geometry", "metrics", "body", "behave", "synth", "render", "model",
          "methods", "evaluation", "fitting", "ablation", "cli", "demo")


@dataclass(frozen=True)
class LibraryImport:
    """One import statement of a library module: ``source`` the importing file (relative to the repo),
    ``line``, ``module`` the absolute module it imports, ``importer`` and ``imported`` their packages."""

    source: str
    line: int
    module: str
    importer: str
    imported: str

    def __str__(self) -> str:
        return f"{self.source}:{self.line}: imports {self.module} ({self.importer} -> {self.imported})"


def _package_of(module: str, library: Path) -> str:
    """The floor name of a ``chore_eval`` module: its first sub-package or top-level module, or
    "chore_eval" for the root package."""
    parts = module.split(".")
    if len(parts) == 1:
        return "chore_eval"
    child = library / parts[1]
    return parts[1] if child.is_dir() or child.with_suffix(".py").is_file() else "chore_eval"


def _is_module(module: str, library: Path) -> bool:
    """Whether the ``chore_eval`` module ``module`` is a file or package folder of ``library``."""
    path = library.joinpath(*module.split(".")[1:])
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _imported_modules(node: ast.Import | ast.ImportFrom, module_parts: list[str], is_package: bool,
                      library: Path) -> list[str]:
    """Absolute names of the modules one import statement imports: relative imports resolved, and for
    ``from P import name`` P.name where that is a module (``from chore_eval import render``), else P."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        base = module_parts if is_package else module_parts[:-1]
        base = base[:len(base) - node.level + 1]
        package = ".".join(base + ([node.module] if node.module else []))
    else:
        package = node.module or ""
    if package.split(".")[0] != "chore_eval":
        return [package]
    submodules = [f"{package}.{alias.name}" for alias in node.names
                  if _is_module(f"{package}.{alias.name}", library)]
    return submodules if len(submodules) == len(node.names) else [*submodules, package]


def library_imports(library: Path, base: Path) -> list[LibraryImport]:
    """Every import of one ``chore_eval`` package by another in the tree ``library`` (a folder named
    chore_eval), at any nesting depth (function-level imports included), relative ones resolved."""
    found = []
    for path in sorted(library.rglob("*.py")):
        rel = path.relative_to(library.parent).with_suffix("")
        is_package = rel.name == "__init__"
        parts = list(rel.parts[:-1] if is_package else rel.parts)
        importer = _package_of(".".join(parts), library)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for module in _imported_modules(node, parts, is_package, library):
                imported = _package_of(module, library) if module.split(".")[0] == "chore_eval" else ""
                if imported and imported != importer:
                    found.append(LibraryImport(path.relative_to(base).as_posix(), node.lineno, module,
                                               importer, imported))
    return sorted(found, key=lambda imp: (imp.source, imp.line, imp.module))


def upward_imports(imports: list[LibraryImport], floors: tuple[str, ...] = FLOORS) -> list[str]:
    """The imports of a package on a floor above the importer's (or of a package missing from
    ``floors``), as "file:line: imports module (importer -> imported)"."""
    rank = {name: floor for floor, name in enumerate(floors)}
    offenders = []
    for imp in imports:
        if imp.importer not in rank or imp.imported not in rank:
            offenders.append(f"{imp} [a package missing from FLOORS]")
        elif rank[imp.imported] > rank[imp.importer]:
            offenders.append(f"{imp} [floor {imp.imported} is above {imp.importer}]")
    return offenders


def package_cycles(imports: list[LibraryImport]) -> list[list[str]]:
    """Circles in the graph of packages (an edge: any import of one by another), each as the packages
    along it with the first repeated at the end: every circle a depth-first walk meets, once each."""
    graph: dict[str, set[str]] = {}
    for imp in imports:
        graph.setdefault(imp.importer, set()).add(imp.imported)
    cycles: dict[frozenset[str], list[str]] = {}
    done: set[str] = set()

    def walk(path: list[str]) -> None:
        for nxt in sorted(graph.get(path[-1], ())):
            if nxt in path:
                cycle = path[path.index(nxt):] + [nxt]
                cycles.setdefault(frozenset(cycle), cycle)
            elif nxt not in done:
                walk([*path, nxt])
        done.add(path[-1])

    for start in sorted(graph):
        if start not in done:
            walk([start])
    return list(cycles.values())


def test_every_library_import_points_down_the_floors():
    offenders = upward_imports(library_imports(LIBRARY, REPO))
    assert offenders == [], "imports of a higher floor (ARCHITECTURE.md, Floors):\n" + "\n".join(offenders)


def test_no_packages_of_the_library_import_each_other_in_a_circle():
    assert package_cycles(library_imports(LIBRARY, REPO)) == []


def test_floors_name_every_library_package_once():
    packages = {child.stem for child in LIBRARY.iterdir() if child.name != "__init__.py"
                and ((child / "__init__.py").is_file() or child.suffix == ".py")}
    assert len(set(FLOORS)) == len(FLOORS)
    assert packages | {"chore_eval"} == set(FLOORS)



def test_the_floor_checker_sees_lazy_and_relative_imports(tmp_path):
    library = tmp_path / "chore_eval"
    for package in ("common", "geometry", "model", "fitting"):
        (library / package).mkdir(parents=True)
        (library / package / "__init__.py").write_text("")
    (library / "__init__.py").write_text('__version__ = "0"\n')
    (library / "common" / "util.py").write_text("from chore_eval import __version__\n")
    (library / "model" / "net.py").write_text("import chore_eval.geometry\nfrom ..common import util\n")
    (library / "geometry" / "bad.py").write_text(
        "from chore_eval.common.util import x\n"
        "def f():\n"
        "    if True:\n"
        "        from chore_eval.fitting.init import rotation_init\n"
        "    from .. import model\n"
        "    import chore_eval.fitting\n")
    (library / "fitting" / "init.py").write_text("from ..geometry import bad\n")
    imports = library_imports(library, tmp_path)
    floors = ("chore_eval", "common", "geometry", "model", "fitting")
    offenders = upward_imports(imports, floors)
    assert offenders == [
        "chore_eval/geometry/bad.py:4: imports chore_eval.fitting.init (geometry -> fitting)"
        " [floor fitting is above geometry]",
        "chore_eval/geometry/bad.py:5: imports chore_eval.model (geometry -> model) [floor model is above "
        "geometry]",
        "chore_eval/geometry/bad.py:6: imports chore_eval.fitting (geometry -> fitting) [floor fitting is "
        "above geometry]",
    ]
    assert package_cycles(imports) == [["fitting", "geometry", "fitting"], ["geometry", "model", "geometry"]]
    assert "missing from FLOORS" in upward_imports(imports, floors[:3])[0]


# ---- method discovery ---------------------------------------------------------------------------------

# ---- module names -------------------------------------------------------------------------------------

def reused_module_names(roots: list[Path]) -> dict[str, list[str]]:
    """Module basenames (``__init__`` aside) that more than one ``*.py`` under ``roots`` has, with the
    files: a name says what a module holds only when no other module has it."""
    found: dict[str, list[str]] = {}
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            if path.stem != "__init__":
                found.setdefault(path.stem, []).append(str(path.relative_to(root.parent)))
    return {name: paths for name, paths in found.items() if len(paths) > 1}


def test_no_two_modules_of_the_toolkit_share_a_name():
    assert reused_module_names([LIBRARY, *(REPO / name for name in UPPER_PACKAGES)]) == {}


def test_the_name_checker_sees_a_reused_name(tmp_path):
    for folder in ("a", "b"):
        (tmp_path / "pkg" / folder).mkdir(parents=True)
        (tmp_path / "pkg" / folder / "losses.py").write_text("")
        (tmp_path / "pkg" / folder / "__init__.py").write_text("")
    assert reused_module_names([tmp_path / "pkg"]) == {"losses": ["pkg/a/losses.py", "pkg/b/losses.py"]}


# ---- the size of functions ------------------------------------------------------------------------------

#: The longest function (its ``def`` to its last line, docstring included) the library and the upper
#: packages may hold (issue 32); tests and benchmarks are not held to it.
MAX_FUNCTION_LINES = 80


def long_functions(root: Path, base: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``path:line name (n lines)`` for every function (methods and nested ones included) of the
    ``*.py`` files under ``root`` longer than ``limit`` lines."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    found.append(f"{path.relative_to(base)}:{node.lineno} {node.name} ({lines} lines)")
    return found


def test_no_function_of_the_toolkit_is_longer_than_80_lines():
    roots = [LIBRARY, *(REPO / name for name in UPPER_PACKAGES)]
    assert [f for root in roots for f in long_functions(root, REPO)] == []


def test_the_length_checker_counts_nested_functions(tmp_path):
    body = "".join(f"        x{i} = {i}\n" for i in range(80))
    (tmp_path / "m.py").write_text(f"def outer():\n    def inner():\n{body}    return inner\n")
    assert long_functions(tmp_path, tmp_path) == ["m.py:1 outer (83 lines)", "m.py:2 inner (81 lines)"]


def test_methods_come_from_the_entry_point_group_in_declaration_order():
    methods_module.available_methods.cache_clear()
    names = list(methods_module.available_methods())
    assert names[:3] == ["mocap", "phosa", "naive"]
    from baselines.methods import NAIVE, PHOSA

    assert methods_module.available_methods()["phosa"] is PHOSA
    assert methods_module.available_methods()["naive"] is NAIVE


def test_source_checkout_entries_are_read_from_pyproject():
    import tomllib

    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    entries = plugins.group_entry_points(methods_module.METHOD_GROUP)
    assert [(ep.name, ep.value) for ep in entries[:len(declared[methods_module.METHOD_GROUP])]] == \
        list(declared[methods_module.METHOD_GROUP].items())
    scripts = {ep.name: ep.value for ep in plugins.group_entry_points(plugins.CONSOLE_SCRIPTS)}
    assert scripts["chore-prep"] == "preprocessing.cli:main"


def test_another_distribution_adds_a_method(monkeypatch, capsys):
    spec = methods_module.MethodSpec(run=lambda frame, kinect, context: {}, help="from elsewhere")
    other = SimpleNamespace(name="other-method", value="other_pkg:SPEC", group=methods_module.METHOD_GROUP,
                            dist=SimpleNamespace(name="other-pkg"), load=lambda: spec)

    def broken_load():
        raise ImportError("no module named broken_pkg")

    broken = SimpleNamespace(name="broken", value="broken_pkg:SPEC", group=methods_module.METHOD_GROUP,
                             dist=SimpleNamespace(name="broken-pkg"), load=broken_load)
    real = plugins.entry_points

    def fake_entry_points(group):
        extra = [other, broken] if group == methods_module.METHOD_GROUP else []
        return [*real(group=group), *extra]

    monkeypatch.setattr(plugins, "entry_points", fake_entry_points)
    methods_module.available_methods.cache_clear()
    try:
        methods = methods_module.available_methods()
        assert methods["other-method"] is spec
        assert "broken" not in methods
        assert "method 'broken' (broken_pkg:SPEC) failed to load" in capsys.readouterr().err
    finally:
        methods_module.available_methods.cache_clear()
