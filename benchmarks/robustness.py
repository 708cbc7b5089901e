"""Fault scenarios and a long run: recovery after blank frames, noisy or cut masks, a bystander,
and memory over a looped sequence.

    python benchmarks/robustness.py [--long-frames 2000] [--particles 100]
"""
from __future__ import annotations

import argparse
import math
import resource
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.eval.metrics import EVAL_JOINTS, mpjpe  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402

FAULT_AT = 20
FAULT_LEN = 10


def rss_mib() -> float:
    """Current resident memory of this process (VmRSS), MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024


def errors(model, res, seq):
    idx = model.skeleton.joint_index(EVAL_JOINTS)
    return (1000 * mpjpe(res.joints[:, idx], seq.root_relative_camera[:, idx].to(res.joints))).numpy()


def recovery(err, pre, start, factor=1.5):
    for k in range(start, len(err)):
        if err[k] <= factor * pre:
            return k - start
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--long-frames", type=int, default=2000)
    args = ap.parse_args()
    model = load_model(args.model)
    trial = load_trial("16_32", None, model.fps)
    seq = render_sequence(model.skeleton, trial.motion.poses[:60], math.pi / 2, model.fps)
    print(f"machine: {machine()}; 16_32 side view, 60 frames, {args.particles} particles, faults at frame {FAULT_AT}\n")
    g = torch.Generator().manual_seed(0)
    noise = torch.rand(seq.masks.shape, generator=g)
    H, W = seq.masks.shape[1:]
    scenarios = {"none": lambda m: m}

    def blank(m):
        m = m.clone()
        m[FAULT_AT : FAULT_AT + FAULT_LEN] = False
        return m

    def cut(m):
        m = m.clone()
        m[FAULT_AT, : H // 2] = False  # the upper half of one frame occluded
        return m

    def salt_pepper(m):
        m = m.clone()
        sl = slice(FAULT_AT, FAULT_AT + FAULT_LEN)
        m[sl] = m[sl] ^ (noise[sl] < 0.01)
        return m

    def holes(m):
        m = m.clone()
        sl = slice(FAULT_AT, FAULT_AT + FAULT_LEN)
        m[sl] = m[sl] & ~(noise[sl] < 0.15)
        return m

    def bystander(m):
        m = m.clone()
        m[FAULT_AT : FAULT_AT + FAULT_LEN, H // 2 - 30 : H // 2 + 10, 10:30] = True  # a smaller second blob
        return m

    scenarios.update(blank=blank, cut=cut, salt_pepper=salt_pepper, holes=holes, bystander=bystander)
    print("| scenario | MPJPE before (frames 10–19) | during | after (30–59) | frames to recover (≤ 1.5× before) | flagged lost | re-inits | NaN |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, f in scenarios.items():
        trk = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=args.particles)))
        res = trk.track(f(seq.masks), torch.Generator().manual_seed(1))
        e = errors(model, res, seq)
        pre = float(e[10:20].mean())
        rec = recovery(e, pre, FAULT_AT + FAULT_LEN)
        nan = any(not torch.isfinite(t).all() for t in (res.base, res.heading, res.joints))
        print(f"| {name} | {pre:.1f} | {e[FAULT_AT:FAULT_AT + FAULT_LEN].mean():.1f} | {e[30:].mean():.1f} | "
              f"{'–' if rec is None else rec} | {int(res.lost.sum())} | {int(res.reinit.sum()) - 1} | {'yes' if nan else 'no'} |")

    # long run: the 60 frames looped, memory measured as it goes
    n = args.long_frames
    masks = seq.masks[torch.arange(n) % seq.masks.shape[0]]
    rss = []
    trk = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=50)))

    def on_frame(t, d):
        if t % max(n // 10, 1) == 0 or t == n - 1:
            rss.append((t, rss_mib()))

    res = trk.track(masks, torch.Generator().manual_seed(2), on_frame=on_frame)
    print(f"\nlong run: {n} frames (the 60 looped), 50 particles, {res.fps:.1f} frames/s, NaN: "
          f"{'yes' if not torch.isfinite(res.joints).all() else 'no'}, re-inits {int(res.reinit.sum()) - 1}")
    print("| frame | RSS MiB |\n|---:|---:|")
    for t, r in rss:
        print(f"| {t} | {r:.0f} |")


if __name__ == "__main__":
    main()
