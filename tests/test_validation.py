"""Shared argument checks (motionbase._validation): broadcast_shapes against torch.broadcast_shapes,
and that it costs no torch.fx / sympy import (torch's own does, on its first call in a process)."""
from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from motionbase._validation import broadcast_shapes
from motionbase.errors import ShapeError


@pytest.mark.parametrize("shapes", [((2, 1), (1, 3)), ((5, 1, 4), (3, 1)), ((), (4,)), ((0, 1), (1, 7)),
                                    (torch.Size([3, 1]), (1,), (2, 1, 1)), ((1,),)])
def test_broadcast_shapes_equals_torch(shapes):
    assert broadcast_shapes(*shapes) == torch.broadcast_shapes(*shapes)
    assert isinstance(broadcast_shapes(*shapes), torch.Size)


def test_shapes_that_do_not_broadcast_are_a_shape_error():
    with pytest.raises(RuntimeError):
        torch.broadcast_shapes((2, 3), (4, 3))
    with pytest.raises(ShapeError, match=r"shapes \(2, 3\), \(4, 3\) do not broadcast"):
        broadcast_shapes((2, 3), (4, 3))


def test_building_a_camera_imports_neither_torch_fx_nor_sympy():
    code = ("import sys, torch\n"
            "from motionbase.render.camera import upright_camera\n"
            "upright_camera(0.5, 5.0, 1.0, (120, 160))\n"
            "print(any(m in sys.modules for m in ('sympy', 'torch.fx.experimental.symbolic_shapes')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
