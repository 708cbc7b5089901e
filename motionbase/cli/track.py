"""``python track.py``: recover 3D motion from a silhouette sequence.

With no arguments it runs the demo: the walking model (``runs/walking/model.pt``, trained from the
demo's config, ``configs/walking.yaml``, shipped inside the package, first when missing) tracks the
held-out CMU walk 16_32 rendered from the side, and the outputs are compared with the ground truth.

The command parses its arguments into :class:`~motionbase.run.RunOptions` and runs
:mod:`motionbase.run` (reading the inputs, tracking them, writing the outputs: ``docs/outputs.md``);
its last lines say what the run did, and its errors are one line each.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import torch

from motionbase.cli._common import OneLineParser, process_seconds, run_cli
from motionbase.errors import ConfigError
from motionbase.run import (BANK_SWITCH_RATE, RunOptions, check_device, input_labels, load_model_or_bank, read_input,
                            track_inputs)

__all__ = ["main", "parser", "options_from_args", "add_tracking_options", "tracking_argv", "DEMO_MODEL",
           "DEMO_CONFIG", "DEMO_TRIAL", "DEMO_HEADING_DEG", "DEMO_FRAMES"]

DESCRIPTION = (
    "Track 3D human motion in a monocular silhouette sequence (masks, video or a rendered CMU trial) "
    "with a trained motion model and a particle filter."
)

#: The demo's model, its training config, trial, heading and frame range (rendered shaded, see ``_shaded``).
DEMO_MODEL = Path("runs/walking/model.pt")

#: the walking model's config, shipped inside the package (the repository's ``configs/walking.yaml``)
DEMO_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "walking.yaml"

DEMO_TRIAL = "16_32"

DEMO_HEADING_DEG = 90.0

DEMO_FRAMES = "0:75"

#: Highest input frame rate (as the highest a model may be trained at): beyond it nothing moves between frames.
MAX_INPUT_FPS = 1000.0



def _number(name: str, strict: bool):
    """An argparse type: a finite number > 0 (``strict``) or >= 0 (argparse names the option
    ``name`` in its message)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not (math.isfinite(v) and (v > 0 if strict else v >= 0)):
            raise argparse.ArgumentTypeError(f"must be a finite number {'>' if strict else '>='} 0, got {text!r}")
        return v
    return parse



def _positive(name: str):
    """An argparse type: a finite number > 0."""
    return _number(name, strict=True)



def _non_negative(name: str):
    """An argparse type: a finite number >= 0."""
    return _number(name, strict=False)



def _fps(text: str) -> float:
    v = _positive("--fps")(text)
    if v > MAX_INPUT_FPS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_INPUT_FPS:g} frames per second, got {text!r}")
    return v



def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v



def _fov(text: str) -> float:
    v = _positive("--fov")(text)
    if not v < 180:
        raise argparse.ArgumentTypeError(f"must be a horizontal field of view below 180 degrees, got {text!r}")
    return v



