"""The layers of docs/architecture.md: no module imports from a later layer."""

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchcgmm"

INFRASTRUCTURE = {"_device", "_distributed", "_threads", "_validation"}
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
