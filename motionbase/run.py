"""The run layer: read an input, track it, write every output, as ``track.py`` and ``motionbase.batch`` do.

A run is described by :class:`RunOptions` (what ``track.py``'s options say, typed); an input read
by :func:`read_input` is a :class:`RunInput` (its masks, frame rate, camera, output folder and, for
a rendered trial, the ground truth); :func:`track_inputs` tracks inputs (those that share a model
and a frame rate in one batch of the filter, each exactly as alone), runs the offline passes
(the readings decided over the clip, the smoother, the refinement) and writes each input's outputs
with :func:`write_outputs`, whose ``summary.json`` is :func:`run_summary`'s. ::

    from motionbase.run import RunOptions, load_model_or_bank, read_input, track_inputs

    options = RunOptions(particles=300, fov=65)
    model = load_model_or_bank("runs/walking/model.pt")
    inp = read_input(options, "video", "walk.mp4", model, out=Path("runs/mine"))
    inp.out.mkdir(parents=True, exist_ok=True)
    track_inputs(options, model, [inp])          # runs/mine/: poses.npz, motion.bvh, summary.json, …

Outputs in the input's folder: ``poses.npz`` (joints, poses, base coordinates, heading, cost, the
root's path ``root`` in the camera frame), ``motion.amc`` + ``skeleton.asf`` (the root moving through
the scene in a world frame with Y up), ``motion.bvh``, ``overlay.mp4`` (or PNG frames),
``viewer.html``, ``summary.json``, and ``frames.jsonl`` (one line per finished frame).
``motion.amc`` and ``frames.jsonl`` grow frame by frame and ``poses.npz`` is rewritten every 25
frames (less often on a long run), so an interrupted run keeps its finished frames; ``resume``
continues after them. With a bank of activities, ``activity.json`` holds the activity read on every
frame, written before the tracking starts, so that a resumed run tracks on with the same activity's
model. The fields are described in ``docs/outputs.md``.

The input's camera: a rendered trial carries its own; for masks and video it is a pinhole camera
with the principal point at the image centre and a horizontal optical axis, whose focal length is
``focal`` (pixels), or follows from ``fov`` (horizontal field of view, degrees), or from the default
field of view of 60°. The dynamics run at the input's frame rate (the video's, ``fps``, 25 for
masks, the model's for a trial unless ``fps`` renders it at another).
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence, Union

import numpy as np
import torch

from motionbase.errors import ConfigError, InputError

__all__ = [
    "RunOptions", "RunInput", "load_model_or_bank", "read_input", "track_inputs", "write_outputs", "run_summary",
    "input_labels", "check_device", "ACTIVITY_FILE", "AMBIGUOUS_SHARE", "BANK_SWITCH_RATE", "DEFAULT_MASK_FPS",
    "VIDEO_SUFFIXES",
]

#: the most segments of a bank's reading that the activity's line lists (more: their count alone)
MAX_SEGMENTS_SAID = 6
#: the default switch rate of a bank's activity chain: :class:`~motionbase.track.bank_tracker.BankSettings`' own
BANK_SWITCH_RATE = 0.2
#: Frame rate assumed for a mask folder when no ``fps`` is given.
DEFAULT_MASK_FPS = 25.0
#: File suffixes of videos (an input path with one is named by its stem).
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v", ".gif")
#: Input kinds :func:`read_input` reads.
INPUT_KINDS = ("trial", "masks", "video")
#: Background subtraction methods for a video.
BACKGROUNDS = ("median", "mog2", "knn")


def _check_number(name: str, v, lo: float, strict: bool, optional: bool = False) -> None:
    if optional and v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not (v > lo if strict else v >= lo):
        raise ConfigError(f"RunOptions.{name} must be a finite number {'>' if strict else '>='} {lo:g}, got {v!r}")


@dataclass(frozen=True)
class RunOptions:
    """How inputs are tracked and what is written: ``track.py``'s options, typed.

    Args:
        particles: particles of the filter.
        seed: the run's random seed (an input resumed after ``d`` frames draws from ``seed + d``).
        device, dtype: where and in which precision the model tracks (``"float32"`` or ``"float64"``).
        frames: the input's frame range ``"START:STOP"`` (``None``: all of it).
        fps: the input's frame rate (``None``: the video's, 25 for masks, the model's for a trial).
        focal, fov: the camera of masks and video: focal length (pixels) or horizontal field of
            view (degrees); neither: the default field of view.
        background: background subtraction of a video (``"median"``, ``"mog2"``, ``"knn"``).
        heading_deg, walk_through: a rendered trial's body yaw to the camera, and whether the person
            walks through the scene under a pinhole camera (else on the spot, weak perspective).
        shaded: a rendered trial also as grey frames of the shaded body, as a video shows it
            (:func:`~motionbase.vision.synthetic.render_sequence`); the overlay is drawn on them.
        edges: where the input has frames (a video, a ``shaded`` trial), their edges inside the
            silhouette weigh the particles (:attr:`~motionbase.track.tracker.TrackerSettings.edge_weight`)
            and decide the depth mirror over the clip, the first offline pass
            (:func:`~motionbase.track.depth_order.choose_depth_order`).
        feet: weigh the feet's heights where the person is seen from the front or behind under a
            pinhole camera (:attr:`~motionbase.track.tracker.TrackerSettings.feet_weight`; off: 0).
        data_root: the CMU data root of a trial (``None``: ``MOTIONBASE_DATA`` or the cache).
        overlay, viewer: write ``overlay.mp4`` and ``viewer.html``.
        online: the filter alone (no offline pass after it).
        refine, smooth: the refinement through the soft renderer; the particle smoother before it.
        speed, still_camera, switch_rate, interact: a bank's activity chain (``BankSettings``'
            ``speed_evidence``, ``still_camera``, ``switch_rate``, ``interact``).
        resume: continue an interrupted run in each input's folder after its last finished frame.
        progress: progress bars.
        started, before: the run's clock: ``time.perf_counter()`` when it started, and the seconds the
            process had run before that (a command counts from the process's start).
    """

    particles: int = 200
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    frames: Union[str, None] = None
    fps: Union[float, None] = None
    focal: Union[float, None] = None
    fov: Union[float, None] = None
    background: str = "median"
    heading_deg: float = 90.0
    walk_through: bool = False
    shaded: bool = False
    edges: bool = True
    feet: bool = True
    data_root: Union[str, None] = None
    overlay: bool = True
    viewer: bool = True
    online: bool = False
    refine: bool = True
    smooth: bool = False
    speed: bool = True
    still_camera: bool = False
    switch_rate: float = BANK_SWITCH_RATE
    interact: bool = False
    resume: bool = False
    progress: bool = False
    started: float = field(default_factory=time.perf_counter, compare=False)
    before: float = field(default=0.0, compare=False)

    def __post_init__(self):
        if isinstance(self.particles, bool) or not isinstance(self.particles, int) or self.particles < 1:
            raise ConfigError(f"RunOptions.particles must be an int >= 1, got {self.particles!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(f"RunOptions.seed must be an int, got {self.seed!r}")
        if self.dtype not in ("float32", "float64"):
            raise ConfigError(f"RunOptions.dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if self.background not in BACKGROUNDS:
            raise ConfigError(f"RunOptions.background must be one of {list(BACKGROUNDS)}, got {self.background!r}")
        if self.focal is not None and self.fov is not None:
            raise ConfigError("RunOptions: give the focal length or the field of view, not both")
        _check_number("fps", self.fps, 0.0, True, optional=True)
        _check_number("focal", self.focal, 0.0, True, optional=True)
        _check_number("fov", self.fov, 0.0, True, optional=True)
        _check_number("heading_deg", self.heading_deg, -math.inf, True)
        _check_number("switch_rate", self.switch_rate, 0.0, False)

    def elapsed(self) -> float:
        """Seconds since the run started (for a command: since its process started)."""
        return self.before + time.perf_counter() - self.started


def _json_number(v: float) -> float | None:
    """``v``, or None where it is not finite (JSON has no NaN)."""
    return v if math.isfinite(v) else None


def _truth_metrics(model, tracked, truth, likelihood) -> dict:
    """Errors against the synthetic ground truth, next to the PCA-oracle floor."""
    from motionbase.eval.metrics import (EVAL_JOINTS, depth_ambiguous_mpjpe, heading_error, joint_angle_error,
                                         left_right_swap, mirror_rate, mpjpe, one_reading_mpjpe, pa_mpjpe,
                                         phase_against_share)

    idx = model.skeleton.joint_index(EVAL_JOINTS)
    gt = truth.root_relative_camera.to(tracked.joints)
    pred = tracked.joints
    with torch.no_grad():
        x, _ = model.amc_to_base(truth.poses.to(model.dtype))
        oracle = model.skeleton(model.base_to_amc(x, truth.heading.to(model.dtype)))
        oracle = (oracle - oracle[:, :1]) @ likelihood.camera.R.to(oracle).transpose(-1, -2)
    dofs = list(model.layout.dofs)
    return {
        "mpjpe_mm": 1000 * float(mpjpe(pred[:, idx], gt[:, idx]).mean()),
        "pa_mpjpe_mm": 1000 * float(pa_mpjpe(pred[:, idx], gt[:, idx]).mean()),
        "oracle_mpjpe_mm": 1000 * float(mpjpe(oracle[:, idx], gt[:, idx]).mean()),
        "joint_angle_error_deg": float(joint_angle_error(tracked.poses, truth.poses.to(tracked.poses), dofs).mean()),
        "heading_error_deg": math.degrees(float(heading_error(tracked.heading, truth.heading.to(tracked.heading)).mean())),
        "mirror_rate": mirror_rate(tracked.heading, truth.heading.to(tracked.heading)),
        "one_reading_mpjpe_mm": 1000 * one_reading_mpjpe(pred[:, idx], gt[:, idx], left_right_swap(EVAL_JOINTS)),
        "best_reading_mpjpe_mm": 1000 * float(depth_ambiguous_mpjpe(pred[:, idx], gt[:, idx],
                                                                   left_right_swap(EVAL_JOINTS)).mean()),
        "phase_against_share": _json_number(phase_against_share(pred[:, idx], gt[:, idx], EVAL_JOINTS)),
    }


@dataclass(frozen=True)
class RunInput:
    """One input of a run, read (:func:`read_input`): its masks and everything its outputs need.

    Shapes:
        masks: (T, H, W) silhouettes (non-zero = person); backgrounds: (T, H, W[, 3]) or None.
    """

    masks: object
    fps: float
    label: str
    camera: object
    out: Path
    backgrounds: object = None  # the frames the overlay is drawn on: the video's, else the masks
    truth: object = None
    input_s: float = 0.0


def _frames(spec: str | None, n: int) -> range:
    if not spec:
        return range(n)
    try:
        a, b = (spec.split(":") + [""])[:2]
        rng = range(n)[slice(int(a) if a else None, int(b) if b else None)]
    except ValueError:
        raise ConfigError(f"--frames must look like START:STOP, got {spec!r}") from None
    if len(rng) == 0:
        raise ConfigError(f"--frames {spec} selects no frame of the {n} available")
    return rng


def check_device(name: str) -> None:
    """Refuse a ``--device`` this machine does not have.

    Raises:
        ConfigError: an unknown device, or one not available here.
    """
    try:
        torch.empty(0, device=torch.device(name))
    except (RuntimeError, ValueError, AssertionError) as e:  # torch asserts on a CUDA-less build
        raise ConfigError(f"--device {name!r} is not available here ({e})") from None


def input_labels(paths: Sequence[Path]) -> list[str]:
    """A name for each input path, unique among them: its name, with as many parent folders
    joined before it (``a_b_name``) as needed to tell two inputs of one name apart.

    Raises:
        ConfigError: the same input twice.
    """
    resolved = [Path(p).resolve() for p in paths]
    dup = {str(p) for p in resolved if resolved.count(p) > 1}
    if dup:
        raise ConfigError(f"the same input is given twice: {sorted(dup)[0]}")
    stem = lambda p: p.stem if p.is_file() or p.suffix.lower() in VIDEO_SUFFIXES else p.name  # noqa: E731
    depth = [0] * len(resolved)
    while True:
        labels = ["_".join([q.name for q in reversed(p.parents[:d])] + [stem(p)]) if d else stem(p)
                  for p, d in zip(resolved, depth)]
        clash = {lab for lab in labels if labels.count(lab) > 1}
        if not clash:
            return labels
        grown = False
        for i, lab in enumerate(labels):
            if lab in clash and depth[i] < len(resolved[i].parents) - 1:
                depth[i] += 1
                grown = True
        if not grown:  # the folders' names ran out (/a_b/c and /a/b/c): number what still clashes
            seen: dict = {}
            for i, lab in enumerate(labels):
                if lab in clash:
                    seen[lab] = seen.get(lab, 0) + 1
                    labels[i] = f"{lab}-{seen[lab]}"
            return labels


def _named_path(q: Path) -> tuple[str | None, Path]:
    """``--model``'s ``NAME=PATH`` as ``(NAME, PATH)``, or ``(None, q)`` for a plain path: one with no
    ``=``, a file that exists as written, or one whose part before the first ``=`` is not an activity
    name (a letter, then letters, digits, ``_`` or ``-``)."""
    from motionbase.config import ACTIVITY_NAME

    text = str(q)
    name, _, rest = text.partition("=")
    if not rest or q.exists() or not ACTIVITY_NAME.match(name):
        return None, q
    return name, Path(rest)


def load_model_or_bank(path, device: str = "cpu", dtype: str = "float32"):
    """The model or bank of one path, or a bank of several (each ``PATH`` or ``NAME=PATH``, named
    by ``NAME``, else by its config's name, else by its folder's), on ``device`` in ``dtype``.

    Raises:
        ConfigError: no path, two models of one name, a name given to a bank file.
        CheckpointError: a file that is not a readable checkpoint.
    """
    from motionbase.model import load_model

    dt = getattr(torch, dtype)
    named = [_named_path(Path(q)) for q in ([path] if isinstance(path, (str, Path)) else list(path or []))]
    if not named:
        raise ConfigError("no model given")
    if len(named) > 1 or (named and named[0][0] is not None):
        from motionbase.bank import MotionBank, as_bank
        from motionbase.config import ACTIVITY_NAME
        from motionbase.model import MotionModel

        models: dict = {}
        for given, q in named:
            loaded = load_model(q, device=device, dtype=dt)
            if isinstance(loaded, MotionModel):  # NAME=, else its config's name, else its folder's (runs/<name>/)
                label = str((loaded.config or {}).get("name") or "")
                folder = q.resolve().parent.name
                loaded = as_bank(loaded, given if given is not None else label if ACTIVITY_NAME.match(label)
                                 else folder if ACTIVITY_NAME.match(folder) else None)
            elif given is not None:
                raise ConfigError(f"--model {given}={q}: a name is for one model, and {q} is a bank of "
                                  f"{list(loaded.names)} (give it without the name)")
            for name, m in loaded:
                if name in models:
                    raise ConfigError(f"two models named {name!r} (--model {q}); a bank needs one model per "
                                      "activity: name them with --model NAME=PATH")
                models[name] = m
        return MotionBank(models)
    return load_model(named[0][1], device=device, dtype=dt)


def read_input(options: RunOptions, kind: str, source, model, out: Path | None = None) -> RunInput:
    """Read one input as ``options`` say: a rendered CMU trial (``kind="trial"``, ``source`` its name,
    rendered with ground truth for ``model``), a folder of masks (``"masks"``) or a video
    (``"video"``, silhouettes by background subtraction). ``out`` is its output folder (default
    ``runs/track/<input name>``).

    Raises:
        ConfigError: an unknown kind, a frame range that selects nothing.
        InputError: a missing or unreadable input, a video with no usable frame rate.
        DataNotFoundError: a trial not found.
    """
    if kind not in INPUT_KINDS:
        raise ConfigError(f"input kind must be one of {list(INPUT_KINDS)}, got {kind!r}")
    from motionbase.render.camera import ImageCamera

    clock = time.perf_counter()
    truth = backgrounds = None
    if kind == "trial":
        from motionbase.training import load_trial
        from motionbase.body.skeleton import Skeleton
        from motionbase.vision.synthetic import DEFAULT_FOCAL, render_sequence

        fps = options.fps or model.fps
        tr = load_trial(source, options.data_root, fps)
        rng = _frames(options.frames, tr.motion.n_frames)
        truth = render_sequence(Skeleton(tr.asf), tr.motion.poses[rng.start : rng.stop], math.radians(options.heading_deg),
                                fps, focal=DEFAULT_FOCAL if options.walk_through else None,
                                root_motion=options.walk_through, shaded=options.shaded)
        masks, label, camera = truth.masks, f"{source}_h{options.heading_deg:g}", truth.camera
        backgrounds = truth.frames
    elif kind == "masks":
        from motionbase.vision.masks import load_mask_folder

        masks = load_mask_folder(source)
        rng = _frames(options.frames, masks.shape[0])
        masks, fps = masks[rng.start : rng.stop], options.fps or DEFAULT_MASK_FPS
        camera = ImageCamera.for_input(tuple(masks.shape[-2:]), options.focal, options.fov)
        label = Path(source).name
    else:
        from motionbase.vision.video import masks_from_frames, read_video

        if not Path(source).is_file():
            raise InputError(f"video not found: {source}")
        video = read_video(source)  # decoded once, in a child process
        if options.fps is None and not (isinstance(video.fps, (int, float)) and math.isfinite(video.fps) and video.fps > 0):
            raise InputError(f"{source}: the video gives no usable frame rate ({video.fps!r}); pass --fps")
        masks = masks_from_frames(video.frames, method=options.background)
        rng = _frames(options.frames, masks.shape[0])
        fps = options.fps or float(video.fps)
        masks, label = masks[rng.start : rng.stop], Path(source).stem
        backgrounds = video.frames[rng.start : rng.stop]
        camera = ImageCamera.for_input(tuple(masks.shape[-2:]), options.focal, options.fov)
    out = Path(out) if out is not None else Path("runs/track") / label
    return RunInput(masks=masks, fps=fps, label=label, camera=camera, out=out, backgrounds=backgrounds, truth=truth,
                  input_s=time.perf_counter() - clock)


def track_inputs(options: RunOptions, model, inputs: Sequence[RunInput], timings: dict | None = None,
                 bank=None) -> None:
    """Track every input and write its outputs: the inputs that share a model and a frame rate in
    one batch of the filter (:meth:`~motionbase.track.tracker.Tracker.track_batch`), each exactly
    as it would be tracked alone. With a ``bank`` of activities (a
    :class:`~motionbase.bank.MotionBank`; ``model`` then its first), each input is first read by the
    whole bank and tracked with the activity it shows. ``timings`` (seconds of the stages before,
    ``start_s``, ``model_s``) go into each ``summary.json``.

    Raises:
        ConfigError: a resume refused (another model, a bank's folder without the bank).
        InputError: a resumed folder that holds more frames than its input.
    """
    from motionbase.bank import MotionBank
    from motionbase.track.bank_tracker import UNKNOWN
    from motionbase.track.particle_filter import FilterSettings
    from motionbase.track.stream import check_resume
    from motionbase.track.tracker import Tracker, TrackerSettings

    if isinstance(model, MotionBank):  # a bank of one tracks as its model, and names its activity
        bank, model = model, model.models[0]
    timings = dict(timings or {})
    progress = options.progress

    settings = TrackerSettings(filter=FilterSettings(n_particles=options.particles),
                               **({} if options.feet else {"feet_weight": 0.0}))
    chosen, activities = [], []
    for inp in inputs:
        activity, m = None, model
        if bank is None:
            _check_no_activity(options, inp)
        else:
            activity = _activity(options, bank, settings, inp, progress)
            m = bank[activity["main"]]
            which = f"{inp.label}: " if len(inputs) > 1 else ""
            how = f", read back from {ACTIVITY_FILE}" if activity["read_back"] else ""
            speed = f"; moving at {activity['speed_mps']:.2f} m/s" if activity["speed_mps"] is not None else ""
            if activity["recognised"] and activity["verdict"] == UNKNOWN:
                lead = "an unmeasured share" if activity["lead"] is None else f"{activity['lead']:.3f}"
                print(f"track.py: {which}activity unknown: none of the bank's fits (the closest, "
                      f"{activity['main']}, leads {activity['runner_up']} by {lead} of its evidence, "
                      f"below its usual {activity['level']:.3f}); tracking with {activity['main']}'s model"
                      f"{speed}{how}", file=sys.stderr)
            elif activity["recognised"]:
                segs = activity["segments"]
                runs = (": " + ", ".join(f"{sg['activity']} {sg['start']}–{sg['end']}" for sg in segs)
                        if 1 < len(segs) <= MAX_SEGMENTS_SAID else "")
                print(f"track.py: {which}activity {activity['main']} (mean probability "
                      f"{activity['mean_prob'][activity['main']]:.2f}; {len(segs)} segment(s){runs}"
                      f"{speed}{how})", file=sys.stderr)
            else:
                print(f"track.py: {which}no activity: no frame showed the person to the bank's models; tracking "
                      f"with {activity['main']}'s{how}", file=sys.stderr)
        if options.resume:  # every input's frames checked against its model before any is tracked
            check_resume(inp.out, m)
        chosen.append(m)
        activities.append(activity)
    # inputs tracked together: one model, one input rate
    groups: dict = {}
    for i, (inp, m) in enumerate(zip(inputs, chosen)):
        groups.setdefault((id(m), inp.fps), []).append(i)
    for members in groups.values():
        m, fps = chosen[members[0]], inputs[members[0]].fps
        dynamics_fps = fps
        # a bank's own pass (a fresh one, of several activities) notes each activity it cannot retime
        said = all(a is not None and not a["read_back"] and len(a["activity_names"]) > 1
                   for a in (activities[i] for i in members))
        if abs(fps - m.fps) > 1e-9 * m.fps and not m.can_retime:  # the model that tracks, chosen
            if not said:  # (the bank's pass said it of this activity)
                print(f"track.py: note: input at {fps:g} fps, but this model keeps no training motion at one "
                      f"recording rate to refit its dynamics for that rate (retrain it with train.py from trials of "
                      f"one rate); tracking with its {m.fps:g} fps dynamics", file=sys.stderr)
            dynamics_fps = m.fps
        tracker = Tracker(m, settings, fps=fps, dynamics_fps=dynamics_fps)
        _track_group(options, tracker, [inputs[i] for i in members], [activities[i] for i in members], timings, progress)


#: A bank's reading of the input's activity, written before the tracking starts: ``--resume`` reads it back.
ACTIVITY_FILE = "activity.json"


def _activity(options: RunOptions, bank, settings, inp: "RunInput", progress: bool) -> dict:
    """Which activity the input shows, per frame and over the input: every model of the bank tracks
    it (its share of the particles) and the activity chain weighs them; the most probable one is then
    tracked in full. Written to ``ACTIVITY_FILE`` in the input's output folder at once, so that a
    resumed run (``--resume``) tracks on with the same model instead of recognising the input again.

    Raises:
        ConfigError: a resumed folder whose activity came from another bank.
        InputError: a resumed folder's activity of another input's length, or a broken file.
    """
    from motionbase.track.stream import STREAM_FILE

    path = inp.out / ACTIVITY_FILE
    fingerprint = _input_fingerprint(inp.masks)
    if options.resume and path.is_file():  # (the chain's options then do nothing: the reading is the record's)
        return _read_activity(path, bank.names, len(inp.masks), fingerprint)
    stream = inp.out / STREAM_FILE
    # (a bank of one measures nothing: a run of its model alone, from before a bank of one wrote its
    # record, resumes with it)
    if options.resume and len(bank) > 1 and stream.is_file() and stream.stat().st_size > 0:
        raise ConfigError(f"{inp.out} holds tracked frames but no {ACTIVITY_FILE}: they were not tracked with a bank of "
                          "activities; resume with their model, or give another --out")
    from motionbase.track.bank_tracker import BankTracker, activity_segments

    clock = time.perf_counter()
    T = len(inp.masks)
    if len(bank) == 1:
        # a bank of one: its activity throughout, not measured (the model tracks once, in full, as itself)
        name = bank.names[0]
        record = {"frames": T, "input_sha256": fingerprint, "names": [name], "main": name, "recognised": True,
                  "activity": [name] * T, "activity_prob": [[1.0]] * T, "activity_prob_online": [[1.0]] * T,
                  "segments": activity_segments([0] * T, bank.names, inp.fps), "mean_prob": {name: 1.0},
                  "mean_cost": {name: None}, "particles_each": settings.filter.n_particles, "seconds": 0.0,
                  "speed_evidence": False, "speed_mps": None, "speed_frames": 0, "proposals": None,
                  "switch_rate": None, "interact": False, "still_camera": False}
        seconds = time.perf_counter() - clock
    else:
        bt = BankTracker(bank, settings, _bank_settings(options), fps=inp.fps)
        for k in bt.unretimed:
            m = bank.models[k]
            print(f"track.py: note: input at {inp.fps:g} fps, but activity {bank.names[k]!r} keeps no training motion "
                  f"to refit its dynamics for that rate (retrain it with train.py from trials of one rate); it is "
                  f"weighed, and tracks if chosen, with its {m.fps:g} fps dynamics", file=sys.stderr)
        bres = bt.track(inp.masks, torch.Generator().manual_seed(options.seed), progress=progress, camera=inp.camera)
        seconds = time.perf_counter() - clock
        ok = bres.recognised  # a frame showed the person to every activity
        record = {"frames": T, "input_sha256": fingerprint, "names": list(bres.names), "main": bres.main_name,
                  "recognised": ok, "activity": bres.activity_names() if ok else [""] * T,
                  "activity_prob": bres.prob.tolist(), "activity_prob_online": bres.filtered.tolist(),
                  "segments": bres.segments() if ok else [],
                  "mean_prob": {n: round(float(v), 4) for n, v in zip(bres.names, bres.prob.mean(dim=0))},
                  "mean_cost": {n: (round(v, 4) if math.isfinite(v) else None) for n, v in bres.mean_costs().items()},
                  "particles_each": bt.trackers[0].filter.settings.n_particles,
                  "seconds": round(seconds, 3),
                  "speed_evidence": bres.speed is not None,
                  "still_camera": bres.speed is not None and bt.bank_settings.still_camera,  # (as weighed)
                  "speed_mps": round(bres.median_speed, 3) if bres.median_speed is not None else None,
                  "speed_frames": bres.speed_frames,
                  # the shared proposals: [frame, activity] of each proposal frame's turn (None: each activity
                  # its own; a record from before this key reads back None too)
                  "proposals": [[f, bres.names[k]] for f, k in bres.proposers] if bt.shares_proposals else None,
                  "switch_rate": bt.bank_settings.switch_rate, "interact": bt.bank_settings.interact,
                  "moved": bres.moved,
                  # none of these: the main activity's relative lead over the runner-up against its usual
                  # level (None without levels); "verdict" is the main activity or "unknown"
                  "verdict": bres.verdict if ok else None, "lead": _json_number(round(bres.lead, 4)) if ok else None,
                  "runner_up": bres.runner_up, "level": bres.level}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record), encoding="utf-8")
    tmp.replace(path)
    return _activity_of_record(record, seconds, read_back=False)


def _bank_settings(options: RunOptions):
    """The activity chain's settings of the options (``speed``, ``still_camera``, ``switch_rate``, ``interact``)."""
    from motionbase.track.bank_tracker import BankSettings

    return BankSettings(speed_evidence=options.speed, still_camera=options.still_camera,
                        switch_rate=options.switch_rate, interact=options.interact)


def _activity_of_record(rec: dict, seconds: float, read_back: bool) -> dict:
    """What the rest of a run reads of an activity record (:func:`_activity`'s, or one read back)."""
    return {"activity": np.array([str(a) for a in rec["activity"]]),
            "activity_prob": np.asarray(rec["activity_prob"], dtype=np.float64),
            "activity_names": np.array([str(n) for n in rec["names"]]), "main": str(rec["main"]),
            "segments": rec["segments"], "mean_prob": rec["mean_prob"], "mean_cost": rec["mean_cost"],
            "particles_each": rec["particles_each"], "seconds": seconds, "read_back": read_back,
            # records from before the speed of travel was weighed lack these three
            "speed_evidence": rec.get("speed_evidence", False), "speed_mps": rec.get("speed_mps"),
            "speed_frames": rec.get("speed_frames", 0), "proposals": rec.get("proposals"),
            "still_camera": rec.get("still_camera", False),  # (records from before it: the default)
            # records from before these: every one had evidence, kept no online probabilities, and
            # tracked side by side (the chain's switch rate not kept)
            "recognised": rec.get("recognised", True), "switch_rate": rec.get("switch_rate"),
            "interact": rec.get("interact", False), "moved": rec.get("moved", 0),
            # records from before the usual levels: no verdict but the main activity
            "verdict": rec.get("verdict", rec["main"] if rec.get("recognised", True) else None),
            "lead": rec.get("lead"), "runner_up": rec.get("runner_up"), "level": rec.get("level"),
            "activity_prob_online": (None if rec.get("activity_prob_online") is None
                                     else np.asarray(rec["activity_prob_online"], dtype=np.float64))}


def _check_no_activity(options: RunOptions, inp: "RunInput") -> None:
    """A run with one model: it cannot resume a bank's run (but can a bank of one's, which tracked as
    its model; :func:`~motionbase.track.stream.check_resume` then checks the model), and a fresh run
    drops a stale ``ACTIVITY_FILE``."""
    path = inp.out / ACTIVITY_FILE
    if not path.is_file():
        return
    if options.resume:
        names = _record_names(path)
        if names is not None and len(names) == 1:
            return
        raise ConfigError(f"{inp.out} was tracked with a bank of activities ({ACTIVITY_FILE}): resume with that bank, "
                          "or give another --out")
    path.unlink()  # a new run in this folder: its frames will not be the bank's


def _record_names(path: Path) -> list | None:
    """The activities an ``ACTIVITY_FILE`` names (``None``: not a record that can be read)."""
    try:
        names = json.loads(path.read_text(encoding="utf-8")).get("names")
    except (OSError, ValueError, AttributeError):
        return None
    return names if isinstance(names, list) else None


def _input_fingerprint(masks) -> str:
    """SHA-256 of the masks' shape and pixels (non-zero = person): whether a resumed input is the same."""
    import hashlib

    m = np.asarray(masks.numpy() if isinstance(masks, torch.Tensor) else masks) != 0
    h = hashlib.sha256(str(m.shape).encode())
    h.update(np.packbits(m).tobytes())
    return h.hexdigest()


def _read_activity(path: Path, names: Sequence[str], frames: int, fingerprint: str) -> dict:
    """The activity record a run wrote (:func:`_activity`), checked against this bank and input."""
    from motionbase.track.bank_tracker import UNKNOWN

    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
        a = _activity_of_record(rec, 0.0, read_back=True)
        rec_frames, stamp = rec["frames"], str(rec["input_sha256"])
        if not (isinstance(a["segments"], list) and all(isinstance(sg, dict) for sg in a["segments"])
                and isinstance(a["mean_prob"], dict) and a["main"] in a["mean_prob"] and isinstance(a["mean_cost"], dict)):
            raise ValueError("its segments or mean probabilities are not those of a record")
        v = a["speed_mps"]
        if not (isinstance(a["speed_evidence"], bool) and (v is None or (isinstance(v, (int, float))
                and not isinstance(v, bool) and math.isfinite(v) and v >= 0))
                and isinstance(a["speed_frames"], int) and not isinstance(a["speed_frames"], bool)
                and 0 <= a["speed_frames"] <= len(a["activity"]) and isinstance(a["still_camera"], bool)):
            raise ValueError("its speed of travel is not that of a record")
        online, T, K = a["activity_prob_online"], len(a["activity"]), len(a["activity_names"])
        rate, moved = a["switch_rate"], a["moved"]
        if not ((rate is None or (isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate)
                                  and rate >= 0)) and isinstance(a["interact"], bool)
                and isinstance(moved, int) and not isinstance(moved, bool) and moved >= 0):
            raise ValueError("its switch rate, interaction or moved particles are not those of a record")
        if not (isinstance(a["recognised"], bool) and (online is None or online.shape == (T, K))
                and (a["recognised"] or (not a["segments"] and all(n == "" for n in a["activity"])))):
            raise ValueError("its online probabilities or its recognition are not those of a record")
        turns = a["proposals"]
        if not (turns is None or (isinstance(turns, list) and all(
                isinstance(p, list) and len(p) == 2 and isinstance(p[0], int) and not isinstance(p[0], bool)
                and 0 <= p[0] < len(a["activity"]) and p[1] in a["mean_prob"] for p in turns))):
            raise ValueError("its proposals are not [frame, activity] pairs of its frames and activities")
        lead, level, verdict = a["lead"], a["level"], a["verdict"]
        if not (all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v))
                    for v in (lead, level))
                and (verdict is None or verdict == UNKNOWN or verdict == a["main"])
                and (a["runner_up"] is None or a["runner_up"] in a["mean_prob"])):
            raise ValueError("its verdict, lead, runner-up or level are not those of a record")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: not an activity record this program wrote ({type(e).__name__}: {e}); "
                         "track again without --resume") from None
    rec_names = a["activity_names"].tolist()
    if rec_names != list(names):
        raise ConfigError(f"{path}: the activity was read by a bank of {rec_names}, not of {list(names)}: resume "
                          "with that bank, or give another --out")
    if rec_frames != frames or len(a["activity"]) != frames or stamp != fingerprint:
        raise InputError(f"{path}: the activity of another input ({rec_frames} frames; this one has {frames}"
                         f"{'' if rec_frames != frames else ', other masks'}): not the same input?")
    known = set(names)
    if not (all(n in known or (n == "" and not a["recognised"]) for n in a["activity"].tolist())
            and all(sg.get("activity") in known for sg in a["segments"])):
        raise InputError(f"{path}: not an activity record this program wrote (its frames or segments name "
                         "activities the bank does not hold); track again without --resume")
    prob = a["activity_prob"]
    if prob.shape != (frames, len(names)) or a["main"] not in names:
        raise InputError(f"{path}: not an activity record this program wrote (probabilities of shape "
                         f"{prob.shape}, main activity {a['main']!r}); track again without --resume")
    return a


