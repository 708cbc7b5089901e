"""The overlay video's pieces: the crop, the background under the model, and the 3D panel's views."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from motionbase.errors import ShapeError
from motionbase.viz.overlay import AlignedModel, overlay_frame, shift_aligned
from motionbase.viz.scene import (
    PATH_BGR,
    TRACKED_BGR,
    TRUTH_BGR,
    annotate,
    crop_window,
    panel_bounds,
    scene_panel,
    side_by_side,
    side_view_pixel,
    top_view_pixel,
)


def _stick(n=31):
    parents = [-1] + list(range(n - 1))
    j = np.stack([np.linspace(-0.3, 0.3, n), -np.linspace(0, 1.6, n), 5.0 + np.linspace(-0.2, 0.2, n)], -1)
    return j, parents


def test_the_top_view_draws_the_path_where_the_root_was():
    j, parents = _stick()
    path = np.stack([np.linspace(-1, 1, 30), np.zeros(30), np.linspace(6, 4, 30)], -1)
    b = panel_bounds(np.concatenate([path, j + path[-1]]), ground_y=0.9)
    img = scene_panel(j + path[-1], parents, path, math.radians(45), b, (400, 300), 0.9)
    assert img.shape == (400, 300, 3) and img.dtype == np.uint8
    top = img[:200]
    for p in path[2:-3:4]:  # the path's pixels (away from the body at its end) have the path's colour
        u, v = np.round(top_view_pixel(p, b, 300, 200)).astype(int)
        patch = top[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3)
        assert any(np.abs(px.astype(int) - PATH_BGR).max() < 40 for px in patch), (p, patch)
    # the top view: the left end of the path (x = −1) is left of the right end, the far end above the near one
    a, c = top_view_pixel(path[[0, -1]], b, 300, 200)
    assert a[0] < c[0] and a[1] < c[1]
    # the side view: the ground line at y = 0.9, the head above the feet
    side = img[200:]
    g = int(round(side_view_pixel(np.array([0, 0.9, 0]), b, 300, 200)[1]))
    assert (np.abs(side[g].astype(int) - 120).max(axis=-1) < 30).mean() > 0.9
    head, feet = side_view_pixel(np.stack([j[-1] + path[-1], j[0] + path[-1]]), b, 300, 200)
    assert head[1] < feet[1]
    # a truth in its own colour
    with_truth = scene_panel(j + path[-1], parents, path, 0.0, b, (400, 300), 0.9, truth=j + path[-1] + [0.3, 0, 0])
    assert (np.abs(with_truth.astype(int) - TRUTH_BGR).max(-1) < 40).sum() > 20
    assert (np.abs(img.astype(int) - TRACKED_BGR).max(-1) < 40).sum() > 20
    with pytest.raises(ShapeError, match="joints"):
        scene_panel(np.zeros((3, 2)), parents[:3], path, 0.0, b, (100, 100))


def test_the_crop_has_one_size_and_follows_the_person():
    boxes = [(10.0, 20.0, 30.0, 80.0), None, (100.0, 22.0, 118.0, 84.0), (170.0, 20.0, 179.0, 70.0)]
    (h, w), corners = crop_window(boxes, (144, 180))
    assert h <= 144 and w <= 180 and h >= 65 * 1.6 and w >= 21 * 1.6
    for (x0, y0), b in zip(corners, boxes):
        assert 0 <= x0 <= 180 - w and 0 <= y0 <= 144 - h
        if b is not None and b[2] < 170:
            assert x0 <= b[0] and b[2] <= x0 + w  # the person inside the crop
    assert corners[1] == corners[0]  # no box: the last one's place
    assert crop_window([None, None], (50, 60)) == ((50, 60), [(0, 0), (0, 0)])


def test_overlay_draws_on_the_video_frame_or_the_mask():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)
    a = torch.tensor([[20.0, 10.0]], dtype=torch.float64)
    al = AlignedModel(a=a, b=a + torch.tensor([[0.0, 15.0]], dtype=torch.float64), radius=torch.tensor([3.0], dtype=torch.float64),
                      joints=torch.tensor([[20.0, 10.0], [20.0, 25.0]], dtype=torch.float64))
    img = overlay_frame(frame, al, [-1, 0], scale=2)
    up = cv2.resize(frame[..., ::-1], (100, 80), interpolation=cv2.INTER_NEAREST)
    far = np.ones((80, 100), bool)
    far[10:60, 25:60] = False  # around the model
    assert np.array_equal(img[far], up[far])  # the video's own pixels (as BGR) under the overlay
    mask = np.zeros((40, 50), bool)
    mask[10:25, 18:23] = True
    grey = overlay_frame(mask, al, [-1, 0], scale=2)
    assert set(np.unique(grey[far])) <= {0, 110}
    moved = shift_aligned(al, -5, -3)
    torch.testing.assert_close(moved.a, al.a - torch.tensor([5.0, 3.0], dtype=torch.float64))
    with pytest.raises(ShapeError, match="background"):
        overlay_frame(np.zeros((4, 4, 2)), al, [-1, 0])
    canvas = np.zeros((60, 200, 3), np.uint8)
    annotate(canvas, ["frame 3"], [("LOST", (0, 0, 200))])
    assert ((canvas == (0, 0, 200)).all(-1)).sum() > 50 and canvas.max() == 255  # the flag's box, white text
    assert side_by_side(np.zeros((5, 3, 3), np.uint8), np.zeros((7, 2, 3), np.uint8)).shape == (7, 5, 3)


def _best_match(haystack: np.ndarray, needle: np.ndarray) -> float:
    return float(cv2.matchTemplate(haystack, needle, cv2.TM_CCOEFF_NORMED).max())


def test_track_cli_overlays_the_video_and_writes_bvh_and_viewer(walk_model_path, real_root, tmp_path):
    """--video: the overlay's background is the video's frame (not the mask); the outputs are all there."""
    from motionbase.cli.track import main as track_main
    from motionbase.mocap.bvh import load_bvh
    from motionbase.vision.video import read_video

    video = real_root / "weizmann/videos/walk/ido_walk.avi"
    out = tmp_path / "v"
    assert track_main(["--model", str(walk_model_path), "--video", str(video), "--frames", "10:16", "--particles", "20",
                       "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overlay"] == "overlay.mp4" and summary["bvh"] == "motion.bvh" and summary["viewer"] == "viewer.html"
    assert load_bvh(out / "motion.bvh").num_frames == 6
    cap = cv2.VideoCapture(str(out / "overlay.mp4"))
    ok, first = cap.read()
    cap.release()
    assert ok and first.shape[0] >= 360  # a 144-row input, upscaled to a readable size
    from motionbase.vision.video import masks_from_frames

    frames = read_video(video).frames
    frame = np.ascontiguousarray(frames[10][..., ::-1])  # RGB → BGR
    # the mask the run tracked (background subtraction is deterministic), drawn as the mask overlay would
    mask = masks_from_frames(frames)[10].numpy()
    grey = np.dstack([mask.astype(np.uint8) * 110] * 3)
    # the overlay's left part (below the text), shrunk back, is found in the video frame, far better
    # than in the mask
    left = first[60:, : first.shape[1] // 2]
    best = {"frame": -1.0, "grey": -1.0}
    for s in range(2, 7):
        cand = cv2.resize(left, (left.shape[1] // s, left.shape[0] // s), interpolation=cv2.INTER_AREA)
        if cand.shape[0] < frame.shape[0] and cand.shape[1] < frame.shape[1]:
            best["frame"] = max(best["frame"], _best_match(frame, cand))
            best["grey"] = max(best["grey"], _best_match(grey, cand))
    assert best["frame"] > 0.4 and best["frame"] > best["grey"] + 0.2, best
