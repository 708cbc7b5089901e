"""The depth-motion cue (silhouette height trend) and its use by the initialisation and the tracker."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DTypeError, ShapeError
from motionbase.render.camera import default_focal
from motionbase.track.init import InitSettings, auto_initialise, heading_bins
from motionbase.track.motion_cue import DepthCue, silhouette_height, theil_sen_slope
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.vision.contour import EmptySilhouetteError, largest_contour, mask_contour_points
from motionbase.vision.synthetic import render_sequence

SIZE = (200, 200)
FOCAL = default_focal(SIZE[0])


# ------------------------------------------------------------------------------------ pieces


def _height_reference(mask: np.ndarray):
    """Rows of the 8-connected blob of largest enclosed area, by scipy.

    The area here is the pixel count with holes filled, a little more than the outline's polygon
    area that the code ranks by; the two agree on which blob is largest when one is clearly so.
    """
    from scipy import ndimage

    labels, n = ndimage.label(mask != 0, structure=np.ones((3, 3)))
    if n == 0:
        return None
    filled = [ndimage.binary_fill_holes(labels == k) for k in range(1, n + 1)]
    k = int(np.argmax([f.sum() for f in filled]))
    rows = np.nonzero(filled[k].any(axis=1))[0]
    if rows[0] == 0 or rows[-1] == mask.shape[0] - 1:
        return None
    return int(rows[-1] - rows[0] + 1)


def test_silhouette_height_is_the_matched_blobs_against_scipy():
    rng = np.random.default_rng(0)
    for _ in range(40):
        m = rng.random((24, 18)) < 0.08  # specks
        top, left = rng.integers(2, 8), rng.integers(2, 10)
        m[top : top + rng.integers(9, 15), left : left + 4] = True  # the person, by far the largest blob
        assert silhouette_height(torch.from_numpy(m)) == _height_reference(m)
    # a ring holds fewer pixels than a solid blob but encloses more: the tracker's outline is the ring's
    m = np.zeros((30, 30), dtype=np.uint8)
    m[2:20, 2:12] = 1
    m[4:18, 4:10] = 0  # a ring of 96 pixels whose outline encloses 17 × 9 = 153 px²
    m[21:29, 14:29] = 1  # a solid blob of 120 pixels enclosing 7 × 14 = 98 px²
    assert silhouette_height(torch.from_numpy(m)) == 18 == _height_reference(m)
    pts = mask_contour_points(torch.from_numpy(m), r=32, min_area=0)
    assert float(pts[:, 1].max()) < 20  # the query's outline is the ring too
    m = np.zeros((10, 10), dtype=np.uint8)
    m[3:8, 3:6] = 255  # 5 rows; its outline, through the pixel centres, encloses 4 × 2 = 8 px²
    assert silhouette_height(torch.from_numpy(m)) == 5
    m[0, 9] = 1  # a speck in the top row is not the person
    assert silhouette_height(torch.from_numpy(m)) == 5
    assert silhouette_height(torch.from_numpy(m), min_area=8) == 5
    assert silhouette_height(torch.from_numpy(m), min_area=9) is None  # min_area as for the query
    with pytest.raises(EmptySilhouetteError):
        mask_contour_points(torch.from_numpy(m), min_area=9)
    assert silhouette_height(torch.zeros(5, 5)) is None
    m[0:3, 4] = 1  # the person touches the top: a cut silhouette has no measurable height
    assert silhouette_height(torch.from_numpy(m)) is None
    m[0:3, 4] = 0
    m[7:10, 4] = 1  # ... or the bottom
    assert silhouette_height(torch.from_numpy(m)) is None
    m[9, 4] = 0  # one row short of it
    assert silhouette_height(torch.from_numpy(m)) == 6
    with pytest.raises(ShapeError, match="mask"):
        silhouette_height(torch.zeros(2, 3, 4))
    # the public outline function checks its input too
    with pytest.raises(ShapeError, match="mask must have shape"):
        largest_contour(np.zeros((2, 3, 4)))
    with pytest.raises(DTypeError, match="mask must be a numpy array or a torch.Tensor"):
        largest_contour([[0, 1]])
    curve, area = largest_contour(np.pad(np.ones((3, 4), dtype=bool), 2))
    assert area == 6.0 and curve.min(0).tolist() == [2, 2] and curve.max(0).tolist() == [5, 4]


def _theil_sen_loop(t, y):
    s = [(y[j] - y[i]) / (t[j] - t[i]) for i in range(len(t)) for j in range(i + 1, len(t)) if t[j] != t[i]]
    return float(np.median(s)) if len(s) % 2 else float(sorted(s)[len(s) // 2 - 1])  # torch's lower median


def test_theil_sen_matches_a_pair_loop_and_batches():
    g = torch.Generator().manual_seed(0)
    t = torch.cumsum(torch.rand(4, 9, generator=g, dtype=torch.float64) + 0.1, -1)
    y = torch.randn(4, 9, generator=g, dtype=torch.float64)
    got = theil_sen_slope(t, y)
    for b in range(4):
        assert float(got[b]) == pytest.approx(_theil_sen_loop(t[b].tolist(), y[b].tolist()), abs=1e-12)
        assert float(theil_sen_slope(t[b], y[b])) == float(got[b])


def test_theil_sen_ignores_an_outlier_and_equal_times():
    t = torch.arange(10.0, dtype=torch.float64)
    y = 0.3 * t + 1.0
    y[4] = 50.0
    assert float(theil_sen_slope(t, y)) == pytest.approx(0.3, abs=1e-12)
    t2 = torch.tensor([0.0, 0.0, 1.0, 2.0], dtype=torch.float64)
    assert float(theil_sen_slope(t2, 2 * t2)) == pytest.approx(2.0)
    with pytest.raises(ShapeError, match="same shape"):
        theil_sen_slope(t, y[:3])
    with pytest.raises(ShapeError, match="at least 2"):
        theil_sen_slope(t[:1], y[:1])


def test_depth_cue_calls_growth_shrinkage_and_nothing():
    grow, shrink, bob = DepthCue(10, 0.06), DepthCue(10, 0.06), DepthCue(10, 0.06)
    for k in range(10):
        assert grow.hemisphere(k) is None  # not before the window is full
        grow.push(k, round(100 * 1.02**k))
        shrink.push(k, round(100 * 0.98**k))
        bob.push(k, 100 + (2 if k % 2 else -2))
    assert grow.change(9) == pytest.approx(9 * math.log(1.02), abs=0.01)
    assert grow.hemisphere(9) == 1 and shrink.hemisphere(9) == -1 and bob.hemisphere(9) is None
    grow.push(10, None)  # an unmeasurable frame records nothing
    assert grow.hemisphere(10) == 1 and grow.n_heights == 10
    assert grow.hemisphere(9 + 2 * 10) is None  # the window went stale and was dropped
    assert grow.n_heights == 0
    grow.reset()
    assert grow.change(0) is None
    for bad in (1, 2.5, True):
        with pytest.raises(ConfigError, match="window"):
            DepthCue(bad)
    for bad in (0, -1, "x"):
        with pytest.raises(ConfigError, match="threshold"):
            DepthCue(10, bad)
    for bad in (9, 12.5, True):
        with pytest.raises(ConfigError, match="max_span"):
            DepthCue(10, 0.06, max_span=bad)
    cue = DepthCue(3)
    cue.push(5, 100)
    with pytest.raises(ValueError, match="frames must increase: got 5 after 5"):
        cue.push(5, 101)


# ---------------------------------------------------------------------------- synthetic walks


@pytest.fixture(scope="module")
def walking_at_45(walk_model, heldout_walk):
    """16_32 (its steady part) walked through the scene at 45° (towards the camera's right), seen in perspective."""
    return render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:80], math.radians(45), 25,
                           image_size=SIZE, focal=FOCAL, root_motion=True)


