"""Reading videos safely and extracting silhouettes by background subtraction.

Decoding runs in a child process by default (docs/design.md §8): some OpenCV builds abort the whole process
(``malloc_consolidate(): invalid chunk size``) on some raw-RGB AVIs, and a decoder crash must not
take the tracker down. :func:`read_video` starts ``python -c "<bootstrap>" ... --decode FILE --out
DIR``: the bootstrap gives the child the parent's ``sys.path``, loads this file alone (without
importing torch) and calls its command-line entry point, which is also reachable as ``python -m
motionbase.vision.video --decode FILE --out DIR`` (there runpy warns, harmlessly, that the package
had already imported the module). The child writes the frames to ``DIR/frames.npy`` and then
``DIR/meta.json``, and the parent reads them back. If the child dies by a signal, exits non-zero,
runs past its timeout or writes nothing, the parent raises :class:`VideoDecodeError` with the file
name and the child's exit status, and carries on.

Background subtraction (:func:`masks_from_frames`, :func:`masks_from_video`) assumes a static
camera. Methods:

- ``"median"``: per-pixel temporal median of the clip as background; foreground where the largest
  per-channel difference ``max_c |I_t(x, c) - median_s I_s(x, c)|`` exceeds ``median_threshold``
  (the alignment check of the data README). Fails for a person who never leaves a spot (the median
  then contains them).
- ``"mog2"`` / ``"knn"``: OpenCV's ``createBackgroundSubtractorMOG2`` / ``...KNN`` with
  ``detectShadows=True``; pixels marked as shadow (value 127) are dropped. Short clips (the Weizmann
  ones are 28-51 frames) give these online models too few frames to learn the background before
  the person is already in view, so the clip is run through the subtractor ``warmup`` times first
  with the automatic learning rate (learning passes), then once more with ``learningRate=0`` to
  extract the masks from the learnt model. ``history`` defaults to the clip length.

Every method is followed by :func:`motionbase.vision.masks.clean_mask` (opening, closing, largest
connected component).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, Sequence

import cv2
import numpy as np

# Only light imports at module level: the decoder child loads this file on its own (see
# _CHILD_BOOTSTRAP) and must not pay for importing torch; torch and the mask helpers are imported
# where the background subtraction needs them.
from motionbase.errors import ConfigError, DataNotFoundError, DTypeError, InputError, ShapeError

if TYPE_CHECKING:
    import torch

__all__ = [
    "VideoDecodeError",
    "Video",
    "DECODE_TIMEOUT_S",
    "BACKGROUND_METHODS",
    "MEDIAN_THRESHOLD",
    "MOG2_VAR_THRESHOLD",
    "KNN_DIST2_THRESHOLD",
    "read_video",
    "masks_from_frames",
    "masks_from_video",
]

#: Default wall-clock limit of the decoder child process, in seconds.
DECODE_TIMEOUT_S = 300.0
#: Exit status of the decoder child when the file opens but cannot be decoded (a typed failure).
EXIT_DECODE_FAILED = 3
#: How many trailing characters of the child's stderr an error message quotes.
STDERR_TAIL_CHARS = 600
#: Files the decoder child writes into its output folder (the metadata last, as a completion mark).
FRAMES_FILE = "frames.npy"
META_FILE = "meta.json"

BACKGROUND_METHODS = ("median", "mog2", "knn")
#: "median": foreground where the largest channel difference to the median exceeds this (0-255).
MEDIAN_THRESHOLD = 30.0
#: "mog2": squared Mahalanobis distance threshold (OpenCV's default 16).
MOG2_VAR_THRESHOLD = 16.0
#: "knn": squared distance threshold. OpenCV's default is 400; 200 measured better on Weizmann.
KNN_DIST2_THRESHOLD = 200.0
#: "mog2": fraction of the mixture weight that counts as background. OpenCV's default 0.9 makes a
#: walker who covers a pixel in ~20 % of a short clip part of the background; 0.6 does not.
MOG2_BACKGROUND_RATIO = 0.6
#: "knn": neighbours within the threshold needed to call a pixel background (OpenCV's default 2).
KNN_SAMPLES = 4
#: Shadow test of both subtractors: a pixel darker than the background by a factor in
#: [threshold, 1] with the same chromaticity is "shadow". OpenCV's default 0.5 also calls dark
#: clothing on a light wall shadow; 0.8 keeps it (measured on the Weizmann videos).
SHADOW_THRESHOLD = 0.8
#: Value of a foreground pixel in the subtractors' output (shadows are 127, background 0).
SUBTRACTOR_FOREGROUND = 255
#: Default number of learning passes over the clip before the extraction pass (mog2/knn).
WARMUP_PASSES = 2

_THIS_FILE = Path(__file__).resolve()
_PACKAGE_ROOT = _THIS_FILE.parents[2]
#: Runs in the child: adopt the parent's import path (argv[1], JSON), load this file (argv[2]) as a
#: stand-alone module (so the package __init__, and with it torch, is not imported) and call its
#: ``_main``. Only numpy, OpenCV and motionbase.errors get imported: the child starts in a fraction
#: of a second.
_CHILD_BOOTSTRAP = (
    "import importlib.util, json, sys\n"
    "sys.path[:] = json.loads(sys.argv.pop(1))\n"
    "spec = importlib.util.spec_from_file_location('_motionbase_video_decoder', sys.argv.pop(1))\n"
    "module = importlib.util.module_from_spec(spec)\n"
    "spec.loader.exec_module(module)\n"
    "sys.exit(module._main(sys.argv[1:]))\n"
)


class VideoDecodeError(InputError):
    """A video could not be decoded (bad file, zero frames, or the decoder process failed).

    Attributes:
        path: the video file.
        reason: what went wrong.
        exit_status: the decoder child's exit status (negative: killed by that signal; ``None``
            when decoding in-process or when the child never finished, e.g. a timeout).
    """

    def __init__(self, path: str | Path, reason: str, exit_status: int | None = None):
        self.path = str(path)
        self.reason = reason
        self.exit_status = exit_status
        super().__init__(f"cannot decode video {self.path}: {reason}")

    def __reduce__(self):  # keep picklable (used across processes)
        return (type(self), (self.path, self.reason, self.exit_status))


class Video(NamedTuple):
    """Decoded frames and frame rate (unpacks as ``frames, fps = read_video(...)``).

    Attributes:
        frames: ``uint8`` RGB frames, shape ``(T, H, W, 3)``.
        fps: frames per second stated by the container (``nan`` when it states none).
    """

    frames: np.ndarray
    fps: float


# --------------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------------


def _check_max_frames(max_frames: int | None) -> int | None:
    if max_frames is None:
        return None
    if (
        isinstance(max_frames, bool)
        or not isinstance(max_frames, (int, np.integer))
        or max_frames < 1
    ):
        raise ConfigError(f"max_frames must be a positive integer or None, got {max_frames!r}")
    return int(max_frames)


def _to_rgb(frame: np.ndarray, index: int, path: Path) -> np.ndarray:
    """A decoded OpenCV frame (grey, BGR or BGRA; 8-bit) as ``(H, W, 3)`` uint8 RGB."""
    if frame.dtype != np.uint8:
        raise VideoDecodeError(path, f"frame {index} has pixel type {frame.dtype}; only 8-bit video is read")
    channels = 1 if frame.ndim == 2 else frame.shape[2]
    codes = {1: cv2.COLOR_GRAY2RGB, 3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}
    if frame.ndim not in (2, 3) or channels not in codes:
        raise VideoDecodeError(path, f"frame {index} has an unsupported layout {frame.shape}")
    return cv2.cvtColor(frame, codes[channels])


def _decode(path: Path, max_frames: int | None) -> Video:
    """Decode in this process with ``cv2.VideoCapture``; BGR -> RGB."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise VideoDecodeError(
                path, "OpenCV cannot open it (not a video, or a codec this OpenCV build lacks)"
            )
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        frames: list[np.ndarray] = []
        while max_frames is None or len(frames) < max_frames:
            ok, frame = capture.read()
            if not ok or frame is None:
                break
            frames.append(_to_rgb(frame, len(frames), path))
            if frames[-1].shape != frames[0].shape:
                raise VideoDecodeError(
                    path,
                    f"frame {len(frames) - 1} has shape {frames[-1].shape} but frame 0 has "
                    f"{frames[0].shape} (the size changes within the stream)",
                )
    except cv2.error as exc:
        raise VideoDecodeError(path, f"OpenCV failed while decoding: {exc}".replace("\n", " ")) from None
    finally:
        capture.release()
    if not frames:
        raise VideoDecodeError(path, "OpenCV opened it but decoded zero frames")
    if not math.isfinite(fps) or fps <= 0:
        fps = math.nan
    return Video(np.stack(frames), fps)