def _track_group(options: RunOptions, tracker, inputs: Sequence[RunInput], activities: Sequence[dict | None], common: dict,
                 progress: bool) -> None:
    """One batch of the filter over inputs that share a tracker, then each input's passes and outputs."""
    from motionbase.track.stream import TrackStream

    model = tracker.model
    streams, dones, timings = [], [], []
    for inp, activity in zip(inputs, activities):
        t = {**common, "input_s": inp.input_s}
        if activity is not None:
            t["activity_s"] = activity["seconds"]
        stream = TrackStream(inp.out, model, resume=options.resume)
        if activity is not None:
            frames = {"activity": activity["activity"], "activity_prob": activity["activity_prob"]}
            if activity["activity_prob_online"] is not None:
                frames["activity_prob_online"] = activity["activity_prob_online"]
            stream.add_arrays(frames=frames, fixed={"activity_names": activity["activity_names"]})
        done = stream.n_frames
        if done > len(inp.masks):
            raise InputError(f"{inp.out} holds {done} tracked frames but the input has only {len(inp.masks)}: "
                             "not the same input?")
        if done:
            print(f"track.py: resuming after {done} finished frames in {inp.out}/", file=sys.stderr)
        streams.append(stream)
        dones.append(done)
        timings.append(t)
    todo = [i for i, inp in enumerate(inputs) if dones[i] < len(inp.masks)]
    results: list = [None] * len(inputs)
    # a file is known in full: after the filter the refinement runs over it (and the smoother with
    # --smooth; docs/benchmarks/accuracy.md, "Offline passes"), unless --online; a resumed run stays online
    offline = [not options.online and not done for done in dones]
    if todo:
        # one throw-away frame first: the compiled likelihood kernels are built (and cached on disk) on
        # their first call, which would otherwise count against the frame rate reported below
        clock = time.perf_counter()
        first = inputs[todo[0]]
        tracker.track(first.masks[dones[todo[0]] : dones[todo[0]] + 1], torch.Generator().manual_seed(0),
                      camera=first.camera)
        if options.refine and any(offline[i] for i in todo):  # and the refinement's render kernels
            from motionbase.render import _silhouette_cpu

            _silhouette_cpu.warm_up()
        images = {i: _frames_of(options, inputs[i], dones[i]) for i in todo}
        if any(images[i] is not None for i in todo):  # the frames' edge kernel
            from motionbase.vision import _edges_cpu

            _edges_cpu.warm_up(model.dtype)
        warmup = time.perf_counter() - clock
        for i in todo:
            timings[i]["warmup_s"] = warmup

        def on_frame(k, t, d):
            i = todo[k]
            streams[i].write(d)
            if "first_frame_s" not in timings[i]:  # process start → first tracked frame written
                timings[i]["first_frame_s"] = options.elapsed()

        out = tracker.track_batch([inputs[i].masks[dones[i] :] for i in todo],
                                  [torch.Generator().manual_seed(options.seed + dones[i]) for i in todo],
                                  [inputs[i].camera for i in todo], progress=progress, on_frame=on_frame,
                                  keep_clouds=options.smooth and any(offline[i] for i in todo), keep_observations=True,
                                  frames=[images[i] for i in todo],
                                  # (where the depth order's branch re-tracks may start from the track's frames)
                                  keep_checkpoints=any(offline[i] and images[i] is not None for i in todo))
        for i, res in zip(todo, out):
            if not (offline[i] and images[i] is not None):
                res = replace(res, checkpoints=None)  # (only the depth order's branch re-tracks read them)
            results[i] = res if (options.smooth and offline[i]) else replace(res, clouds=None)
            timings[i]["loop_s"] = res.seconds
            if len(todo) > 1:
                timings[i]["batch"] = len(todo)
    for i, inp in enumerate(inputs):
        result, done, passes = results[i], dones[i], {"passes": ["filter"], "smoother": None, "refine": None, "decode": None,
                                                       "depth_order": None, "legs_order": None}
        # nothing to pass over when no frame was ever tracked (every silhouette blank or clipped)
        tracked = result is not None and offline[i] and result.n_frames and bool(result.valid.any())
        if tracked:  # the clip's depth order by its travel and its frames' edges, first; then its legs' order
            result = _depth_order_pass(options, tracker, result, inp, done, streams[i], passes, timings[i], progress)
            result = _legs_order_pass(options, tracker, result, inp, done, streams[i], passes, timings[i], progress)
        if tracked and (options.smooth or options.refine):
            result = _offline_passes(options, tracker, result, inp, done, streams[i], passes, timings[i], progress)
        write_outputs(options, tracker, streams[i], result, inp, timings[i], passes, activities[i])


