"""Where the person goes: the root's path, the dynamics at other frame rates, and real walkers' facing.

    python benchmarks/trajectory.py [--section path|retime|weizmann|all] [--walking runs/walking/model.pt]
                                    [--running runs/running/model.pt] [--particles 200]

``path``: held-out walks and runs walking through the scene (the eval's protocol: root motion kept,
pinhole camera f = 290 px at 240 × 240 px, 5 m; the slim-short build, 40 frames) at headings 0, 30,
45, 90, 150 and 180°, tracked with the true focal length and with it 20 % too long and too short:
the root's position error (median over the frames, metres) and the clip's direction of travel
(robust velocity over the whole tracked path) against the truth's, in degrees, with the heading error.

``retime``: AR(2) prediction errors (one- and ten-step RMS, base coordinates) on held-out mocap loaded
at 30 and 50 fps: the model's 25 fps dynamics applied unchanged, the dynamics refit for that rate
(:meth:`MotionModel.dynamics_at`), and, as the reference, dynamics fit on the training trials loaded
at that rate.

``weizmann``: all 20 Weizmann walk and run mask sequences (walking model for walks, running model for
runs): which way the person crosses the frame (the masks' own centroids, robust slope) and the
fraction of frames whose tracked body faces that way (``sin h`` of that sign), counted from the first
initialisation on (a runner entering the frame is cut by its border for the first few frames, and
before it is first seen whole there is no tracked body). Its crossing and
facing code needs nothing of this session's API, so it also runs on older code (``--legacy``: the
tracker's default camera, no ``camera=`` argument).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

WEIZMANN = ([f"{n}_walk" for n in ("daria", "denis", "eli", "ido", "ira", "lyova", "moshe", "shahar")]
            + ["lena_walk1", "lena_walk2"]
            + [f"{n}_run" for n in ("daria", "denis", "eli", "ido", "ira", "lyova", "moshe", "shahar")]
            + ["lena_run1", "lena_run2"])
PATH_CLIPS = (("16_32", "walking", 40), ("16_47", "walking", 0), ("07_01", "walking", 0), ("35_01", "walking", 0),
              ("16_55", "running", 0), ("09_01", "running", 0))
HEADINGS = (0, 30, 45, 90, 150, 180)


def _deg(a: float) -> float:
    return abs(math.degrees(math.remainder(a, 2 * math.pi)))


def path_section(models: dict, particles: int) -> None:
    from motionbase.eval.bench import BuildSpec, _render
    from motionbase.eval.metrics import heading_error, path_errors
    from motionbase.render.camera import ImageCamera
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import Tracker, TrackerSettings
    from motionbase.training import load_trial

    build = BuildSpec("slim-short", 0.94, 0.85)
    print(f"machine: {machine()}; 40 frames, {particles} particles, slim-short build, pinhole f = 290 px\n")
    print("| trial | heading ° | moved m | true speed m/s | focal | root err m | path direction err ° | median heading err ° |")
    print("|---|---:|---:|---:|---|---:|---:|---:|")
    pooled = {}
    for trial_name, kind, start in PATH_CLIPS:
        model = models[kind]
        trial = load_trial(trial_name, None, model.fps)
        if start:
            from dataclasses import replace

            trial = replace(trial, motion=trial.motion.frames(start, trial.motion.n_frames))
        for deg in HEADINGS:
            truth = _render(trial, deg, build, 40, model.fps, True, True)
            for label, factor in (("true", 1.0), ("+20 %", 1.2), ("−20 %", 0.8)):
                cam = ImageCamera(truth.camera.image_size, truth.camera.focal * factor, "focal")
                tr = Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=particles)))
                res = tr.track(truth.masks, torch.Generator().manual_seed(0), camera=cam)
                pe = path_errors(res.root, res.root_measured, truth.joints_camera[:, 0], truth.fps)
                he = torch.rad2deg(heading_error(res.heading, truth.heading.to(res.heading)))
                pooled.setdefault(label, []).append((pe, float(he.median()), kind))
                print(f"| {trial_name}{f'[{start}:]' if start else ''} | {deg} | {pe['moved_m']:.2f} | "
                      f"{pe['true_speed_mps']:.2f} | {label} | {pe['root_error_m']:.2f} | "
                      f"{pe['path_direction_error_deg']:.1f} | {float(he.median()):.1f} |", flush=True)
    print("\n| focal | clips | clips moving ≥ 1 m | of those, direction within 10° | median root err m | "
          "median path direction err ° | max path direction err ° (≥ 1 m) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, rows in pooled.items():
        moving = [r for r in rows if r[0]["moved_m"] >= 1.0]
        errs = [r[0]["path_direction_error_deg"] for r in moving]
        print(f"| {label} | {len(rows)} | {len(moving)} | {sum(e <= 10 for e in errs)} | "
              f"{np.median([r[0]['root_error_m'] for r in rows]):.2f} | {np.median(errs):.1f} | {max(errs):.1f} |")


def retime_section(models: dict) -> None:
    from motionbase.space import AR2Dynamics
    from motionbase.training import state_of, load_trial

    held = {"walking": ("16_32", "16_47", "16_58"), "running": ("16_55", "16_56")}
    print(f"machine: {machine()}\n")
    print("| model | held-out trials | fps | dynamics | one-step RMS | ten-step RMS |")
    print("|---|---|---:|---|---:|---:|")
    for kind, model in models.items():
        cfg_trials = model.config["data"]["trials"]
        root = model.config["data"].get("root")
        for fps in (30.0, 50.0):
            seqs = [model.base.project(state_of(load_trial(t, None, fps).motion.poses, model.layout, "canonical"))
                    for t in held[kind]]
            train = []
            for t in cfg_trials:
                s = state_of(load_trial(t, root, fps).motion.poses, model.layout, "canonical")
                train.append(model.base.project(s[: s.shape[0] - int(round(0.2 * s.shape[0]))]))
            direct = AR2Dynamics(model.n_components).fit(train)
            for label, dyn in ((f"the {model.fps:g} fps model, unchanged", model.dynamics),
                               ("retimed (dynamics_at)", model.dynamics_at(fps)),
                               (f"fit on the training trials at {fps:g} fps", direct)):
                one = dyn.prediction_error(seqs, k=1)
                ten = dyn.prediction_error(seqs, k=10)
                print(f"| {kind} | {', '.join(held[kind])} | {fps:g} | {label} | {one:.4f} | {ten:.4f} |", flush=True)


def _crossing(masks: np.ndarray) -> int:
    """+1 right, −1 left, 0 neither: the robust slope of the masks' centroid column over the clip."""
    xs, ts = [], []
    for t, m in enumerate(masks):
        cols = np.nonzero(m)[1]
        if cols.size:
            xs.append(cols.mean())
            ts.append(t)
    if len(xs) < 2:
        return 0
    xs, ts = np.array(xs), np.array(ts, dtype=float)
    i, j = np.triu_indices(len(xs), 1)
    slope = np.median((xs[j] - xs[i]) / (ts[j] - ts[i]))
    moved = slope * (ts[-1] - ts[0])
    return 0 if abs(moved) < 10 else int(np.sign(moved))