def _main(argv: Sequence[str] | None = None) -> int:
    """Decoder child entry point: decode ``--decode FILE`` into the folder ``--out DIR``."""
    parser = argparse.ArgumentParser(
        prog="python -m motionbase.vision.video",
        description="Decode a video into DIR/frames.npy (uint8 RGB, (T, H, W, 3)) and "
        "DIR/meta.json.",
    )
    parser.add_argument("--decode", required=True, type=Path, metavar="FILE")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR")
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    try:
        video = _decode(args.decode, _check_max_frames(args.max_frames))
    except (VideoDecodeError, ConfigError) as exc:
        print(getattr(exc, "reason", str(exc)), file=sys.stderr)
        return EXIT_DECODE_FAILED
    except Exception as exc:  # noqa: BLE001 - OpenCV/numpy on a bad file (cv2.error, frames of two sizes, ...)
        print(f"the decoder failed ({type(exc).__name__}: {exc})", file=sys.stderr)
        return EXIT_DECODE_FAILED
    meta = {
        "fps": None if math.isnan(video.fps) else video.fps,
        "frames": int(video.frames.shape[0]),
    }
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        np.save(args.out / FRAMES_FILE, video.frames)
        (args.out / META_FILE).write_text(json.dumps(meta))
    except OSError as exc:  # e.g. the temporary folder's disk is full
        print(f"cannot write the decoded frames to {args.out}: {exc}", file=sys.stderr)
        return EXIT_DECODE_FAILED
    return 0


