"""torchcgmm.robot imports without the ``robot`` extra and names it when a conversion needs it."""

import subprocess
import sys

SCRIPT = """
import builtins
real = builtins.__import__
def without_pytorch_kinematics(name, *args, **kwargs):
    if name.startswith("pytorch_kinematics"):
        raise ImportError("no pytorch_kinematics here")
    return real(name, *args, **kwargs)
builtins.__import__ = without_pytorch_kinematics
import torch
import torchcgmm.robot as robot
try:
    robot.rotation_to_quaternion(torch.eye(3))
except ImportError as error:
    print(error)
"""


def test_the_robot_package_imports_without_pytorch_kinematics_and_names_the_extra():
    # A fresh interpreter, so that no earlier test has imported pytorch_kinematics already.
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True)
    assert "torchcgmm.robot needs pytorch-kinematics: pip install 'torchcgmm[robot]'" in result.stdout
