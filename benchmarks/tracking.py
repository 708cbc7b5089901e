"""Tracking speed and accuracy at 50, 100, 200, 500 particles on a rendered held-out walk.

    python benchmarks/tracking.py [--model runs/walking/model.pt] [--frames 50] [--heading 90] [--points 64]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.eval.metrics import EVAL_JOINTS, heading_error, mpjpe  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.track.likelihood import LikelihoodSettings  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--trial", default="16_32")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--heading", type=float, default=90.0)
    ap.add_argument("--particles", default="50,100,200,500")
    ap.add_argument("--dtype", default="float64", choices=("float32", "float64"))
    ap.add_argument("--points", type=int, default=LikelihoodSettings().n_points, help="contour points r of the likelihood")
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)
    model = load_model(args.model, dtype=dtype)
    trial = load_trial(args.trial, None, model.fps)
    seq = render_sequence(model.skeleton, trial.motion.poses[: args.frames].to(dtype), math.radians(args.heading),
                          model.fps)
    idx = model.skeleton.joint_index(EVAL_JOINTS)
    x, _ = model.amc_to_base(seq.poses)
    with torch.no_grad():
        o = model.joints(x, seq.heading.to(dtype))
        o = (o - o[:, :1]) @ torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=dtype))
    oracle = 1000 * float(mpjpe(o[:, idx], seq.root_relative_camera[:, idx].to(dtype)).mean())
    print(f"machine: {machine()}; trial {args.trial}, {args.frames} frames, heading {args.heading:g} deg, {args.dtype}, "
          f"{args.points} contour points\n")
    print("| particles | frames/s (incl. init) | frames/s (after init) | MPJPE mm | oracle mm | heading err deg |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n in [int(v) for v in args.particles.split(",")]:
        trk = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=n),
                                             likelihood=LikelihoodSettings(n_points=args.points)))
        trk.track(seq.masks[:2], torch.Generator().manual_seed(0), camera=seq.camera)  # warm-up (compiles the kernel)
        times = []
        res = trk.track(seq.masks, torch.Generator().manual_seed(0), camera=seq.camera,
                        on_frame=lambda t, d: times.append(__import__("time").perf_counter()))
        after = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else float("nan")
        err = 1000 * float(mpjpe(res.joints[:, idx], seq.root_relative_camera[:, idx].to(res.joints)).mean())
        h = math.degrees(float(heading_error(res.heading, seq.heading.to(res.heading)).mean()))
        print(f"| {n} | {res.fps:.1f} | {after:.1f} | {err:.1f} | {oracle:.1f} | {h:.1f} |")


if __name__ == "__main__":
    main()
