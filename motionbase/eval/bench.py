"""The accuracy benchmark (docs/design.md §6): synthetic sequences with ground truth, and real silhouettes.

``python -m motionbase.eval configs/eval.yaml [key=value …]`` trains (or loads) the models, renders
held-out trials of the training subjects and of unseen subjects at several headings with body builds
different from the tracker's, tracks them with motionbase and the baselines on the same frames, and
tracks the real Weizmann and CASIA-B-style silhouettes. It writes ``results.json``, ``report.md``
and figures into the output folder. Seeds are fixed: a repeated run gives the same numbers.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from motionbase.config import dataclass_from_dict, apply_overrides, yaml_load
from motionbase.errors import ConfigError
from motionbase.track.refine import RefineSettings
from motionbase.track.tracker import DEFAULT_FEET_WEIGHT

__all__ = ["EvalConfig", "load_eval_config", "run_benchmark"]


@dataclass
class SequenceSpec:
    """A held-out trial to render: which model tracks it and whose motion it is."""

    trial: str = "16_32"
    model: str = "walking"
    split: str = "same-subject"


@dataclass
class BuildSpec:
    """A rendered body differing from the tracker's: bone-length scale and width factor."""

    name: str = "default"
    height: float = 1.0
    build: float = 1.0


@dataclass
class RealSpec:
    """Real silhouettes: Weizmann sequences from the .mat file and CASIA-B-style GIFs."""

    weizmann: list[str] = field(default_factory=list)
    weizmann_model: dict[str, str] = field(default_factory=dict)
    casia: list[str] = field(default_factory=list)
    frames: int = 0


@dataclass
class EvalConfig:
    """The benchmark's settings (``configs/eval.yaml``)."""

    name: str = "eval"
    seed: int = 0
    models: dict[str, str] = field(default_factory=lambda: {"walking": "configs/walking.yaml"})
    sequences: list[SequenceSpec] = field(default_factory=list)
    headings_deg: list[float] = field(default_factory=lambda: [90.0])
    builds: list[BuildSpec] = field(default_factory=lambda: [BuildSpec()])
    frames: int = 40
    particles: int = 200
    particle_sweep: list[int] = field(default_factory=list)
    sweep_sequences: int = 1
    methods: list[str] = field(default_factory=lambda: ["tracker", "no_dynamics", "full_state"])
    real: RealSpec = field(default_factory=RealSpec)
    data_root: Optional[str] = None
    real_root: Optional[str] = None
    output: str = "runs/eval"
    figures: bool = True
    root_motion: bool = False
    perspective: bool = False
    travel: bool = True
    contour_points: int = 64
    #: the filter's estimate ("mode" or "mean", :attr:`~motionbase.track.particle_filter.FilterSettings.estimate`)
    #: and whether the tracker chooses among the readings (:attr:`~motionbase.track.tracker.TrackerSettings.readings`)
    estimate: str = "mode"
    readings: bool = True
    #: whether the tracker draws its bodies with a pinhole camera's perspective at the person's place
    #: (:attr:`~motionbase.track.tracker.TrackerSettings.perspective`; off: the canvas's weak perspective)
    drawn_in_perspective: bool = True
    #: ``β`` of the feet's heights seen from the front or behind
    #: (:attr:`~motionbase.track.tracker.TrackerSettings.feet_weight`; 0: off)
    feet_weight: float = DEFAULT_FEET_WEIGHT
    #: render each clip's frames too (the shaded body, :func:`~motionbase.vision.synthetic.render_sequence`):
    #: their edges weigh the particles (:attr:`~motionbase.track.tracker.TrackerSettings.edge_weight`) and
    #: the depth-order pass, which the offline methods start with
    #: (:func:`~motionbase.track.depth_order.choose_depth_order`; on masks alone by the clip's travel), weighs them
    shaded: bool = False
    #: the refinement's settings for the ``refined`` methods and the real sequences' refined overlap
    refine: RefineSettings = field(default_factory=RefineSettings)


#: ``tracker`` is the filter; ``smoothed``, ``refined`` and ``smoothed_refined`` add the offline
#: passes to the same filter run (same seed): the readings decided over the clip, then the particle
#: smoother, the gradient refinement, both.
METHODS = ("tracker", "no_dynamics", "full_state", "smoothed", "refined", "smoothed_refined")


