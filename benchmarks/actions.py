"""Which of Weizmann's ten actions does a bank of CMU-trained base spaces see? All 93 sequences.

    python benchmarks/actions.py [--bank runs/actions/model.pt] [--particles 200] [--sequences all|NAME,…]
                                 [--figure docs/figures/actions_cmu_confusion.png] [--section weizmann|cmu|all]

``weizmann``: every sequence of ``original_masks.mat`` (9 actors × bend, jack, jump, pjump, run, side,
skip, walk, wave1, wave2; lena has two of run, skip and walk) tracked by the bank
(:class:`~motionbase.track.bank_tracker.BankTracker`, the particles split between the activities),
its label read from the name and compared with the activity the whole sequence shows
(:attr:`~motionbase.track.bank_tracker.BankResult.main_name`). No Weizmann data trains or tunes
anything. Skipping has no motion capture: it counts as a miss. A bank whose activities are named
``walking`` and ``running`` (the three-activity bank) is read as walk and run. For each sequence: the
bank's activity, the mean probability of the truth, each activity's mean matching cost, the overlap
(mean IoU) of the chosen activity's filter track with the masks, and the seconds it took; then the
confusion matrix and the share right, with and without skip; then the same tracks read again as a
still camera's (``BankSettings.still_camera``: Weizmann's camera stands still, so a person on the spot
weighs against the activities that travel), its column and its confusion matrix. A bank with usual levels
(``python train.py configs/actions.yaml --levels``) also gives each sequence's relative lead and its
verdict (``unknown`` where the lead is below the named activity's level: none of these), and the
confusion matrix of the verdicts beside that of the closest activity.

``cmu``: held-out CMU clips of the same actions (other takes and subjects than the configs train on),
rendered on the spot under weak perspective with the subject's own skeleton in a slimmer, shorter
build (lengths × 0.94, widths × 0.85) from the front (0°) and the side (90°); the confusion matrix as
a table and, with ``--figure``, as a figure (CMU renderings only).
"""
from __future__ import annotations

import argparse
import copy
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from motionbase.model import load_model  # noqa: E402
from motionbase.track.bank_tracker import BankTracker  # noqa: E402
from motionbase.track.particle_filter import FilterSettings  # noqa: E402
from motionbase.track.tracker import TrackerSettings  # noqa: E402

#: Weizmann's labels, in the dataset's order.
LABELS = ("bend", "jack", "jump", "pjump", "run", "side", "skip", "walk", "wave1", "wave2")
#: the three-activity bank's names read as Weizmann's
ALIASES = {"walking": "walk", "running": "run"}
#: held-out CMU clips: (clip, label); none of them is trained on by configs/actions.yaml
CMU_HELDOUT = [("16_32[0:300]", "walk"), ("07_01[0:300]", "walk"), ("16_55", "run"), ("09_01", "run"),
               ("13_39[90:300]", "pjump"), ("118_03[160:350]", "pjump"), ("16_10[210:430]", "jump"),
               ("02_04[30:260]", "jump"), ("14_20[0:430]", "jack"), ("02_06[1690:1881]", "bend"),
               ("14_20[2501:2682]", "bend"), ("14_25[1807:1957]", "wave1"), ("14_25[2037:2199]", "wave2")]
HEADINGS = (0.0, 90.0)


def label_of(name: str) -> str:
    """Weizmann's label of a sequence name (``lena_run2`` → ``run``; ``daria_wave1`` stays ``wave1``)."""
    action = name.split("_", 1)[1]
    return action if action.startswith("wave") else re.sub(r"\d+$", "", action)


def read(name: str) -> str:
    return ALIASES.get(name, name)


def confusion(rows: list[tuple[str, str]], columns) -> str:
    labels = [lab for lab in LABELS if any(t == lab for t, _ in rows)]
    out = ["| truth \\ bank | " + " | ".join(columns) + " | right |", "|---|" + "---:|" * (len(columns) + 1)]
    for t in labels:
        n = sum(1 for a, _ in rows if a == t)
        out.append(f"| {t} | " + " | ".join(str(sum(1 for a, b in rows if a == t and b == c)) for c in columns)
                   + f" | {sum(1 for a, b in rows if a == t and b == t)}/{n} |")
    return "\n".join(out)