def _describe_status(code: int) -> str:
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"the decoder process was killed by {name} (exit status {code})"
    return f"the decoder process exited with status {code}"


def _tail(text: bytes) -> str:
    """The end of the child's stderr as one line: its non-blank lines joined with ``" | "``.

    Error messages stay one line (the CLI prints them as one); FFmpeg's and OpenCV's multi-line
    chatter is kept, in order, within :data:`STDERR_TAIL_CHARS`.
    """
    lines = [ln.strip() for ln in text.decode("utf-8", errors="replace").splitlines()]
    s = " | ".join(ln for ln in lines if ln)
    return s[-STDERR_TAIL_CHARS:]


def _decode_in_child(
    path: Path,
    max_frames: int | None,
    timeout_s: float | None,
    decoder_command: Sequence[str] | None,
) -> Video:
    if decoder_command is None:
        parent_path = [p if p else os.getcwd() for p in sys.path]
        if str(_PACKAGE_ROOT) not in parent_path:
            parent_path.append(str(_PACKAGE_ROOT))
        command = [sys.executable, "-c", _CHILD_BOOTSTRAP, json.dumps(parent_path), str(_THIS_FILE)]
    else:
        command = [str(c) for c in decoder_command]
    with tempfile.TemporaryDirectory(prefix="motionbase-decode-") as tmp:
        out = Path(tmp)
        args = command + ["--decode", str(path), "--out", str(out)]
        if max_frames is not None:
            args += ["--max-frames", str(max_frames)]
        try:
            done = subprocess.run(args, capture_output=True, timeout=timeout_s, check=False)
        except subprocess.TimeoutExpired as exc:
            tail = _tail(exc.stderr or b"")
            raise VideoDecodeError(
                path,
                f"the decoder process ran past timeout_s={timeout_s} s and was killed"
                + (f"; its stderr ends with: {tail}" if tail else ""),
            ) from None
        except OSError as exc:
            raise VideoDecodeError(
                path, f"cannot start the decoder process {args[0]}: {exc}"
            ) from exc
        tail = _tail(done.stderr)
        if done.returncode == EXIT_DECODE_FAILED:
            raise VideoDecodeError(path, tail or "the decoder reported a failure", done.returncode)
        if done.returncode != 0:
            raise VideoDecodeError(
                path,
                _describe_status(done.returncode)
                + (f"; its stderr ends with: {tail}" if tail else ""),
                done.returncode,
            )
        meta_file = out / META_FILE
        frames_file = out / FRAMES_FILE
        if not meta_file.is_file() or not frames_file.is_file():
            raise VideoDecodeError(
                path, "the decoder process exited with status 0 but produced no frames", 0
            )
        try:
            meta = json.loads(meta_file.read_text())
            frames = np.load(frames_file)
        except (OSError, ValueError) as exc:
            raise VideoDecodeError(path, f"the decoder's output is unreadable: {exc}", 0) from exc
    if not isinstance(meta, dict):
        raise VideoDecodeError(path, f"the decoder's metadata is not a JSON object: {meta!r:.80}", 0)
    if (
        frames.dtype != np.uint8
        or frames.ndim != 4
        or frames.shape[-1] != 3
        or frames.shape[0] != meta.get("frames")
        or frames.shape[0] == 0
    ):
        raise VideoDecodeError(
            path,
            f"the decoder's output is inconsistent: frames {frames.dtype} {frames.shape}, "
            f"metadata {meta}",
            0,
        )
    fps = meta.get("fps")
    return Video(frames, math.nan if fps is None else float(fps))


