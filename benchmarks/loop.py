"""The tracking loop's rate, one checkout against another, in alternating processes.

    python benchmarks/loop.py [--repo DIR ...] [--pairs 5] [--tracks 3] [--bank runs/actions/model.pt]
                              [--bank-particles 200]

Each process imports motionbase from its ``--repo`` (default: this checkout; give an older
commit's worktree to time it in the same run) and times ``Tracker.track`` on the demo's clip
(CMU 16_32 rendered from the side, on the spot, weak perspective, frames 0–74, 200 particles,
float32, the default settings) after an untimed warm-up track: the best of ``--tracks`` tracks;
then one more track with each call of the compiled kernels (contour, shape contexts, χ²,
kinematics) timed, which splits a frame's time into the kernels' and the work around them.
With ``--bank``, the same process also times the bank on Weizmann daria_walk's 84 masks
(``--bank-particles`` asked for, 200 by default) and the bank's first model alone at the particles
the bank has in all, best of ``--tracks`` each, and gives their ratio and the bank's extra
milliseconds a frame. The checkouts run in turn, ``--pairs`` rounds (the
machine's speed drifts within minutes: only numbers of one round compare), each round starting
with another checkout. Every process's estimates are compared with the first checkout's, bit for
bit, and the table says whether they are equal.

The model files are this checkout's (``--model``, ``--bank``), trained where missing.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parents[1]

#: What each process runs (its own checkout's motionbase first on the path); prints one JSON line.
CHILD = r"""
import hashlib, json, math, sys, time
import torch
from motionbase.model import load_model
from motionbase.track.particle_filter import FilterSettings
from motionbase.track.tracker import Tracker, TrackerSettings
from motionbase.training import load_trial
from motionbase.vision.synthetic import render_sequence

args = json.loads(sys.argv[1])

def best(fn, n):
    fn()  # warm-up: kernels loaded, caches filled
    times = []
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out

def digest(*tensors):
    h = hashlib.sha256()
    for t in tensors:
        h.update(t.detach().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]

model = load_model(args["model"], dtype=torch.float32)
trial = load_trial("16_32", None, model.fps)
seq = render_sequence(model.skeleton, trial.motion.poses[:75].to(torch.float32), math.radians(90), model.fps)
tracker = Tracker(model, TrackerSettings())
loop_s, r = best(lambda: tracker.track(seq.masks, torch.Generator().manual_seed(0), camera=seq.camera), args["tracks"])
out = {"loop_s": loop_s, "frames": int(seq.masks.shape[0]), "digest": digest(r.base, r.heading, r.joints)}
# one more track with the compiled kernels timed (each call, where the checkout has them): the
# rest of the loop's time is the work around the particles' kernels
import importlib
spent = [0.0]

def timed_kernel(f):
    def call(*a, **k):
        t0 = time.perf_counter()
        res = f(*a, **k)
        spent[0] += time.perf_counter() - t0
        return res
    return call

wrapped = []
for mod_name, attr in (("motionbase.render._contour_cpu", "_contour_kernel"), ("motionbase.match._chi2_cpu", "_kernel"),
                       ("motionbase.match._histogram_cpu", "_kernel"), ("motionbase.body._fk_cpu", "_kernel")):
    try:
        mod = importlib.import_module(mod_name)
    except ImportError:
        continue
    if hasattr(mod, attr):
        wrapped.append((mod, attr, getattr(mod, attr)))
        setattr(mod, attr, timed_kernel(getattr(mod, attr)))
t = time.perf_counter()
tracker.track(seq.masks, torch.Generator().manual_seed(0), camera=seq.camera)
whole = time.perf_counter() - t
for mod, attr, f in wrapped:
    setattr(mod, attr, f)
out.update(kernels=len(wrapped), kernel_ms=1000 * spent[0] / out["frames"],
           outside_ms=1000 * (whole - spent[0]) / out["frames"])
if args.get("bank"):
    from motionbase.track.bank_tracker import BankTracker
    from motionbase.vision.masks import load_weizmann_masks

    bank = load_model(args["bank"], dtype=torch.float32)
    bt = BankTracker(bank, TrackerSettings(filter=FilterSettings(n_particles=args["bank_particles"])))
    masks = load_weizmann_masks(args["weizmann"], "daria_walk")
    bank_s, br = best(lambda: bt.track(masks, torch.Generator().manual_seed(0)), args["tracks"])
    n_all = sum(t.filter.settings.n_particles for t in bt.trackers)
    one = Tracker(bank.models[0], TrackerSettings(filter=FilterSettings(n_particles=n_all)))
    one_s, _ = best(lambda: one.track(masks, torch.Generator().manual_seed(0)), args["tracks"])
    out.update(bank_s=bank_s, one_s=one_s, particles=n_all, bank_frames=int(masks.shape[0]),
               bank_digest=digest(*[x.base for x in br.results], br.prob))
