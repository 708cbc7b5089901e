"""Fault injection on masks: a person moved sideways, and cut by the image border."""
from __future__ import annotations

import pytest
import torch

from motionbase.errors import ConfigError, InputError, ShapeError
from motionbase.vision.synthetic import cut_by_border, shift_mask


def _person(H=20, W=30, lo=10, hi=15):
    m = torch.zeros(H, W, dtype=torch.bool)
    m[4:16, lo : hi + 1] = True
    return m


@pytest.mark.parametrize("dx", [0, 3, -4, 29, -29, 30, -31])
def test_shift_mask_equals_a_pixel_loop(dx):
    m = _person()
    H, W = m.shape
    want = torch.zeros_like(m)
    for y in range(H):
        for x in range(W):
            if 0 <= x - dx < W:
                want[y, x] = m[y, x - dx]
    assert torch.equal(shift_mask(m, dx), want)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("fraction", [0.0, 0.4, 0.8])
def test_cut_by_border_removes_that_fraction(side, fraction):
    m = _person(lo=10, hi=20)  # 11 columns wide, hi − lo = 10
    out = cut_by_border(m, fraction, side)
    cols = out.any(0).nonzero().flatten()
    assert out.shape == m.shape
    edge = 0 if side == "left" else m.shape[1] - 1
    assert edge in cols.tolist()  # the border cuts the person
    assert cols.numel() == 11 - round(fraction * 10)


def test_fault_injection_errors():
    with pytest.raises(ConfigError, match="side must be 'left' or 'right'"):
        cut_by_border(_person(), 0.5, "top")
    with pytest.raises(InputError, match="empty mask"):
        cut_by_border(torch.zeros(5, 5, dtype=torch.bool), 0.5)
    with pytest.raises(ShapeError):
        shift_mask(torch.zeros(2, 5, 5, dtype=torch.bool), 1)
