"""How much silhouette overlap (IoU) the body model can reach on real walks: tracked vs fitted.

    python benchmarks/iou_ceiling.py [--model runs/walking/model.pt] [--sequences daria_walk,denis_walk] [--every 4]

For each Weizmann walk the tracker runs on the first ``--frames`` frames (as in the accuracy
benchmark); then on every ``--every``-th frame the tracked estimate is the start of a local fit that
maximises the soft IoU between the rendered model and the mask directly (Adam on the base
coordinates, the heading, the image scale and translation; and, in the second variant, a width
factor of the body too). The fitted IoU bounds what any pose near the tracked one, in this base
space and with this body, can reach; the gap to the tracked IoU is what tracking loses.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.model import load_model  # noqa: E402
from motionbase.render.silhouette import render_silhouette  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.vision.masks import load_weizmann_masks  # noqa: E402
from motionbase.viz.overlay import align_model, silhouette_iou  # noqa: E402

WALKS = "daria_walk,denis_walk,eli_walk,ido_walk,ira_walk,lena_walk1,lyova_walk,moshe_walk,shahar_walk"
MARGIN = 12  # pixels of canvas around the mask's bounding box


def fit_iou(lk, x, heading, mask: np.ndarray, aligned, steps: int, width: bool) -> float:
    """Local fit of (x, heading, log scale, translation[, log width]) maximising the soft IoU; returns the hard IoU."""
    ys, xs = np.nonzero(mask)
    y0, x0 = max(ys.min() - MARGIN, 0), max(xs.min() - MARGIN, 0)
    crop = mask[y0 : ys.max() + MARGIN + 1, x0 : xs.max() + MARGIN + 1]
    m = torch.as_tensor(crop, dtype=torch.float64)
    off = torch.tensor([x0, y0], dtype=torch.float64)
    x = x.detach().double().clone().requires_grad_(True)
    h = heading.detach().double().reshape(1).clone().requires_grad_(True)
    with torch.no_grad():
        a0, b0, _ = lk.segments(x[None], h)
        # the aligned model's similarity: image = s · model + t
        s0 = float((aligned.a[0] - aligned.b[0]).norm() / (a0[0, 0] - b0[0, 0]).norm().clamp_min(1e-9))
        t0 = aligned.a[0].double() - s0 * a0[0, 0]
    log_s = torch.tensor(math.log(s0), dtype=torch.float64, requires_grad=True)
    t = (t0 - off).clone().requires_grad_(True)
    log_w = torch.zeros((), dtype=torch.float64, requires_grad=width)
    params = [x, h, log_s, t] + ([log_w] if width else [])
    opt = torch.optim.Adam(params, lr=0.02)

    def render():
        a, b, r = lk.segments(x[None], h)
        s = log_s.exp()
        return render_silhouette(a * s + t, b * s + t, r * s * log_w.exp(), tuple(m.shape))[0]

    for _ in range(steps):
        sil = render()
        inter = (sil * m).sum()
        # 1 − soft IoU
        loss = 1 - inter / (sil.sum() + m.sum() - inter)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        hard = render() > 0.5
    full = np.zeros_like(mask, dtype=bool)
    full[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] = hard.numpy()
    union = np.logical_or(full, mask).sum()
    return float(np.logical_and(full, mask).sum() / union)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--real-root", default="../shared/data/real")
    ap.add_argument("--sequences", default=WALKS)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--particles", type=int, default=200)
    args = ap.parse_args()
    model = load_model(args.model, dtype=torch.float64)
    tracker = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=args.particles)))
    lk = tracker.likelihood
    print(f"machine: {machine()}; model {args.model}; {args.frames} frames per sequence, fits on every "
          f"{args.every}th frame, {args.steps} Adam steps\n")
    print("| sequence | tracked IoU (all frames) | tracked IoU (fitted frames) | fitted: pose, heading, scale, shift | "
          "fitted: + body width |")
    print("|---|---:|---:|---:|---:|")
    totals = []
    for i, name in enumerate(args.sequences.split(",")):
        masks = load_weizmann_masks(Path(args.real_root) / "weizmann/original_masks.mat", name)[: args.frames]
        res = tracker.track(masks, torch.Generator().manual_seed(i))
        tracked, sub, fit, fit_w = [], [], [], []
        for k in range(res.n_frames):
            al = align_model(lk, res.base[k], res.heading[k], masks[k]) if bool(res.valid[k]) else None
            tracked.append(silhouette_iou(al, masks[k]) if al is not None else float("nan"))
            if al is None or k % args.every:
                continue
            m = np.asarray(masks[k]) != 0
            sub.append(tracked[-1])
            fit.append(fit_iou(lk, res.base[k], res.heading[k], m, al, args.steps, width=False))
            fit_w.append(fit_iou(lk, res.base[k], res.heading[k], m, al, args.steps, width=True))
        row = (np.nanmean(tracked), np.mean(sub), np.mean(fit), np.mean(fit_w))
        totals.append(row)
        print(f"| {name} | {row[0]:.3f} | {row[1]:.3f} | {row[2]:.3f} | {row[3]:.3f} |", flush=True)
    t = np.mean(totals, axis=0)
    print(f"| mean | {t[0]:.3f} | {t[1]:.3f} | {t[2]:.3f} | {t[3]:.3f} |")


if __name__ == "__main__":
    main()
