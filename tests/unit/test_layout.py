"""The layout is the architecture (docs/ARCHITECTURE.md, "The map"): imports point one way.

Read from the source with ``ast``, so a lazy import inside a function counts as much as one at
the top of a module.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = ("cgvf", "swarm", "agent", "target", "recorder", "bridge", "simhost", "lab")
PROCESSES = ("agent", "target", "recorder", "bridge", "simhost")
MATH_DEPENDENCIES = {"numpy", "scipy", "sympy"}


def _imports(package: str) -> dict[str, set[str]]:
    """Top-level names each module of ``package`` imports (relative imports resolve to ``package``)."""
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).glob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                names.add(package if node.level else (node.module or "").split(".")[0])
        out[f"{package}/{path.name}"] = names
    return out


@pytest.mark.parametrize("package", ["cgvf", "swarm"])
def test_shared_packages_import_no_process_and_not_the_command(package: str) -> None:
    for module, names in _imports(package).items():
        assert not names & {*PROCESSES, "lab"}, f"{module} imports {sorted(names & {*PROCESSES, 'lab'})}"


def test_cgvf_imports_only_the_standard_library_numpy_scipy_sympy() -> None:
    allowed = MATH_DEPENDENCIES | set(sys.stdlib_module_names) | {"cgvf", "__future__"}
    for module, names in _imports("cgvf").items():
        assert names <= allowed, f"{module} imports {sorted(names - allowed)}"
        assert "swarm" not in names


@pytest.mark.parametrize("package", PROCESSES)
def test_no_process_imports_another_or_the_command(package: str) -> None:
    others = {*PROCESSES, "lab"} - {package}
    for module, names in _imports(package).items():
        assert not names & others, f"{module} imports {sorted(names & others)}"


def test_no_package_holds_more_than_30_percent_of_the_product() -> None:
    lines = {p: sum(len(f.read_text().splitlines()) for f in (ROOT / p).glob("*.py")) for p in PRODUCT}
    total = sum(lines.values())
    for package, count in lines.items():
        assert count <= 0.30 * total, f"{package}/ holds {count} of {total} lines"


def test_test_files_have_distinct_basenames() -> None:
    """tests/ has no __init__.py: pytest imports test modules by basename, and two files of the
    same name in two rings stop the whole collection."""
    names = [path.name for path in (ROOT / "tests").rglob("test_*.py")]
    assert sorted(names) == sorted(set(names)), sorted({n for n in names if names.count(n) > 1})
