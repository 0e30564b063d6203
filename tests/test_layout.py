"""The habits of docs/architecture.md that import-linter does not check: no private name is
reached across modules, functions and modules stay short, and nothing cites a file outside
the repository.  (The layers and the absence of import cycles are `lint-imports`' job.)"""

from __future__ import annotations

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("controller", "plant_sim", "transport", "smdob")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 400


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in MODULES.items()}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    is_pkg = MODULES[module].name == "__init__.py"
    base = module.split(".")[: len(module.split(".")) - node.level + (1 if is_pkg else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _defined_private(tree: ast.AST) -> set[str]:
    """Private names a module defines: functions, classes, assignments and attributes it sets."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and re.fullmatch(r"_\w+", node.value):
            names.add(node.value)  # _scalars = ("_started",) and the like
    return {n for n in names if _private(n)}


DEFINED = {name: _defined_private(tree) for name, tree in TREES.items()}
PROJECT_PRIVATE = set().union(*DEFINED.values())


def test_no_private_name_is_imported_from_another_module():
    bad = []
    for module, tree in TREES.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and _resolve(module, node).split(".")[0] in PACKAGES:
                bad += [
                    f"{module}:{node.lineno} imports {a.name} from {_resolve(module, node)}"
                    for a in node.names
                    if _private(a.name)
                ]
    assert not bad, bad


def test_no_private_attribute_of_another_module_is_reached():
    """``obj._name`` where this module never defines ``_name`` but another module of the
    project does: reaching into that module's private state (``node._seen`` and the like)."""
    bad = []
    for module, tree in TREES.items():
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and _private(node.attr)
                and node.attr in PROJECT_PRIVATE
                and node.attr not in DEFINED[module]
            ):
                bad.append(f"{module}:{node.lineno} reaches {ast.unparse(node)}")
    assert not bad, bad


@pytest.mark.parametrize("module", sorted(MODULES))
def test_functions_and_modules_stay_short(module):
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{module}: {lines} lines"
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(TREES[module])
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{module}: {long}"


def test_nothing_cites_a_file_outside_the_repository():
    pattern = re.compile(r"\bSPEC\b|\.\./shared|shared/SPEC")
    files = [
        p
        for pkg in (*PACKAGES, "tests", "scenarios", "docs")
        for p in (ROOT / pkg).rglob("*")
        if p.suffix in (".py", ".toml", ".md", ".json5") and p.resolve() != pathlib.Path(__file__).resolve()
    ]
    files += [ROOT / "README.md", ROOT / "pyproject.toml"]
    bad = [
        f"{p.relative_to(ROOT)}:{i + 1}"
        for p in files
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines())
        if pattern.search(line)
    ]
    assert not bad, bad