def matrix(rows: list[tuple[str, str]], columns) -> np.ndarray:
    labels = [lab for lab in LABELS if any(t == lab for t, _ in rows)]
    return np.array([[sum(1 for a, b in rows if a == t and b == c) for c in columns] for t in labels]), labels


def _iou(bt: BankTracker, r, masks) -> float:
    """Mean IoU of the chosen activity's filter track with the masks (its bodies aligned on them)."""
    from motionbase.render.camera import ImageCamera
    from motionbase.viz.overlay import model_overlap

    k = bt.names.index(r.main_name)
    res, tracker = r.results[k], bt.trackers[k]
    if not bool(res.valid.any()):
        return float("nan")
    camera = ImageCamera.for_input(tuple(masks.shape[-2:]))  # the tracker's default for real footage
    sight = torch.tensor([tracker.line_of_sight(tracker.observe(m), camera) for m in masks], dtype=res.heading.dtype)
    _, _, ious = model_overlap(tracker.likelihood, res.base, res.heading + sight, masks, res.valid)
    return float(np.nanmean(np.array(ious, dtype=float)))


def weizmann(bt: BankTracker, root: Path, names: list[str]) -> list[tuple[str, str]]:
    from motionbase.vision.masks import load_weizmann_masks

    columns = [read(n) for n in bt.names]
    # the same tracks read again as a still camera's (Weizmann's camera stands still): a slow person weighs too
    held = copy.copy(bt)
    held.bank_settings = replace(bt.bank_settings, still_camera=True)
    print("| sequence | truth | bank | lead | verdict | still camera | mean probability of the truth | "
          "mean cost per activity | IoU (filter) | frames | s |")
    print("|---|---|---|---:|---|---|---:|---|---:|---:|---:|")
    rows, verdicts, stills, t_all = [], [], [], time.perf_counter()
    for i, name in enumerate(names):
        masks = load_weizmann_masks(root / "weizmann/original_masks.mat", name)
        truth = label_of(name)
        t0 = time.perf_counter()
        r = bt.track(masks, torch.Generator().manual_seed(i))
        seconds = time.perf_counter() - t0
        said = read(r.main_name) if r.recognised else "none"
        p = f"{float(r.prob[:, columns.index(truth)].mean()):.3f}" if truth in columns else "–"
        costs = ", ".join(f"{read(k)} {v:.2f}" for k, v in r.mean_costs().items())
        verdict = read(r.verdict) if r.recognised else "none"
        still = read(held.weigh(r.results).main_name) if r.recognised else "none"
        rows.append((truth, said))
        verdicts.append((truth, verdict))
        stills.append((truth, still))
        print(f"| {name} | {truth} | {said} | {r.lead:.3f} | {verdict} | {still} | {p} | {costs} | "
              f"{_iou(bt, r, masks):.3f} | {len(masks)} | {seconds:.1f} |", flush=True)
    for title, got in (("", rows), (" read as a still camera's (BankSettings.still_camera)", stills)):
        right = sum(1 for t, b in got if t == b)
        no_skip = [(t, b) for t, b in got if t != "skip"]
        print(f"\nWeizmann, {len(got)} sequences{title}: {right} right ({100 * right / len(got):.1f} %, skip counted); "
              f"{sum(1 for t, b in no_skip if t == b)} of {len(no_skip)} without skip; "
              f"{time.perf_counter() - t_all:.0f} s\n")
        print(confusion(got, columns + (["none"] if any(b == "none" for _, b in got) else [])) + "\n")
    if bt.bank.levels is not None:
        _verdicts(verdicts, rows, columns, bt)
    return rows


def _verdicts(verdicts: list[tuple[str, str]], rows: list[tuple[str, str]], columns: list[str], bt: BankTracker) -> None:
    """The verdicts (unknown below the named activity's usual level) against the closest activity."""
    held = set(columns)
    unknown = [(t, b) for (t, b), (_, v) in zip(rows, verdicts) if v == "unknown"]
    print("usual levels: " + ", ".join(f"{read(n)} {v:.3f}" for n, v in zip(bt.names, bt.bank.levels)))
    missing = sorted({t for t, _ in rows if t not in held})
    of_missing = (f"{sum(1 for t, _ in unknown if t not in held)} of the {sum(1 for t, _ in rows if t not in held)} "
                  f"sequences of actions the bank has no model of ({', '.join(missing)}), " if missing else "")
    print(f"verdict unknown on {len(unknown)} of {len(rows)} sequences: {of_missing}"
          f"{sum(1 for t, b in unknown if t in held and t == b)} named right by the closest activity, "
          f"{sum(1 for t, b in unknown if t in held and t != b)} named wrong by it")
    right = sum(1 for t, v in verdicts if t == v)
    print(f"verdicts right: {right} of {len(verdicts)} (an unknown is never right: the bank has no unknown action)\n")
    print(confusion(verdicts, columns + ["unknown"]) + "\n")


