"""What the offline passes cost against the filter: the smoother and the refinement on the same clips.

    python benchmarks/offline.py [--model runs/walking/model.pt] [--particles 200] [--frames 40]

The offline issue's cost target: smoothing plus refinement take at most as long as the filter on
the same clip at 200 particles. Clips: CMU walks rendered walking through the scene under the
pinhole camera (the eval's protocol, the slim-short build: lengths × 0.94, widths × 0.85) at three
headings, and Weizmann walks and runs (their masks, 25 fps). Each clip: the filter's loop
(``TrackResult.seconds``, its first initialisation included), then :meth:`Tracker.smooth` (FFBSi,
64 draws) and :meth:`Tracker.refine` (``RefineSettings()``, the default of ``track.py``), timed
around the calls. The first refinement of the process is included as measured (``track.py``
refines once per process), after one throw-away filter frame (the compiled kernels).
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
CMU = [("16_47", 0), ("07_01", 0), ("35_01", 0)]
HEADINGS = (45.0, 90.0, 150.0)
WEIZMANN = ["daria_walk", "ido_walk", "shahar_walk", "denis_run", "lena_run1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(HERE / "runs/walking/model.pt"))
    ap.add_argument("--running-model", default=None, help="model for the Weizmann runs (default: --model)")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--frames", type=int, default=40, help="frames of each rendered clip")
    ap.add_argument("--real", type=Path, default=HERE.parent / "shared/data/real")
    args = ap.parse_args()

    from motionbase.eval.bench import BuildSpec, _render
    from motionbase.model import load_model
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import Tracker, TrackerSettings
    from motionbase.training import load_trial
    from motionbase.vision.masks import load_weizmann_masks

    torch.set_num_threads(2)
    walk = load_model(args.model, dtype=torch.float32)
    run = load_model(args.running_model, dtype=torch.float32) if args.running_model else walk
    settings = TrackerSettings(filter=FilterSettings(n_particles=args.particles))
    clips = []
    build = BuildSpec("slim-short", 0.94, 0.85)
    for trial, start in CMU:
        tr = load_trial(trial, None, walk.fps)
        for h in HEADINGS:
            seq = _render(tr, h, build, args.frames, walk.fps, root_motion=True, perspective=True)
            clips.append((f"{trial} at {h:g}°", walk, seq.masks, seq.camera))
    for name in WEIZMANN:
        masks = load_weizmann_masks(args.real / "weizmann/original_masks.mat", name)
        clips.append((name, run if "_run" in name else walk, masks, None))

    print(f"# {machine()}; {args.particles} particles, float32\n")
    print("| clip | frames | filter s | smoother s | refinement s | refinement / filter | (smoother + refinement) / filter |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    first = True
    ratios, both = [], []
    for i, (name, model, masks, camera) in enumerate(clips):
        tracker = Tracker(model, settings, 25.0)
        if first:  # the compiled kernels loaded (track.py's warm-up frame)
            tracker.track(masks[:1], torch.Generator().manual_seed(0), camera=camera)
            first = False
        res = tracker.track(masks, torch.Generator().manual_seed(i), camera=camera, keep_clouds=True)
        t0 = time.perf_counter()
        tracker.smooth(res, torch.Generator().manual_seed(i))
        smooth_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        tracker.refine(res, masks, camera)
        refine_s = time.perf_counter() - t0
        r, b = refine_s / res.seconds, (smooth_s + refine_s) / res.seconds
        ratios.append(r)
        both.append(b)
        print(f"| {name} | {len(masks)} | {res.seconds:.2f} | {smooth_s:.2f} | {refine_s:.2f} | {r:.2f} | {b:.2f} |",
              flush=True)
    print(f"\nrefinement / filter: median {statistics.median(ratios):.2f} (range {min(ratios):.2f}–{max(ratios):.2f}), "
          f"≤ 1 on {sum(r <= 1 for r in ratios)} of {len(ratios)}; smoother + refinement / filter: median "
          f"{statistics.median(both):.2f} (range {min(both):.2f}–{max(both):.2f}), ≤ 1 on "
          f"{sum(b <= 1 for b in both)} of {len(both)}")
    if math.isnan(statistics.median(ratios)):
        raise SystemExit("no clip timed")


if __name__ == "__main__":
    main()