def weizmann_section(models: dict, particles: int, root: Path, legacy: bool) -> None:
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import Tracker, TrackerSettings
    from motionbase.vision.masks import load_weizmann_masks

    print(f"machine: {machine()}; {particles} particles{', legacy code' if legacy else ''}\n")
    print("| sequence | model | frames | first tracked | crosses | faces that way | re-inits (reasons) |")
    print("|---|---|---:|---:|---|---:|---|")
    fractions = []
    for i, name in enumerate(WEIZMANN):
        masks = load_weizmann_masks(root / "weizmann/original_masks.mat", name)
        kind = "running" if "_run" in name else "walking"
        tr = Tracker(models[kind], TrackerSettings(filter=FilterSettings(n_particles=particles)))
        res = tr.track(masks, torch.Generator().manual_seed(i))
        d = _crossing(masks.numpy())
        first = res.inits[0]["frame"] if res.inits else res.n_frames  # no body before the person is first seen whole
        h = res.heading[first:]
        frac = float((torch.sin(h) * d > 0).double().mean()) if d and h.numel() else float("nan")
        fractions.append(frac)
        reasons = ", ".join(f"{r['reason']}@{r['frame']}" for r in res.inits[1:]) or "–"
        print(f"| {name} | {kind} | {res.n_frames} | {first} | {'right' if d > 0 else 'left' if d < 0 else '–'} | {frac:.2f} | "
              f"{len(res.inits) - 1} ({reasons}) |", flush=True)
    f = np.array(fractions)
    print(f"\n{int((f >= 0.9).sum())} of {len(f)} face the way they cross in ≥ 90 % of frames; "
          f"mean fraction {np.nanmean(f):.3f}, lowest {np.nanmin(f):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--section", default="all", choices=("path", "retime", "weizmann", "all"))
    ap.add_argument("--walking", default="runs/walking/model.pt")
    ap.add_argument("--running", default="runs/running/model.pt")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--real-root", default=str(Path(__file__).resolve().parents[2] / "shared/data/real"))
    ap.add_argument("--legacy", action="store_true", help="the weizmann section only, on code before this session")
    args = ap.parse_args()
    if args.particles < 1:
        ap.error("--particles must be at least 1")
    from motionbase.model import load_model

    models = {"walking": load_model(args.walking), "running": load_model(args.running)}
    if args.legacy:
        weizmann_section(models, args.particles, Path(args.real_root), True)
        return
    if args.section in ("path", "all"):
        path_section(models, args.particles)
        print()
    if args.section in ("retime", "all"):
        retime_section(models)
        print()
    if args.section in ("weizmann", "all"):
        weizmann_section(models, args.particles, Path(args.real_root), False)


if __name__ == "__main__":
    main()