def _offline_passes(options: RunOptions, tracker, result, inp: RunInput, done: int, stream, passes: dict, timings: dict,
                    progress: bool):
    """The readings decided over the whole clip, the smoother (with ``--smooth``) and the refinement
    (unless ``--no-refine``) over a tracked input (after :func:`_depth_order_pass` where it has frames)."""
    spread, fit = None, None
    clock = time.perf_counter()
    decoded = tracker.decode_readings(result)
    if decoded is not result:
        timings["readings_s"] = time.perf_counter() - clock
        passes["passes"].append("readings")
        swapped = int(((decoded.base != result.base).any(-1)).sum())
        passes["decode"] = {"seconds": round(timings["readings_s"], 3), "frames_taking_the_other_reading": swapped}
        result = decoded
    if options.smooth and result.clouds is not None:
        clock = time.perf_counter()
        smoothed = tracker.smooth(result, torch.Generator().manual_seed(options.seed))
        timings["smooth_s"] = time.perf_counter() - clock
        spread = smoothed.spread
        passes["passes"].append("smoother")
        passes["smoother"] = {"seconds": round(timings["smooth_s"], 3),
                              "mean_spread_mm": float(np.nanmean(spread.numpy()))
                              if bool(torch.isfinite(spread).any()) else None}
        result = replace(smoothed, clouds=None)
    if options.refine:
        result, fit = tracker.refine(result, inp.masks[done:], inp.camera, progress=progress)
        timings["refine_s"] = fit.seconds
        passes["passes"].append("refine")
        # (no frame fitted: null, not NaN)
        passes["refine"] = {"steps": fit.steps, "seconds": round(fit.seconds, 3),
                            "loss_before": _json_number(fit.loss_before), "loss_after": _json_number(fit.loss_after),
                            "terms_before": fit.terms_before, "terms_after": fit.terms_after,
                            "iou_before": _json_number(fit.iou_before), "iou_after": _json_number(fit.iou_after),
                            "width": {name: round(float(v), 4)
                                      for name, v in zip(tracker.model.geometry.segment_names, fit.width)}}
    # each frame's record keeps where the fit put the body (poses.npz: image_scale, image_shift, …)
    stream.replace_estimates(done, result.base, result.heading, spread, fit, _readings_of(result))
    return result


