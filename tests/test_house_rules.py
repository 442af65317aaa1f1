"""The map of the house (docs/contributing.md), checked on the package code: who may import whom, module sizes.

Tests may import anything; these rules are about the installed library. Imports are read from the source with `ast`
(every ``import`` and ``from … import`` anywhere in a module, also inside functions and ``TYPE_CHECKING`` blocks).
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = {
    "minifab": ROOT / "minifab",
    "minifab.control": ROOT / "control",
    "minifab.protocol": ROOT / "protocol",
    "minifab.layouts": ROOT / "layouts",
    "minifab.agents": ROOT / "agents",
    "minifab.testing": ROOT / "testing",
}
MAX_LINES = 700
#: The CLI layer: argument parsing and printing, calling the library.
CLI_LAYER = ("minifab.agents.cli", "minifab.agents.commands", "minifab.agents.bench")


def module_files() -> dict[str, Path]:
    """Every module of the package code, by its dotted name."""
    modules: dict[str, Path] = {}
    for package, folder in ROOMS.items():
        for path in sorted(folder.rglob("*.py")):
            if package == "minifab" and path.parent != folder:
                continue  # the top-level package is one folder; its siblings are the rooms above
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


MODULES = module_files()


def imported_modules(name: str, path: Path) -> set[str]:
    """The minifab modules ``name`` imports (absolute names; relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level \
                else node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return {m for m in found if m == "minifab" or m.startswith("minifab.")}


IMPORTS = {name: imported_modules(name, path) for name, path in MODULES.items()}


def room(module: str) -> str:
    """The room a module belongs to: ``minifab.control``, ``minifab.agents``, … (``minifab`` for the top)."""
    for package in sorted(ROOMS, key=len, reverse=True):
        if module == package or module.startswith(package + "."):
            return package
    return module


def in_cli_layer(module: str) -> bool:
    return any(module == prefix or module.startswith(prefix + ".") for prefix in CLI_LAYER)


def offenders(rule) -> list[str]:
    return sorted(f"{name} imports {target}" for name, targets in IMPORTS.items() for target in targets
                  if rule(name, target))


def test_the_rules_see_the_whole_house():
    counts = {package: sum(room(name) == package for name in MODULES) for package in ROOMS}
    assert counts["minifab.control"] >= 10 and counts["minifab.protocol"] >= 8
    assert counts["minifab.layouts"] >= 8 and counts["minifab.agents"] >= 40
    assert counts["minifab.testing"] >= 5
    assert any(target.startswith("minifab.control.") for target in IMPORTS["minifab.layouts.model"])


@pytest.mark.parametrize(("package", "allowed"), [
    ("minifab.control", set()),
    ("minifab.protocol", set()),
    ("minifab.layouts", {"minifab.control", "minifab.protocol"}),
])
def test_lower_rooms_import_only_what_they_may(package, allowed):
    allowed = allowed | {package}
    bad = offenders(lambda name, target: room(name) == package and room(target) not in allowed)
    assert not bad, f"{package} may import only {sorted(allowed)}:\n" + "\n".join(bad)


def test_testing_imports_the_library_and_nothing_imports_testing():
    """`minifab.testing` (the pytest plugin) builds on agents, layouts, control and protocol, but not on the CLI
    layer (checked below for every library module); no other room imports it."""
    allowed = {"minifab.testing", "minifab.agents", "minifab.layouts", "minifab.control", "minifab.protocol"}
    bad = offenders(lambda name, target: room(name) == "minifab.testing" and room(target) not in allowed)
    assert not bad, f"minifab.testing may import only {sorted(allowed)}:\n" + "\n".join(bad)
    users = offenders(lambda name, target: room(name) != "minifab.testing" and room(target) == "minifab.testing")
    assert not users, "no room imports minifab.testing:\n" + "\n".join(users)


def test_no_library_module_imports_the_cli_layer():
    bad = offenders(lambda name, target: not in_cli_layer(name) and name not in ("minifab.__main__",
                                                                                 "minifab.agents.__main__")
                    and in_cli_layer(target))
    assert not bad, "the CLI layer (cli.py, commands/, bench/) is imported by no library module:\n" + "\n".join(bad)


@pytest.mark.parametrize("layer", ["minifab.agents.commands", "minifab.agents.bench"])
def test_commands_do_not_import_each_other(layer):
    def sibling(name: str, target: str) -> bool:
        return name.startswith(layer + ".") and target.startswith(layer + ".") and target != name

    bad = offenders(sibling)
    assert not bad, f"modules of {layer} share code through the library, not each other:\n" + "\n".join(bad)


def test_no_module_is_over_the_size_limit():
    sizes = {name: len(path.read_text().splitlines()) for name, path in MODULES.items()}
    big = sorted(f"{name}: {lines} lines" for name, lines in sizes.items() if lines > MAX_LINES)
    assert not big, f"modules over {MAX_LINES} lines (split them by role):\n" + "\n".join(big)


def test_every_package_folder_is_on_the_map():
    """Every subpackage is listed in pyproject.toml (or it is not installed) and named in docs/contributing.md."""
    pyproject = (ROOT / "pyproject.toml").read_text()
    contributing = (ROOT / "docs" / "contributing.md").read_text()
    packages = sorted(name for name, path in MODULES.items() if path.name == "__init__.py")
    missing = [p for p in packages if f'"{p}"' not in pyproject]
    unmapped = [p for p in packages if p != "minifab" and p.rpartition(".")[2] + "/" not in contributing]
    assert not missing, f"packages not listed in pyproject.toml: {missing}"
    assert not unmapped, f"packages missing from the map in docs/contributing.md: {unmapped}"
