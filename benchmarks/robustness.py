"""Fault scenarios and a long run: recovery after blank frames, noisy or cut masks, a bystander,
the person leaving and re-entering the frame, sudden turns (between a front view and ``--heading``),
float32 vs float64, determinism, and memory over a looped sequence.

    python benchmarks/robustness.py [--long-frames 10000] [--particles 100] [--heading 90] [--walk-through]

``--walk-through`` renders the walker moving through the scene as recorded, seen by a pinhole camera
(as ``track.py --walk-through``), so that the direction of travel is at work during the faults; on
the spot (the default) it is silent. ``--heading`` is the faulted sequence's heading (degrees); the
direction of travel has most to say away from a side view, e.g. 45. ``--long-frames 0`` leaves the long run out.

Errors are depth-ambiguous MPJPE (mm; a silhouette cannot tell a pose from its reflection through
the image plane). "Frames to recover" counts frames after the silhouette is back until the error
(3-frame mean) is within 1.5× the fault-free run's error on the same frames; the issue's stricter
reading (within 1.5× the error of the 10 frames before the fault) is the next column.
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

from motionbase.eval.metrics import EVAL_JOINTS, depth_ambiguous_heading_error, depth_ambiguous_mpjpe, left_right_swap  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import DEFAULT_FOCAL, cut_by_border, render_sequence  # noqa: E402

FAULT_AT = 20
FAULT_LEN = 10


class Looped:
    """``n`` frames of a mask sequence played in a loop, without copying it."""

    def __init__(self, masks, n):
        self.masks, self.n = masks, n

    def __len__(self):
        return self.n

    def __getitem__(self, t):
        return self.masks[t % self.masks.shape[0]]


def rss_mib() -> float:
    """Current resident memory of this process (VmRSS), MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024


def errors(model, res, gt):
    idx = model.skeleton.joint_index(EVAL_JOINTS)
    swap = left_right_swap([model.skeleton.joint_names[i] for i in idx])
    return (1000 * depth_ambiguous_mpjpe(res.joints[:, idx], gt[:, idx].to(res.joints), swap)).numpy()


