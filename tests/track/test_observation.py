"""One observation per frame: the outline measured once, against independent references."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.track.likelihood import ShapeContextLikelihood
from motionbase.track.observation import CLIP_SIDES, observe
from motionbase.vision.contour import EmptySilhouetteError, largest_contour, mask_contour_points


@pytest.fixture(scope="module")
def lk(walk_model):
    return ShapeContextLikelihood(walk_model)


def _blob_reference(mask: np.ndarray):
    """Rows, columns and pixel-centre polygon of the 8-connected blob of largest area (holes filled), by scipy."""
    from scipy import ndimage

    labels, n = ndimage.label(mask != 0, structure=np.ones((3, 3)))
    if n == 0:
        return None
    filled = [ndimage.binary_fill_holes(labels == k) for k in range(1, n + 1)]
    blob = filled[int(np.argmax([f.sum() for f in filled]))]
    rows, cols = np.nonzero(blob.any(axis=1))[0], np.nonzero(blob.any(axis=0))[0]
    return blob, (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))


def test_the_query_is_the_likelihoods_own(walk_model, lk, heldout_walk):
    from motionbase.vision.synthetic import render_sequence

    masks = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[:6], 1.0, 25).masks
    for m in masks:
        obs = observe(m, lk)
        q = lk.encode_mask(m)
        assert torch.equal(obs.query.points, q.points) and torch.equal(obs.query.descriptors, q.descriptors)
        assert float(obs.query.area) == float(q.area) == obs.pixel_area == float(m.sum())


def test_box_height_foot_and_centroid_against_scipy(lk):
    rng = np.random.default_rng(0)
    for _ in range(30):
        m = rng.random((40, 30)) < 0.04  # specks
        top, left = rng.integers(2, 10), rng.integers(2, 12)
        h, w = rng.integers(12, 25), rng.integers(5, 12)
        m[top : top + h, left : left + w] = True  # the person, by far the largest blob
        obs = observe(torch.from_numpy(m), lk, min_area=10)
        blob, box = _blob_reference(m)
        assert obs.bbox == box
        assert obs.height == int(box[3] - box[1] + 1)
        assert obs.foot == (0.5 * (box[0] + box[2]), box[3])
        # the outline's area centroid is the blob's centroid up to the outline's half-pixel inset
        ys, xs = np.nonzero(blob)
        assert obs.centroid == pytest.approx((xs.mean(), ys.mean()), abs=0.6)
        curve, area = largest_contour(m)
        assert obs.area == area and not obs.touches_border


def test_a_ring_is_the_blob_whose_outline_encloses_most(lk):
    m = np.zeros((30, 30), dtype=np.uint8)
    m[2:20, 2:12] = 1
    m[4:18, 4:10] = 0  # a ring of 96 pixels whose outline encloses 17 × 9 = 153 px²
    m[21:29, 14:29] = 1  # a solid blob of 120 pixels enclosing 7 × 14 = 98 px²
    obs = observe(m, lk, min_area=0)
    assert obs.height == 18 and obs.bbox == (2.0, 2.0, 11.0, 19.0)
    assert float(obs.query.points[:, 1].max()) < 20


def test_cut_blank_and_tiny_silhouettes(lk):
    m = np.zeros((10, 10), dtype=np.uint8)
    m[3:8, 3:6] = 255  # 5 rows; its outline, through the pixel centres, encloses 4 × 2 = 8 px²
    assert observe(m, lk, min_area=8).height == 5
    m[0, 9] = 1  # a speck in the top row is not the person
    assert observe(m, lk, min_area=8).height == 5
    tiny = observe(m, lk, min_area=9)  # min_area as for the query
    assert not tiny.present and tiny.bbox is None and tiny.height is None and tiny.foot is None
    assert tiny.area == 8.0 and tiny.pixel_area == 16.0
    with pytest.raises(EmptySilhouetteError):
        mask_contour_points(m, min_area=9)
    blank = observe(np.zeros((5, 5)), lk)
    assert not blank.present and blank.area == 0 and blank.clipped_sides == () and not blank.touches_border
    m[0:3, 4] = 1  # the person touches the top: no measurable height, and a cut body
    obs = observe(m, lk, min_area=0)
    assert obs.height is None and obs.touches_border
    m[0:3, 4] = 0
    m[7:10, 4] = 1  # ... or the bottom
    assert observe(m, lk, min_area=0).height is None
    m[9, 4] = 0  # one row short of it
    assert observe(m, lk, min_area=0).height == 6 and not observe(m, lk, min_area=0).touches_border


def test_clipped_sides_follow_the_contour_points_rule(lk):
    m = np.zeros((40, 40), dtype=np.uint8)
    m[5:35, 0:10] = 1  # along the left border
    obs = observe(m, lk, min_area=0)
    assert obs.clipped_sides == ("left",) and obs.clipped and obs.touches_border
    assert not observe(m, lk, min_area=0, clip_sides=("right", "top")).clipped
    x = obs.query.points[:, 0]
    assert int((x <= 1.0).sum()) >= 2  # the rule: at least two of the r points within `border`
    m2 = np.zeros((40, 40), dtype=np.uint8)
    m2[2:38, 15:25] = 1  # two rows from the top and bottom: within border=2, not within 1
    assert observe(m2, lk, min_area=0).clipped_sides == ()
    assert observe(m2, lk, min_area=0, border=2.0).clipped_sides == ("top", "bottom")
    assert set(CLIP_SIDES) == {"left", "right", "top", "bottom"}


def test_errors_name_the_argument(lk):
    with pytest.raises(ShapeError, match="mask must have shape"):
        observe(np.zeros((2, 3, 4)), lk)
    with pytest.raises(DTypeError, match="mask must be a numpy array or a torch.Tensor"):
        observe([[0, 1]], lk)
    for bad in (-1, float("nan"), "1"):
        with pytest.raises(ConfigError, match="min_area"):
            observe(np.zeros((4, 4)), lk, min_area=bad)
        with pytest.raises(ConfigError, match="border"):
            observe(np.zeros((4, 4)), lk, border=bad)
    with pytest.raises(ConfigError, match="clip_sides"):
        observe(np.zeros((4, 4)), lk, clip_sides=("front",))
    with pytest.raises(ConfigError, match="clip_sides"):
        observe(np.zeros((4, 4)), lk, clip_sides="left")
