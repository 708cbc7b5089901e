"""Tests of motionbase.vision.video: crash-safe decoding and background subtraction."""
from __future__ import annotations

import json
import os
import pickle
import signal
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DataNotFoundError, DTypeError, InputError, ShapeError
from motionbase.vision import video as V
from motionbase.vision.masks import load_weizmann_masks
from motionbase.vision.video import (
    Video,
    VideoDecodeError,
    masks_from_frames,
    masks_from_video,
    read_video,
)


@pytest.fixture(scope="module")
def ido_path(real_root) -> Path:
    return real_root / "weizmann" / "videos" / "walk" / "ido_walk.avi"


@pytest.fixture(scope="module")
def ido_video(ido_path) -> Video:
    return read_video(ido_path)  # decoded in the child process (the default)


@pytest.fixture(scope="module")
def ido_truth(real_root) -> torch.Tensor:
    return load_weizmann_masks(real_root / "weizmann" / "original_masks.mat", "ido_walk")


def _mean_iou(a: torch.Tensor, b: torch.Tensor) -> float:
    """Per-frame IoU averaged over frames; a frame where both are empty counts as 1."""
    ious = []
    for x, y in zip(a.numpy(), b.numpy()):
        union = np.logical_or(x, y).sum()
        ious.append(1.0 if union == 0 else np.logical_and(x, y).sum() / union)
    return float(np.mean(ious))


def _reference_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


# --------------------------------------------------------------------------------------------
# read_video
# --------------------------------------------------------------------------------------------


def test_read_ido_walk_in_child(ido_video, ido_path):
    frames, fps = ido_video
    assert isinstance(ido_video, Video)
    assert frames.shape == (43, 144, 180, 3) and frames.dtype == np.uint8
    assert fps == 25.0
    reference = _reference_frames(ido_path)  # BGR, straight from cv2
    assert len(reference) == 43
    for t in (0, 21, 42):
        assert np.array_equal(frames[t], reference[t][:, :, ::-1])  # returned as RGB


def test_in_process_equals_child(ido_video, ido_path):
    frames, fps = read_video(ido_path, in_process=True)
    assert np.array_equal(frames, ido_video.frames) and fps == ido_video.fps


def test_max_frames(ido_video, ido_path):
    frames, _ = read_video(ido_path, max_frames=3, in_process=True)
    assert np.array_equal(frames, ido_video.frames[:3])
    frames, _ = read_video(ido_path, max_frames=1000, in_process=True)
    assert frames.shape[0] == 43


def test_garbage_avi(tmp_path):
    bad = tmp_path / "garbage.avi"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    msg = r"cannot decode video .*garbage\.avi: OpenCV cannot open"
    with pytest.raises(VideoDecodeError, match=msg) as info:
        read_video(bad)
    assert info.value.exit_status == V.EXIT_DECODE_FAILED
    assert isinstance(info.value, InputError)
    with pytest.raises(VideoDecodeError, match=r"garbage\.avi") as info:
        read_video(bad, in_process=True)
    assert info.value.exit_status is None


def test_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(VideoDecodeError, match=r"empty\.avi"):
        read_video(empty, in_process=True)
    with pytest.raises(DataNotFoundError, match=r"video file .*missing\.avi does not exist"):
        read_video(tmp_path / "missing.avi")
    with pytest.raises(VideoDecodeError, match="it is not a file"):
        read_video(tmp_path)


def test_zero_frames_video(tmp_path, monkeypatch):
    # a capture that opens but yields nothing: the typed error, not an empty array
    class _Opens:
        def __init__(self, *_):
            pass

        def isOpened(self):
            return True

        def get(self, _):
            return 25.0

        def read(self):
            return False, None

        def release(self):
            pass

    monkeypatch.setattr(V.cv2, "VideoCapture", _Opens)
    file = tmp_path / "nothing.avi"
    file.write_bytes(b"x")
    msg = r"nothing\.avi: OpenCV opened it but decoded zero frames"
    with pytest.raises(VideoDecodeError, match=msg):
        read_video(file, in_process=True)


def test_child_crash_does_not_kill_the_caller(ido_path):
    crash = [sys.executable, "-c", "import os; os.abort()"]
    with pytest.raises(VideoDecodeError, match=r"ido_walk\.avi: .*killed by SIGABRT") as info:
        read_video(ido_path, decoder_command=crash)
    assert info.value.exit_status == -signal.SIGABRT
    # still alive: decode for real afterwards
    frames, _ = read_video(ido_path, max_frames=2, in_process=True)
    assert frames.shape == (2, 144, 180, 3)