def cmu(bt: BankTracker, frames: int, figure: Path | None) -> list[tuple[str, str]]:
    from motionbase.eval.bench import BuildSpec, _render
    from motionbase.training import load_trial

    columns = [read(n) for n in bt.names]
    build = BuildSpec("slim-short", 0.94, 0.85)
    print("| clip | truth | heading ° | bank | lead | verdict | mean probability of the truth |")
    print("|---|---|---:|---|---:|---|---:|")
    rows, verdicts = [], []
    for i, (clip, truth) in enumerate(CMU_HELDOUT):
        tr = load_trial(clip, None, bt.fps)
        for j, h in enumerate(HEADINGS):
            seq = _render(tr, h, build, min(frames, tr.motion.n_frames), bt.fps, root_motion=False, perspective=False)
            r = bt.track(seq.masks, torch.Generator().manual_seed(100 * i + j), camera=seq.camera)
            said = read(r.main_name)
            rows.append((truth, said))
            verdicts.append((truth, read(r.verdict)))
            p = f"{float(r.prob[:, columns.index(truth)].mean()):.3f}" if truth in columns else "–"
            print(f"| {clip} | {truth} | {h:g} | {said} | {r.lead:.3f} | {read(r.verdict)} | {p} |", flush=True)
    right = sum(1 for t, b in rows if t == b)
    print(f"\nheld-out CMU clips: {right} of {len(rows)} right ({100 * right / len(rows):.1f} %)\n")
    print(confusion(rows, columns) + "\n")
    if bt.bank.levels is not None:
        _verdicts(verdicts, rows, columns, bt)
    if figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        m, labels = matrix(rows, columns)
        fig, ax = plt.subplots(figsize=(1 + 0.6 * len(columns), 1 + 0.5 * len(labels)))
        ax.imshow(m, cmap="Blues")
        ax.set_xticks(range(len(columns)), columns, rotation=45, ha="right")
        ax.set_yticks(range(len(labels)), labels)
        for (a, b), v in np.ndenumerate(m):
            if v:
                ax.text(b, a, str(v), ha="center", va="center", color="black")
        ax.set_xlabel("the bank's activity")
        ax.set_ylabel("truth")
        ax.set_title(f"held-out CMU clips, {len(HEADINGS)} headings: {right} of {len(rows)} right")
        fig.tight_layout()
        figure.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=110)
        print(f"figure: {figure}\n")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bank", default="runs/actions/model.pt")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--section", default="all", choices=("weizmann", "cmu", "all"))
    ap.add_argument("--sequences", default="all", help="all, or Weizmann names separated by commas")
    ap.add_argument("--frames", type=int, default=50, help="frames of each held-out CMU clip")
    ap.add_argument("--figure", type=Path, default=None, help="write the CMU confusion matrix as a figure")
    ap.add_argument("--real-root", default=str(Path(__file__).resolve().parents[2] / "shared/data/real"))
    args = ap.parse_args()
    from motionbase.vision.masks import list_weizmann_sequences

    bank = load_model(args.bank, dtype=torch.float32)
    bt = BankTracker(bank, TrackerSettings(filter=FilterSettings(n_particles=args.particles)))
    root = Path(args.real_root)
    names = (list_weizmann_sequences(root / "weizmann/original_masks.mat") if args.sequences == "all"
             else args.sequences.split(","))
    each = bt.trackers[0].filter.settings.n_particles
    print(f"machine: {machine()}; bank {list(bt.names)}, {args.particles} particles asked for, {each} each "
          f"({each * len(bt.names)} in all)\n")
    t0 = time.perf_counter()
    if args.section in ("weizmann", "all"):
        weizmann(bt, root, names)
    if args.section in ("cmu", "all"):
        cmu(bt, args.frames, args.figure)
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