def test_root_motion_follows_the_heading(walk_model, heldout_walk):
    poses = heldout_walk.motion.poses[40:60]
    for deg, axis, sign in ((0, 2, -1), (90, 0, 1), (180, 2, 1), (-90, 0, -1)):
        seq = render_sequence(walk_model.skeleton, poses, math.radians(deg), 25, image_size=SIZE, focal=FOCAL,
                              root_motion=True)
        root = seq.joints_camera[:, 0]
        travel = root[-1] - root[0]
        # facing the camera (0°) walks towards it (−z), 90° to the image right (+x)
        assert sign * float(travel[axis]) > 0.5, (deg, travel)
        assert abs(float(travel[2 - axis])) < 0.25 * abs(float(travel[axis])), (deg, travel)
        # the middle frame's root is on the camera's axis
        assert abs(float(seq.joints_camera[10, 0, 0])) < 1e-9
    centred = render_sequence(walk_model.skeleton, poses, math.radians(45), 25, image_size=SIZE, focal=FOCAL)
    moving = render_sequence(walk_model.skeleton, poses, math.radians(45), 25, image_size=SIZE, focal=FOCAL,
                             root_motion=True)
    torch.testing.assert_close(moving.root_relative_camera, centred.root_relative_camera)
    assert torch.equal(moving.poses[:, 1], centred.poses[:, 1])  # the vertical bob is the same
    assert not torch.equal(moving.poses[:, 0], centred.poses[:, 0])


