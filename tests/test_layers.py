"""The layers of docs/architecture.md, checked from the source: the array core imports no
file, table or plotting library, and no module of the layers above it."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cspace_bayes"

#: The array core: arrays in, arrays out (numpy, scipy, jax, numpyro).
CORE = {
    "models",
    "rows",
    "surfaces",
    "projection",
    "fns",
    "orientation",
    "likelihood",
    "robust",
    "anchors",
    "posterior",
    "profile",
    "trust",
    "kcr",
    "misfit",
    "dependence",
    "search",
    "sampling",
    "errors",
    "xla_flags",
    "compilation_cache",
}
FORBIDDEN = {"pandas", "tomllib", "xarray", "arviz", "matplotlib", "h5netcdf", "pyarrow"}


def _imports(path: Path) -> set[str]:
    """Every module that ``path`` imports, anywhere in it (top level or inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def _source(module: str) -> list[Path]:
    """The files of a module, or of every module of a subpackage."""
    path = PACKAGE / f"{module}.py"
    return [path] if path.exists() else sorted((PACKAGE / module).glob("*.py"))


@pytest.mark.parametrize("module", sorted(CORE))
def test_the_core_imports_no_file_table_or_plot_library(module):
    files = _source(module)
    assert files, module
    imported = set().union(*(_imports(path) for path in files))
    roots = {name.split(".")[0] for name in imported}
    assert not roots & FORBIDDEN, f"{module} imports {sorted(roots & FORBIDDEN)}"
    ours = {name.split(".")[1] for name in imported if name.startswith("cspace_bayes.")}
    assert ours <= CORE, f"{module} imports {sorted(ours - CORE)}, outside the core"


def test_the_check_sees_an_import_inside_a_function(tmp_path):
    path = tmp_path / "m.py"
    path.write_text("def f():\n    import pandas as pd\n    from cspace_bayes.task import Task\n")
    assert _imports(path) == {"pandas", "cspace_bayes.task"}


def test_no_import_circle_among_our_modules():
    # A subpackage counts as one module (its own files import each other).
    modules = [p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"]
    modules += [p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()]
    graph = {
        module: {
            name.split(".")[1]
            for path in _source(module)
            for name in _imports(path)
            if name.startswith("cspace_bayes.") and name.count(".") >= 1
        }
        - {module}
        for module in modules
    }

    def reaches(start, target, seen=()):
        return any(
            nxt == target or (nxt not in seen and reaches(nxt, target, (*seen, nxt)))
            for nxt in graph.get(start, ())
        )

    circles = sorted(module for module in graph if reaches(module, module))
    assert not circles, f"import circles through {circles}"