def recovery(err, ref, start, factor=1.5):
    """Frames after ``start`` until the 3-frame mean error is within ``factor`` × ``ref``'s."""
    for k in range(start, len(err) - 2):
        if err[k : k + 3].mean() <= factor * ref[k : k + 3].mean():
            return k - start
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--long-frames", type=int, default=10000)
    ap.add_argument("--heading", type=float, default=90.0, help="the faulted sequence's heading, degrees")
    ap.add_argument("--walk-through", action="store_true", help="the walker moves through the scene (pinhole camera)")
    args = ap.parse_args()
    model = load_model(args.model)
    trial = load_trial("16_32", None, model.fps)
    T = 60
    scene = {"root_motion": True, "focal": DEFAULT_FOCAL} if args.walk_through else {}

    def render(n, heading_deg):
        return render_sequence(model.skeleton, trial.motion.poses[:n], math.radians(heading_deg), model.fps, **scene)

    seq = render(T, args.heading)
    front = render(T, 0.0)
    print(f"machine: {machine()}; 16_32 at {args.heading:g}°, "
          f"{'walking through the scene, pinhole camera' if args.walk_through else 'on the spot, weak perspective'}, "
          f"{T} frames, {args.particles} particles, faults at frame {FAULT_AT}\n")
    g = torch.Generator().manual_seed(0)
    noise = torch.rand(seq.masks.shape, generator=g)
    H, W = seq.masks.shape[1:]
    sl = slice(FAULT_AT, FAULT_AT + FAULT_LEN)

    def blank(m):
        m = m.clone()
        m[sl] = False
        return m

    def cut(m):
        m = m.clone()
        m[FAULT_AT, : H // 2] = False  # the upper half of one frame occluded
        return m

    def salt_pepper(m):
        m = m.clone()
        m[sl] = m[sl] ^ (noise[sl] < 0.01)
        return m

    def holes(m):
        m = m.clone()
        m[sl] = m[sl] & ~(noise[sl] < 0.15)
        return m

    def bystander(m):
        m = m.clone()
        m[sl, H // 2 - 30 : H // 2 + 10, 10:30] = True  # a smaller second blob
        return m

    def leave(m):
        m = m.clone()
        for k, t in enumerate(range(FAULT_AT, FAULT_AT + 4)):  # out through the right border
            m[t] = cut_by_border(m[t], 0.2 * (k + 1), "right")
        m[FAULT_AT + 4 : FAULT_AT + 6] = False
        for k, t in enumerate(range(FAULT_AT + 6, FAULT_AT + FAULT_LEN)):  # back in from the left
            m[t] = cut_by_border(m[t], 0.8 - 0.2 * k, "left")
        return m

    scenarios = {"none": lambda m: m, "blank": blank, "cut": cut, "salt_pepper": salt_pepper, "holes": holes,
                 "bystander": bystander, "leave_and_reenter": leave}
    settings = TrackerSettings(filter=FilterSettings(n_particles=args.particles))
    print("| scenario | error before (frames 10–19) | during | after (30–59) | fault-free after | frames to recover "
          "(≤ 1.5× fault-free) | (≤ 1.5× before) | flagged lost | clipped | re-inits (reasons) | NaN |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|")
    ref = None
    for name, f in scenarios.items():
        res = Tracker(model, settings).track(f(seq.masks), torch.Generator().manual_seed(1), camera=seq.camera)
        e = errors(model, res, seq.root_relative_camera)
        if ref is None:
            ref = e
        pre = float(e[10:20].mean())
        end = FAULT_AT + 1 if name == "cut" else FAULT_AT + FAULT_LEN
        rec = recovery(e, ref, end)
        strict = recovery(e, np.full_like(e, pre), end)
        nan = any(not torch.isfinite(t).all() for t in (res.base, res.heading, res.joints))
        reasons = ", ".join(f"{i['reason']}@{i['frame']}" for i in res.inits[1:]) or "–"
        print(f"| {name} | {pre:.1f} | {e[sl].mean():.1f} | {e[30:].mean():.1f} | {ref[30:].mean():.1f} | "
              f"{'–' if rec is None else rec} | {'–' if strict is None else strict} | {int(res.lost.sum())} | "
              f"{int(res.clipped.sum())} | {len(res.inits) - 1} ({reasons}) | {'yes' if nan else 'no'} |")

    print(f"\nSudden turns at frame 30 between 0° and {args.heading:g}° (heading error up to the depth mirror, "
          "degrees, frames 40–59):\n")
    print("| turn | error to the new heading | error to the old heading | re-inits (reasons) |")
    print("|---|---:|---:|---|")
    side = f"{args.heading:g}°"
    for (a, an), (b, bn) in (((front, "front"), (seq, side)), ((seq, side), (front, "front"))):
        masks = torch.cat([a.masks[:30], b.masks[30:]])
        res = Tracker(model, settings).track(masks, torch.Generator().manual_seed(1), camera=seq.camera)
        h = res.heading[40:]
        new = float(torch.rad2deg(depth_ambiguous_heading_error(h, b.heading[40:].to(h))).mean())
        old = float(torch.rad2deg(depth_ambiguous_heading_error(h, a.heading[40:].to(h))).mean())
        reasons = ", ".join(f"{i['reason']}@{i['frame']}" for i in res.inits[1:]) or "–"
        print(f"| {an} → {bn} | {new:.1f} | {old:.1f} | {len(res.inits) - 1} ({reasons}) |")

    # float32 vs float64 over 100 frames, same seed; and determinism
    seq100 = render(100, args.heading)
    runs = {}
    for dt in (torch.float64, torch.float32):
        m = load_model(args.model, dtype=dt)
        runs[dt] = Tracker(m, settings).track(seq100.masks, torch.Generator().manual_seed(1), camera=seq.camera)
    a, b = runs[torch.float64], runs[torch.float32]
    d = (1000 * (a.joints - b.joints.to(a.joints)).norm(dim=-1).mean(-1)).numpy()
    first = next((k for k in range(len(d)) if d[k] > 1.0), None)
    print(f"\nfloat32 vs float64, 100 frames, same seed: joint difference mean {d.mean():.2f} mm, max {d.max():.2f} mm; "
          f"first frame differing by > 1 mm: {first if first is not None else 'none'}; error float64 "
          f"{errors(model, a, seq100.root_relative_camera).mean():.1f} mm, float32 "
          f"{errors(model, b, seq100.root_relative_camera).mean():.1f} mm")
    again = Tracker(model, settings).track(seq100.masks, torch.Generator().manual_seed(1), camera=seq.camera)
    same = all(torch.equal(getattr(a, k), getattr(again, k)) for k in ("base", "heading", "poses", "joints"))
    print(f"determinism: the same seed twice gives bit-identical poses: {'yes' if same else 'no'}")

    # long run: the 60 frames looped, memory measured as it goes
    n = args.long_frames
    if n <= 0:
        return
    masks = Looped(seq.masks, n)
    rss = []
    trk = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=50)))

    def on_frame(t, d):
        if t % 1000 == 0 or t == n - 1:
            rss.append((t, rss_mib()))

    res = trk.track(masks, torch.Generator().manual_seed(2), on_frame=on_frame, camera=seq.camera)
    print(f"\nlong run: {n} frames (the {T} looped), 50 particles, {res.fps:.1f} frames/s, NaN: "
          f"{'yes' if not torch.isfinite(res.joints).all() else 'no'}, re-inits {int(res.reinit.sum()) - 1}")
    print("| frame | RSS MiB |\n|---:|---:|")
    for t, r in rss:
        print(f"| {t} | {r:.0f} |")


if __name__ == "__main__":
    main()
