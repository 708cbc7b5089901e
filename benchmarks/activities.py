"""Which activity does a bank see? Weizmann walks and runs, held-out CMU clips, and clips that change activity.

    python benchmarks/activities.py [--bank runs/activities/model.pt] [--section weizmann|cmu|switch|cost|all]
                                    [--walk-through] [--seeds 3] [--interact] [--own-proposals] [--proposal-floor 0]
                                    [--seed-shift 0]
                                    [--repeats 6]

``weizmann``: the 20 Weizmann walk and run mask sequences (the label is in the name) and the other
actions of one subject (no label in the bank: what it says is reported). ``cmu``: held-out CMU
clips (walks, runs, and boxing frames of 14_02 after the 3,000 trained on) rendered with the subject's own skeleton
in a slimmer, shorter build (lengths × 0.94, widths × 0.85) at three headings. ``switch``: CMU 127_04
(walk, then run) and 16_57 (run, then stop) rendered walking through the scene under the pinhole
camera: the frame where the bank's activity changes against the frame where the mocap root's
horizontal speed crosses 2 m/s, for ``--seeds`` seeds each.

Every recognition row is read twice from the same tracking run: by the matching costs alone and
with the person's speed of travel weighed too (``BankSettings.speed_evidence``, the default); the
confusion tables are the default's. ``--walk-through`` renders the held-out CMU clips walking
through the scene under the pinhole camera (the eval's protocol) instead of on the spot.
``cost``: the bank's tracking loop against one model's (the bank's first model, at the particles the
bank has in all: ``K · max(min_particles, ⌊N / K⌋)``, 198 for three activities at N = 200) and
against the activities' trackers stepped one after another (the bank before its kernels were
batched over the models), same sequences and seeds, ``--repeats`` repeats (6 by default) that run
the three in each of their six orders in turn (the machine's speed drifts within minutes, and
whichever runs first in a repeat must not always be the same); the bank's estimates are checked
equal to the loop's. The bank tracks with ``--particles`` (200) in all (``N / K`` each).
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.model import load_model  # noqa: E402
from motionbase.track.bank_tracker import BankSettings, BankTracker  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import TrackerSettings  # noqa: E402

WEIZMANN = ["daria_walk", "denis_walk", "eli_walk", "ido_walk", "ira_walk", "lena_walk1", "lena_walk2", "lyova_walk",
            "moshe_walk", "shahar_walk", "daria_run", "denis_run", "eli_run", "ido_run", "ira_run", "lena_run1",
            "lena_run2", "lyova_run", "moshe_run", "shahar_run"]
OTHER = ["daria_bend", "daria_jack", "daria_jump", "daria_pjump", "daria_side", "daria_skip", "daria_wave1", "daria_wave2"]
#: held-out clips: (trial, first frame at 120 fps, label)
CMU = [("16_32", 0, "walking"), ("16_47", 0, "walking"), ("07_01", 0, "walking"), ("35_01", 0, "walking"),
       ("16_55", 0, "running"), ("09_01", 0, "running"), ("35_17", 0, "running"), ("02_03", 0, "running"),
       ("14_02", 3600, "boxing"), ("14_02", 4400, "boxing")]
HEADINGS = (0.0, 60.0, 120.0)
#: ``--seed-shift s`` tracks every recognition clip with its seed + s × this (0: the recorded runs' seeds)
SEED_SHIFT = 10_000


def _costs_alone(bt: BankTracker) -> BankTracker:
    """The same bank reading its tracks by the matching costs alone (no speed of travel)."""
    from dataclasses import replace

    off = copy.copy(bt)
    off.bank_settings = replace(bt.bank_settings, speed_evidence=False)
    return off


def _speed(r) -> str:
    """The person's median measured speed over the clip, m/s."""
    return "–" if r.median_speed is None else f"{r.median_speed:.2f}"