def add_tracking_options(p: argparse.ArgumentParser) -> None:
    """The options of how an input is tracked and what is written (``track.py``'s and ``motionbase.batch``'s)."""
    p.add_argument("--frames", help="frame range START:STOP of the input (default: all; demo 0:75)")
    p.add_argument("--particles", type=int, default=200, help="particles (default 200)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"),
                   help="precision of tracking (default float32: 1.5x faster than float64 on a CPU, same accuracy)")
    p.add_argument("--fps", type=_fps,
                   help="frame rate of the input (default: the video's, 25 for masks; with --trial: render it at this "
                        "rate, default the model's); the dynamics run at it")
    cam = p.add_mutually_exclusive_group()
    cam.add_argument("--focal", type=_positive("--focal"),
                     help="focal length of the camera that filmed the masks or video, pixels")
    cam.add_argument("--fov", type=_fov,
                     help="horizontal field of view of that camera, degrees (default 60 when --focal is not given)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--background", default="median", choices=("median", "mog2", "knn"),
                   help="background subtraction for --video (default median)")
    p.add_argument("--no-overlay", action="store_true", help="do not write the overlay video")
    p.add_argument("--no-viewer", action="store_true", help="do not write the interactive viewer (viewer.html)")
    p.add_argument("--online", action="store_true",
                   help="the filter alone, each frame from the past only (no offline pass after it; what --resume "
                        "does); a bank still reads the input's activity over all of it first (poses.npz's "
                        "activity_prob_online: each frame's from the frames up to it, and half a speed window "
                        "ahead where the speed is weighed)")
    p.add_argument("--no-refine", action="store_true",
                   help="do not fit the tracked trajectory to the masks through the soft renderer afterwards")
    p.add_argument("--no-feet", action="store_true",
                   help="do not weigh the feet's heights against the silhouette's bottom where the person is seen "
                        "from the front or behind under a pinhole camera (which leg is in front then goes by the "
                        "outline alone)")
    p.add_argument("--smooth", action="store_true",
                   help="run the particle smoother over the whole input before the refinement (and write its spread)")
    p.add_argument("--no-speed", action="store_true",
                   help="with a bank: tell the activities apart by the silhouettes' costs alone, not also by the "
                        "person's speed of travel (for a camera that moves)")
    p.add_argument("--still-camera", action="store_true",
                   help="with a bank: the camera and the ground stand still (no camera that follows, no "
                        "treadmill), so a person on the spot is evidence against the activities that travel")
    p.add_argument("--switch-rate", type=_non_negative("--switch-rate"), default=BANK_SWITCH_RATE,
                   help=f"with a bank: expected changes of activity per second (default {BANK_SWITCH_RATE:g}; 0: the "
                        "activity never changes)")
    p.add_argument("--interact", action="store_true",
                   help="with a bank: move particles between the activities' filters as the activity chain expects "
                        "(their poses carried across base spaces) instead of tracking them side by side")



def tracking_argv(ns: argparse.Namespace) -> list[str]:
    """The command-line options of :func:`add_tracking_options` that ``ns`` sets to other than their
    defaults, as ``track.py`` arguments (what a batch hands its workers)."""
    p = argparse.ArgumentParser(add_help=False)
    add_tracking_options(p)
    argv: list[str] = []
    for action in p._actions:
        v = getattr(ns, action.dest, action.default)
        if v == action.default:
            continue
        flag = action.option_strings[-1]
        argv += [flag] if isinstance(action, argparse._StoreTrueAction) else [flag, str(v)]
    return argv



