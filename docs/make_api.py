"""Render docs/api.md from the docstrings: ``python docs/make_api.py`` (a test checks it is current)."""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

MODULES = {
    "torchcgmm": ["CurvedGaussianMixture", "GaussianMixture", "FuzzyGaussianMixture", "CGMR", "GMR", "GMMGPR",
                  "save", "load", "relative_log_likelihood"],
    "torchcgmm.pipeline": ["DTWAligner", "SkillRecognizer", "LifelongSkillLearner"],
    "torchcgmm.perception": None,
    "torchcgmm.robot": ["Sawyer", "NullSpaceIK", "IKResult", "Retargeting", "JointTrajectory", "UnreachableTargetWarning",
                        "robot_to_dh", "dh_to_robot", "dh_limits", "sawyer_urdf", "clip_step", "damped_pseudo_inverse",
                        "interpolate_configurations", "null_space_projector", "null_space_step", "quaternion_to_rotation",
                        "rotation_error", "rotation_to_quaternion"],
    "torchcgmm.viz": None,
    "torchcgmm.distributed": None,
    "torchcgmm.metrics": None,
    "torchcgmm.evaluation": None,
    "torchcgmm.datasets": None,
    "torchcgmm.kernels": None,
}


def _summary(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n")[0].replace("\n", " ")


def _signature(obj) -> str:
    try:
        return str(inspect.signature(obj))
    except (TypeError, ValueError):
        return ""


def render() -> str:
    import importlib

    lines = ["# API reference", "", "Generated from the docstrings by `python docs/make_api.py`; each entry's full "
             "docstring (parameters, shapes, the thesis equation) is one `help()` away.", ""]
    for module_name, names in MODULES.items():
        module = importlib.import_module(module_name)
        lines += [f"## `{module_name}`", "", _summary(module), ""]
        if names is None:
            names = getattr(module, "__all__", None) or [
                n for n in dir(module) if not n.startswith("_")
                and getattr(getattr(module, n), "__module__", "").startswith(module_name)]
        for name in names:
            obj = getattr(module, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            kind = "class" if inspect.isclass(obj) else "def"
            lines.append(f"- **`{kind} {name}{_signature(obj)}`**: {_summary(obj)}")
            if inspect.isclass(obj):
                for method_name, method in inspect.getmembers(obj, inspect.isfunction):
                    if method_name.startswith("_") or method.__qualname__.split(".")[0] != obj.__name__:
                        continue
                    lines.append(f"  - `{method_name}{_signature(method)}`: {_summary(method)}")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    target = Path(__file__).with_name("api.md")
    target.write_text(render())
    sys.stdout.write(f"wrote {target}\n")