def _confusion(rows: list[tuple[str, str]], names) -> str:
    labels = sorted({t for t, _ in rows})
    out = ["| truth \\ bank | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for t in labels:
        out.append(f"| {t} | " + " | ".join(str(sum(1 for a, b in rows if a == t and b == n)) for n in names) + " |")
    return "\n".join(out)


def weizmann(bt: BankTracker, root: Path, shift: int = 0) -> None:
    from motionbase.vision.masks import load_weizmann_masks

    off = _costs_alone(bt)
    print("| sequence | truth | bank, costs alone | bank, with the speed | speed m/s | mean cost per activity | "
          "mean probability of the truth | segments | s |")
    print("|---|---|---|---|---:|---|---:|---|---:|")
    rows, rows_off = [], []
    for i, name in enumerate(WEIZMANN + OTHER):
        masks = load_weizmann_masks(root / "weizmann/original_masks.mat", name)
        truth = "running" if "_run" in name else "walking" if "_walk" in name else "–"
        t0 = time.perf_counter()
        r = bt.track(masks, torch.Generator().manual_seed(SEED_SHIFT * shift + i))
        r_off = off.weigh(r.results)
        costs = ", ".join(f"{k} {v:.2f}" for k, v in r.mean_costs().items())
        p = f"{float(r.prob[:, bt.names.index(truth)].mean()):.3f}" if truth in bt.names else "–"
        segs = " → ".join(f"{s['activity']} {s['start']}–{s['end']}" for s in r.segments())
        if truth != "–":
            rows.append((truth, r.main_name))
            rows_off.append((truth, r_off.main_name))
        print(f"| {name} | {truth} | {r_off.main_name} | {r.main_name} | {_speed(r)} | {costs} | {p} | {segs} | "
              f"{time.perf_counter() - t0:.1f} |", flush=True)
    right, right_off = (sum(1 for t, b in rr if t == b) for rr in (rows, rows_off))
    print(f"\nWeizmann walks and runs: {right} of {len(rows)} right with the speed, {right_off} by the costs alone\n")
    print(_confusion(rows, bt.names) + "\n")


def cmu(bt: BankTracker, frames: int, walk_through: bool = False, shift: int = 0) -> None:
    from motionbase.eval.bench import BuildSpec, _render
    from motionbase.training import load_trial

    build = BuildSpec("slim-short", 0.94, 0.85)
    off = _costs_alone(bt)
    print(f"rendered {'walking through the scene, pinhole camera' if walk_through else 'on the spot, weak perspective'}\n")
    print("| trial | truth | heading ° | bank, costs alone | bank, with the speed | speed m/s | "
          "mean probability of the truth | mean cost per activity |")
    print("|---|---|---:|---|---|---:|---:|---|")
    rows, rows_off = [], []
    for i, (trial, start, truth) in enumerate(CMU):
        tr = load_trial(f"{trial}[{start}:{start + 6 * frames}]" if start else trial, None, bt.fps)
        for j, h in enumerate(HEADINGS):
            seq = _render(tr, h, build, frames, bt.fps, root_motion=walk_through, perspective=walk_through)
            r = bt.track(seq.masks, torch.Generator().manual_seed(SEED_SHIFT * shift + 100 * i + j), camera=seq.camera)
            r_off = off.weigh(r.results)
            rows.append((truth, r.main_name))
            rows_off.append((truth, r_off.main_name))
            costs = ", ".join(f"{k} {v:.2f}" for k, v in r.mean_costs().items())
            print(f"| {trial} | {truth} | {h:g} | {r_off.main_name} | {r.main_name} | {_speed(r)} | "
                  f"{float(r.prob[:, bt.names.index(truth)].mean()):.3f} | {costs} |", flush=True)
    right, right_off = (sum(1 for t, b in rr if t == b) for rr in (rows, rows_off))
    print(f"\nheld-out CMU clips: {right} of {len(rows)} right ({100 * right / len(rows):.1f} %) with the speed, "
          f"{right_off} ({100 * right_off / len(rows):.1f} %) by the costs alone\n")
    print(_confusion(rows, bt.names) + "\n")


def switch(bt: BankTracker, seeds: int = 3) -> None:
    from motionbase.eval.bench import BuildSpec, _render
    from motionbase.training import load_trial

    off = _costs_alone(bt)
    print("| trial | frames | seed | speed crosses 2 m/s at | reading | bank's segments | "
          "change into the activity after it, at | off by s |")
    print("|---|---:|---:|---:|---|---|---:|---:|")
    for i, trial in enumerate(["127_04", "16_57"]):
        tr = load_trial(trial, None, bt.fps)
        T = tr.motion.poses.shape[0]
        seq = _render(tr, 90.0, BuildSpec(), T, bt.fps, root_motion=True, perspective=True)
        for seed in range(7 + i, 7 + i + 10 * seeds, 10):  # the first seed is the single-seed run's
            tracked = bt.track(seq.masks, torch.Generator().manual_seed(seed), camera=seq.camera)
            for reading, r in (("costs alone", off.weigh(tracked.results)), ("with the speed", tracked)):
                _switch_row(bt, trial, T, seed, tr, r, reading)
    print()


def _switch_row(bt: BankTracker, trial: str, T: int, seed: int, tr, r, reading: str) -> None:
    """One reading of a switching clip: its segments and the change after the speed crossing."""
    root = tr.motion.poses[:, :3].double() * tr.asf.metres_per_unit  # root.tx, ty, tz
    xz = root[:, [0, 2]].numpy()
    speed = np.linalg.norm(np.gradient(xz, axis=0), axis=1) * bt.fps
    k = max(1, int(round(0.5 * bt.fps)))
    padded = np.pad(speed, (k // 2, k - 1 - k // 2), mode="edge")
    speed = np.convolve(padded, np.ones(k) / k, mode="valid")  # half a second's mean
    fast = speed > 2.0
    cross = next((t for t in range(1, T) if fast[t] != fast[t - 1]), None)
    segs = r.segments()
    act = r.activity.tolist()
    # the change into the activity the bank sees most after the crossing (the last run of it that starts there)
    change = None
    if cross is not None and len(segs) > 1:
        after = max(set(act[cross:]), key=act[cross:].count)
        starts = [sg["start"] for sg in segs[1:] if sg["activity"] == bt.names[after]]
        change = min(starts, key=lambda f: abs(f - cross)) if starts else None
    off = f"{abs(change - cross) / bt.fps:.2f}" if change is not None else "–"
    runs = " → ".join(f"{sg['activity']} {sg['start']}–{sg['end']}" for sg in segs)
    print(f"| {trial} | {T} | {seed} | {cross if cross is not None else '–'} | {reading} | {runs} | "
          f"{change if change is not None else '–'} | {off} |", flush=True)


def _one_after_another(bt: BankTracker, masks, seed: int) -> list[list]:
    """The bank's activities stepped one tracker after another on each frame (each its own kernels),
    with the bank's seeding: the reference :func:`step_models` must equal."""
    from motionbase.track.tracker import ObservationWindow

    g = torch.Generator().manual_seed(seed)
    trs = bt.trackers
    # the bank's seeding: a bank of one tracks with the generator itself
    gens = [g] if len(trs) == 1 else [torch.Generator().manual_seed(int(torch.randint(0, 2**62, (1,), generator=g)))
                                      for _ in trs]
    window = ObservationWindow(trs[0].observe, masks, trs[0].travel_frames)
    states, frames = [tr.initial_state() for tr in trs], [[] for _ in trs]
    log_mu, credit = None, torch.zeros(len(trs), dtype=torch.float64)
    for t in range(len(masks)):
        obs = window.at(t)
        proposals, credit = bt.proposals_at(t, log_mu, credit)  # the bank's shared proposals, if it shares them
        for k, tr in enumerate(trs):
            states[k], fr = tr.step(states[k], obs, gens[k], None, window.ahead(t),
                                    propose=None if proposals is None else proposals[k])
            frames[k].append(fr)
        window.release(t)
        if proposals is not None:
            log_mu = bt.online_step(log_mu, [f[-1].cost for f in frames])
    return frames


def cost(bt: BankTracker, root: Path, particles: int, repeats: int = 6) -> None:
    from itertools import permutations

    from motionbase.track.tracker import Tracker
    from motionbase.vision.masks import load_weizmann_masks

    if bt.bank_settings.interact:
        raise SystemExit("--section cost compares the bank with its activities stepped apart, which do not "
                         "interact: run it without --interact")

    # one model at the particles the bank tracks with in all: K · max(min_particles, ⌊N / K⌋)
    total = sum(t.filter.settings.n_particles for t in bt.trackers)
    one = Tracker(bt.bank.models[0], TrackerSettings(filter=FilterSettings(n_particles=total)), bt.fps)
    names = ["daria_walk", "denis_run"]
    clips = {n: load_weizmann_masks(root / "weizmann/original_masks.mat", n) for n in names}
    one.track(clips[names[0]][:4])  # compile and warm every kernel once
    bt.track(clips[names[0]][:4])
    print(f"{len(bt.trackers)} activities, {total} particles in all ({particles} asked for); one model at {total}\n")
    print(f"| sequence | frames | order | one model, {total} particles, s | bank, kernels batched over the models, s | "
          "activities one after another, s | bank / one | bank / one after another |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    # the three in every order in turn (six repeats: each order once): the machine's speed drifts within minutes
    orders = list(permutations(("one", "bank", "loop")))
    ratios, gains = [], []
    for rep in range(repeats):
        order = orders[rep % len(orders)]
        for n in names:
            m = clips[n]
            timed = {}
            for which in order:
                run = {"one": lambda: one.track(m, torch.Generator().manual_seed(rep)),
                       "bank": lambda: bt.track(m, torch.Generator().manual_seed(rep)),
                       "loop": lambda: _one_after_another(bt, m, rep)}[which]
                t0 = time.perf_counter()
                out = run()
                timed[which] = (time.perf_counter() - t0, out)
            a = timed["one"][0]
            (b, res), (c, frames) = timed["bank"], timed["loop"]
            for r, fr in zip(res.results, frames):
                if not torch.equal(r.base, torch.stack([f.base for f in fr])):
                    raise SystemExit(f"{n}: the bank's estimates differ from its activities' own steps")
            ratios.append(b / a)
            gains.append(c / b)
            print(f"| {n} | {len(m)} | {', '.join(order)} | {a:.2f} | {b:.2f} | {c:.2f} | {b / a:.2f} | {b / c:.2f} |",
                  flush=True)
    print(f"\nbank / one model: median {float(np.median(ratios)):.2f} (range {min(ratios):.2f}–{max(ratios):.2f}); "
          f"one after another / bank: median {float(np.median(gains)):.2f}; estimates equal on every run\n")


def _at_least_one(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bank", default="runs/activities/model.pt")
    ap.add_argument("--section", default="all", choices=("weizmann", "cmu", "switch", "cost", "all"))
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--frames", type=int, default=40, help="frames of each held-out CMU clip")
    ap.add_argument("--interact", action="store_true", help="the interacting step: particles move between activities")
    ap.add_argument("--own-proposals", action="store_true",
                    help="every activity proposes on its own schedule (BankSettings.share_proposals off)")
    ap.add_argument("--proposal-floor", type=float, default=0.0,
                    help="BankSettings.proposal_floor: the share of the shared proposals spread evenly")
    ap.add_argument("--seed-shift", type=int, default=0,
                    help=f"track the recognition clips with other seeds: each one's + this × {SEED_SHIFT}")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of each switching clip")
    ap.add_argument("--repeats", type=_at_least_one, default=6,
                    help="repeats of the cost section (each runs the three in one of their six orders, in turn)")
    ap.add_argument("--walk-through", action="store_true",
                    help="render the held-out CMU clips walking through the scene under the pinhole camera")
    ap.add_argument("--real-root", default=str(Path(__file__).resolve().parents[2] / "shared/data/real"))
    args = ap.parse_args()
    bank = load_model(args.bank, dtype=torch.float32)
    bt = BankTracker(bank, TrackerSettings(filter=FilterSettings(n_particles=args.particles)),
                     BankSettings(interact=args.interact, share_proposals=not args.own_proposals,
                                  proposal_floor=args.proposal_floor))
    print(f"machine: {machine()}; bank {list(bt.names)}, {args.particles} particles in all "
          f"({bt.trackers[0].filter.settings.n_particles} each), switch rate {bt.bank_settings.switch_rate:g}/s, "
          f"λ_a {bt.bank_settings.temperature:g}, {'interacting' if bt.bank_settings.interact else 'side by side'}, "
          f"{'proposals shared' if bt.shares_proposals else 'each activity its own proposals'}\n")
    t0 = time.perf_counter()
    if args.section in ("weizmann", "all"):
        weizmann(bt, Path(args.real_root), args.seed_shift)
    if args.section in ("cmu", "all"):
        cmu(bt, args.frames, args.walk_through, args.seed_shift)
    if args.section in ("switch", "all"):
        switch(bt, args.seeds)
    if args.section in ("cost", "all"):
        cost(bt, Path(args.real_root), args.particles, args.repeats)
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
