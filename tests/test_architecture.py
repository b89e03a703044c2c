"""The package boundaries of ARCHITECTURE.md: the library (``chore_eval``) imports neither the
``preprocessing`` pipeline nor the ``baselines`` built on it, and finds methods through entry points."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

import chore_eval
from chore_eval.common import plugins
from chore_eval.reports import methods as methods_module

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


# ---- method discovery ---------------------------------------------------------------------------------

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