def parser() -> argparse.ArgumentParser:
    """``track.py``'s argument parser (errors as one line)."""
    p = OneLineParser(prog="track.py", description=DESCRIPTION,
                                epilog="With no input the demo runs (a held-out CMU walk rendered from the side).")
    p.add_argument("--model", type=Path, action="append",
                   help=f"trained model or bank of activities (default {DEMO_MODEL}, trained if missing); given "
                        "several times, a bank of those models, each named NAME as --model NAME=PATH, else by its "
                        "config's name, else by its folder's (one NAME=PATH alone: a bank of one named activity); "
                        "a resumed bank run reads its activity back, and the bank's options then do nothing")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--masks", type=Path, nargs="+", metavar="FOLDER",
                     help="folder(s) of PNG/JPEG silhouettes (non-zero = person); several are tracked in one batch")
    src.add_argument("--video", type=Path, nargs="+", metavar="FILE",
                     help="video file(s); silhouettes by background subtraction; several are tracked in one batch")
    src.add_argument("--trial", help="CMU trial SS_TT rendered as synthetic silhouettes (with ground truth)")
    p.add_argument("--heading", type=_finite, default=DEMO_HEADING_DEG,
                   help="with --trial: body yaw relative to the camera, degrees (default 90: side view)")
    p.add_argument("--walk-through", action="store_true",
                   help="with --trial: the person walks through the scene as recorded and a pinhole camera sees "
                        "it (default: on the spot, weak perspective)")
    p.add_argument("--shaded", action=argparse.BooleanOptionalAction, default=None,
                   help="with --trial or the demo: render grey frames of the shaded body too, as a video shows it; "
                        "their edges inside the silhouette then tell the body from its depth mirror (the overlay is "
                        "drawn on them). Default: on for the demo, off for --trial; --no-shaded tracks the demo's "
                        "silhouettes alone")
    p.add_argument("--no-edges", action="store_true",
                   help="do not decide the depth mirror by the frames' edges (a video, --shaded)")
    p.add_argument("--out", type=Path, help="output folder (default runs/track/<input name>); with several inputs, "
                                            "one folder per input under it")
    p.add_argument("--data", help="CMU data root (default: MOTIONBASE_DATA or the cache)")
    add_tracking_options(p)
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out after its last finished frame (re-initialising there)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def options_from_args(args: argparse.Namespace, progress: bool = False, demo: bool = False,
                      started: float | None = None, before: float = 0.0) -> RunOptions:
    """The :class:`~motionbase.run.RunOptions` of parsed ``track.py`` arguments (the demo's frame
    range when ``demo`` and none is given); ``started``/``before``: the run's clock (default now)."""
    clock = {} if started is None else {"started": started}
    return RunOptions(
        particles=args.particles, seed=args.seed, device=args.device, dtype=args.dtype,
        frames=args.frames if args.frames else (DEMO_FRAMES if demo else None), fps=args.fps, focal=args.focal,
        fov=args.fov, background=args.background, heading_deg=getattr(args, "heading", DEMO_HEADING_DEG),
        walk_through=getattr(args, "walk_through", False), shaded=_shaded(args, demo),
        edges=not getattr(args, "no_edges", False), data_root=getattr(args, "data", None),
        overlay=not args.no_overlay, viewer=not args.no_viewer, online=args.online, refine=not args.no_refine,
        feet=not getattr(args, "no_feet", False),
        smooth=args.smooth, speed=not args.no_speed, still_camera=args.still_camera, switch_rate=args.switch_rate,
        interact=args.interact,
        resume=getattr(args, "resume", False), progress=progress, before=before, **clock)


def _shaded(args: argparse.Namespace, demo: bool) -> bool:
    """Whether a rendered trial gets the shaded body's frames: ``--shaded``/``--no-shaded`` where
    given, else on for the demo (its input is then a video's, frames and silhouettes, so the depth
    mirror that a weak-perspective side view's silhouettes cannot tell is told by the frames) and
    off for ``--trial``."""
    given = getattr(args, "shaded", None)
    return demo if given is None else bool(given)


def _load_or_train_model(path, device: str, progress: bool, dtype: str = "float32"):
    """The model (or bank) of ``--model``: one path, several (a bank of them), or none (the demo's)."""
    from motionbase.model import load_model

    paths = [path] if isinstance(path, Path) else list(path or [])
    if paths:
        return load_model_or_bank(paths, device, dtype)
    dt = getattr(torch, dtype)
    if not DEMO_MODEL.is_file():
        from motionbase.cli.train import run_training
        from motionbase.config import load_config

        if not DEMO_CONFIG.is_file():
            raise ConfigError(f"no model at {DEMO_MODEL} and no {DEMO_CONFIG} to train one: pass --model")
        print(f"track.py: no model at {DEMO_MODEL}; training it from {DEMO_CONFIG} first", file=sys.stderr)
        run_training(load_config(DEMO_CONFIG), progress=progress, out=DEMO_MODEL.parent)
    return load_model(DEMO_MODEL, device=device, dtype=dt)