def _readings_of(result) -> dict | None:
    """A result's other readings as :meth:`~motionbase.track.stream.TrackStream.replace_estimates`
    takes them (None where it has none)."""
    if result.alt_base is None:
        return None
    return {"alt_base": result.alt_base, "alt_heading": result.alt_heading, "reading_prob": result.reading_prob,
            "reading_evidence": result.reading_evidence}


def _frames_of(options: RunOptions, inp: RunInput, done: int):
    """The input's frames from ``done`` on, where their edges weigh the particles (``options.edges``;
    a video, a shaded trial), else None."""
    return inp.backgrounds[done:] if options.edges and inp.backgrounds is not None else None


def _track_again(options: RunOptions, tracker, inp: RunInput, done: int, progress: bool, resume=None, **track):
    """The input tracked again from ``done`` by a pass (the run's seed, camera and clouds; its
    observations kept), with ``track``'s own options (``Tracker.track``'s keywords), and its
    per-frame records: from a checkpoint ``resume``, the kept track's records up to it, then the
    new frames'."""
    records: list = [] if resume is None else [fr.record() for fr in resume.source.frames[: resume.frame]]
    again = tracker.track(inp.masks[done:], torch.Generator().manual_seed(options.seed + done), progress=progress,
                          on_frame=lambda t, rec: records.append(rec), camera=inp.camera, keep_clouds=options.smooth,
                          keep_observations=True, resume=resume, **track)
    return again, records