def read_video(
    path: str | Path,
    max_frames: int | None = None,
    *,
    in_process: bool = False,
    timeout_s: float | None = DECODE_TIMEOUT_S,
    decoder_command: Sequence[str] | None = None,
) -> Video:
    """Decode a video file into RGB frames with ``cv2.VideoCapture``.

    By default the decoding runs in a child process (see the module docstring), which costs the
    child's start-up (Python, numpy and OpenCV: a few tenths of a second) and a round trip of the
    frames through a temporary ``.npy`` file.

    Args:
        path: the video file.
        max_frames: decode at most this many frames from the start (``None``: all). Use it to
            drop trailing junk: Weizmann ``lena_run1.avi`` decodes to 29 frames, of which only
            the first 28 are in its index (and have masks).
        in_process: decode in this process instead: faster, but a crashing decoder then ends
            this process too. Opt in only for files known to decode.
        timeout_s: wall-clock limit of the child in seconds (``None``: no limit).
        decoder_command: the command that starts the decoder child, before its ``--decode FILE
            --out DIR [--max-frames N]`` arguments (default: this interpreter running this module).
            A hook for tests (point it at a program that crashes) and for decoding with another
            interpreter/environment.

    Returns:
        :class:`Video` ``(frames, fps)``.

    Shapes:
        - frames: ``(T, H, W, 3)`` ``uint8`` RGB.

    Raises:
        DataNotFoundError: the file does not exist.
        VideoDecodeError: the file cannot be opened or yields no frames, or the decoder child
            crashed, exited non-zero, timed out or wrote nothing; the message names the file and,
            for the child, its exit status.
        ConfigError: ``max_frames`` is not a positive integer.
    """
    file = Path(path)
    max_frames = _check_max_frames(max_frames)
    if timeout_s is not None and not (timeout_s > 0):
        raise ConfigError(f"timeout_s must be positive or None, got {timeout_s!r}")
    if not file.exists():
        raise DataNotFoundError(f"video file {file} does not exist")
    if not file.is_file():
        raise VideoDecodeError(file, "it is not a file")
    if in_process:
        return _decode(file, max_frames)
    return _decode_in_child(file, max_frames, timeout_s, decoder_command)


