"""The likelihood inside the tracker: evaluations/s at 100, 200, 500 particles against OpenCV's shape-context distance.

    python benchmarks/tracker_likelihood.py [--model runs/walking/model.pt] [--opencv-python PYTHON]

Three rates, timed in one run on the same contours:

- inside the tracker: ``Tracker.track`` on rendered frames of a held-out walk (side view), N particles;
  the issue's measure is N × the loop's frames/s (every tracked frame weighs N particles);
- the likelihood alone: one call of ``ShapeContextLikelihood.cost`` on N particles, best of 5;
- OpenCV's ``ShapeContextDistanceExtractor.computeDistance`` on one (query, particle) pair of the same
  contour points (``r`` points each), best of 3 over 40 pairs. It lives in opencv-contrib; when this
  interpreter's ``cv2`` lacks it, give ``--opencv-python`` an interpreter that has it
  (``python -m venv /tmp/ocv && /tmp/ocv/bin/pip install numpy opencv-contrib-python-headless``).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_of, machine  # noqa: E402

from motionbase.model import load_model  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.training import load_trial  # noqa: E402
from motionbase.vision.synthetic import render_sequence  # noqa: E402

#: Timed by the OpenCV interpreter: pairs/s of computeDistance, best of 3 (pairs from an .npz).
OPENCV_TIMING = r"""
import json, sys, time
import cv2, numpy as np
d = np.load(sys.argv[1])
q, m = d["query"].astype(np.float32), d["model"].astype(np.float32)
sc = cv2.createShapeContextDistanceExtractor()
pairs = [(q[i % len(q)].reshape(-1, 1, 2), m[i].reshape(-1, 1, 2)) for i in range(len(m))]
sc.computeDistance(*pairs[0])
best = float("inf")
for _ in range(3):
    t0 = time.perf_counter()
    for a, b in pairs:
        sc.computeDistance(a, b)
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"pairs_per_s": len(pairs) / best, "cv2": cv2.__version__}))
"""


def opencv_rate(query: np.ndarray, model: np.ndarray, python: str | None) -> dict:
    """Pairs/s of OpenCV's shape-context distance on (query, model) contour pairs, in ``python`` or here."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pairs.npz"
        np.savez(path, query=query, model=model)
        exe = python or sys.executable
        done = subprocess.run([exe, "-c", OPENCV_TIMING, str(path)], capture_output=True, text=True)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["?"])[-1]
            raise SystemExit(f"OpenCV's shape-context distance is not available in {exe} ({last}); "
                             "pass --opencv-python with an interpreter that has opencv-contrib")
        return json.loads(done.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--trial", default="16_32")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--particles", default="100,200,500")
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--opencv-python", default=None, help="an interpreter whose cv2 has the shape module (contrib)")
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)
    model = load_model(args.model, dtype=dtype)
    trial = load_trial(args.trial, None, model.fps)
    seq = render_sequence(model.skeleton, trial.motion.poses[: args.frames].to(dtype), math.radians(90), model.fps)
    print(f"machine: {machine()}; trial {args.trial}, {args.frames} frames, side view, {args.dtype}\n")

    rows = []
    for n in [int(v) for v in args.particles.split(",")]:
        trk = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=n)))
        trk.track(seq.masks[:2], torch.Generator().manual_seed(0), camera=seq.camera)  # warm-up (kernels)
        t0 = time.perf_counter()
        res = trk.track(seq.masks, torch.Generator().manual_seed(0), camera=seq.camera)
        loop = time.perf_counter() - t0
        obs = trk.observe(seq.masks[args.frames // 2])
        g = torch.Generator().manual_seed(1)
        x = model.prior.sample(n, generator=g).to(dtype)
        h = torch.rand(n, generator=g, dtype=torch.float64).to(dtype) * 2 * math.pi
        with torch.no_grad():
            alone = best_of(lambda: trk.likelihood.cost(x, h, obs.query), repeats=5)
        evals = n * args.frames + sum(int(i["evaluations"]) for i in res.inits)
        rows.append((n, args.frames / loop, n * args.frames / loop, evals / loop, n / alone))
        if n == 200:
            with torch.no_grad():
                cloud_pts = trk.likelihood.contour(x[:40], h[:40]).double().numpy()
            query_pts = torch.stack([trk.observe(m).query.points for m in seq.masks[:40]]).double().numpy()

    if 200 not in [r[0] for r in rows]:
        raise SystemExit("--particles must include 200 (the contours OpenCV is timed on)")
    ocv = opencv_rate(query_pts, cloud_pts, args.opencv_python)
    rate = ocv["pairs_per_s"]
    print(f"OpenCV {ocv['cv2']} ShapeContextDistanceExtractor.computeDistance, {query_pts.shape[1]} points: "
          f"{rate:,.0f} pairs/s (best of 3 over 40 pairs)\n")
    print("| particles | loop frames/s | N × frames/s | × OpenCV | all evaluations/s (incl. init) | "
          "likelihood alone, evaluations/s | × OpenCV |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n, fps, nf, ev, alone in rows:
        print(f"| {n} | {fps:.1f} | {nf:,.0f} | {nf / rate:.1f}× | {ev:,.0f} | {alone:,.0f} | {alone / rate:.1f}× |")


if __name__ == "__main__":
    main()
