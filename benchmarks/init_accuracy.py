"""Heading found by the automatic initialisation, with and without the depth-motion cue.

    python benchmarks/init_accuracy.py [--model runs/walking/model.pt] [--clips 100] [--trials 16_32,16_47]

Each clip: a random start frame of a held-out walk and a random heading; the walker moves through the
scene as recorded (root motion kept) and a pinhole camera sees it. The initialisation runs on the
clip's first frame (paper Sec. 5.1) once over all heading bins, and once over the hemisphere the
depth-motion cue reads from the clip's first ``cue_window`` frames (the tracker's lookahead). Reported
per variant: the winning bin and the initial heading's bin, each right, depth-mirrored (the bin of
π − h) or other; and the initial heading's error (strict, and up to the mirror).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.eval.metrics import depth_ambiguous_heading_error, heading_error  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.render.camera import default_focal  # noqa: E402
from motionbase.track.init import heading_bins  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402

SIZE = (200, 200)


def _bin(h: float, edges: torch.Tensor) -> int:
    return int(torch.bucketize(torch.tensor(math.remainder(h, 2 * math.pi)), edges, right=True)) - 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--trials", default="16_32,16_47", help="held-out walks (comma-separated)")
    ap.add_argument("--clips", type=int, default=100)
    ap.add_argument("--skip", type=int, default=30, help="first frames of each trial not used (the walk's start)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    model = load_model(args.model)
    tracker = Tracker(model, TrackerSettings())
    window = tracker.settings.cue_window
    trials = [load_trial(t, None, model.fps) for t in args.trials.split(",")]
    g = torch.Generator().manual_seed(args.seed)
    edges = heading_bins(tracker.settings.init.n_bins)
    focal = default_focal(SIZE[0])
    counts = {v: {"win_right": 0, "win_mirror": 0, "right": 0, "mirror": 0, "err": [], "amb": []} for v in ("all bins", "cue")}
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
        hemi = tracker.lookahead_hemisphere(seq.masks, 0)
        silent += hemi is None
        for variant, hs in (("all bins", None), ("cue", hemi)):
            res = tracker.initialise(q, torch.Generator().manual_seed(args.seed + k), hs)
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
          f"{SIZE[1]}x{SIZE[0]} px, pinhole f = {focal:.0f} px; the cue was silent on {silent}/{n} clips\n")
    print("| variant | winning bin right | winning bin mirrored | initial heading's bin right | mirrored | "
          "error ≤ 22.5° | median error ° | ≤ 22.5° up to the mirror |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for variant, c in counts.items():
        err, amb = sorted(c["err"]), c["amb"]
        print(f"| {variant} | {c['win_right']}/{n} | {c['win_mirror']}/{n} | {c['right']}/{n} | {c['mirror']}/{n} | "
              f"{sum(e <= 22.5 for e in err)}/{n} | {err[n // 2]:.1f} | {sum(e <= 22.5 for e in amb)}/{n} |")


if __name__ == "__main__":
    main()