# --------------------------------------------------------------------------------------------
# background subtraction
# --------------------------------------------------------------------------------------------


def _frames_array(frames: object) -> np.ndarray:
    import torch

    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    if not isinstance(frames, np.ndarray):
        raise DTypeError(
            f"frames must be a numpy array or torch tensor, got {type(frames).__name__}"
        )
    if frames.dtype != np.uint8:
        raise DTypeError(f"frames must be uint8 (as read_video returns), got {frames.dtype}")
    if frames.ndim == 3:  # grey (T, H, W)
        frames = frames[..., None]
    if frames.ndim != 4 or frames.shape[-1] not in (1, 3):
        raise ShapeError(f"frames must have shape (T, H, W, 3) or (T, H, W), got {frames.shape}")
    if frames.shape[0] == 0 or frames.shape[1] == 0 or frames.shape[2] == 0:
        raise InputError(f"frames must hold at least one non-empty frame, got shape {frames.shape}")
    return frames


def _median_foreground(frames: np.ndarray, threshold: float) -> np.ndarray:
    background = np.median(frames, axis=0)  # (H, W, C) float64
    out = np.empty(frames.shape[:3], dtype=bool)
    for t, frame in enumerate(frames):  # per frame: no (T, H, W, C) float copy
        # m_t(x) = max_c |I_t(x, c) - median_s I_s(x, c)| > τ
        out[t] = np.abs(frame - background).max(axis=-1) > threshold
    return out


def _subtractor_foreground(
    frames: np.ndarray,
    method: str,
    history: int,
    var_threshold: float,
    warmup: int,
    shadow_threshold: float,
) -> np.ndarray:
    if method == "mog2":
        sub = cv2.createBackgroundSubtractorMOG2(history, var_threshold, True)
        sub.setBackgroundRatio(MOG2_BACKGROUND_RATIO)
    else:
        sub = cv2.createBackgroundSubtractorKNN(history, var_threshold, True)
        sub.setkNNSamples(KNN_SAMPLES)
    sub.setShadowThreshold(shadow_threshold)
    # Both models treat the colour channels symmetrically, so RGB and BGR give the same masks.
    images = list(frames) if frames.shape[-1] == 3 else [f[..., 0] for f in frames]
    for _ in range(warmup):
        for image in images:
            sub.apply(image)  # learning pass, automatic rate 1 / min(n, history)
    out = np.empty(frames.shape[:3], dtype=bool)
    for t, image in enumerate(images):
        # learningRate=0: classify against the learnt model without updating it; shadows (127) off
        out[t] = sub.apply(image, learningRate=0) == SUBTRACTOR_FOREGROUND
    return out