def _depth_order_pass(options: RunOptions, tracker, result, inp: RunInput, done: int, stream, passes: dict,
                      timings: dict, progress: bool):
    """The depth mirror decided by the clip's direction of travel and the frames' edges
    (:func:`~motionbase.track.depth_order.choose_depth_order`): where the track faces away from
    where the clip goes, or the mirrors of its estimates fit the edges better, the input is tracked
    again from the depth mirror of its first initialisation (the same seed), and the better of the
    two kept. Without frames and without a direction of travel the pass has nothing to weigh: the
    result is returned as it is and no pass is recorded."""
    from motionbase.track.depth_order import choose_depth_order, clip_travel, edge_distances

    frames = _frames_of(options, inp, done)
    if frames is None and clip_travel(tracker, result) is None:
        return replace(result, checkpoints=None)

    def track_again(mirrored: bool, turn_at: tuple = (), resume=None, stop=None):
        return _track_again(options, tracker, inp, done, progress, resume, start_mirrored=mirrored, frames=frames,
                            mirror_at=turn_at, keep_checkpoints=frames is not None, stop=stop)

    # (with the frames' edges, the runs of frames that changed branch are tracked again from their mirrors)
    choice = choose_depth_order(tracker, result, inp.masks[done:], frames, track_again, track_again)
    if choice.kept == "mirrored" or choice.turned_at:
        stream.replace_frames(done, choice.records)
    if choice.kept == "mirrored" or choice.segments or choice.turned_at:
        result = choice.result if options.smooth else replace(choice.result, clouds=None)
    result = replace(result, checkpoints=None)  # (the branch re-tracks' starts: not needed after the pass)
    if choice.segments:  # the runs of frames that took their depth mirrors
        stream.replace_estimates(done, result.base, result.heading, readings=_readings_of(result))
    timings["depth_order_s"] = choice.seconds
    passes["passes"].append("depth_order")
    distances = None  # each track's own estimates against the edges, over the frames where both give evidence
    if choice.mirrored is not None and choice.first is not None:
        again_px, first_px = edge_distances(choice.mirrored, choice.first)
        distances = {"first": _json_number(first_px), "mirrored": _json_number(again_px)}
    travel = None
    if choice.travel is not None:
        travel = {"heading_deg": round(math.degrees(float(choice.travel.heading)), 2),
                  "sigma_deg": round(math.degrees(float(choice.travel.sigma)), 2),
                  "speed_mps": round(float(choice.travel.speed), 3),
                  "first_facing_off_deg": _json_number(math.degrees(choice.facing_off_travel[0])),
                  "mirrored_facing_off_deg": _json_number(math.degrees(choice.facing_off_travel[1]))}
    first = choice.first
    passes["depth_order"] = {
        "seconds": round(choice.seconds, 3), "frames_with_evidence": first.n_frames if first is not None else 0,
        "mean_margin_px": _json_number(first.mean_margin) if first is not None else None,
        "tracked_again": choice.tracked_again,
        "mirrored_mean_margin_px": _json_number(choice.mirrored.mean_margin) if choice.mirrored is not None else None,
        "travel": travel, "decided_by": choice.decided_by,
        "edge_distance_px": distances,
        "costs": ({"first": _json_number(choice.costs[0]), "mirrored": _json_number(choice.costs[1])}
                  if choice.tracked_again else None),
        "mirror_distance_mm": ({"to_its_mirror": _json_number(1000 * choice.mirror_distances[0]),
                                "to_itself": _json_number(1000 * choice.mirror_distances[1])}
                               if math.isfinite(choice.mirror_distances[0]) else None),
        "kept": choice.kept, "mirrored_segments": [[done + a, done + b] for a, b in choice.segments],
        "frames_mirrored": choice.frames_mirrored,
        "branch_tracks": choice.branch_tracks, "turned_at": [done + a for a in choice.turned_at],
        "branch_runs": [[done + a, done + b] for a, b in choice.branch_runs],
        # the mirror-started track stopped after this many frames, back at the first's reading (its
        # costs, distances and edges over those frames); None: it ran to the end
        "stopped_after": choice.stopped_at}
    return result