def test_the_cue_reads_the_rendered_walks(walk_model, heldout_walk):
    poses = heldout_walk.motion.poses[40:80]
    for deg, want in ((45, 1), (135, -1), (-45, 1), (90, None)):
        seq = render_sequence(walk_model.skeleton, poses, math.radians(deg), 25, image_size=SIZE, focal=FOCAL,
                              root_motion=True)
        cue = DepthCue(20, 0.08)
        calls = []
        for t in range(seq.masks.shape[0]):
            cue.push(t, silhouette_height(seq.masks[t]))
            calls.append(cue.hemisphere(t))
        assert set(calls[19:]) == {want}, (deg, calls)
        assert calls[:19] == [None] * 19


def test_init_searches_only_the_hemisphere(walk_model, walking_at_45):
    from motionbase.track.likelihood import ShapeContextLikelihood

    lk = ShapeContextLikelihood(walk_model)
    q = lk.encode_mask(walking_at_45.masks[0])
    centres = 0.5 * (heading_bins(8)[1:] + heading_bins(8)[:-1])
    for hemi in (1, -1):
        r = auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator().manual_seed(0),
                            InitSettings(), hemisphere=hemi)
        searched = torch.isfinite(r.bin_costs)
        assert torch.equal(searched, torch.cos(centres) * hemi > 0)
        assert hemi * math.cos(float(r.heading)) > -math.sin(math.radians(22.5))  # margin: half a bin past ±90°
    for bad in (0, 2, True, "front"):
        with pytest.raises(ConfigError, match="hemisphere"):
            auto_initialise(walk_model.prior, lambda x, h: lk.cost(x, h, q), torch.Generator(), hemisphere=bad)


def _bin_reaches(lo: float, hi: float, hemi: int) -> bool:
    grid = np.linspace(lo, hi, 2001)
    return bool((np.cos(grid) * hemi > 1e-9).any())


@pytest.mark.parametrize("n_bins", range(1, 13))
def test_hemisphere_bins_cover_every_heading(n_bins):
    from motionbase.track.init import _hemisphere_bins

    edges = heading_bins(n_bins)
    for hemi in (1, -1):
        got = set(_hemisphere_bins(edges, hemi).tolist())
        want = {k for k in range(n_bins) if _bin_reaches(float(edges[k]), float(edges[k + 1]), hemi)}
        assert got == want, (n_bins, hemi)
    assert set(_hemisphere_bins(edges, 1).tolist()) | set(_hemisphere_bins(edges, -1).tolist()) == set(range(n_bins))
    if n_bins == 8:  # the paper's bins split 4 / 4
        assert _hemisphere_bins(edges, 1).tolist() == [2, 3, 4, 5]


class _MirroredStart(Tracker):
    """A tracker whose first initialisation is forced into the wrong (facing-away) hemisphere."""

    def initialise(self, query, generator, hemisphere=None):
        return super().initialise(query, generator, -1 if hemisphere is None else hemisphere)


