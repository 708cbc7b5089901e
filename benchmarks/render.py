"""Dense silhouette render: every segment at every pixel (exact) against each segment near it (the cut-off).

    python benchmarks/render.py [--model runs/walking/model.pt] [--repeats 5]

One body (CMU 16_32, frame 40, the walking model's 28 segments) seen at 35° by a pinhole camera at
5 m, rendered at 144 × 180, 240 × 320 and 480 × 480 in float32 without autograd, best of
``--repeats``; the exact render (``cutoff=None``), the default cut-off (5.5 σ), and OpenCV drawing
the same 28 capsules (filled circles and lines, no field: a floor for any dense render). The error
columns are the bounded render's against the exact one in float64.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_of, machine  # noqa: E402

from motionbase.model import load_model  # noqa: E402
from motionbase.render.camera import default_focal, project_segments, upright_camera  # noqa: E402
from motionbase.render.silhouette import DEFAULT_CUTOFF, cutoff_error_bound, render_silhouette  # noqa: E402
from motionbase.training import load_trial  # noqa: E402


def _opencv(a: np.ndarray, b: np.ndarray, rad: np.ndarray, size) -> np.ndarray:
    img = np.zeros(size, np.uint8)
    for (ax, ay), (bx, by), r in zip(a, b, rad):
        r = max(1, int(round(r)))
        cv2.line(img, (int(ax), int(ay)), (int(bx), int(by)), 255, 2 * r)
        cv2.circle(img, (int(ax), int(ay)), r, 255, -1)
        cv2.circle(img, (int(bx), int(by)), r, 255, -1)
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    model = load_model(args.model)
    pose = load_trial("16_32", None, model.fps).motion.poses[40:41]
    joints = model.skeleton(pose)
    g = model.geometry
    print(f"machine: {machine()}; {g.start.numel()} segments, float32, no autograd, best of {args.repeats}\n")
    print("| image | exact ms | cut-off 5.5 σ ms | speed-up | OpenCV capsules ms | max field error | bound | "
          "max soft error | hard-mask pixels differing |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for size in ((144, 180), (240, 320), (480, 480)):
        cam = upright_camera(0.6, 5.0, 0.95, size, default_focal(size[0]), dtype=torch.float64)
        a, b, rad = project_segments(joints, g.start, g.end, g.radius, cam)
        a32, b32, r32 = a.float(), b.float(), rad.float()
        with torch.no_grad():
            exact = best_of(lambda: render_silhouette(a32, b32, r32, size, cutoff=None), args.repeats)
            near = best_of(lambda: render_silhouette(a32, b32, r32, size), args.repeats)
            ref = render_silhouette(a, b, rad, size, cutoff=None, return_field=True)
            got = render_silhouette(a, b, rad, size, return_field=True)
        an, bn, rn = a[0].numpy(), b[0].numpy(), rad[0].numpy()
        ocv = best_of(lambda: _opencv(an, bn, rn, size), args.repeats)
        ferr = float((ref.field - got.field).abs().max())
        serr = float((ref.silhouette - got.silhouette).abs().max())
        flips = int(((ref.field > 0.5) != (got.field > 0.5)).sum())
        print(f"| {size[0]} × {size[1]} | {1000 * exact:.1f} | {1000 * near:.2f} | {exact / near:.1f}× | "
              f"{1000 * ocv:.2f} | {ferr:.1e} | {cutoff_error_bound(a.shape[1], DEFAULT_CUTOFF):.1e} | {serr:.1e} | "
              f"{flips} of {size[0] * size[1]} |", flush=True)


if __name__ == "__main__":
    main()