def test_child_nonzero_exit_and_stderr_quoted(ido_path):
    script = "import sys; sys.stderr.write('decoder exploded'); sys.exit(7)"
    failing = [sys.executable, "-c", script]
    msg = r"exited with status 7; its stderr ends with: decoder exploded"
    with pytest.raises(VideoDecodeError, match=msg) as info:
        read_video(ido_path, decoder_command=failing)
    assert info.value.exit_status == 7


def test_child_that_writes_nothing(ido_path):
    with pytest.raises(VideoDecodeError, match="exited with status 0 but produced no frames"):
        read_video(ido_path, decoder_command=[sys.executable, "-c", "pass"])


def _decoder_writing(meta_json: str) -> list[str]:
    """A stand-in decoder that writes two 4 × 4 frames and ``meta_json`` as its metadata."""
    script = (
        "import sys, numpy as np; from pathlib import Path\n"
        "out = Path(sys.argv[sys.argv.index('--out') + 1])\n"
        "np.save(out / 'frames.npy', np.zeros((2, 4, 4, 3), np.uint8))\n"
        f"(out / 'meta.json').write_text({meta_json!r})\n"
    )
    return [sys.executable, "-c", script]


def test_child_with_inconsistent_output(ido_path):
    with pytest.raises(VideoDecodeError, match="output is inconsistent"):
        read_video(ido_path, decoder_command=_decoder_writing(json.dumps({"fps": 25.0, "frames": 5})))


def test_child_timeout(ido_path):
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    with pytest.raises(VideoDecodeError, match=r"ran past timeout_s=0\.5 s") as info:
        read_video(ido_path, timeout_s=0.5, decoder_command=sleeper)
    assert info.value.exit_status is None


def test_child_cannot_start(ido_path, tmp_path):
    with pytest.raises(VideoDecodeError, match="cannot start the decoder process"):
        read_video(ido_path, decoder_command=[str(tmp_path / "no-such-program")])


def test_child_entry_point_directly(ido_path, tmp_path):
    assert V._main(["--decode", str(ido_path), "--out", str(tmp_path), "--max-frames", "4"]) == 0
    frames = np.load(tmp_path / V.FRAMES_FILE)
    assert frames.shape == (4, 144, 180, 3)
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"nope" * 100)
    assert V._main(["--decode", str(bad), "--out", str(tmp_path / "o")]) == V.EXIT_DECODE_FAILED