print(json.dumps(out))
"""


def _run(repo: Path, payload: dict, env: dict) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(payload)], cwd=repo, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"benchmarks/loop.py: the process of {repo} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _label(repo: Path) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return f"`{rev}`" + (" + changes" if dirty else "")
    except (subprocess.CalledProcessError, FileNotFoundError):
        return str(repo)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", action="append", default=None, help="a checkout to time (repeatable; default this one)")
    ap.add_argument("--pairs", type=int, default=5, help="rounds of every checkout in turn")
    ap.add_argument("--tracks", type=int, default=3, help="timed tracks a process (the best kept)")
    ap.add_argument("--model", default=str(HERE / "runs/walking/model.pt"))
    ap.add_argument("--bank", default=None, help="also time this bank against its first model (e.g. runs/actions/model.pt)")
    ap.add_argument("--bank-particles", type=int, default=200,
                    help="the particles the bank is asked for (split between its activities)")
    ap.add_argument("--data", default=None, help="CMU data root (default: MOTIONBASE_DATA or ../shared/data/cmu)")
    a = ap.parse_args()
    if a.pairs < 1 or a.tracks < 1 or a.bank_particles < 1:
        raise SystemExit("benchmarks/loop.py: --pairs, --tracks and --bank-particles must be at least 1")
    repos = [Path(r).resolve() for r in (a.repo or [str(HERE)])]
    for r in repos:
        if not (r / "motionbase" / "__init__.py").is_file():
            raise SystemExit(f"benchmarks/loop.py: {r} is not a motionbase checkout")
    model = Path(a.model).resolve()
    if not model.is_file():
        subprocess.run([sys.executable, str(HERE / "train.py"), str(HERE / "configs/walking.yaml")], check=True)
    data = Path(a.data or os.environ.get("MOTIONBASE_DATA") or HERE.parent / "shared/data/cmu").resolve()
    env = dict(os.environ, MOTIONBASE_DATA=str(data))
    payload = {"model": str(model), "tracks": a.tracks}
    if a.bank:
        bank = Path(a.bank).resolve()
        if not bank.is_file():
            raise SystemExit(f"benchmarks/loop.py: no bank at {bank} (python train.py configs/actions.yaml)")
        payload.update(bank=str(bank), weizmann=str(data.parent / "real/weizmann/original_masks.mat"),
                       bank_particles=a.bank_particles)
    labels = [_label(r) for r in repos]
    rows: dict[int, list[dict]] = {i: [] for i in range(len(repos))}
    for p in range(a.pairs):
        order = list(range(len(repos)))
        order = order[p % len(order):] + order[: p % len(order)]
        for i in order:
            rows[i].append(_run(repos[i], payload, env))
            print(f"round {p + 1}: {labels[i]} {rows[i][-1]}", file=sys.stderr, flush=True)
    first = rows[0][0]
    print(f"machine: {machine()}; {a.pairs} rounds, best of {a.tracks} tracks a process\n")
    print("| checkout | demo loop frames/s, each round | median | estimates equal to the first's | "
          "ms a frame in the compiled kernels / around them, each round |"
          + (" bank / one model, each round | median | the bank's extra ms a frame, each round |" if a.bank else ""))
    print("|---|---|---:|---|---|" + ("---|---:|---|" if a.bank else ""))
    for i, lab in enumerate(labels):
        fps = [r["frames"] / r["loop_s"] for r in rows[i]]
        same = all(r["digest"] == first["digest"] and r.get("bank_digest") == first.get("bank_digest") for r in rows[i])
        split = ", ".join(f"{r['kernel_ms']:.1f} / {r['outside_ms']:.1f}" for r in rows[i])
        line = (f"| {lab} | {', '.join(f'{v:.1f}' for v in fps)} | {statistics.median(fps):.1f} | {'yes' if same else 'no'} "
                f"| {split} |")
        if a.bank:
            ratio = [r["bank_s"] / r["one_s"] for r in rows[i]]
            extra = [1000 * (r["bank_s"] - r["one_s"]) / r["bank_frames"] for r in rows[i]]
            line += (f" {', '.join(f'{v:.2f}' for v in ratio)} | {statistics.median(ratio):.2f} "
                     f"| {', '.join(f'{v:.1f}' for v in extra)} |")
        print(line)
    if a.bank:
        print(f"\nbank: {a.bank}, {a.bank_particles} particles asked for ({first['particles']} in all), against its first model at "
              f"{first['particles']}; Weizmann daria_walk, 84 frames")


if __name__ == "__main__":
    main()