def _main(argv: Sequence[str] | None) -> int:
    # the wall clock the user waits on: from the process's start when run as a command (argv None),
    # from this call when called with arguments from Python
    t_call = time.perf_counter()
    before = process_seconds() if argv is None else 0.0
    args = parser().parse_args(argv)
    progress = not args.no_progress and sys.stderr.isatty()
    if args.particles < 1:
        raise ConfigError(f"--particles must be at least 1, got {args.particles}")
    demo = args.masks is None and args.video is None and args.trial is None
    if args.walk_through and not (demo or args.trial):
        raise ConfigError("--walk-through renders a CMU trial: use it with --trial (or the demo)")
    if args.shaded is not None and not (demo or args.trial):
        flag = "--shaded" if args.shaded else "--no-shaded"
        raise ConfigError(f"{flag} is about a rendered CMU trial: use it with --trial (or the demo)")
    if (args.focal is not None or args.fov is not None) and (demo or args.trial):
        raise ConfigError("--focal and --fov describe the camera of real footage; a rendered trial carries its own")
    if args.still_camera and args.no_speed:
        raise ConfigError("--still-camera weighs the person's speed of travel: it cannot go with --no-speed")
    check_device(args.device)
    options = options_from_args(args, progress, demo, started=t_call, before=before)
    kind, sources = (("trial", [args.trial or DEMO_TRIAL]) if demo or args.trial else
                     ("masks", args.masks) if args.masks is not None else ("video", args.video))
    if len(sources) > 1:  # one output folder per input under --out (default runs/track/<input name>)
        outs = [(args.out or Path("runs/track")) / lab for lab in input_labels(sources)]
    else:
        outs = [args.out or (Path("runs/demo") if demo else None)]

    timings: dict = {"start_s": options.elapsed()}  # process start → arguments read (interpreter, imports)
    clock = time.perf_counter()
    model = _load_or_train_model(args.model, args.device, progress, args.dtype)
    bank = None
    from motionbase.bank import MotionBank

    if isinstance(model, MotionBank):  # a bank of one tracks as its model, and names its activity
        bank, model = model, model.models[0]
    timings["model_s"] = time.perf_counter() - clock
    _note_unused_bank_options(args, bank)
    inputs = [read_input(options, kind, src, model, out) for src, out in zip(sources, outs)]
    for inp in inputs:
        inp.out.mkdir(parents=True, exist_ok=True)
    track_inputs(options, model, inputs, timings, bank=bank)
    for inp in inputs:
        summary = json.loads((inp.out / "summary.json").read_text())
        n_new, rate, wall = summary["tracked_frames"], summary["fps_achieved"], summary["wall_seconds"]
        line = (f"track.py: tracked {n_new} frames at {rate if rate is not None else float('nan'):.1f} fps with "
                f"{args.particles} particles ({n_new / wall if wall > 0 else float('nan'):.1f} fps end to end, "
                f"{wall:.1f} s in all); outputs in {inp.out}/")
        print(line)
        if "metrics" in summary:
            mt = summary["metrics"]
            print(f"track.py: MPJPE {mt['mpjpe_mm']:.1f} mm (PCA-oracle floor {mt['oracle_mpjpe_mm']:.1f} mm), "
                  f"PA-MPJPE {mt['pa_mpjpe_mm']:.1f} mm, heading error {mt['heading_error_deg']:.1f} deg")
            against = mt["phase_against_share"]
            print(f"track.py: one reading per clip {mt['one_reading_mpjpe_mm']:.1f} mm, best reading per frame "
                  f"{mt['best_reading_mpjpe_mm']:.1f} mm (an oracle figure)"
                  + (f", legs swinging against the truth on {100 * against:.0f} % of the frames"
                     if against is not None else ""))
        rd = summary.get("readings")
        if rd and rd["ambiguous"]:
            print(f"track.py: the silhouette has two readings on {100 * rd['ambiguous_share']:.0f} % of the frames "
                  "and nothing told them apart there (which leg is in front, or the depth mirror); the other is in "
                  "poses.npz (alt_joints, reading_prob)")
        if summary.get("legs_told") is False:
            print("track.py: seen from the front or behind on masks: which leg is forward is not told apart by the "
                  "outline (a pose with the legs in another phase fits the masks as well as the true one, or better; "
                  "under a pinhole camera the feet's heights weigh it, weakly), so the legs may swing the other way")
        lo = summary.get("legs_order")
        if lo:
            took = ("the track started with the legs exchanged" if lo["kept"] == "exchanged" else "the first track")
            ev = lo["evidence"]
            print(f"track.py: tracked again with the legs exchanged; kept {took}, whose silhouettes and feet's "
                  f"heights weigh more over the clip (log-likelihood {max(ev['first'], ev['exchanged']):.1f} against "
                  f"{min(ev['first'], ev['exchanged']):.1f})")
        do = summary.get("depth_order")
        tv = do.get("travel") if do else None
        if tv and do["decided_by"] == "travel":
            took = "the track started from the depth mirror" if do["kept"] == "mirrored" else "the first track"
            print(f"track.py: the clip goes towards {tv['heading_deg']:.0f}° (±{tv['sigma_deg']:.0f}°, "
                  f"{tv['speed_mps']:.2f} m/s); kept {took}, the one that faces where it goes")
        md = do.get("mirror_distance_mm") if do else None
        if md is not None and do["decided_by"] in ("costs", None):  # seen from the side on masks: the costs' verdict
            c = do["costs"]
            if do["decided_by"] == "costs":
                took = ("the track started from the depth mirror, whose silhouettes cost less in all under the "
                        f"camera's perspective ({c['mirrored']:.1f} against {c['first']:.1f})")
            elif c["first"] <= c["mirrored"]:
                took = ("the first track, whose silhouettes cost less in all under the camera's perspective "
                        f"({c['first']:.1f} against {c['mirrored']:.1f})")
            else:
                took = (f"the first track: the one started from the depth mirror cost less ({c['mirrored']:.1f} against "
                        f"{c['first']:.1f}) but went back to the first's reading (its estimates {md['to_itself']:.0f} mm "
                        f"from the first's, {md['to_its_mirror']:.0f} mm from their mirrors)")
            if do.get("stopped_after") is not None:
                took = (f"the first track: the one started from the depth mirror was back at the first's reading and "
                        f"stopped after {do['stopped_after']} frames (its estimates {md['to_itself']:.0f} mm from the "
                        f"first's, {md['to_its_mirror']:.0f} mm from their mirrors)")
            print(f"track.py: seen from the side, the clip was tracked again from its depth mirror (the legs "
                  f"exchanged); kept {took}")
        if do and do["frames_with_evidence"]:
            took = ("the track started from the depth mirror (its edges fit better)" if do["kept"] == "mirrored" else
                    "the first track" + (" (the one started from the depth mirror fit no better)"
                                         if do["tracked_again"] else ""))
            if do["tracked_again"] and do.get("stopped_after") is not None:
                took = (f"the first track (the one started from the depth mirror was back at the first's reading and "
                        f"stopped after {do['stopped_after']} frames)")
            if do["decided_by"] == "travel":
                took = "the one the direction of travel chose"
            seg = do.get("frames_mirrored") or 0
            turned = do.get("turned_at") or []
            if turned:
                took += (f", tracked again from the depth mirror at frame{'s' if len(turned) > 1 else ''} "
                         f"{', '.join(str(a) for a in turned)}, where it had changed branch (from there its edges "
                         "and silhouettes fit better)")
            if seg:
                took += (f", with {seg} frames in {len(do['mirrored_segments'])} run(s) taking their depth mirrors "
                         "(the track had changed branch there)")
            print(f"track.py: the frames' edges inside the silhouette told the body from its depth mirror on "
                  f"{do['frames_with_evidence']} frames (mean margin {do['mean_margin_px']:+.2f} px); kept {took}")
        elif rd and rd["depth_mirror_cue"] is None:
            print("track.py: under this weak-perspective camera the body and its depth mirror (from the side, the "
                  "legs exchanged throughout) cast the same silhouettes: the clip shows one of the two, and "
                  "nothing in the silhouettes says which")
    return 0


def _note_unused_bank_options(args, bank) -> None:
    """A note when ``--no-speed``, ``--still-camera``, ``--switch-rate`` or ``--interact`` is given
    without a bank of several activities, which alone reads them (the run goes on)."""
    given = [flag for flag, on in (("--no-speed", args.no_speed), ("--still-camera", args.still_camera),
                                   ("--switch-rate", args.switch_rate != BANK_SWITCH_RATE),
                                   ("--interact", args.interact)) if on]
    if given and (bank is None or len(bank) < 2):
        what = "one model" if bank is None else "a bank of one activity"
        one = len(given) == 1
        print(f"track.py: note: {', '.join(given)} {'is' if one else 'are'} for a bank of several activities; with "
              f"{what} {'it does' if one else 'they do'} nothing", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli(_main, argv, "track.py")