def load_eval_config(path: str | Path, overrides: Sequence[str] = ()) -> EvalConfig:
    """Read and validate an evaluation YAML (unknown keys and wrong types are ConfigErrors)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    data = yaml_load(p.read_text(), str(p)) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the config must be a mapping of keys")
    apply_overrides(data, overrides, f"{p} (override)")
    cfg = dataclass_from_dict(EvalConfig, data, str(p))
    bad = [m for m in cfg.methods if m not in METHODS]
    if bad:
        raise ConfigError(f"{p}: unknown methods {bad}; known: {list(METHODS)}")
    for s in cfg.sequences:
        if s.model not in cfg.models:
            raise ConfigError(f"{p}: sequence {s.trial} names model {s.model!r}, not in models {list(cfg.models)}")
    if cfg.frames < 3:
        raise ConfigError(f"{p}: frames must be at least 3, got {cfg.frames}")
    if cfg.contour_points < 8:
        raise ConfigError(f"{p}: contour_points must be at least 8, got {cfg.contour_points}")
    if not (math.isfinite(cfg.feet_weight) and cfg.feet_weight >= 0):
        raise ConfigError(f"{p}: feet_weight must be a finite number >= 0, got {cfg.feet_weight}")
    return cfg


# ------------------------------------------------------------------------------------------ models


def _model(name: str, config_path: str, out: Path, data_root: Optional[str]):
    from motionbase.cli.train import run_training
    from motionbase.config import load_config
    from motionbase.model import load_model

    cfg = load_config(config_path, [f"data.root={data_root}"] if data_root else [])
    folder = out / "models" / name
    run_training(dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, dir=str(folder), figures=False)),
                 progress=False, out=folder)
    return load_model(folder / "model.pt"), cfg


def _train_states(cfg, model):
    """The canonical states of the motion the model's dynamics learnt from (``data.trials`` and
    ``dynamics.trials``), for the full-state baseline's random walk."""
    from motionbase.training import state_of, load_trial

    return [state_of(load_trial(t, cfg.data.root, model.fps, cfg.data.download).motion.poses, model.layout, "canonical")
            for t in [*cfg.data.trials, *cfg.dynamics.trials]]


# ------------------------------------------------------------------------------------------ metrics


def _metrics(model, est, truth, frames: slice | None = None) -> dict:
    from motionbase.eval.metrics import (
        EVAL_JOINTS,
        depth_ambiguous_mpjpe,
        heading_error,
        joint_angle_error,
        left_right_swap,
        mirror_rate,
        mpjpe,
        one_reading_mpjpe,
        pa_mpjpe,
        path_errors,
        phase_against_share,
    )

    idx = model.skeleton.joint_index(EVAL_JOINTS)
    gt = truth.root_relative_camera.to(est.joints)[:, idx]
    pred = est.joints[:, idx]
    dofs = list(model.layout.dofs)
    per_frame = 1000 * mpjpe(pred, gt)
    return {
        "mpjpe_mm": float(per_frame.mean()),
        "pa_mpjpe_mm": float(1000 * pa_mpjpe(pred, gt).mean()),
        "ambiguous_mpjpe_mm": float(1000 * depth_ambiguous_mpjpe(pred, gt, left_right_swap(EVAL_JOINTS)).mean()),
        "one_reading_mpjpe_mm": 1000 * one_reading_mpjpe(pred, gt, left_right_swap(EVAL_JOINTS)),
        "phase_against_share": phase_against_share(pred, gt, EVAL_JOINTS),
        "angle_error_deg": float(joint_angle_error(est.poses, truth.poses.to(est.poses), dofs).mean()),
        "heading_error_deg": math.degrees(float(heading_error(est.heading, truth.heading.to(est.heading)).mean())),
        "median_heading_error_deg": math.degrees(float(heading_error(est.heading, truth.heading.to(est.heading)).median())),
        "per_frame_heading_error_deg": [round(math.degrees(float(v)), 2)
                                        for v in heading_error(est.heading, truth.heading.to(est.heading))],
        "mirror_rate": mirror_rate(est.heading, truth.heading.to(est.heading)),
        "per_frame_mpjpe_mm": [round(float(v), 2) for v in per_frame],
        "per_joint_mpjpe_mm": {n: round(float(v), 2) for n, v in zip(EVAL_JOINTS, 1000 * (pred - gt).norm(dim=-1).mean(0))},
        "fps": est.fps,
        **path_errors(est.root, est.root_measured, truth.joints_camera[:, 0], truth.fps),
    }


