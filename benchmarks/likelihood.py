"""Likelihood throughput: pose batch → cost (evaluations/s), against a per-particle reference.

    python benchmarks/likelihood.py [--model runs/walking/model.pt] [--reference-particles 16]

The reference is the straightforward implementation: for each particle alone, forward kinematics, a
dense render of the soft silhouette on the canvas, OpenCV contour points of the thresholded image,
shape contexts and the eq. 3 cost (torch path). Prints Markdown tables for docs/benchmarks/speed.md, the last
one a breakdown of a batch of 1024 particles into its stages, with the default backends (compiled
on the CPU) and the torch backends of each stage.
"""
from __future__ import annotations

import argparse
import math
import resource
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_of, machine  # noqa: E402

from motionbase.match.shape_context import matching_cost, shape_context  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.render.contour import model_contour_points  # noqa: E402
from motionbase.render.silhouette import render_silhouette  # noqa: E402
from motionbase.track.likelihood import ShapeContextLikelihood  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.contour import mask_contour_points  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402


def reference_points(lk: ShapeContextLikelihood, x: torch.Tensor, h: torch.Tensor) -> list[torch.Tensor]:
    """Contour points of each particle from a dense image (OpenCV on the thresholded render)."""
    H, W = lk.settings.canvas
    pts = []
    for i in range(x.shape[0]):
        a, b, r = lk.segments(x[i : i + 1], h[i : i + 1])
        img = render_silhouette(a, b, r, (H, W))[0] > 0.5
        pts.append(mask_contour_points(img, r=lk.settings.n_points, dtype=x.dtype))
    return pts


def reference_cost(lk: ShapeContextLikelihood, x: torch.Tensor, h: torch.Tensor, query) -> torch.Tensor:
    """One particle at a time, through a dense image."""
    out = [matching_cost(query.descriptors, shape_context(p)[None], backend="torch")[0] for p in reference_points(lk, x, h)]
    return torch.stack(out)


#: Particles of the per-stage breakdown.
BREAKDOWN_PARTICLES = 1024


def stage_times(lk: ShapeContextLikelihood, x: torch.Tensor, h: torch.Tensor, query, backend: str) -> dict[str, float]:
    """Seconds of each stage of ``lk.cost`` for one batch (best of 3), with the given backend."""
    s = lk.settings
    with torch.no_grad():
        a, b, rad = lk.segments(x, h)
        pts = model_contour_points(a, b, rad, r=s.n_points, samples_per_segment=s.samples_per_segment,
                                   newton_steps=s.newton_steps, backend=backend).points
        sc = shape_context(pts, backend=backend)

        def contour():
            return model_contour_points(a, b, rad, r=s.n_points, samples_per_segment=s.samples_per_segment,
                                        newton_steps=s.newton_steps, backend=backend)

        # the torch χ² runs in its default chunks (the compiled kernel has no temporaries to bound)
        return {
            "FK + projection": best_of(lambda: lk.segments(x, h), repeats=3),
            "contour points": best_of(contour, repeats=3),
            "shape contexts": best_of(lambda: shape_context(pts, backend=backend), repeats=3),
            "χ² cost (eq. 3)": best_of(lambda: matching_cost(query.descriptors, sc, backend=backend), repeats=3),
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--reference-particles", type=int, default=16)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    print(f"machine: {machine()}\n")
    rows = []
    stages = {}
    for dtype in (torch.float32, torch.float64):
        model = load_model(args.model, device=args.device, dtype=dtype)
        trial = load_trial("16_32", None, model.fps)
        seq = render_sequence(model.skeleton, trial.motion.poses[:64].to(dtype), math.pi / 2, model.fps)
        lk = ShapeContextLikelihood(model)
        q = lk.encode_mask(seq.masks[0])
        x, _ = model.amc_to_base(seq.poses)
        g = torch.Generator().manual_seed(0)
        for n in (64, 256, 1024):
            idx = torch.randint(0, x.shape[0], (n,), generator=g)
            xx, hh = x[idx].to(args.device), seq.heading[idx].to(args.device, dtype)
            with torch.no_grad():
                t = best_of(lambda: lk.cost(xx, hh, q), repeats=3)
            rows.append((str(dtype).replace("torch.", ""), n, n / t, t))
        m = args.reference_particles
        with torch.no_grad():
            t_ref = best_of(lambda: reference_cost(lk, x[:m], seq.heading[:m].to(dtype), q), repeats=1) / m
            fast_pts = lk.contour(x[:m], seq.heading[:m].to(dtype))
            ref_pts = reference_points(lk, x[:m], seq.heading[:m].to(dtype))
        rows.append((str(dtype).replace("torch.", ""), f"reference ({m} particles)", 1 / t_ref, t_ref * m))
        idx = torch.randint(0, x.shape[0], (BREAKDOWN_PARTICLES,), generator=g)
        xx, hh = x[idx].to(args.device), seq.heading[idx].to(args.device, dtype)
        for backend in ("auto", "torch"):
            stages[(str(dtype).replace("torch.", ""), backend)] = stage_times(lk, xx, hh, q, backend)
        gap = torch.stack([torch.cdist(f, r).min(dim=1).values.mean() for f, r in zip(fast_pts, ref_pts)])
        print(f"{dtype}: image-free contour points lie {float(gap.mean()):.2f} px (mean) from the dense-image "
              f"outline's points (the body is about 105 px tall)")
    print("\n| dtype | N | evaluations/s | seconds per batch | × reference |")
    print("|---|---:|---:|---:|---:|")
    ref_rate = {r[0]: r[2] for r in rows if isinstance(r[1], str)}
    for dt, n, rate, sec in rows:
        ratio = "1×" if isinstance(n, str) else f"{rate / ref_rate[dt]:,.0f}×"
        print(f"| {dt} | {n} | {rate:,.0f} | {sec:.3f} | {ratio} |")
    print(f"\nStages of one batch of {BREAKDOWN_PARTICLES} particles, seconds (auto: compiled kernels on the CPU; "
          "torch: the torch path of every stage):\n")
    names = list(next(iter(stages.values())))
    print("| dtype | backend | " + " | ".join(names) + " | sum |")
    print("|---|---|" + "---:|" * (len(names) + 1))
    for (dt, backend), t in stages.items():
        print(f"| {dt} | {backend} | " + " | ".join(f"{t[k]:.3f}" for k in names) + f" | {sum(t.values()):.3f} |")
    print(f"\nmax RSS of the process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
