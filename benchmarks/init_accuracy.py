"""Heading found by the automatic initialisation, with and without the direction of travel.

    python benchmarks/init_accuracy.py [--model runs/walking/model.pt] [--clips 100] [--trials 16_32,16_47]

Each clip: a random start frame of a held-out walk and a random heading; the walker moves through the
scene as recorded (root motion kept) and a pinhole camera sees it. The initialisation runs on the
clip's first frame (paper Sec. 5.1) once over all heading bins, and once over the heading window
the direction of travel gives, read from the clip's first ``travel_window`` seconds of silhouettes
with the body's nominal size (the tracker's lookahead). Reported
per variant: the winning bin and the initial heading's bin, each right, depth-mirrored (the bin of
π − h) or other; and the initial heading's error (strict, and up to the mirror).

``--single-frame`` runs instead the protocol of the tracking issue and of ``tests/track/test_init.py``:
``--seeds`` sets of ``--clips`` single frames of 16_32, each at a uniformly random heading, centred,
weak perspective, 160 × 160 px, all bins searched. A silhouette alone cannot tell h from π − h, so the
depth-mirrored bin is its own class. Misses of both bins are split by how far the true heading (or
its mirror) lies from the nearest bin edge: a heading a few degrees from an edge is missed by any
estimate whose error is a few degrees. The last column is the likelihood's own bound: the true pose
itself (not its base-space projection), turned through 360 headings 1° apart (half a degree off
the whole degrees, so that none lies on a bin edge), and the heading at which it costs least.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.body.pose import amc_to_canonical  # noqa: E402
from motionbase.eval.metrics import depth_ambiguous_heading_error, heading_error  # noqa: E402
from motionbase.model import load_model, yaw_matrix  # noqa: E402
from motionbase.render.camera import default_focal  # noqa: E402
from motionbase.track.init import heading_bin, heading_bins  # noqa: E402
from motionbase.track.likelihood import LikelihoodSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402

SIZE = (200, 200)


def _bin(h: float, edges: torch.Tensor) -> int:
    return int(heading_bin(h, edges.numel() - 1))


def _edge_distance(h: float, edges: torch.Tensor) -> float:
    """Degrees from heading ``h`` to the nearest bin edge."""
    lo = edges[:-1]
    return math.degrees(float(heading_error(torch.full_like(lo, h), lo).min()))


def single_frame(tracker: Tracker, model, seeds: int, clips: int) -> None:
    """The tracking issue's protocol, over several seeds; prints one row per seed and the pooled row."""
    edges = heading_bins(tracker.settings.init.n_bins)
    poses = load_trial("16_32", None, model.fps).motion.poses
    print(f"machine: {machine()}; {seeds} seeds × {clips} single frames of 16_32, centred, weak perspective, "
          f"160x160 px, all {tracker.settings.init.n_bins} bins, {tracker.settings.likelihood.n_points} contour points\n")
    print("| seed | initial heading's bin right | mirrored | right or mirrored | missed, truth ≤ 5° from an edge | "
          "missed, 5–11.25° | missed, farther | median error up to the mirror ° | winning bin right or mirrored | "
          "true pose, best of 360 headings: bin right or mirrored |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    pooled = []
    for seed in range(1, seeds + 1):
        g = torch.Generator().manual_seed(seed)
        frames = torch.randint(0, poses.shape[0], (clips,), generator=g)
        headings = (torch.rand(clips, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
        rows = []
        for f, h in zip(frames.tolist(), headings.tolist()):
            seq = render_sequence(model.skeleton, poses[f : f + 1], h, model.fps, image_size=(160, 160))
            q = tracker.query(seq.masks[0])
            res = tracker.initialise(q, g)
            true_h = float(seq.heading[0])
            tb, mb, fb = _bin(true_h, edges), _bin(math.pi - true_h, edges), _bin(float(res.heading), edges)
            amb = math.degrees(float(depth_ambiguous_heading_error(res.heading, torch.tensor(true_h))))
            # the likelihood's own bound: the true pose itself, turned through 360 headings
            ob = _bin(_best_heading_of_true_pose(tracker, model, poses[f : f + 1], q), edges)
            rows.append((fb == tb, fb != tb and fb == mb, res.bin in (tb, mb), _edge_distance(true_h, edges), amb,
                         ob in (tb, mb)))
        pooled += rows
        _single_frame_row(str(seed), rows)
    _single_frame_row(f"all {len(pooled)}", pooled)


def _best_heading_of_true_pose(tracker: Tracker, model, pose: torch.Tensor, query) -> float:
    """The heading (1° grid, none on a bin edge) at which the true AMC pose (1, C) costs least."""
    p = pose.to(model.dtype)
    own = amc_to_canonical(p, model.layout).heading
    grid = torch.deg2rad(torch.arange(-180, 180, dtype=model.dtype) + 0.5)
    # joints at heading θ: Ry(θ − own heading) · joints (the likelihood makes them root-relative)
    joints = (yaw_matrix(grid - own) @ model.skeleton(p).transpose(-1, -2)).transpose(-1, -2)
    return float(grid[torch.argmin(tracker.likelihood.cost_of_joints(joints, query))])


def _single_frame_row(label: str, rows: list) -> None:
    n = len(rows)
    right = sum(r[0] for r in rows)
    mirror = sum(r[1] for r in rows)
    miss = [r[3] for r in rows if not (r[0] or r[1])]
    med = sorted(r[4] for r in rows)[n // 2]
    print(f"| {label} | {right} | {mirror} | {right + mirror} ({100 * (right + mirror) / n:.1f} %) | "
          f"{sum(d <= 5 for d in miss)} | {sum(5 < d <= 11.25 for d in miss)} | {sum(d > 11.25 for d in miss)} | "
          f"{med:.1f} | {sum(r[2] for r in rows)} | {sum(r[5] for r in rows)} ({100 * sum(r[5] for r in rows) / n:.1f} %) |",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--trials", default="16_32,16_47", help="held-out walks (comma-separated); ignored with --single-frame")
    ap.add_argument("--clips", type=int, default=100)
    ap.add_argument("--skip", type=int, default=30,
                    help="first frames of each trial not used (the walk's start); ignored with --single-frame")
    ap.add_argument("--seed", type=int, default=0, help="ignored with --single-frame, whose sets are seeds 1..--seeds")
    ap.add_argument("--single-frame", action="store_true", help="the tracking issue's single-frame protocol (16_32)")
    ap.add_argument("--seeds", type=int, default=5, help="with --single-frame: sets of --clips frames")
    ap.add_argument("--points", type=int, default=LikelihoodSettings().n_points, help="contour points r of the likelihood")
    args = ap.parse_args()
    for name in ("clips", "seeds"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1")
    if args.points < 8:
        ap.error("--points must be at least 8")
    model = load_model(args.model)
    tracker = Tracker(model, TrackerSettings(likelihood=LikelihoodSettings(n_points=args.points)))
    if args.single_frame:
        single_frame(tracker, model, args.seeds, args.clips)
        return
    window = tracker.travel_frames
    trials = [load_trial(t, None, model.fps) for t in args.trials.split(",")]
    g = torch.Generator().manual_seed(args.seed)
    edges = heading_bins(tracker.settings.init.n_bins)
    focal = default_focal(SIZE[0])
    counts = {v: {"win_right": 0, "win_mirror": 0, "right": 0, "mirror": 0, "err": [], "amb": []}
              for v in ("all bins", "travel")}
    silent = 0
    for k in range(args.clips):
        trial = trials[k % len(trials)]
        poses = trial.motion.poses
        start = args.skip + int(torch.randint(0, poses.shape[0] - args.skip - window, (1,), generator=g))
        h = float((torch.rand(1, generator=g, dtype=torch.float64) * 2 - 1) * math.pi)
        seq = render_sequence(model.skeleton, poses[start : start + window], h, model.fps, image_size=SIZE,
                              focal=focal, root_motion=True)
        q = tracker.query(seq.masks[0])
        true_h = float(seq.heading[0])
        tb, mb = _bin(true_h, edges), _bin(math.pi - true_h, edges)
        travel = tracker.lookahead_travel([tracker.observe(m) for m in seq.masks], 0, seq.camera)
        silent += travel is None
        for variant, win in (("all bins", None), ("travel", tracker.travel_window_of(travel))):
            res = tracker.initialise(q, torch.Generator().manual_seed(args.seed + k), None, win)
            c = counts[variant]
            fb = _bin(float(res.heading), edges)
            c["win_right"] += res.bin == tb
            c["win_mirror"] += res.bin != tb and res.bin == mb
            c["right"] += fb == tb
            c["mirror"] += fb != tb and fb == mb
            c["err"].append(math.degrees(float(heading_error(res.heading, torch.tensor(true_h, dtype=res.heading.dtype)))))
            c["amb"].append(math.degrees(float(depth_ambiguous_heading_error(res.heading, torch.tensor(true_h)))))
    n = args.clips
    print(f"machine: {machine()}; model {args.model}; trials {args.trials}; {n} clips of {window} frames, "
          f"{SIZE[1]}x{SIZE[0]} px, pinhole f = {focal:.0f} px; the direction of travel was silent on {silent}/{n} clips\n")
    print("| variant | winning bin right | winning bin mirrored | initial heading's bin right | mirrored | "
          "error ≤ 22.5° | median error ° | ≤ 22.5° up to the mirror |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for variant, c in counts.items():
        err, amb = sorted(c["err"]), c["amb"]
        print(f"| {variant} | {c['win_right']}/{n} | {c['win_mirror']}/{n} | {c['right']}/{n} | {c['mirror']}/{n} | "
              f"{sum(e <= 22.5 for e in err)}/{n} | {err[n // 2]:.1f} | {sum(e <= 22.5 for e in amb)}/{n} |")


if __name__ == "__main__":
    main()
