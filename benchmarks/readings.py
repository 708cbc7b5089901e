"""The README's demo across seeds, by how each frame's estimate is read from the particle cloud.

    python benchmarks/readings.py [--model runs/walking/model.pt] [--mirror-model PATH] [--seeds 0-9]
                                  [--variants mean,mode,readings] [--refine] [--walk-through]

The demo's clip (CMU 16_32 from the side, on the spot, weak perspective, frames 0–74, 200
particles), tracked with every seed in one batch per variant (a sequence's numbers do not depend on
its batch), strict MPJPE over the evaluation joints against the truth, next to the clip's
PCA-oracle floor (the truth's own base-space projection):

- ``mean``: the weighted mean of the cloud (the paper's estimate), readings off;
- ``mode``: the cloud's dominant mode (:mod:`motionbase.track.modes`), readings off;
- ``readings``: the mode chosen among the silhouette's readings (:meth:`Tracker.readings_of`);
- ``flat``: the same with the bodies drawn under the canvas's weak perspective whatever the camera
  (``TrackerSettings(perspective=False)``; the same as ``readings`` under a weak-perspective camera);
- ``mirror-*``: the same with ``--mirror-model`` (a model trained with ``model.mirror: true``,
  whose readings include the depth mirror and whose particles jump to it).

The loop's seconds are the batch's (every seed), measured in the same process, so the variants'
times compare. ``--refine`` adds ``track.py``'s offline passes per seed: the readings decided
over the clip (:meth:`Tracker.decode_readings`), then the gradient refinement.

``--walk-through``: the clip as ``track.py --walk-through`` renders it (the person moving through the
scene as recorded, a pinhole camera at 5 m), where perspective can tell the readings apart.

``--speed R``: instead, the tracking loop's frame rate of one sequence (seed 0, float32 as
``track.py`` loads it, 200 particles) per variant, the variants run in turn R times and the best
of each kept (the machine's speed drifts; alternating keeps the comparison fair).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
WITHIN = 1.15


def _seeds(spec: str) -> list[int]:
    out = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(HERE / "runs/walking/model.pt"))
    ap.add_argument("--mirror-model", default=None, help="a model trained with model.mirror: true")
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--variants", default="mean,mode,readings")
    ap.add_argument("--refine", action="store_true")
    ap.add_argument("--walk-through", action="store_true", help="root motion and a pinhole camera (track.py --walk-through)")
    ap.add_argument("--data", default=str(HERE.parent / "shared/data/cmu"))
    ap.add_argument("--speed", type=int, default=0, help="rounds of the frame-rate comparison (0: accuracy)")
    args = ap.parse_args()

    from motionbase.body.skeleton import Skeleton
    from motionbase.eval.metrics import EVAL_JOINTS, mpjpe
    from motionbase.model import load_model
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import Tracker, TrackerSettings
    from motionbase.training import load_trial
    from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence

    torch.set_num_threads(2)
    seeds = _seeds(args.seeds)
    settings = {"mean": TrackerSettings(filter=FilterSettings(estimate="mean"), readings=False),
                "mode": TrackerSettings(readings=False), "readings": TrackerSettings(),
                "flat": TrackerSettings(perspective=False)}
    if args.speed:
        _speed(args, settings)
        return
    print(f"machine: {machine()}; seeds {args.seeds}; refine {'on' if args.refine else 'off'}; "
          f"{'walking through, pinhole camera' if args.walk_through else 'on the spot, weak perspective'}")
    print()
    print("| model | variant | within 1.15× oracle | worst mm | median mm | per seed mm | loop s |")
    print("|---|---|---:|---:|---:|---|---:|")
    for name in args.variants.split(","):
        mirrored = name.startswith("mirror-")
        path = args.mirror_model if mirrored else args.model
        if path is None:
            raise SystemExit(f"readings.py: variant {name} needs --mirror-model")
        model = load_model(path)
        tr = load_trial("16_32", args.data, model.fps)
        truth = render_sequence(Skeleton(tr.asf), tr.motion.poses[0:75], math.radians(90), model.fps,
                                focal=DEFAULT_FOCAL if args.walk_through else None, root_motion=args.walk_through)
        tracker = Tracker(model, settings[name.removeprefix("mirror-")], fps=model.fps)
        idx = model.skeleton.joint_index(EVAL_JOINTS)
        gt = truth.root_relative_camera
        with torch.no_grad():
            x, _ = model.amc_to_base(truth.poses.to(model.dtype))
            orc = model.skeleton(model.base_to_amc(x, truth.heading.to(model.dtype)))
            orc = (orc - orc[:, :1]) @ tracker.likelihood.camera.R.to(orc).T
        oracle = 1000 * float(mpjpe(orc[:, idx], gt[:, idx]).mean())
        tracker.track(truth.masks[:1], torch.Generator().manual_seed(0), camera=truth.camera)  # compiled kernels
        t0 = time.perf_counter()
        results = tracker.track_batch([truth.masks] * len(seeds), [torch.Generator().manual_seed(s) for s in seeds],
                                      [truth.camera] * len(seeds), keep_observations=args.refine)
        loop = time.perf_counter() - t0
        errs = []
        for r in results:
            if args.refine:  # as track.py: the readings decided over the clip, then the refinement
                r, _ = tracker.refine(tracker.decode_readings(r), truth.masks, truth.camera)
            errs.append(1000 * float(mpjpe(r.joints[:, idx], gt[:, idx].to(r.joints)).mean()))
        ok = sum(e <= WITHIN * oracle for e in errs)
        srt = sorted(errs)
        med = 0.5 * (srt[(len(srt) - 1) // 2] + srt[len(srt) // 2])
        print(f"| {Path(path).parent.name} (oracle {oracle:.1f} mm) | {name} | {ok} of {len(errs)} | {max(errs):.1f} | "
              f"{med:.1f} | {' '.join(f'{e:.0f}' for e in errs)} | {loop:.1f} |", flush=True)


def _speed(args, settings: dict) -> None:
    from motionbase.body.skeleton import Skeleton
    from motionbase.model import load_model
    from motionbase.track.tracker import Tracker
    from motionbase.training import load_trial
    from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence

    names = args.variants.split(",")
    trackers, clips = {}, {}
    for name in names:
        mirrored = name.startswith("mirror-")
        model = load_model(args.mirror_model if mirrored else args.model, dtype=torch.float32)
        tr = load_trial("16_32", args.data, model.fps)
        clips[name] = render_sequence(Skeleton(tr.asf), tr.motion.poses[0:75], math.radians(90), model.fps,
                                      focal=DEFAULT_FOCAL if args.walk_through else None, root_motion=args.walk_through)
        trackers[name] = Tracker(model, settings[name.removeprefix("mirror-")], fps=model.fps)
        trackers[name].track(clips[name].masks[:1], torch.Generator().manual_seed(0), camera=clips[name].camera)
    best = {n: 0.0 for n in names}
    for _ in range(args.speed):
        for n in names:
            r = trackers[n].track(clips[n].masks, torch.Generator().manual_seed(0), camera=clips[n].camera)
            best[n] = max(best[n], r.fps)
    print(f"machine: {machine()}; 75 frames, 200 particles, float32, best of {args.speed} alternating rounds; "
          f"{'walking through, pinhole camera' if args.walk_through else 'on the spot, weak perspective'}")
    print()
    print("| variant | loop frames/s | against the first |")
    print("|---|---:|---:|")
    for n in names:
        print(f"| {n} | {best[n]:.1f} | {best[n] / best[names[0]]:.2f} |")


if __name__ == "__main__":
    main()