# ------------------------------------------------------------------------------------------ running


def _render(trial, heading_deg: float, build, frames: int, fps: float, root_motion: bool = False,
            perspective: bool = False, shaded: bool = False):
    from motionbase.vision.synthetic import DEFAULT_FOCAL, render_in_build

    return render_in_build(trial.asf, trial.motion.poses[:frames], math.radians(heading_deg), fps, build.height,
                           build.build, DEFAULT_FOCAL if perspective else None, root_motion, shaded)


def _tracker(model, cfg: EvalConfig, particles: int):
    """The tracker the benchmark runs: ``particles``, and the config's direction of travel and contour points."""
    from motionbase.track.likelihood import LikelihoodSettings
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.tracker import Tracker, TrackerSettings

    return Tracker(model, TrackerSettings(filter=FilterSettings(n_particles=particles, estimate=cfg.estimate),
                                          travel=cfg.travel, readings=cfg.readings,
                                          perspective=cfg.drawn_in_perspective, feet_weight=cfg.feet_weight,
                                          likelihood=LikelihoodSettings(n_points=cfg.contour_points)))


def _track(method: str, model, masks, seed: int, particles: int, rw, cfg: EvalConfig, camera=None, frames=None):
    """One method's estimate of a clip; ``frames`` (a shaded render's) go to the tracker's methods,
    not to the baselines."""
    from motionbase.eval.baselines import Estimate, track_full_state, track_no_dynamics

    tracker = _tracker(model, cfg, particles)
    g = torch.Generator().manual_seed(seed)
    if method in ("tracker", "smoothed", "refined", "smoothed_refined"):
        smooth = method in ("smoothed", "smoothed_refined")
        # (with frames, the depth order's branch re-tracks start from the track's checkpoints)
        branches = method != "tracker" and frames is not None
        r = tracker.track(masks, g, camera=camera, keep_clouds=smooth, frames=frames, keep_checkpoints=branches)
        seconds = r.seconds
        kept_mirrored = False
        if method != "tracker":  # as track.py's: the depth order by the clip's travel and the frames' edges
            from motionbase.track.depth_order import choose_depth_order, choose_legs_order, clip_travel

            if frames is not None or clip_travel(tracker, r) is not None:
                again = lambda mirrored, turn_at=(), resume=None, stop=None: (  # noqa: E731
                    tracker.track(masks, torch.Generator().manual_seed(seed), camera=camera, keep_clouds=smooth,
                                  frames=frames, start_mirrored=mirrored, mirror_at=turn_at, keep_checkpoints=branches,
                                  resume=resume, stop=stop), None)
                choice = choose_depth_order(tracker, r, masks, frames, again, again)
                r = dataclasses.replace(choice.result, checkpoints=None)
                seconds += choice.seconds
                kept_mirrored = choice.kept == "mirrored"
            # then, seen from the front on masks, the legs' exchange by the costs and the feet
            legs = choose_legs_order(tracker, r, masks, frames, lambda mirrored, exchanged: (
                tracker.track(masks, torch.Generator().manual_seed(seed), camera=camera, keep_clouds=smooth,
                              start_mirrored=mirrored, start_exchanged=exchanged), None), kept_mirrored)
            r = legs.result
            seconds += legs.seconds
        if method != "tracker":  # the offline passes start, as track.py's, by deciding the readings
            t0 = time.perf_counter()
            r = tracker.decode_readings(r)
            seconds += time.perf_counter() - t0
        if smooth:
            t0 = time.perf_counter()
            r = tracker.smooth(r, torch.Generator().manual_seed(seed))
            seconds += time.perf_counter() - t0
        if method.endswith("refined"):
            r, fit = tracker.refine(r, masks, camera, settings=cfg.refine)
            seconds += fit.seconds
        return Estimate(heading=r.heading, poses=r.poses, joints=r.joints, cost=r.cost, seconds=seconds,
                        root=r.root, root_measured=r.root_measured)
    if method == "no_dynamics":
        return track_no_dynamics(tracker, masks, g, camera)
    return track_full_state(tracker, masks, g, rw, particles, camera)