def masks_from_frames(
    frames: np.ndarray | torch.Tensor,
    method: str = "median",
    *,
    history: int | None = None,
    var_threshold: float | None = None,
    median_threshold: float = MEDIAN_THRESHOLD,
    shadow_threshold: float = SHADOW_THRESHOLD,
    warmup: int = WARMUP_PASSES,
    open_radius: int = 1,
    close_radius: int = 2,
    keep_largest: bool = True,
) -> torch.Tensor:
    """Silhouettes of the moving person in frames from a static camera (background subtraction).

    Args:
        frames: ``uint8`` frames, as :func:`read_video` returns (RGB) or grey.
        method: ``"median"``, ``"mog2"`` or ``"knn"`` (see the module docstring).
        history: frames the mog2/knn model remembers (``None``: the clip length ``T``).
        var_threshold: mog2's ``varThreshold`` / knn's ``dist2Threshold`` (``None``:
            :data:`MOG2_VAR_THRESHOLD` / :data:`KNN_DIST2_THRESHOLD`); unused by "median".
        median_threshold: "median" only: foreground threshold on the 0-255 scale.
        shadow_threshold: mog2/knn shadow test (see :data:`SHADOW_THRESHOLD`), in (0, 1].
        warmup: mog2/knn learning passes over the clip before the extraction pass (0: a single
            extraction pass with a model that has learnt nothing; poor on short clips).
        open_radius, close_radius, keep_largest: clean-up (:func:`clean_mask`).

    Returns:
        Bool CPU tensor, ``True`` on the person.

    Shapes:
        - frames: ``(T, H, W, 3)`` or ``(T, H, W)``.
        - output: ``(T, H, W)``.

    Raises:
        DTypeError: frames are not uint8 (or not an array).
        ShapeError: frames have another shape.
        InputError: no frames.
        ConfigError: unknown method or an out-of-range parameter.
    """
    import torch

    from motionbase.vision.masks import clean_mask

    if method not in BACKGROUND_METHODS:
        raise ConfigError(f"method must be one of {', '.join(BACKGROUND_METHODS)}, got {method!r}")
    arr = _frames_array(frames)
    if method == "median":
        if not 0 <= median_threshold < 255:
            raise ConfigError(f"median_threshold must lie in [0, 255), got {median_threshold}")
        fg = _median_foreground(arr, float(median_threshold))
    else:
        if history is None:
            history = arr.shape[0]
        if isinstance(history, bool) or not isinstance(history, (int, np.integer)) or history < 1:
            raise ConfigError(f"history must be a positive integer, got {history!r}")
        if var_threshold is None:
            var_threshold = MOG2_VAR_THRESHOLD if method == "mog2" else KNN_DIST2_THRESHOLD
        if not var_threshold > 0:
            raise ConfigError(f"var_threshold must be positive, got {var_threshold}")
        if not 0 < shadow_threshold <= 1:
            raise ConfigError(f"shadow_threshold must lie in (0, 1], got {shadow_threshold}")
        if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or warmup < 0:
            raise ConfigError(f"warmup must be a non-negative integer, got {warmup!r}")
        fg = _subtractor_foreground(
            arr, method, int(history), float(var_threshold), int(warmup), float(shadow_threshold)
        )
    return clean_mask(torch.from_numpy(fg), open_radius, close_radius, keep_largest)


def masks_from_video(
    path: str | Path,
    method: str = "median",
    *,
    history: int | None = None,
    var_threshold: float | None = None,
    median_threshold: float = MEDIAN_THRESHOLD,
    shadow_threshold: float = SHADOW_THRESHOLD,
    warmup: int = WARMUP_PASSES,
    open_radius: int = 1,
    close_radius: int = 2,
    keep_largest: bool = True,
    max_frames: int | None = None,
    in_process: bool = False,
    timeout_s: float | None = DECODE_TIMEOUT_S,
) -> torch.Tensor:
    """Silhouettes from a static-camera video: :func:`read_video`, then :func:`masks_from_frames`.

    Arguments are those of the two functions; see them for meanings and errors.

    Shapes:
        - output: ``(T, H, W)`` bool, ``T`` = decoded frames.
    """
    frames, _ = read_video(path, max_frames, in_process=in_process, timeout_s=timeout_s)
    return masks_from_frames(
        frames,
        method,
        history=history,
        var_threshold=var_threshold,
        median_threshold=median_threshold,
        shadow_threshold=shadow_threshold,
        warmup=warmup,
        open_radius=open_radius,
        close_radius=close_radius,
        keep_largest=keep_largest,
    )


if __name__ == "__main__":
    sys.exit(_main())