def test_child_max_frames_from_another_cwd(ido_video, ido_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the child must not rely on the caller's working directory
    frames, fps = read_video(ido_path, max_frames=3)
    assert np.array_equal(frames, ido_video.frames[:3]) and fps == 25.0


def test_read_video_argument_errors(ido_path):
    with pytest.raises(ConfigError, match="max_frames must be a positive integer or None, got 0"):
        read_video(ido_path, max_frames=0)
    with pytest.raises(ConfigError, match="max_frames must be a positive integer or None, got 2.5"):
        read_video(ido_path, max_frames=2.5)
    with pytest.raises(ConfigError, match="timeout_s must be positive or None, got -1"):
        read_video(ido_path, timeout_s=-1)


def test_decoder_messages_become_one_line(tmp_path):
    """FFmpeg prints several lines for a broken file; the error (one CLI line) joins them."""
    bad = tmp_path / "riff.avi"  # an AVI header without its header list: OpenCV's AVI reader complains first
    bad.write_bytes(b"RIFF\x00\x00\x00\x00AVI LIST" + b"\x00" * 100)
    with pytest.raises(VideoDecodeError, match=r"riff\.avi: Unexpected list type.* \| OpenCV cannot open") as info:
        read_video(bad)
    assert "\n" not in str(info.value)
    script = "import sys; sys.stderr.write('first\\n\\n  second  \\nthird\\n'); sys.exit(9)"
    with pytest.raises(VideoDecodeError, match=r"its stderr ends with: first \| second \| third$") as info:
        read_video(bad, decoder_command=[sys.executable, "-c", script])
    assert info.value.exit_status == 9


def test_child_reports_an_unexpected_exception_as_one_line(tmp_path, monkeypatch, capsys):
    """An exception other than VideoDecodeError in the decoder (OpenCV on a bad stream) is a typed
    failure of the child, EXIT_DECODE_FAILED and one line, not a traceback in the message."""

    def explode(path, max_frames):
        raise cv2.error("OpenCV(4.10.0) bad stream\nsecond line")

    monkeypatch.setattr(V, "_decode", explode)
    assert V._main(["--decode", str(tmp_path / "x.avi"), "--out", str(tmp_path / "o")]) == V.EXIT_DECODE_FAILED
    err = capsys.readouterr().err
    assert err.startswith("the decoder failed (error: OpenCV(4.10.0) bad stream") and "Traceback" not in err


def test_frames_of_changing_size_and_odd_layouts(tmp_path, monkeypatch):
    """In-process decoding checks every frame: a size change or a frame that is not 8-bit
    grey/BGR/BGRA is a VideoDecodeError naming the file and the frame (np.stack would raise a
    bare ValueError; cvtColor a cv2.error)."""

    def capture_of(frames):
        class _Capture:
            def __init__(self, *_):
                self.frames = list(frames)

            def isOpened(self):
                return True

            def get(self, _):
                return 25.0

            def read(self):
                return (True, self.frames.pop(0)) if self.frames else (False, None)

            def release(self):
                pass

        return _Capture

    file = tmp_path / "odd.avi"
    file.write_bytes(b"x")
    bgr = np.zeros((4, 6, 3), np.uint8)
    cases = [
        ([bgr, np.zeros((4, 7, 3), np.uint8)], r"odd\.avi: frame 1 has shape \(4, 7, 3\) but frame 0 has \(4, 6, 3\)"),
        ([np.zeros((4, 6), np.float32)], r"odd\.avi: frame 0 has pixel type float32"),
        ([np.zeros((4, 6, 2), np.uint8)], r"odd\.avi: frame 0 has an unsupported layout \(4, 6, 2\)"),
    ]
    for frames, match in cases:
        monkeypatch.setattr(V.cv2, "VideoCapture", capture_of(frames))
        with pytest.raises(VideoDecodeError, match=match):
            read_video(file, in_process=True)
    # grey and BGRA frames come back as RGB
    bgra = np.zeros((4, 6, 4), np.uint8)
    bgra[..., 0] = 200  # blue
    monkeypatch.setattr(V.cv2, "VideoCapture", capture_of([bgra, np.full((4, 6), 7, np.uint8)]))
    frames, fps = read_video(file, in_process=True)
    assert frames.shape == (2, 4, 6, 3) and fps == 25.0
    assert (frames[0, ..., 2] == 200).all() and (frames[0, ..., :2] == 0).all() and (frames[1] == 7).all()


def test_child_metadata_that_is_not_an_object(ido_path):
    with pytest.raises(VideoDecodeError, match="metadata is not a JSON object"):
        read_video(ido_path, decoder_command=_decoder_writing("[1, 2]"))


def test_decode_error_pickles():
    err = VideoDecodeError("/x/a.avi", "boom", -6)
    back = pickle.loads(pickle.dumps(err))
    assert isinstance(back, VideoDecodeError)
    assert (back.path, back.reason, back.exit_status, str(back)) == (
        "/x/a.avi",
        "boom",
        -6,
        "cannot decode video /x/a.avi: boom",
    )


# --------------------------------------------------------------------------------------------
# background subtraction on a synthetic clip (exact reference)
# --------------------------------------------------------------------------------------------


def _synthetic_clip(t=12, h=24, w=56, seed=0):
    """Textured static background, a flat-coloured 14x8 block walking left to right."""
    rng = np.random.default_rng(seed)
    background = rng.integers(60, 120, size=(h, w, 3)).astype(np.uint8)
    frames = np.repeat(background[None], t, axis=0)
    truth = np.zeros((t, h, w), bool)
    for i in range(t):
        x0 = 1 + 4 * i
        frames[i, 5:19, x0 : x0 + 8] = (230, 20, 200)
        truth[i, 5:19, x0 : x0 + 8] = True
    frames = frames.astype(np.int16) + rng.integers(-3, 4, size=frames.shape)  # sensor noise
    return np.clip(frames, 0, 255).astype(np.uint8), truth


def test_median_against_per_pixel_reference():
    frames, _ = _synthetic_clip(t=6, h=8, w=20, seed=1)
    frames[2, 3, 4] = (0, 0, 0)
    got = masks_from_frames(frames, "median", open_radius=0, close_radius=0, keep_largest=False)
    t, h, w, c = frames.shape
    for y in range(h):
        for x in range(w):
            med = [
                float(np.median([int(frames[s, y, x, ch]) for s in range(t)])) for ch in range(c)
            ]
            for s in range(t):
                diff = max(abs(int(frames[s, y, x, ch]) - med[ch]) for ch in range(c))
                assert bool(got[s, y, x]) == (diff > V.MEDIAN_THRESHOLD)


@pytest.mark.parametrize("method", ["median", "mog2", "knn"])
def test_methods_recover_synthetic_walker(method):
    frames, truth = _synthetic_clip()
    got = masks_from_frames(frames, method)
    assert got.shape == truth.shape and got.dtype == torch.bool
    assert _mean_iou(got, torch.from_numpy(truth)) > 0.9


def test_grey_frames_and_tensor_input():
    frames, truth = _synthetic_clip()
    grey = frames.mean(axis=-1).astype(np.uint8)
    got = masks_from_frames(torch.from_numpy(grey), "median", median_threshold=20)
    assert _mean_iou(got, torch.from_numpy(truth)) > 0.9


def test_mog2_shadows_are_dropped():
    # a shadow: the background darkened by 30 % with its chromaticity kept, moving like a person
    rng = np.random.default_rng(2)
    background = rng.integers(150, 200, size=(20, 40, 3)).astype(np.float64)
    frames = np.repeat(background[None], 10, axis=0)
    for i in range(10):
        frames[i, 10:18, 3 * i : 3 * i + 6] *= 0.7
    frames = frames.astype(np.uint8)
    raw = dict(open_radius=0, close_radius=0, keep_largest=False)
    dropped = masks_from_frames(frames, "mog2", shadow_threshold=0.5, **raw)
    assert dropped.float().mean() < 0.01  # classified as shadow (127) and dropped
    kept = masks_from_frames(frames, "mog2", shadow_threshold=0.8, **raw)
    assert kept.float().mean() > 0.03  # 0.7 < 0.8: not a shadow any more, so foreground


# --------------------------------------------------------------------------------------------
# background subtraction on the Weizmann video vs the dataset's own masks
# --------------------------------------------------------------------------------------------

# Measured mean IoU on ido_walk with the defaults (OpenCV 4.10): median 0.926, mog2 0.924,
# knn 0.887. The bounds leave a margin for other OpenCV builds.
IOU_BOUNDS = {"median": 0.85, "mog2": 0.85, "knn": 0.8}


@pytest.mark.parametrize("method", ["median", "mog2", "knn"])
def test_ido_walk_iou(ido_video, ido_truth, method):
    masks = masks_from_frames(ido_video.frames, method)
    assert masks.shape == ido_truth.shape == (43, 144, 180)
    iou = _mean_iou(masks, ido_truth)
    assert iou >= 0.7
    assert iou >= IOU_BOUNDS[method], f"{method}: mean IoU {iou:.3f}"


def test_mog2_two_pass_beats_single_pass(ido_video, ido_truth):
    learnt = _mean_iou(masks_from_frames(ido_video.frames, "mog2"), ido_truth)
    single = _mean_iou(masks_from_frames(ido_video.frames, "mog2", warmup=0), ido_truth)
    assert learnt > single + 0.3  # measured 0.92 vs 0.10


def test_masks_from_video_end_to_end(ido_path, ido_video, ido_truth):
    masks = masks_from_video(ido_path, "median", in_process=True)
    assert torch.equal(masks, masks_from_frames(ido_video.frames, "median"))
    assert _mean_iou(masks, ido_truth) >= 0.7
    few = masks_from_video(ido_path, "mog2", max_frames=20, in_process=True, history=20)
    assert few.shape == (20, 144, 180)


def test_masks_from_frames_errors():
    frames, _ = _synthetic_clip(t=3)
    with pytest.raises(ConfigError, match="method must be one of median, mog2, knn, got 'gmm'"):
        masks_from_frames(frames, "gmm")
    with pytest.raises(DTypeError, match="frames must be uint8.*float32"):
        masks_from_frames(frames.astype(np.float32))
    with pytest.raises(DTypeError, match="numpy array or torch tensor, got list"):
        masks_from_frames([frames])
    msg = r"frames must have shape \(T, H, W, 3\) or \(T, H, W\), got \(3, 24, 40, 4\)"
    with pytest.raises(ShapeError, match=msg):
        masks_from_frames(np.zeros((3, 24, 40, 4), np.uint8))
    with pytest.raises(InputError, match="at least one non-empty frame"):
        masks_from_frames(np.zeros((0, 24, 30, 3), np.uint8))
    with pytest.raises(ConfigError, match=r"median_threshold must lie in \[0, 255\)"):
        masks_from_frames(frames, "median", median_threshold=-1)
    with pytest.raises(ConfigError, match="history must be a positive integer, got 0"):
        masks_from_frames(frames, "mog2", history=0)
    with pytest.raises(ConfigError, match="var_threshold must be positive, got 0"):
        masks_from_frames(frames, "knn", var_threshold=0)
    with pytest.raises(ConfigError, match=r"shadow_threshold must lie in \(0, 1\], got 1.5"):
        masks_from_frames(frames, "mog2", shadow_threshold=1.5)
    with pytest.raises(ConfigError, match="warmup must be a non-negative integer, got -1"):
        masks_from_frames(frames, "knn", warmup=-1)
    with pytest.raises(ConfigError, match="open_radius"):
        masks_from_frames(frames, "median", open_radius=-1)


def test_documented_module_command_line(ido_path, monkeypatch):
    # `python -m motionbase.vision.video --decode FILE --out DIR` is the decoder's public form
    root = str(Path(V.__file__).resolve().parents[2])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    frames, fps = read_video(
        ido_path, max_frames=2, decoder_command=[sys.executable, "-m", "motionbase.vision.video"]
    )
    assert frames.shape == (2, 144, 180, 3) and fps == 25.0