def test_the_tracker_leaves_the_depth_mirror(walk_model, walking_at_45):
    truth = walking_at_45.heading
    runs = {}
    for cue in (True, False):
        tr = _MirroredStart(walk_model, TrackerSettings(filter=FilterSettings(n_particles=40), motion_cue=cue,
                                                        cue_lookahead=False))
        runs[cue] = tr.track(walking_at_45.masks, torch.Generator().manual_seed(1))
    assert math.cos(float(runs[True].heading[0])) < -0.35  # both start on the mirror side
    moved = [i["frame"] for i in runs[True].inits if i["reason"] == "motion"]
    assert moved == [19]  # as soon as the window is full
    err = torch.rad2deg((runs[True].heading - truth + math.pi) % (2 * math.pi) - math.pi).abs()
    assert float(err[20:].mean()) < 20, err
    # without the cue the track stays on the mirror heading π − h
    assert not any(i["reason"] == "motion" for i in runs[False].inits)
    assert float(torch.cos(runs[False].heading[20:]).max()) < 0


def test_lookahead_starts_on_the_right_side(walk_model, walking_at_45):
    tr = _MirroredStart(walk_model, TrackerSettings(filter=FilterSettings(n_particles=40)))
    assert tr.lookahead_hemisphere(walking_at_45.masks, 0) == 1
    assert tr.lookahead_hemisphere(walking_at_45.masks.numpy(), 25) is None  # fewer than cue_window frames left
    res = tr.track(walking_at_45.masks, torch.Generator().manual_seed(0))
    assert [i["reason"] for i in res.inits] == ["start"]
    err = torch.rad2deg((res.heading - walking_at_45.heading + math.pi) % (2 * math.pi) - math.pi).abs()
    assert float(err.mean()) < 20, err


def test_a_silent_cue_changes_nothing(walk_model, heldout_walk):
    """On the spot under weak perspective the cue is silent: bit-identical to the tracker without it."""
    seq = render_sequence(walk_model.skeleton, heldout_walk.motion.poses[40:70], math.radians(45), 25, image_size=SIZE)
    runs = [Tracker(walk_model, TrackerSettings(filter=FilterSettings(n_particles=30), motion_cue=cue)).track(
        seq.masks, torch.Generator().manual_seed(0)) for cue in (True, False)]
    assert torch.equal(runs[0].heading, runs[1].heading) and torch.equal(runs[0].base, runs[1].base)
    assert [i["reason"] for i in runs[0].inits] == [i["reason"] for i in runs[1].inits]


def test_lookahead_start_is_checked(walk_model, walking_at_45):
    tr = Tracker(walk_model)
    for bad in (-1, 41, 2.0):
        with pytest.raises(ConfigError, match="start must be a frame index in \\[0, 40\\]"):
            tr.lookahead_hemisphere(walking_at_45.masks, bad)
    assert tr.lookahead_hemisphere(walking_at_45.masks, 40) is None


def test_baseline_a_gets_the_cue_too(walk_model, walking_at_45):
    from motionbase.eval.baselines import track_no_dynamics

    for cue, side in ((True, 1), (False, -1)):
        tr = _MirroredStart(walk_model, TrackerSettings(filter=FilterSettings(n_particles=20), motion_cue=cue))
        est = track_no_dynamics(tr, walking_at_45.masks, torch.Generator().manual_seed(0))
        # with the cue every frame's initialisation searches the facing side (within the margin);
        # without it the forced start searches the side facing away on every frame
        assert (torch.cos(est.heading) * side > -math.sin(math.radians(22.5))).all(), est.heading


@pytest.mark.parametrize(
    "field, value, match",
    [("motion_cue", 1, "motion_cue must be a bool"), ("cue_window", 1, "cue_window"),
     ("cue_window", 2.0, "cue_window"), ("cue_threshold", 0, "cue_threshold"), ("cue_min_cos", 1.5, "cue_min_cos"),
     ("cue_accept", math.inf, "cue_accept"), ("cue_accept", "big", "cue_accept"),
     ("cue_lookahead", None, "cue_lookahead must be a bool")],
)
def test_cue_settings_are_validated(field, value, match):
    with pytest.raises(ConfigError, match=match):
        TrackerSettings(**{field: value})
