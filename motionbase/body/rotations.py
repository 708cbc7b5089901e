"""pytorch-kinematics' rotation conversions, loaded without the rest of pytorch-kinematics.

``import pytorch_kinematics.transforms`` runs the package's ``__init__``, which imports its SDF,
URDF, MJCF and inverse-kinematics modules and, through them, ``matplotlib.pyplot``: most of a second
of every command's start-up, for three functions. Those live in one module of pytorch-kinematics
that needs only torch (``transforms/rotation_conversions.py``); it is loaded here from the installed
package's files on its own, the same code under another module name. Where the file is not where
this expects it (another pytorch-kinematics layout), the package is imported as usual.

The pytorch-kinematics chain (``Skeleton.forward_kinematics(method="chain")``) imports the whole
package when it is first built.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

__all__ = ["euler_angles_to_matrix", "matrix_to_euler_angles", "axis_and_angle_to_matrix_33"]

#: The module name the conversions are loaded under.
_NAME = "motionbase.body._pk_rotation_conversions"


def _load() -> ModuleType:
    spec = importlib.util.find_spec("pytorch_kinematics")  # finds the package without importing it
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        path = Path(root) / "transforms" / "rotation_conversions.py"
        if path.is_file():
            own = importlib.util.spec_from_file_location(_NAME, path)
            module = importlib.util.module_from_spec(own)
            sys.modules[_NAME] = module  # registered, so that its functions pickle
            own.loader.exec_module(module)
            return module
    import pytorch_kinematics.transforms.rotation_conversions as module  # noqa: PLC0415 - the usual way

    return module


_conversions = _load()
euler_angles_to_matrix = _conversions.euler_angles_to_matrix
matrix_to_euler_angles = _conversions.matrix_to_euler_angles
axis_and_angle_to_matrix_33 = _conversions.axis_and_angle_to_matrix_33
