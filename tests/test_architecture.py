"""The layers of docs/architecture.md: no module imports from a later layer."""

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchcgmm"

INFRASTRUCTURE = {"_arrays", "_device", "_distributed", "_files", "_threads", "_validation"}
ALLOWED = {
    "kernels": set(),
    "mixture": {"kernels"},
    "regression": {"kernels", "mixture"},
    "io": {"mixture"},
    "evaluation": {"kernels", "mixture"},
    "metrics": {"kernels", "mixture"},
    "pipeline": {"kernels", "mixture", "regression", "io", "evaluation", "metrics"},
    "perception": {"kernels"},
    "robot": {"kernels"},
    "viz": {"kernels", "mixture", "regression", "pipeline"},
    "datasets": {"kernels", "mixture", "perception"},
}
IMPORT = re.compile(r"^\s*from (\.+)([\w.]*) import|^\s*(?:from|import) torchcgmm\.(\w+)", re.M)


def _imported_layers(path: Path) -> set:
    relative = path.relative_to(PACKAGE).parts
    layers = set()
    for match in IMPORT.finditer(path.read_text()):
        if match.group(3):
            layers.add(match.group(3))
            continue
        dots, module = len(match.group(1)), match.group(2)
        depth = len(relative) - 1  # 0 for a top-level module
        if dots <= depth:  # within its own package
            continue
        layers.add(module.split(".")[0])
    return layers


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_no_layer_imports_a_later_one(layer):
    root = PACKAGE / layer
    modules = sorted(root.rglob("*.py")) if root.is_dir() else [PACKAGE / f"{layer}.py"]
    assert modules
    for module in modules:
        later = _imported_layers(module) - ALLOWED[layer] - INFRASTRUCTURE - {layer}
        assert not later, f"{module.relative_to(PACKAGE)} imports {sorted(later)}, a later layer (docs/architecture.md)"


MEASURED = re.compile(r"(?<!not )\bmeasured\b(?! (?:as|in units))", re.I)


def test_docstrings_leave_measured_results_to_docs():
    """Docstrings say what a parameter or function does; measurements live in docs/
    (design_measurements.md, performance.md, results/). The experiments' own table captions are exempt."""
    import ast

    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.relative_to(PACKAGE).parts[0] == "experiments":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node) or ""
                if MEASURED.search(doc):
                    offenders.append(f"{path.relative_to(PACKAGE)}:{getattr(node, 'name', '<module>')}")
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if line.lstrip().startswith("#:") and MEASURED.search(line):
                offenders.append(f"{path.relative_to(PACKAGE)}:{number}")
    assert not offenders, offenders


#: The function-local imports that stay: each breaks an import cycle (the module imported imports the
#: importing one) or keeps an optional dependency lazy (docs/architecture.md).
CYCLES = {("kernels/frame_statistics.py", ".curved_em"), ("mixture/_base.py", "._chunked")}
OPTIONAL = ("matplotlib", "gmr", "pytorch_kinematics", "tslearn", "toppra", "rerun")


def test_function_local_imports_only_break_cycles_or_keep_extras_lazy():
    import ast

    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = str(path.relative_to(PACKAGE))
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom):
                    module = "." * sub.level + (sub.module or "")
                elif isinstance(sub, ast.Import):
                    module = sub.names[0].name
                else:
                    continue
                if module.split(".")[0] in OPTIONAL or (name, module) in CYCLES:
                    continue
                offenders.append(f"{name}:{sub.lineno} {module}")
    assert not offenders, offenders
