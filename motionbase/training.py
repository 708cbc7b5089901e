"""Training a :class:`~motionbase.model.MotionModel` from CMU motion capture (paper Sec. 3 and 5).

Stages: load and resample the trials → base space (PCA) → motion phases (k-means) → mixture prior
→ AR(2) dynamics → report. Each trial's last ``data.heldout_fraction`` of frames is held out: the
models are fit on the rest and the AR(2) prediction errors are measured on the held-out parts.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import torch

from motionbase.body.geometry import BodyGeometry
from motionbase.body.pose import PoseLayout, amc_to_canonical, amc_to_state, continuous_canonical, unwrap_angles
from motionbase.body.skeleton import Skeleton
from motionbase.config import TrainConfig, TrialSpec, config_to_dict, parse_trial_spec
from motionbase.errors import ConfigError, DataNotFoundError
from motionbase.mocap import cmu
from motionbase.mocap.amc import Motion, load_amc
from motionbase.mocap.asf import AsfData, read_asf
from motionbase.model import MotionModel, RetimeData
from motionbase.space import AR2Dynamics, BaseSpace, MixturePrior, kmeans
from motionbase.track.trajectory import LocomotionStats, locomotion_stats

__all__ = ["LoadedTrial", "TrainResult", "load_trial", "train", "table1_row", "TABLE1_BASES"]

#: How many leading bases the paper's Table 1 lists.
TABLE1_BASES = 5
#: Minimum held-out frames for the k-step prediction error of a trial.
MIN_HELDOUT = 3


@dataclass(frozen=True)
class LoadedTrial:
    """One training trial at the model's frame rate.

    Attributes:
        spec: what the config named.
        subject: the CMU subject (or the ASF's stem for paths).
        asf: its skeleton file.
        motion: the motion resampled to the model's fps (AMC units).
        source_frames: rows used from the file (after the range), at the file's rate.
        source_fps: the file's frame rate.
        first_row: the first source row used (0-based).
        source_motion: the rows used at the file's rate (what retimes the dynamics).
    """

    spec: TrialSpec
    subject: str
    asf: AsfData
    motion: Motion
    source_frames: int
    source_fps: float
    first_row: int
    source_motion: Optional[Motion] = field(default=None, repr=False)


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` produced: the model, its report and the data behind the figures."""

    model: MotionModel
    report: dict
    trials: list[LoadedTrial]
    train_coords: list[torch.Tensor] = field(repr=False)
    labels: torch.Tensor = field(repr=False)


def load_trial(spec: TrialSpec | str, root: str | None, fps: float, download: bool = True) -> LoadedTrial:
    """Resolve, read, cut and resample one trial.

    Raises:
        DataNotFoundError / DownloadError: the trial's files are missing and cannot be fetched.
        ConfigError: the frame range selects no frames.
    """
    if isinstance(spec, str):
        spec = parse_trial_spec(spec)
    if spec.path is None:
        asf_path, amc_path = cmu.trial_paths(spec.name, root=root, download=download)
        subject = spec.name.split("_")[0]
    else:
        amc_path = Path(spec.path)
        if not amc_path.is_file():
            raise DataNotFoundError(f"trial file not found: {amc_path}")
        subject = amc_path.stem.split("_")[0]
        asf_path = amc_path.with_name(f"{subject}.asf")
        if not asf_path.is_file():
            raise DataNotFoundError(f"no skeleton for {amc_path}: expected {asf_path} beside it")
    asf = read_asf(asf_path)
    motion = load_amc(amc_path, asf)
    rows = range(motion.n_frames)[slice(spec.start, spec.stop)]
    if len(rows) < 3:
        raise ConfigError(f"trial {spec}: the frame range keeps {len(rows)} of {motion.n_frames} frames (need at least 3)")
    cut = motion.frames(rows.start, rows.stop)
    return LoadedTrial(
        spec=spec,
        subject=subject,
        asf=asf,
        motion=cut.resample(fps),
        source_frames=len(rows),
        source_fps=motion.fps,
        first_row=rows.start,
        source_motion=cut,
    )


def state_of(poses: torch.Tensor, layout: PoseLayout, kind: str) -> torch.Tensor:
    """The (T, D) state sequence of a trial, unwrapped over time."""
    if kind == "canonical":
        return continuous_canonical(amc_to_canonical(poses, layout)).state
    return unwrap_angles(amc_to_state(poses, layout), 0)


def table1_row(states: torch.Tensor | list[torch.Tensor], n: int = TABLE1_BASES) -> list[float]:
    """Cumulative variance percentage of the first ``n`` bases (the paper's Table 1 row)."""
    bs = BaseSpace(n_components=1).fit(states)
    cum = bs.cumulative_variance_ratio
    return [round(100.0 * float(v), 2) for v in cum[:n]]


def _split(T: int, fraction: float) -> int:
    """Index where the held-out tail of a T-frame trial starts."""
    n_out = int(round(T * fraction))
    if fraction > 0 and n_out < MIN_HELDOUT:
        return T  # too short to hold anything out meaningfully
    return T - n_out


def train(cfg: TrainConfig, progress: bool = True, log: Callable[[str], None] | None = None) -> TrainResult:
    """Learn a motion model as configured.

    Raises:
        ConfigError: impossible settings for the data (p larger than the state dimension or the
            number of frames, more clusters than frames, …), named in the message.
        DataNotFoundError / DownloadError: a trial cannot be found or fetched.
    """
    from tqdm.auto import tqdm

    stages = ["load trials", "base space", "motion phases", "mixture prior", "AR(2) dynamics", "locomotion", "report"]
    bar = tqdm(total=len(stages), desc="train", unit="stage", disable=not progress, leave=False)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    def done(stage: str) -> None:
        nonlocal t0
        timings[stage] = round(time.perf_counter() - t0, 3)
        t0 = time.perf_counter()
        bar.set_postfix_str(stage)
        bar.update(1)

    m = cfg.model
    gen = torch.Generator().manual_seed(int(cfg.seed))

    # ---- trials
    trials = [load_trial(parse_trial_spec(t), cfg.data.root, m.fps, cfg.data.download) for t in cfg.data.trials]
    if cfg.body.skeleton is not None:
        asf_path = cmu.subject_asf(cfg.body.skeleton, root=cfg.data.root, download=cfg.data.download) \
            if not cfg.body.skeleton.lower().endswith(".asf") else Path(cfg.body.skeleton)
        if not Path(asf_path).is_file():
            raise DataNotFoundError(f"skeleton file not found: {asf_path}")
        body_asf = read_asf(asf_path)
    else:
        body_asf = trials[0].asf
    skeleton = Skeleton(body_asf)
    if cfg.body.height_scale != 1.0:
        with torch.no_grad():
            skeleton.lengths.mul_(cfg.body.height_scale)
    layout = PoseLayout.from_skeleton(skeleton)
    _check_channels(trials, layout, body_asf.name, "trial")
    originals = trials
    if m.mirror:  # every clip and its left/right mirror (the exchange then maps the space onto itself)
        trials = trials + [mirror_trial(tr) for tr in trials]
    states = [state_of(tr.motion.poses, layout, m.state) for tr in trials]
    splits = [_split(s.shape[0], cfg.data.heldout_fraction) for s in states]
    train_states = [s[:k] for s, k in zip(states, splits)]
    held_states = [s[k:] for s, k in zip(states, splits)]
    n_train = sum(s.shape[0] for s in train_states)
    done("load trials")

    # ---- base space
    D = states[0].shape[1]
    if m.variance is None and m.n_components > min(D, n_train):
        raise ConfigError(f"model.n_components = {m.n_components} is larger than the state dimension {D} "
                          f"or the {n_train} training frames")
    base = BaseSpace(n_components=None if m.variance is not None else m.n_components, variance=m.variance).fit(train_states)
    coords = [base.project(s) for s in train_states]
    held_coords = [base.project(s) for s in held_states]
    X = torch.cat(coords, 0)
    done("base space")

    # ---- motion phases
    if m.n_clusters > X.shape[0]:
        raise ConfigError(f"model.n_clusters = {m.n_clusters} is larger than the {X.shape[0]} training frames")
    km = kmeans(X, k=m.n_clusters, n_init=m.kmeans_restarts, generator=gen)
    offsets = torch.tensor([0] + [c.shape[0] for c in coords]).cumsum(0)
    key_sources = []
    key_poses = []
    for idx in km.key_frame_indices.tolist():
        ti = int(torch.searchsorted(offsets, torch.tensor(idx), right=True)) - 1
        row = idx - int(offsets[ti])
        pose = trials[ti].motion.poses[row].clone()
        pose[list(layout.translation)] = 0.0
        key_poses.append(pose)
        key_sources.append({"trial": str(trials[ti].spec), "mirrored": ti >= len(originals), "frame": row, "source_row": trials[ti].first_row
                            + int(round(row * trials[ti].source_fps / m.fps))})
    done("motion phases")

    # ---- prior
    prior = MixturePrior.from_clusters(X, km.labels, reg=m.prior_reg)
    if m.em_iterations > 0:
        prior = prior.em(X, n_iter=m.em_iterations, reg=m.prior_reg)
    done("mixture prior")

    # ---- dynamics (from the base space's trials and dynamics.trials, projected onto the space)
    p = base.n_components
    more = [load_trial(parse_trial_spec(t), cfg.data.root, m.fps, cfg.data.download) for t in cfg.dynamics.trials]
    _check_channels(more, layout, body_asf.name, "dynamics trial")
    if m.mirror:
        more = more + [mirror_trial(tr) for tr in more]
    more_states = [state_of(tr.motion.poses, layout, m.state) for tr in more]
    more_splits = [_split(s.shape[0], cfg.data.heldout_fraction) for s in more_states]
    dyn_coords = coords + [base.project(s[:k]) for s, k in zip(more_states, more_splits)]
    held_coords = held_coords + [base.project(s[k:]) for s, k in zip(more_states, more_splits)]
    usable = [c for c in dyn_coords if c.shape[0] >= 3]
    if not usable:
        raise ConfigError("every trial is shorter than 3 frames at model.fps: AR(2) needs at least 3")
    dyn = AR2Dynamics(p, forgetting=cfg.dynamics.forgetting).fit(usable)
    held_eval = [c for c in held_coords if c.shape[0] >= MIN_HELDOUT]
    fine = None
    if cfg.dynamics.fine_tune:
        fine = dyn.fine_tune(usable, k=cfg.dynamics.horizon, steps=cfg.dynamics.steps, lr=cfg.dynamics.lr,
                             val_sequences=held_eval or None)
    done("AR(2) dynamics")

    # ---- how the activity moves through the scene; the motion that retimes the dynamics
    locomotion = _locomotion(originals, layout, m.fps)
    # (the dynamics trials recorded at the base trials' rate join the retime data; others cannot)
    rate = {float(tr.source_motion.fps) for tr in trials if tr.source_motion is not None}
    same = [k for k, tr in enumerate(more) if tr.source_motion is not None and {float(tr.source_motion.fps)} == rate]
    retime = _retime_data(trials + [more[k] for k in same], splits + [more_splits[k] for k in same], base, layout,
                          m.state)
    done("locomotion")

    # ---- model + report
    unknown = [b for b in cfg.body.exclude if b not in skeleton.joint_names[1:]]
    if unknown:
        raise ConfigError(f"body.exclude names bones the skeleton does not have: {unknown}")
    geometry = BodyGeometry.from_skeleton(skeleton, build=cfg.body.build, exclude=cfg.body.exclude)
    model = MotionModel(
        skeleton=skeleton,
        geometry=geometry,
        base=base,
        prior=prior,
        dynamics=dyn,
        key_frames=km.centers.clone(),
        key_frame_poses=torch.stack(key_poses),
        fps=m.fps,
        state=m.state,
        config=config_to_dict(cfg),
        locomotion=locomotion,
        retime=retime,
    )
    n = len(originals)
    report = _report(cfg, originals, layout, states[:n], splits[:n], base, km, prior, dyn, usable, held_eval, fine,
                     key_sources)
    report["dynamics_trials"] = list(cfg.dynamics.trials)
    report["mirror"] = _mirror_report(model) if m.mirror else None
    report["locomotion"] = _locomotion_report(locomotion)
    report["retime"] = {"fps": retime.fps, "sequences": len(retime.sequences), "frames": retime.frames} if retime else None
    done("report")
    bar.close()
    report["timings_s"] = timings
    return TrainResult(model=model, report=report, trials=originals, train_coords=coords, labels=km.labels)


def _check_channels(trials: list[LoadedTrial], layout: PoseLayout, asf_name: str, what: str) -> None:
    """Every trial's channels are the model skeleton's.

    Raises:
        ConfigError: naming the first trial (as ``what``) whose skeleton's channels differ.
    """
    for tr in trials:
        if tuple(tr.motion.channel_names) != layout.channel_names:
            raise ConfigError(f"{what} {tr.spec}: its skeleton's channels differ from the model skeleton's ({asf_name})")


def mirror_trial(trial: LoadedTrial) -> LoadedTrial:
    """A trial's left/right mirror: every frame exchanged and the clip reflected in the world's
    ``x = 0`` plane (:func:`~motionbase.body.mirror.channel_mirror`, ``kind="amc"``).

    Raises:
        ShapeError: the trial's skeleton has no left/right mirror.
    """
    from types import SimpleNamespace

    from motionbase.body.mirror import channel_mirror

    mirror = channel_mirror(SimpleNamespace(asf=trial.asf, channel_names=trial.motion.channel_names), "amc")
    flip = lambda mo: None if mo is None else replace(mo, poses=mirror(mo.poses))  # noqa: E731
    return replace(trial, motion=flip(trial.motion), source_motion=flip(trial.source_motion))


def _mirror_report(model: MotionModel) -> dict:
    """How exactly the exchange maps the base space onto itself (0 for a mirror-trained model)."""
    return {"residual": model.base_mirror().residual}


def _locomotion(trials: list[LoadedTrial], layout: PoseLayout, fps: float) -> LocomotionStats | None:
    """How the trials' facing follows their direction of travel (None when no trial spans the window)."""
    headings, positions = [], []
    for tr in trials:
        cp = continuous_canonical(amc_to_canonical(tr.motion.poses, layout))
        headings.append(cp.heading)
        positions.append(cp.translation * tr.asf.metres_per_unit)
    try:
        return locomotion_stats(headings, positions, fps)
    except ConfigError:
        return None


def _retime_data(trials: list[LoadedTrial], splits: list[int], base: BaseSpace, layout: PoseLayout,
                 kind: str) -> RetimeData | None:
    """The training part of every trial in base coordinates at its recording rate."""
    seqs, rates = [], set()
    for tr, k in zip(trials, splits):
        src = tr.source_motion
        if src is None:
            return None
        n_src = tr.motion.n_frames
        keep = src.n_frames if k >= n_src else int(round(k * src.n_frames / max(n_src, 1)))
        if keep >= 3:
            seqs.append(base.project(state_of(src.poses[:keep], layout, kind)))
            rates.add(float(src.fps))
    if not seqs or len(rates) != 1:
        return None  # nothing long enough, or trials recorded at different rates
    return RetimeData(rates.pop(), tuple(seqs))


def _locomotion_report(stats: LocomotionStats | None) -> dict | None:
    if stats is None:
        return None
    d = stats.to_dict()
    d["offset_deg"] = round(math.degrees(d.pop("offset")), 3)
    d["spread_deg"] = round(math.degrees(d.pop("spread")), 3)
    return d


def _ar_errors(dyn: AR2Dynamics, seqs: list[torch.Tensor], horizon: int) -> dict:
    out: dict = {"sequences": len(seqs), "frames": int(sum(s.shape[0] for s in seqs))}
    one = [s for s in seqs if s.shape[0] >= 3]
    kk = [s for s in seqs if s.shape[0] >= horizon + 2]
    out["one_step_rmse"] = float(dyn.prediction_error(one, k=1)) if one else None
    out[f"{horizon}_step_rmse"] = float(dyn.prediction_error(kk, k=horizon)) if kk else None
    # reference: the last frame held constant (x_t = x_{t−1})
    if one:
        d = torch.cat([s[2:] - s[1:-1] for s in one])
        out["constant_one_step_rmse"] = float(d.pow(2).mean().sqrt())
    return out


def _report(cfg, trials, layout, states, splits, base, km, prior, dyn, fitted, held, fine, key_sources) -> dict:
    m = cfg.model
    per_trial = []
    for tr, s, k in zip(trials, states, splits):
        raw = unwrap_angles(amc_to_state(tr.motion.poses, layout), 0)
        per_trial.append({
            "trial": str(tr.spec),
            "subject": tr.subject,
            "source_frames": tr.source_frames,
            "frames": int(s.shape[0]),
            "train_frames": int(k),
            "heldout_frames": int(s.shape[0] - k),
            "seconds": round(tr.source_frames / tr.source_fps, 3),
            "table1_raw": table1_row(raw),
            f"table1_{m.state}": table1_row(s),
        })
    all_raw = [unwrap_angles(amc_to_state(tr.motion.poses, layout), 0) for tr in trials]
    sizes = torch.bincount(km.labels, minlength=km.centers.shape[0]).tolist()
    horizon = cfg.dynamics.horizon
    # (train: the sequences the AR(2) was fitted on, those of dynamics.trials and the mirrors included)
    ar = {"held_out": _ar_errors(dyn, held, horizon) if held else None, "train": _ar_errors(dyn, fitted, horizon)}
    if fine is not None:
        ar["fine_tune"] = {k: (float(v) if isinstance(v, (int, float)) else v) for k, v in vars(fine).items()
                           if isinstance(v, (int, float, bool, str))}
    return {
        "name": cfg.name,
        "description": cfg.description,
        "state": m.state,
        "state_dim": int(states[0].shape[1]),
        "fps": m.fps,
        "n_components": base.n_components,
        "explained_variance_p": round(100.0 * float(base.cumulative_variance_ratio[base.n_components - 1]), 2),
        "trials": per_trial,
        "model": {
            "frames": int(sum(s.shape[0] for s in states)),
            "train_frames": int(sum(splits)),
            "table1_raw": table1_row(all_raw),
            f"table1_{m.state}": [round(100.0 * float(v), 2) for v in base.cumulative_variance_ratio[:TABLE1_BASES]],
        },
        "clusters": {
            "k": int(km.centers.shape[0]),
            "sizes": sizes,
            "inertia": float(km.inertia),
            "key_frames": key_sources,
            "weights": [round(float(w), 4) for w in prior.weights],
        },
        "ar2": ar,
        "skeleton": f"CMU subject {trials[0].subject}" if cfg.body.skeleton is None else cfg.body.skeleton,
    }
