"""``python train.py CONFIG [key=value ...]``: learn a motion model from CMU motion capture.

A config with an ``activities`` section (``configs/activities.yaml``) trains a bank: every activity
into ``output.dir/<activity>/`` as below, and the bank of all of them into ``output.dir/model.pt``.
``--levels`` then measures each activity's usual level on its own held-out motion
(:mod:`motionbase.track.open_set`; ``output.dir/levels.md``), so that tracking with the bank
reports a sequence of none of its activities as unknown.

Writes to ``output.dir`` (default ``runs/<name>/``): ``model.pt``, ``config.yaml`` (resolved),
``report.md`` + ``report.json`` and the figures ``manifold.png`` (paper Fig. 2), ``clusters.png``
(Fig. 3) and ``key_frames.png`` (Fig. 4).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

import torch
import yaml

from motionbase.cli._common import OneLineParser, run_cli
from motionbase.config import BankConfig, TrainConfig, config_to_dict, is_bank_config, load_bank_config, load_config
from motionbase.errors import ConfigError

__all__ = ["main", "run_training", "run_bank_training", "report_markdown"]

DESCRIPTION = (
    "Learn a motion model (PCA base space, motion phases, mixture prior, AR(2) dynamics) "
    "from CMU motion capture, as configured by a YAML file."
)


def output_dir(cfg: TrainConfig) -> Path:
    return Path(cfg.output.dir) if cfg.output.dir else Path("runs") / cfg.name


def report_markdown(report: dict) -> str:
    """The human-readable training report."""
    st = report["state"]
    lines = [f"# Training report: {report['name']}", ""]
    if report.get("description"):
        lines += [report["description"], ""]
    lines += [
        f"- state vector: `{st}` ({report['state_dim']}-D), frame rate {report['fps']} fps",
        f"- base space: p = {report['n_components']} bases keep {report['explained_variance_p']} % of the variance",
        f"- skeleton: {report['skeleton']}",
        "",
        "## Cumulative covariance of the first 5 bases (%, as the paper's Table 1)",
        "",
        "| trial | frames | raw 59-D: 1 | 2 | 3 | 4 | 5 | " + st + ": 1 | 2 | 3 | 4 | 5 |",
        "|---|---:|" + "---:|" * 10,
    ]

    def cells(v: list) -> str:
        v = list(v) + [None] * (5 - len(v))
        return " | ".join("" if x is None else f"{x:.2f}" for x in v[:5])

    for t in report["trials"]:
        lines.append(f"| {t['trial']} | {t['frames']} | {cells(t['table1_raw'])} | {cells(t['table1_' + st])} |")
    mm = report["model"]
    lines.append(f"| **all trials (model)** | {mm['frames']} | {cells(mm['table1_raw'])} | {cells(mm['table1_' + st])} |")
    cl = report["clusters"]
    lines += ["", f"## Motion phases (k = {cl['k']})", "", "| phase | frames | prior weight | key frame |", "|---:|---:|---:|---|"]
    for i, (n, w, kf) in enumerate(zip(cl["sizes"], cl["weights"], cl["key_frames"])):
        lines.append(f"| {i + 1} | {n} | {w:.3f} | {kf['trial']} row {kf['source_row']} |")
    ar = report["ar2"]
    lines += ["", "## AR(2) prediction error (RMS in base coordinates)", "", "| data | frames | one-step | k-step | hold-last one-step |",
              "|---|---:|---:|---:|---:|"]
    for part in ("train", "held_out"):
        e = ar.get(part)
        if not e:
            lines.append(f"| {part} | 0 | – | – | – |")
            continue
        kkey = next(k for k in e if k.endswith("_step_rmse") and not k.startswith("one") and not k.startswith("constant"))

        def f(v):
            return "–" if v is None else f"{v:.4f}"

        lines.append(f"| {part} | {e['frames']} | {f(e['one_step_rmse'])} | {f(e[kkey])} ({kkey.split('_')[0]} steps) | "
                     f"{f(e.get('constant_one_step_rmse'))} |")
    lines += ["", "## Time per stage (s)", "", "| stage | seconds |", "|---|---:|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in report.get("timings_s", {}).items()]
    lines += ["", "Figures: `manifold.png` (Fig. 2), `clusters.png` (Fig. 3), `key_frames.png` (Fig. 4).", "",
              "The data used in this project was obtained from mocap.cs.cmu.edu. "
              "The database was created with funding from NSF EIA-0196217.", ""]
    return "\n".join(lines)


def run_training(cfg: TrainConfig, progress: bool = True, out: Path | None = None) -> Path:
    """Train, then write the model, config, report and figures; returns the output folder."""
    from motionbase.model import save_model
    from motionbase.training import train

    result = train(cfg, progress=progress)
    out = out or output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    save_model(result.model, out / "model.pt")
    (out / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
    (out / "report.json").write_text(json.dumps(result.report, indent=2))
    (out / "report.md").write_text(report_markdown(result.report))
    if cfg.output.figures:
        from motionbase.viz.plots import plot_clusters, plot_key_frames, plot_manifold

        names = [str(t.spec) for t in result.trials]
        plot_manifold(result.train_coords, names, out / "manifold.png", title=f"{cfg.name}: base coordinates 1–3")
        X = torch.cat(result.train_coords)
        plot_clusters(X, result.labels, result.model.key_frames, out / "clusters.png", title=f"{cfg.name}: motion phases")
        with torch.no_grad():
            kj = result.model.joints(result.model.key_frames)
        plot_key_frames(kj, result.model.skeleton.parents, out / "key_frames.png",
                        titles=[f"phase {i + 1}" for i in range(kj.shape[0])])
    return out


def run_bank_training(cfg: BankConfig, progress: bool = True, out: Path | None = None, levels: bool = False) -> Path:
    """Train every activity of a bank (each into ``out/<activity>/`` as :func:`run_training` writes it),
    then write the bank to ``out/model.pt``; returns ``out``. With ``levels``, each activity's usual
    level is measured on the held-out tails of its training trials
    (:func:`~motionbase.track.open_set.calibrate_levels`, default settings), stored in the bank, and
    its tracks written to ``out/levels.md``."""
    from motionbase.bank import MotionBank, save_bank, with_levels
    from motionbase.model import load_model

    out = out or (Path(cfg.output_dir) if cfg.output_dir else Path("runs") / cfg.name)
    models = {}
    for i, (name, sub) in enumerate(cfg.activities):
        if progress:
            print(f"train.py: activity {i + 1} of {len(cfg.activities)}: {name}", file=sys.stderr)
        folder = run_training(sub, progress=progress, out=out / name)
        models[name] = load_model(folder / "model.pt")
    bank = MotionBank(models)
    if levels:
        from motionbase.track.open_set import calibrate_levels

        if progress:
            print("train.py: the usual levels (each activity's held-out motion, tracked by the bank)", file=sys.stderr)
        found = calibrate_levels(bank, progress=progress)
        bank = with_levels(bank, found.as_dict())
        (out / "levels.md").write_text(f"# {cfg.name}: usual levels\n\n{found.table()}\n", encoding="utf-8")
    save_bank(bank, out / "model.pt")
    return out


def _main(argv: Sequence[str] | None) -> int:
    parser = OneLineParser(prog="train.py", description=DESCRIPTION)
    parser.add_argument("config", help="YAML config, e.g. configs/walking.yaml")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="overrides such as data.trials=[07_01,16_15] output.dir=runs/x model.n_components=4")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--levels", action="store_true",
                        help="with a bank: measure each activity's usual level (its lowest lead over the others on "
                             "its own held-out motion), so that tracking reports a sequence of none of its "
                             "activities as unknown (a few minutes for eight activities)")
    args = parser.parse_intermixed_args(argv)
    progress = not args.no_progress and sys.stderr.isatty()
    if is_bank_config(args.config):
        bank = load_bank_config(args.config, args.overrides)
        if args.levels and len(bank.activities) < 2:
            raise ConfigError(f"--levels needs a bank of at least two activities; {args.config} has one")
        out = run_bank_training(bank, progress=progress, levels=args.levels)
        names = ", ".join(n for n, _ in bank.activities)
        extra = f"; usual levels: {out / 'levels.md'}" if args.levels else ""
        print(f"train.py: bank of {len(bank.activities)} activities ({names}) written to {out / 'model.pt'} "
              f"(reports: {out}/<activity>/report.md{extra})")
        return 0
    if args.levels:
        raise ConfigError(f"--levels is for a bank config (one with activities:), and {args.config} trains one model")
    cfg = load_config(args.config, args.overrides)
    out = run_training(cfg, progress=progress)
    print(f"train.py: model written to {out / 'model.pt'} (report: {out / 'report.md'})")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "train.py")
