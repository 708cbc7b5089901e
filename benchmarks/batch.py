"""Several sequences in one batch of the filter against the same sequences tracked one after another.

    python benchmarks/batch.py [--model runs/walking/model.pt] [--sequences 8] [--frames 40]
                               [--particles 200] [--dtype float32] [--repeats 2]

The first ``--frames`` masks of ``--sequences`` Weizmann walks and runs, tracked by one
:class:`~motionbase.track.tracker.Tracker`: one after another with ``Tracker.track``, and all
together with ``Tracker.track_batch``, alternately ``--repeats`` times (best of each kept), in one
process after one warm-up. Prints frames/s of both, their ratio, and whether every result is equal
bit for bit. ``--threads`` sets torch's and numba's threads (default: as they are).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.batch.worker import set_threads  # noqa: E402
from motionbase.model import load_model  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import Tracker, TrackerSettings  # noqa: E402
from motionbase.vision.masks import list_weizmann_sequences, load_weizmann_masks  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def _equal(a, b) -> bool:
    return all(torch.equal(getattr(a, f).nan_to_num(), getattr(b, f).nan_to_num())
               for f in ("base", "heading", "poses", "cost", "ess", "root")) and a.inits == b.inits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--real", type=Path, default=REAL)
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int)
    args = ap.parse_args()
    set_threads(args.threads)
    mat = args.real / "weizmann" / "original_masks.mat"
    names = [n for n in list_weizmann_sequences(mat) if n.endswith(("walk", "run"))][: args.sequences]
    seqs = [load_weizmann_masks(mat, n)[: args.frames] for n in names]
    model = load_model(args.model, dtype=getattr(torch, args.dtype))
    tracker = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=args.particles)), fps=25.0)
    tracker.track(seqs[0][:2], torch.Generator().manual_seed(0))  # warm-up: compiled kernels loaded
    gens = lambda: [torch.Generator().manual_seed(k) for k in range(len(seqs))]  # noqa: E731
    frames = sum(len(s) for s in seqs)
    serial, batched = float("inf"), float("inf")
    equal = True
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        one = [tracker.track(s, g) for s, g in zip(seqs, gens())]
        serial = min(serial, time.perf_counter() - t0)
        t0 = time.perf_counter()
        many = tracker.track_batch(seqs, gens())
        batched = min(batched, time.perf_counter() - t0)
        equal = equal and all(_equal(a, b) for a, b in zip(one, many))
    print(f"machine: {machine()}; numba threads {__import__('numba').get_num_threads()}")
    print(f"{len(seqs)} Weizmann sequences ({', '.join(names)}), {args.frames} frames each, {args.particles} particles, "
          f"{args.dtype}, best of {args.repeats}\n")
    print("| run | seconds | frames/s |")
    print("|---|---:|---:|")
    print(f"| one after another (`track`) | {serial:.2f} | {frames / serial:.1f} |")
    print(f"| one batch (`track_batch`) | {batched:.2f} | {frames / batched:.1f} |")
    print(f"\nbatch / one after another: {serial / batched:.2f}x; every result equal bit for bit: {equal}")


if __name__ == "__main__":
    main()
