"""Tests of motionbase.vision.contour on synthetic masks with known outlines."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, InputError, ShapeError
from motionbase.vision.contour import (
    DEFAULT_MIN_AREA,
    ContourBatch,
    EmptySilhouetteError,
    mask_contour_points,
    mask_contour_points_batch,
)


def disc(shape=(80, 100), centre=(50, 40), radius=25, value=1, dtype=np.uint8) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.circle(m, centre, radius, 1, thickness=-1)
    return (m.astype(dtype) * value).astype(dtype)


def rectangle(shape=(40, 50), x0=10, x1=40, y0=5, y1=25) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    m[y0:y1 + 1, x0:x1 + 1] = 1
    return m


def closed_spacing(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)


def signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_disc_points_on_circle_evenly_spaced():
    R = 25
    pts = mask_contour_points(disc(radius=R), r=64).double().numpy()
    assert pts.shape == (64, 2)
    dist = np.linalg.norm(pts - np.array([50.0, 40.0]), axis=1)
    assert np.all(np.abs(dist - R) < 1.0)  # boundary pixel centres lie within a pixel of the circle
    gaps = closed_spacing(pts)
    assert gaps.mean() == pytest.approx(2 * np.pi * R / 64, rel=0.1)
    assert gaps.std() < 0.05 * gaps.mean()


def test_rectangle_perimeter_exact_points():
    # pixel-centre outline: 30 x 20, perimeter 100; r = 50 puts a point every 2 px from the top-left
    pts = mask_contour_points(rectangle(), r=50, dtype=torch.float64).numpy()
    top = [(x, 5) for x in range(10, 41, 2)]
    right = [(40, y) for y in range(7, 26, 2)]
    bottom = [(x, 25) for x in range(38, 9, -2)]
    left = [(10, y) for y in range(23, 6, -2)]
    expected = np.array(top + right + bottom + left, dtype=np.float64)
    assert expected.shape == (50, 2)
    np.testing.assert_allclose(pts, expected, atol=1e-9)
    np.testing.assert_allclose(closed_spacing(pts), 2.0, atol=1e-9)


def test_blob_touching_the_border():
    full = np.ones((21, 31), np.uint8)  # the outline runs through the border pixels
    pts = mask_contour_points(full, r=50, dtype=torch.float64).numpy()
    np.testing.assert_allclose(pts, mask_contour_points(rectangle((21, 31), 0, 30, 0, 20), r=50,
                                                        dtype=torch.float64).numpy())
    np.testing.assert_allclose(closed_spacing(pts), 2.0, atol=1e-9)


def test_rectangle_resampled_to_any_r():
    pts = mask_contour_points(rectangle(), r=37, dtype=torch.float64).numpy()
    on_edge = (np.isclose(pts[:, 0], 10) | np.isclose(pts[:, 0], 40)
               | np.isclose(pts[:, 1], 5) | np.isclose(pts[:, 1], 25))
    assert on_edge.all()
    np.testing.assert_allclose(pts[0], [10.0, 5.0])


def test_start_point_and_clockwise_order():
    # a triangle whose topmost row is a single pixel at x = 30
    m = np.zeros((50, 60), np.uint8)
    cv2.fillPoly(m, [np.array([[30, 5], [50, 40], [8, 40]], np.int32)], 1)
    pts = mask_contour_points(m, r=40, dtype=torch.float64).numpy()
    ys, xs = np.nonzero(m)
    top = ys.min()
    np.testing.assert_allclose(pts[0], [xs[ys == top].min(), top])
    assert signed_area(pts) > 0  # clockwise on screen (y down)
    assert pts[1, 0] > pts[0, 0]  # first step goes to the right


def test_largest_of_two_blobs_is_chosen():
    m = disc(centre=(20, 20), radius=6) | disc(centre=(65, 45), radius=18)
    pts = mask_contour_points(m, r=32).numpy()
    dist = np.linalg.norm(pts - np.array([65.0, 45.0]), axis=1)
    assert np.all(np.abs(dist - 18) < 1.0)


def test_holes_are_ignored():
    ring = disc(radius=25)
    ring[disc(radius=10).astype(bool)] = 0
    torch.testing.assert_close(mask_contour_points(ring), mask_contour_points(disc(radius=25)))


def test_input_dtypes_agree():
    base = disc(radius=20)
    ref = mask_contour_points(base)
    variants = [
        base.astype(bool),
        base * 255,
        base.astype(np.uint16) * 256,  # a narrowing cast to uint8 would erase these
        base.astype(np.uint16) * 65535,
        base.astype(np.float32) * 0.5,
        base.astype(np.int16) * -3,
        torch.from_numpy(base.astype(bool)),
        torch.from_numpy(base.astype(np.int16) * 256),
        torch.from_numpy(base.astype(np.int32) * 256).to(torch.uint16),
        torch.from_numpy(base.astype(np.float32)) * 0.25,
    ]
    for v in variants:
        torch.testing.assert_close(mask_contour_points(v), ref)


def test_torch_device_and_dtype(device, dtype):
    mask = torch.from_numpy(disc(radius=15)).to(device)
    pts = mask_contour_points(mask, r=20, dtype=dtype)
    assert pts.shape == (20, 2) and pts.dtype == dtype and pts.device.type == device.type
    torch.testing.assert_close(pts.cpu(), mask_contour_points(disc(radius=15), r=20, dtype=dtype))


def test_empty_and_tiny_masks_raise():
    with pytest.raises(EmptySilhouetteError, match=r"no nonzero pixel \(area 0 px\^2\)") as info:
        mask_contour_points(np.zeros((30, 40), np.uint8))
    assert isinstance(info.value, InputError) and info.value.area == 0.0
    tiny = np.zeros((30, 40), np.uint8)
    tiny[10:13, 10:13] = 1  # enclosed area 2 x 2 = 4
    with pytest.raises(EmptySilhouetteError, match=r"area 4 px\^2 < min_area=50") as info:
        mask_contour_points(tiny)
    assert info.value.area == 4.0 and info.value.min_area == DEFAULT_MIN_AREA
    assert mask_contour_points(tiny, min_area=4.0).shape == (64, 2)
    line = np.zeros((30, 40), np.uint8)
    line[5, 2:30] = 1
    with pytest.raises(EmptySilhouetteError, match=r"area 0 px\^2 < min_area"):
        mask_contour_points(line)


def test_batch_validity_mask():
    frames = np.stack([disc(radius=20), np.zeros((80, 100), np.uint8), disc(radius=2), disc(radius=30)])
    out = mask_contour_points_batch(frames, r=24)
    assert isinstance(out, ContourBatch)
    assert out.points.shape == (4, 24, 2) and out.valid.tolist() == [True, False, False, True]
    torch.testing.assert_close(out.points[0], mask_contour_points(frames[0], r=24))
    torch.testing.assert_close(out.points[3], mask_contour_points(frames[3], r=24))
    assert torch.all(out.points[1:3] == 0)
    assert out.area[1] == 0 and 0 < out.area[2] < DEFAULT_MIN_AREA and out.area[3] > out.area[0]
    tout = mask_contour_points_batch(torch.from_numpy(frames).bool(), r=24)
    torch.testing.assert_close(tout.points, out.points)
    assert torch.equal(tout.valid, out.valid)
    # a list of masks of different sizes
    listed = mask_contour_points_batch([disc(radius=20), rectangle()], r=50)
    assert listed.valid.all()
    torch.testing.assert_close(listed.points[1], mask_contour_points(rectangle(), r=50))


def test_errors():
    with pytest.raises(ShapeError, match=r"mask must have shape \(H, W\), got \(2, 3, 4\)"):
        mask_contour_points(np.zeros((2, 3, 4)))
    with pytest.raises(ShapeError, match=r"mask must have shape \(H, W\), got \(5,\)"):
        mask_contour_points(torch.zeros(5))
    with pytest.raises(DTypeError, match="numpy array or a torch.Tensor, got list"):
        mask_contour_points([[0, 1], [1, 0]])
    with pytest.raises(DTypeError, match="boolean or numeric dtype, got <U1"):
        mask_contour_points(np.array([["a", "b"], ["c", "d"]]))
    with pytest.raises(ConfigError, match="r must be an integer >= 2, got 1"):
        mask_contour_points(disc(), r=1)
    with pytest.raises(ConfigError, match="min_area must be a non-negative finite number, got -1"):
        mask_contour_points(disc(), min_area=-1)
    with pytest.raises(DTypeError, match="dtype must be a floating-point torch.dtype"):
        mask_contour_points(disc(), dtype=torch.int64)
    with pytest.raises(ShapeError, match=r"masks must have shape \(T, H, W\), got \(80, 100\)"):
        mask_contour_points_batch(disc())
    with pytest.raises(ShapeError, match=r"masks\[1\] must have shape \(H, W\)"):
        mask_contour_points_batch([disc(), np.zeros((2, 2, 2))])
    with pytest.raises(DTypeError, match="sequence of masks, got int"):
        mask_contour_points_batch(3)