def run_benchmark(cfg: EvalConfig, progress: bool = True, log=print) -> dict:
    """Run the whole benchmark; returns the results (also written to ``cfg.output``)."""
    from tqdm.auto import tqdm

    from motionbase.eval.baselines import oracle_joints
    from motionbase.training import load_trial

    out = Path(cfg.output)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    models, rws = {}, {}
    for name, path in cfg.models.items():
        model, tcfg = _model(name, path, out, cfg.data_root)
        models[name] = model
        rws[name] = _random_walk(tcfg, model) if "full_state" in cfg.methods else None
    rows = []
    jobs = [(s, h, b) for s in cfg.sequences for h in cfg.headings_deg for b in cfg.builds]
    bar = tqdm(total=len(jobs) * len(cfg.methods), desc="synthetic", disable=not progress)
    examples = {}
    for k, (spec, heading, build) in enumerate(jobs):
        model = models[spec.model]
        trial = load_trial(spec.trial, cfg.data_root, model.fps)
        truth = _render(trial, heading, build, cfg.frames, model.fps, cfg.root_motion, cfg.perspective, cfg.shaded)
        oracle = _metrics(model, oracle_joints(model, truth.poses, truth.heading), truth)
        for method in cfg.methods:
            est = _track(method, model, truth.masks, cfg.seed + k, cfg.particles, rws[spec.model], cfg, truth.camera,
                         truth.frames)
            m = _metrics(model, est, truth)
            rows.append({"trial": spec.trial, "model": spec.model, "split": spec.split, "heading_deg": heading,
                         "build": build.name, "method": method, "particles": cfg.particles,
                         "oracle_mpjpe_mm": oracle["mpjpe_mm"], "oracle_angle_error_deg": oracle["angle_error_deg"],
                         "oracle_ambiguous_mpjpe_mm": oracle["ambiguous_mpjpe_mm"], **m})
            if method == "tracker" and k == 0:
                examples["sequence"] = {"trial": spec.trial, "heading_deg": heading, "build": build.name,
                                        "per_frame_mpjpe_mm": m["per_frame_mpjpe_mm"],
                                        "oracle_per_frame_mpjpe_mm": oracle["per_frame_mpjpe_mm"]}
            bar.update(1)
    bar.close()
    sweep = []
    for spec, heading, build in jobs[: cfg.sweep_sequences]:
        model = models[spec.model]
        truth = _render(load_trial(spec.trial, cfg.data_root, model.fps), heading, build, cfg.frames, model.fps,
                        cfg.root_motion, cfg.perspective)
        for n in cfg.particle_sweep:
            for method in [m for m in cfg.methods if m != "no_dynamics"]:
                m = _metrics(model, _track(method, model, truth.masks, cfg.seed, n, rws[spec.model], cfg, truth.camera), truth)
                sweep.append({"trial": spec.trial, "heading_deg": heading, "build": build.name, "method": method,
                              "particles": n, **{k: m[k] for k in ("mpjpe_mm", "pa_mpjpe_mm", "ambiguous_mpjpe_mm", "angle_error_deg",
                                                                   "heading_error_deg", "fps")}})
    real = _real(cfg, models, out) if (cfg.real.weizmann or cfg.real.casia) else []
    results = {"config": dataclasses.asdict(cfg), "synthetic": rows, "particle_sweep": sweep, "real": real,
               "examples": examples, "seconds": time.perf_counter() - t_start}
    (out / "results.json").write_text(json.dumps(results, indent=2))
    from motionbase.eval.report import write_report

    write_report(results, out, figures=cfg.figures)
    return results


def _random_walk(tcfg, model):
    from motionbase.eval.baselines import random_walk_dynamics

    return random_walk_dynamics(_train_states(tcfg, model))