def _legs_order_pass(options: RunOptions, tracker, result, inp: RunInput, done: int, stream, passes: dict,
                     timings: dict, progress: bool):
    """The legs' exchange seen from the front or behind, decided over the clip on masks
    (:func:`~motionbase.track.depth_order.choose_legs_order`): the input tracked again from its
    first initialisation with the legs exchanged (after the depth mirror where the depth order kept
    the mirror-started track, the same seed), and the track whose silhouette costs and feet's
    heights the filter's weighing favours kept. Where it does not apply (frames, seen from the
    side, weak perspective, ``--no-feet``) the result is returned as it is and no pass recorded."""
    from motionbase.track.depth_order import choose_legs_order

    frames = _frames_of(options, inp, done)
    order = passes.get("depth_order")
    mirrored = order is not None and order.get("kept") == "mirrored"

    def track_again(start_mirrored: bool, start_exchanged: bool):
        return _track_again(options, tracker, inp, done, progress, start_mirrored=start_mirrored,
                            start_exchanged=start_exchanged)

    choice = choose_legs_order(tracker, result, inp.masks[done:], frames, track_again, mirrored)
    if not choice.tracked_again:
        return result
    if choice.kept == "exchanged":
        stream.replace_frames(done, choice.records)
        result = choice.result if options.smooth else replace(choice.result, clouds=None)
    timings["legs_order_s"] = choice.seconds
    passes["passes"].append("legs_order")
    passes["legs_order"] = {"seconds": round(choice.seconds, 3), "kept": choice.kept,
                            "evidence": {"first": _json_number(choice.evidence[0]),
                                         "exchanged": _json_number(choice.evidence[1])}}
    return result


def write_outputs(options: RunOptions, tracker, stream, result, inp: RunInput, timings: dict, passes: dict,
                  activity: dict | None = None) -> None:
    """Every output file of a tracked input in ``inp.out``, and ``summary.json`` last
    (:func:`run_summary`).

    Args:
        options: the run's options.
        tracker: the :class:`~motionbase.track.tracker.Tracker` that tracked it.
        stream: its :class:`~motionbase.track.stream.TrackStream` (the frames tracked, resumed ones
            too).
        result: this run's :class:`~motionbase.track.tracker.TrackResult` (after the offline
            passes), or None when no frame was left to track.
        inp: the input.
        timings: seconds per stage so far; gains the outputs' stages.
        passes: the passes that ran and the smoother's, refinement's and readings' records.
        activity: what a bank of activities saw (None: one model).

    The IoU and the overlay place a refined body where the fit put it (the records' ``image``).
    """
    from motionbase.mocap.asf import save_asf
    from motionbase.mocap.bvh import save_bvh
    from motionbase.viz.overlay import Placement, model_overlap

    model, out, masks, fps, camera = tracker.model, inp.out, inp.masks, inp.fps, inp.camera
    clock = time.perf_counter()
    stream.finish()
    A = stream.arrays()
    save_asf(model.skeleton.asf, out / "skeleton.asf")
    save_bvh(out / "motion.bvh", model.skeleton.asf, torch.as_tensor(A["poses"]), fps)
    timings["files_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    base = torch.as_tensor(A["base"], dtype=model.dtype)
    heading = torch.as_tensor(A["heading"], dtype=model.dtype)
    # each frame's observation: the loop's for the frames this run tracked, measured again for those resumed
    first = base.shape[0] - (result.n_frames if result is not None else 0)
    observations = [tracker.observe(masks[t]) for t in range(first)] + tracker.observations_of(
        result, masks[first : base.shape[0]])
    # the body as the camera sees it (turned by the line of sight's azimuth), every frame aligned and
    # rendered once, in one batch: the IoU and the overlay's outline read the same render
    sights = torch.tensor([tracker.line_of_sight(o, camera) for o in observations], dtype=torch.float64)
    seen = heading + sights.to(heading.dtype)
    placement = None
    if "image_scale" in A:  # where the refinement put the body (this run's, or a resumed one's)
        placement = Placement(scale=torch.as_tensor(A["image_scale"]), shift=torch.as_tensor(A["image_shift"]),
                              width=torch.as_tensor(A["body_width"], dtype=torch.float64))
    aligned_all, sils, ious = model_overlap(tracker.likelihood, base, seen, masks[: base.shape[0]], A["valid"],
                                            tuple(masks.shape[-2:]), placement)
    timings["iou_s"] = time.perf_counter() - clock
    camera_height = stream.root_path()["camera_height"]
    video = None
    if options.overlay and base.shape[0]:
        clock = time.perf_counter()
        video = _overlay_video(out / "overlay.mp4", model, A, masks if inp.backgrounds is None else inp.backgrounds,
                               observations, aligned_all, sils, fps, inp.truth, camera_height).name
        timings["overlay_s"] = time.perf_counter() - clock
    viewer = None
    if options.viewer and base.shape[0]:
        from motionbase.view import write_run_viewer

        clock = time.perf_counter()
        viewer = write_run_viewer(out, out / "viewer.html", fps=fps, label=inp.label,
                                  truth=inp.truth.root_relative_camera if inp.truth is not None else None).name
        timings["viewer_s"] = time.perf_counter() - clock
    summary = run_summary(options, tracker, A, result, inp, ious, {"overlay": video, "viewer": viewer}, timings,
                          passes, activity, camera_height, sights)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))


def run_summary(options: RunOptions, tracker, A: dict, result, inp: RunInput, ious, files: dict, timings: dict,
                passes: dict, activity: dict | None, camera_height, sights: torch.Tensor | None = None) -> dict:
    """``summary.json`` of a tracked input (its fields: ``docs/outputs.md``); its ``wall_seconds``
    and end-to-end rate are taken when it is made, after every other output.

    Args:
        A: the stream's arrays (``poses.npz``'s); ious: each frame's silhouette IoU (NaN: none);
        files: the names of the ``overlay`` and ``viewer`` files written (None: not written);
        camera_height: of the root's path (metres); sights: (T,) every frame's line of sight
            (:meth:`~motionbase.track.tracker.Tracker.sights_of`; None: no ``legs_told`` claim);
            the rest as :func:`write_outputs`'.
    """
    from types import SimpleNamespace

    model, fps, truth = tracker.model, inp.fps, inp.truth
    base = torch.as_tensor(A["base"], dtype=model.dtype)
    heading = torch.as_tensor(A["heading"], dtype=model.dtype)
    iou = np.array(ious, dtype=float)
    n_reinit = int(A["reinit"].sum())
    resumed_after = int(base.shape[0] - (result.n_frames if result is not None else 0))
    # initialisations in frames of the whole input; a resumed run's restart is not a re-initialisation
    inits = [{**i, "frame": i["frame"] + resumed_after} for i in result.inits] if result is not None else []
    restarts = 1 + (1 if resumed_after and result is not None and result.n_frames else 0) if n_reinit else 0
    summary = {
        "input": inp.label,
        "frames": int(base.shape[0]),
        "input_fps": fps,
        "model_fps": model.fps,
        "dynamics_fps": tracker.dynamics_fps,
        "camera": inp.camera.to_dict(),
        "tracked_frames": result.n_frames if result is not None else 0,  # by this run (after those resumed)
        "fps_achieved": result.fps if result is not None else None,
        "wall_seconds": None,  # set last, once everything else is written
        "fps_end_to_end": None,
        "seconds": result.seconds if result is not None else 0.0,
        "particles": options.particles,
        "seed": options.seed,
        "feet_weight": tracker.settings.feet_weight,
        "mean_cost": float(np.nanmean(A["cost"])) if bool(A["valid"].any()) else None,
        "mean_iou": float(np.nanmean(iou)) if np.isfinite(iou).any() else None,
        "reinits": max(0, n_reinit - restarts),
        "initialisations": inits,
        "blank_frames": int((~A["valid"] & ~A["clipped"]).sum()),
        "clipped_frames": int(A["clipped"].sum()),
        "lost_frames": int(A["lost"].sum()),
        "temperature": result.temperature if result is not None else None,
        "overlay": files.get("overlay"),
        "bvh": "motion.bvh",
        "viewer": files.get("viewer"),
        "resumed_after": resumed_after,
        "path": _path_summary(A, fps, camera_height),
        "travel_frames": int(np.isfinite(A["travel"]).sum()),
        "readings": _readings_summary(A, perspective=inp.camera.perspective and tracker.settings.perspective,
                                      edges=bool(passes.get("depth_order") and passes["depth_order"]["frames_with_evidence"])),
        # seen from the front on masks: which leg is forward is not told apart (False; None: no claim)
        "legs_told": _legs_told(tracker, A, sights, _frames_of(options, inp, 0) is not None),
        **passes,
    }
    if activity is not None:
        # a bank of activities: the one most probable over the input (whose model made the estimates
        # above), the runs of one activity, and each activity's mean probability and cost
        summary.update(activity=activity["main"] if activity["recognised"] else None,
                       activities=[str(n) for n in activity["activity_names"]],
                       segments=activity["segments"], activity_mean_prob=activity["mean_prob"],
                       activity_mean_cost=activity["mean_cost"], activity_particles_each=activity["particles_each"],
                       activity_read_back=activity["read_back"], activity_speed_evidence=activity["speed_evidence"],
                       activity_speed_mps=activity["speed_mps"], activity_speed_frames=activity["speed_frames"],
                       activity_still_camera=activity["still_camera"],
                       activity_proposals=activity["proposals"], activity_switch_rate=activity["switch_rate"],
                       activity_interact=activity["interact"], activity_moved=activity["moved"],
                       activity_verdict=activity["verdict"], activity_lead=activity["lead"],
                       activity_runner_up=activity["runner_up"], activity_level=activity["level"])
    if truth is not None:
        tracked = SimpleNamespace(joints=torch.as_tensor(A["joints"], dtype=model.dtype),
                                  poses=torch.as_tensor(A["poses"], dtype=model.dtype), heading=heading)
        summary["metrics"] = _truth_metrics(model, tracked, truth, tracker.likelihood)
        from motionbase.eval.metrics import path_errors

        summary["metrics"].update(path_errors(torch.as_tensor(A["root"]), torch.as_tensor(A["root_measured"]),
                                              truth.joints_camera[:, 0], truth.fps))
        summary["heading_deg"] = options.heading_deg
    n_new = result.n_frames if result is not None else 0
    summary["timings"] = {k: round(v, 4) if isinstance(v, float) else v for k, v in timings.items()}
    summary["wall_seconds"] = options.elapsed()  # process start (or the run's start) → outputs written
    summary["fps_end_to_end"] = n_new / summary["wall_seconds"] if summary["wall_seconds"] > 0 else None
    return summary