def _real(cfg: EvalConfig, models: dict, out: Path) -> list[dict]:
    from motionbase.eval.metrics import crossing_direction, faces_crossing
    from motionbase.render.camera import ImageCamera
    from motionbase.viz.overlay import Placement, model_overlap, overlay_frame
    from motionbase.vision.masks import load_gif_masks, load_weizmann_masks

    root = Path(cfg.real_root) if cfg.real_root else Path("../shared/data/real")
    seqs = [(n, "weizmann", lambda n=n: load_weizmann_masks(root / "weizmann/original_masks.mat", n)) for n in cfg.real.weizmann]
    seqs += [(n, "casia", lambda n=n: load_gif_masks(root / "casia_b_opengait" / f"{n}.gif")) for n in cfg.real.casia]
    rows, sheet = [], []
    for i, (name, source, loader) in enumerate(seqs):
        masks = loader()
        if cfg.real.frames:
            masks = masks[: cfg.real.frames]
        kind = next((k for k, v in cfg.real.weizmann_model.items() if k in name), None) if source == "weizmann" else None
        model_name = cfg.real.weizmann_model.get(kind, "walking") if kind else "walking"
        model = models[model_name]
        tracker = _tracker(model, cfg, cfg.particles)
        res = tracker.track(masks, torch.Generator().manual_seed(cfg.seed + i))
        observations = [tracker.observe(m) for m in masks]
        camera = ImageCamera.for_input(tuple(masks.shape[-2:]))  # the tracker's default for real footage
        cx = torch.tensor([o.centroid[0] if o.centroid is not None else float("nan") for o in observations],
                          dtype=torch.float64)
        direction = crossing_direction(cx)
        first = res.inits[0]["frame"] if res.inits else res.n_frames  # no tracked body before it
        facing = (float(faces_crossing(res.heading[first:], direction).double().mean())
                  if direction and first < res.n_frames else None)
        # the body as the camera sees it, every frame aligned and rendered in one batch
        sight = torch.tensor([tracker.line_of_sight(o, camera) for o in observations], dtype=res.heading.dtype)
        seen = res.heading + sight
        aligned, sils, ious = model_overlap(tracker.likelihood, res.base, seen, masks, res.valid)
        refined_iou = refined_placed_iou = None
        if any(m.endswith("refined") for m in cfg.methods):
            # the same run refined: the overlap of the fitted trajectory aligned as the filter's bodies are
            # (by the contours' similarity), and placed where the fit put it
            ref, fit = tracker.refine(res, masks, camera, settings=cfg.refine)
            refined_placed_iou = float(np.nanmean(model_overlap(tracker.likelihood, ref.base, ref.heading + sight,
                                                                masks, ref.valid, placement=Placement.of_fit(fit))[2]))
            refined_iou = float(np.nanmean(model_overlap(tracker.likelihood, ref.base, ref.heading + sight, masks,
                                                         ref.valid)[2]))
        tiles = [overlay_frame(masks[t], aligned[t], model.skeleton.parents, silhouette=sils[t] if aligned[t] is not None else None)
                 for t in (res.n_frames // 4, res.n_frames // 2, 3 * res.n_frames // 4)]
        sheet.append((name, tiles))
        rows.append({"sequence": name, "source": source, "model": model_name, "frames": res.n_frames,
                     "mean_iou": float(np.nanmean(ious)), "refined_mean_iou": refined_iou,
                     "refined_placed_mean_iou": refined_placed_iou,
                     "mean_cost": float(np.nanmean(res.cost.numpy())),
                     "crossing": direction, "facing_travel": facing,
                     "reinits": int(res.reinit.sum()) - 1, "fps": res.fps})
    if sheet:
        _contact_sheet(sheet, out / "real_contact_sheet.png")
    return rows


def _contact_sheet(sheet, path: Path) -> None:
    import cv2

    rows = []
    for name, tiles in sheet:
        if not tiles:
            continue
        h = max(t.shape[0] for t in tiles)
        tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 4, cv2.BORDER_CONSTANT) for t in tiles]
        row = np.concatenate(tiles, axis=1)
        cv2.putText(row, name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    if not rows:
        return
    w = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 4, 0, w - r.shape[1], cv2.BORDER_CONSTANT) for r in rows]
    cv2.imwrite(str(path), np.concatenate(rows, axis=0))