def _overlay_video(path: Path, model, A: dict, backgrounds, observations, aligned_all, sils, fps: float, truth,
                   camera_height) -> Path:
    """``overlay.mp4``: the input cropped around the person with the model over it, beside the 3D panel."""
    from motionbase.viz.overlay import overlay_frame, shift_aligned, write_video
    from motionbase.viz.scene import (
        READABLE_HEIGHT, annotate, crop_window, panel_bounds, scene_panel, side_by_side)

    T = len(observations)
    H, W = observations[0].image_size
    (ch, cw), corners = crop_window([o.bbox for o in observations], (H, W))
    scale = max(1, math.ceil(READABLE_HEIGHT / ch))
    root = A["root"]
    joints = A["joints"] + root[:, None, :]  # camera frame, absolute
    # the truth drawn where the estimate is (its pose beside the estimate's, not where the renderer put
    # a body whose depth a weak-perspective image does not fix), its path from the estimate's first root
    true_joints = true_path = None
    if truth is not None:
        true_joints = truth.root_relative_camera[:T].numpy() + root[:, None, :]
        true_root = truth.joints_camera[:T, 0].numpy()
        first = np.flatnonzero(np.isfinite(root).all(-1))
        true_path = true_root - true_root[first[0]] + root[first[0]] if first.size else None
    pts = [joints] + ([true_joints] if true_joints is not None else [])
    bounds = panel_bounds(np.concatenate([p.reshape(-1, 3) for p in pts]), camera_height)
    size = (ch * scale, max(240, (ch * scale) // 2))
    parents = model.skeleton.parents
    frames = []
    for t in range(T):
        x0, y0 = corners[t]
        crop = np.asarray(backgrounds[t].cpu() if isinstance(backgrounds[t], torch.Tensor) else backgrounds[t])
        crop = crop[y0 : y0 + ch, x0 : x0 + cw]
        al = shift_aligned(aligned_all[t], -x0, -y0) if aligned_all[t] is not None else None
        left = overlay_frame(crop, al, parents, scale, silhouette=sils[t, y0 : y0 + ch, x0 : x0 + cw] if al is not None else None)
        cost = A["cost"][t]
        flags = [(name, colour) for name, on, colour in (("LOST", A["lost"][t], (0, 0, 200)),
                                                        ("RE-INIT", A["reinit"][t], (0, 140, 230)),
                                                        ("CLIPPED", A["clipped"][t], (150, 0, 150))) if on]
        lines = [f"frame {t}", f"cost {cost:.2f}" if np.isfinite(cost) else "no silhouette"]
        if "activity" in A and A["activity"][t]:  # tracked with a bank: the activity seen on this frame, its probability
            k = list(A["activity_names"]).index(A["activity"][t])
            lines.append(f"{A['activity'][t]} {A['activity_prob'][t, k]:.2f}")
        annotate(left, lines, flags)
        panel = scene_panel(joints[t], parents, root[: t + 1], float(A["heading"][t]), bounds, size,
                            camera_height, true_joints[t] if true_joints is not None else None,
                            true_path[: t + 1] if true_path is not None else None)
        frames.append(side_by_side(left, panel))
    return write_video(frames, path, fps)


#: A clip's reading is called ambiguous when at least this share of its weighed frames was not told
#: apart from the other reading by the silhouette.
AMBIGUOUS_SHARE = 0.5


def _legs_told(tracker, A: dict, sights: torch.Tensor | None, with_frames: bool) -> bool | None:
    """False where a walk or run is seen from the front or behind on masks alone
    (:func:`~motionbase.track.depth_order.seen_from_the_front` over every frame of the input:
    ``A``'s headings and validity, ``sights`` (T,) their lines of sight; no frames whose image
    could tell): there which leg is forward is not told apart. None where that does not apply (an
    activity that does not travel, another view, frames, nothing tracked, no sights): no claim
    either way."""
    from types import SimpleNamespace

    from motionbase.track.depth_order import seen_from_the_front

    loco = tracker.model.locomotion
    T = len(A["heading"])
    if with_frames or loco is None or not loco.travels or T == 0 or sights is None:
        return None
    # (the frames' headings and validity, as a track's: what seen_from_the_front reads of one)
    track = SimpleNamespace(n_frames=T, heading=torch.as_tensor(A["heading"], dtype=torch.float64),
                            valid=torch.as_tensor(A["valid"]))
    return False if seen_from_the_front(tracker, track, sights) else None


def _readings_summary(A: dict, *, perspective: bool, edges: bool = False) -> dict | None:
    """Where the silhouette had two readings the run could not tell apart (``poses.npz``'s
    ``ambiguous``): the frames, their share of the frames that weighed readings, and whether the
    clip as a whole is ambiguous; None when no frame weighed readings.

    ``depth_mirror_cue``: what can tell the whole clip from its depth mirror (the body reflected
    front to back: in a side view the legs exchanged throughout, from the front facing away). A
    weak-perspective camera (``perspective`` False) casts the same silhouette for both on every
    frame, up to the body's own left/right asymmetry, so nothing in the silhouettes does (None);
    under a pinhole camera, with the bodies drawn in its perspective
    (:attr:`~motionbase.track.tracker.TrackerSettings.perspective`, ``perspective`` True), the near
    limbs' larger, lower image does, weakly (``"perspective"``). Where the frames' edges decided it
    (``edges``: the depth-order pass ran, :func:`_depth_order_pass`), ``"edges"``."""
    if "ambiguous" not in A:
        return None
    weighed = np.isfinite(A["reading_evidence"]) | np.isfinite(A["reading_prob"])
    amb = A["ambiguous"] & weighed
    n = int(weighed.sum())
    share = float(amb.sum()) / n if n else None
    prob = A["reading_prob"][weighed]
    return {"weighed_frames": n, "ambiguous_frames": [int(t) for t in np.flatnonzero(amb)],
            "ambiguous_share": share, "ambiguous": bool(share is not None and share >= AMBIGUOUS_SHARE),
            "mean_prob": float(np.nanmean(prob)) if n and np.isfinite(prob).any() else None,
            "depth_mirror_cue": "edges" if edges else "perspective" if perspective else None}


def _path_summary(A: dict, fps: float, camera_height) -> dict:
    """Distance travelled, speed and the camera height of a run's root path."""
    from motionbase.track.trajectory import path_length

    measured = torch.as_tensor(A["root_measured"])
    dist, speed = path_length(torch.as_tensor(A["root"]), measured, fps)
    return {"measured_frames": int(measured.sum()), "distance_m": dist, "speed_mps": speed,
            "camera_height_m": camera_height}

