"""Silhouette masks from the world: image folders, the Weizmann ``.mat`` file, GIFs, clean-up.

Every loader returns a boolean tensor of shape ``(T, H, W)`` on the CPU, ``True`` where the person
is. One rule decides "person" everywhere in this module: a pixel is foreground when its value is
**strictly greater** than the threshold.

Image folders (:func:`load_mask_folder`):

- Files are taken in *natural* order of their names (``frame2`` before ``frame10``); files without
  an image extension (:data:`IMAGE_EXTENSIONS`), hidden files (name starting with ``.``) and
  sub-folders are ignored; a file with an image extension that does not decode is an error
  (:class:`~motionbase.errors.InputError` naming the file; what the image codecs print about it
  goes into that message, not onto the terminal).
- Images are read unchanged (``cv2.IMREAD_UNCHANGED``), so 16-bit PNGs keep their values. The
  threshold is given on the 8-bit scale 0–255; for a 16-bit image it is multiplied by
  :data:`UINT16_SCALE` (65535 / 255 = 257), so the same threshold selects the same fraction of the
  range.
- Colour images: a pixel is foreground when **any colour channel** exceeds the threshold. In an
  image with an alpha channel (grey+alpha, RGBA), fully transparent pixels (alpha 0) are background
  whatever their colour.
- JPEG is lossy: a black background comes back with values of a few grey levels, and edges ring.
  With ``threshold=None`` (the default) a JPEG file is thresholded at :data:`JPEG_THRESHOLD` (127,
  i.e. the mid-grey) and a lossless file (PNG, BMP) at :data:`LOSSLESS_THRESHOLD` (0, i.e. any
  non-zero value). An explicit threshold applies to every file.
"""
from __future__ import annotations

import difflib
import os
import re
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, DataNotFoundError, DTypeError, InputError

__all__ = [
    "IMAGE_EXTENSIONS",
    "JPEG_EXTENSIONS",
    "JPEG_THRESHOLD",
    "LOSSLESS_THRESHOLD",
    "GIF_THRESHOLD",
    "UINT16_SCALE",
    "WEIZMANN_VARIABLE",
    "natural_sort_key",
    "load_mask_folder",
    "save_mask_folder",
    "list_weizmann_sequences",
    "load_weizmann_masks",
    "load_gif_masks",
    "largest_component",
    "clean_mask",
    "MaskCleaner",
]

#: File-name extensions (lower case) read as mask images; every other file in a folder is ignored.
IMAGE_EXTENSIONS: frozenset[str] = frozenset({".png", ".jpg", ".jpeg", ".bmp"})
#: Lossy extensions, thresholded at :data:`JPEG_THRESHOLD` unless a threshold is given.
JPEG_EXTENSIONS: frozenset[str] = frozenset({".jpg", ".jpeg"})
#: Default threshold for JPEG masks (8-bit scale): foreground is value > 127, the mid-grey.
JPEG_THRESHOLD = 127
#: Default threshold for lossless masks (8-bit scale): foreground is any non-zero value.
LOSSLESS_THRESHOLD = 0
#: Default grey threshold of :func:`load_gif_masks`: foreground is grey > 127, i.e. grey >= 128.
GIF_THRESHOLD = 127
#: Largest value on the 8-bit scale on which thresholds are given.
UINT8_MAX = 255
#: Factor from the 8-bit threshold scale to 16-bit pixel values (65535 / 255).
UINT16_SCALE = 257
#: Value written for foreground pixels by :func:`save_mask_folder`.
SAVED_FOREGROUND = 255
#: Minimum number of digits of the frame index in file names written by :func:`save_mask_folder`.
MIN_INDEX_DIGITS = 4
#: The variable of the Weizmann ``original_masks.mat`` file holding one field per sequence.
WEIZMANN_VARIABLE = "original_masks"
#: How many valid names an "unknown sequence" error lists.
_NAMES_IN_ERROR = 8
#: How many characters of the codecs' own messages an error about an undecodable image quotes.
_DECODER_TEXT_CHARS = 300
#: Pixel connectivity of connected components (8 = diagonal neighbours are connected).
CONNECTIVITY = 8

_DIGITS = re.compile(r"(\d+)")


def natural_sort_key(name: str) -> tuple[tuple[str | int, ...], str]:
    """Key that orders file names with embedded numbers naturally (``frame2`` < ``frame10``).

    Digit runs compare as integers and the text between them case-insensitively; the full name
    breaks ties (``frame01`` vs ``frame1``) so the order is total and deterministic.
    """
    # re.split with a capture group alternates text (even positions) and digit runs (odd), so
    # entries at one position always have one type and the tuples compare without TypeError.
    parts = _DIGITS.split(name)
    tokens = tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts))
    return tokens, name


# --------------------------------------------------------------------------------------------
# image folders
# --------------------------------------------------------------------------------------------


def _check_threshold(threshold: float, name: str = "threshold") -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)):
        raise ConfigError(f"{name} must be a number on the 0-255 scale, got {threshold!r}")
    if not 0 <= threshold <= UINT8_MAX:
        raise ConfigError(f"{name} must lie in [0, {UINT8_MAX}] (8-bit scale), got {threshold}")
    return float(threshold)


def _read_image(path: Path) -> np.ndarray:
    """Decode one image file unchanged (any bit depth, any channel count); errors name the file."""
    try:
        data = np.fromfile(path, dtype=np.uint8)  # unlike cv2.imread, works with any path encoding
    except OSError as exc:
        raise InputError(f"cannot read mask image {path}: {exc}") from exc
    if data.size == 0:
        raise InputError(f"cannot decode mask image {path}: the file is empty")
    image, said = _imdecode_quietly(data)
    if image is None:
        why = f"not a valid {path.suffix} image" + (f" (the decoder said: {said})" if said else "")
        raise InputError(f"cannot decode mask image {path}: {why}")
    return image


def _imdecode_quietly(data: np.ndarray) -> tuple[np.ndarray | None, str]:
    """``cv2.imdecode(data, IMREAD_UNCHANGED)``, keeping what the codecs print off the terminal.

    libpng and libjpeg write their complaints ("libpng error: PNG input buffer is incomplete")
    straight to file descriptor 2, so a bad mask would print stray lines above the error that
    names the file. The descriptor is pointed at a temporary file for the call and restored
    afterwards; the text comes back (one line, at most :data:`_DECODER_TEXT_CHARS` characters) for
    the error message. It is dropped when the image decodes. Not for use from several threads at
    once: another thread's writes to descriptor 2 during the call land in the same file.

    Returns:
        ``(image or None, what the decoder said)``.
    """
    if sys.stderr is not None:
        sys.stderr.flush()  # Python's own pending text goes out before the descriptor is moved
    try:
        saved = os.dup(2)
    except OSError:  # no descriptor 2 at all: nothing to keep quiet
        saved = None
    with tempfile.TemporaryFile() as sink:
        if saved is not None:
            os.dup2(sink.fileno(), 2)
        try:
            image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
            problem = ""
        except cv2.error as exc:  # e.g. more pixels than OpenCV's CV_IO_MAX_IMAGE_PIXELS
            image, problem = None, f"OpenCV: {exc.err}" if getattr(exc, "err", "") else str(exc)
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
        sink.seek(0)
        printed = sink.read(_DECODER_TEXT_CHARS).decode("utf-8", errors="replace")
    lines = [ln.strip() for ln in (printed + "\n" + problem).splitlines()]
    return image, " | ".join(ln for ln in lines if ln)[:_DECODER_TEXT_CHARS]


def _image_to_mask(image: np.ndarray, threshold: float, path: Path) -> np.ndarray:
    """(H, W[, C]) uint8/uint16 image -> (H, W) bool; see the module docstring for the rules."""
    if image.dtype == np.uint8:
        level = threshold
    elif image.dtype == np.uint16:
        level = threshold * UINT16_SCALE
    else:
        raise InputError(
            f"mask image {path} has pixel type {image.dtype}; only 8-bit and 16-bit images are read"
        )
    if image.ndim == 2:
        return image > level
    if image.ndim != 3 or image.shape[2] not in (1, 2, 3, 4):
        raise InputError(f"mask image {path} has unsupported layout {image.shape}")
    channels = image.shape[2]
    has_alpha = channels in (2, 4)
    colour = image[..., : channels - 1] if has_alpha else image
    mask = (colour > level).any(axis=2)
    if has_alpha:
        mask &= image[..., -1] > 0
    return mask


def _image_files(folder: Path) -> list[Path]:
    files = [
        p
        for p in folder.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS
    ]
    return sorted(files, key=lambda p: natural_sort_key(p.name))


def load_mask_folder(path: str | Path, threshold: float | None = None) -> torch.Tensor:
    """Read a folder of per-frame mask images into one boolean tensor.

    Args:
        path: the folder. Files are ordered by :func:`natural_sort_key` of their names.
        threshold: foreground is value > ``threshold`` on the 8-bit scale (16-bit images are
            compared against ``threshold * 257``; colour images use the largest colour channel).
            ``None``: :data:`JPEG_THRESHOLD` for JPEG files, :data:`LOSSLESS_THRESHOLD` otherwise.

    Returns:
        Boolean CPU tensor, ``True`` on the person.

    Shapes:
        - output: ``(T, H, W)``, ``T`` = number of image files.

    Raises:
        DataNotFoundError: the folder does not exist.
        InputError: ``path`` is not a folder; it holds no image file; an image file does not decode
            (the message names it); images differ in size (the message names both sizes and the
            first file of the other size).
        ConfigError: ``threshold`` is outside [0, 255].
    """
    folder = Path(path)
    if threshold is not None:
        threshold = _check_threshold(threshold)
    if not folder.exists():
        raise DataNotFoundError(f"mask folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(f"mask folder {folder} is not a folder")
    files = _image_files(folder)
    if not files:
        exts = ", ".join(sorted(IMAGE_EXTENSIONS))
        raise InputError(f"mask folder {folder} holds no image file (looked for {exts})")
    masks: list[np.ndarray] = []
    for file in files:
        if threshold is not None:
            level = threshold
        elif file.suffix.lower() in JPEG_EXTENSIONS:
            level = JPEG_THRESHOLD
        else:
            level = LOSSLESS_THRESHOLD
        mask = _image_to_mask(_read_image(file), level, file)
        if masks and mask.shape != masks[0].shape:
            h0, w0 = masks[0].shape
            h, w = mask.shape
            raise InputError(
                f"mask images differ in size: {files[0].name} is {h0}x{w0} (HxW) but {file} is "
                f"{h}x{w}; every mask of a sequence must have one size"
            )
        masks.append(mask)
    return torch.from_numpy(np.stack(masks))


def _as_numpy_masks(mask: torch.Tensor, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Bool/integer tensor (..., H, W) -> (numpy bool (B, H, W), original shape)."""
    check_tensor(mask, name, min_ndim=2)
    if mask.is_floating_point() or mask.is_complex():
        raise DTypeError(
            f"{name} must be a bool or integer tensor (non-zero = person), got {mask.dtype}; "
            "threshold soft masks first"
        )
    shape = tuple(mask.shape)
    batch = int(np.prod(shape[:-2], dtype=np.int64))
    arr = (mask.detach().cpu() != 0).numpy().reshape((batch,) + shape[-2:])
    return arr, shape


def save_mask_folder(
    masks: torch.Tensor,
    path: str | Path,
    prefix: str = "frame",
    exist_ok: bool = False,
) -> list[Path]:
    """Write masks as 8-bit PNGs (0 background, 255 person), one file per frame.

    Files are named ``{prefix}{t:0Nd}.png`` with ``t`` from 0 and ``N = max(4, digits of T-1)``, so
    both natural and plain string order give the frame order, and :func:`load_mask_folder` reads the
    folder back exactly.

    Args:
        masks: bool or integer tensor, non-zero = person (any device).
        path: output folder, created with its parents when missing.
        prefix: file-name prefix.
        exist_ok: allow writing into a folder that already holds image files (files of the same
            name are overwritten, others kept). Off by default, because stale frames of an earlier,
            longer export would be read back as part of the sequence.

    Returns:
        The written files, in frame order.

    Shapes:
        - masks: ``(T, H, W)``.

    Raises:
        DTypeError: ``masks`` is not a tensor, or is floating point.
        ShapeError: ``masks`` is not 3-D.
        InputError: the folder already holds images and ``exist_ok`` is false; ``path`` is a file;
            a file cannot be written; ``prefix`` contains a path separator.
    """
    check_tensor(masks, "masks", shape=("T", "H", "W"))
    arr, _ = _as_numpy_masks(masks, "masks")
    if "/" in prefix or "\\" in prefix:
        raise InputError(f"prefix must be a plain file-name prefix, got {prefix!r}")
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"cannot write masks to {folder}: it is a file, not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    if not exist_ok:
        existing = _image_files(folder)
        if existing:
            raise InputError(
                f"mask folder {folder} already holds {len(existing)} image file(s) (e.g. "
                f"{existing[0].name}); pass exist_ok=True to write into it anyway"
            )
    digits = max(MIN_INDEX_DIGITS, len(str(max(arr.shape[0] - 1, 0))))
    written: list[Path] = []
    for t, frame in enumerate(arr):
        file = folder / f"{prefix}{t:0{digits}d}.png"
        ok, buf = cv2.imencode(".png", frame.astype(np.uint8) * SAVED_FOREGROUND)
        if not ok:
            raise InputError(f"cannot encode mask frame {t} as PNG for {file}")
        try:
            buf.tofile(file)
        except OSError as exc:
            raise InputError(f"cannot write mask image {file}: {exc}") from exc
        written.append(file)
    return written


# --------------------------------------------------------------------------------------------
# Weizmann original_masks.mat
# --------------------------------------------------------------------------------------------


def _weizmann_struct(mat_path: str | Path) -> np.ndarray:
    import scipy.io  # scipy.io is slow to import and only this reader needs it

    path = Path(mat_path)
    if not path.is_file():
        raise DataNotFoundError(f"Weizmann mask file {path} does not exist")
    try:
        content = scipy.io.loadmat(str(path), variable_names=[WEIZMANN_VARIABLE])
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError, ... on bad files
        raise InputError(f"cannot read {path} as a MATLAB .mat file: {exc}") from exc
    if WEIZMANN_VARIABLE not in content:
        raise InputError(f"{path} has no variable {WEIZMANN_VARIABLE!r}; is it original_masks.mat?")
    struct = content[WEIZMANN_VARIABLE]
    if struct.dtype.names is None or struct.size != 1:
        raise InputError(
            f"{path}: {WEIZMANN_VARIABLE!r} must be a 1x1 struct of sequences, got an array of "
            f"shape {struct.shape} and dtype {struct.dtype}"
        )
    return struct.flat[0]


def list_weizmann_sequences(mat_path: str | Path) -> list[str]:
    """Names of the sequences in a Weizmann ``original_masks.mat`` (e.g. ``"daria_walk"``), sorted.

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: it is not a MAT file with an ``original_masks`` struct.
    """
    return sorted(_weizmann_struct(mat_path).dtype.names)


def load_weizmann_masks(mat_path: str | Path, name: str) -> torch.Tensor:
    """Load the silhouettes of one Weizmann sequence from ``original_masks.mat``.

    The file stores each sequence as a ``uint8`` array ``(H, W, T) = (144, 180, T)`` of 0/1 in
    full-frame image coordinates (it lines up pixel for pixel with the dataset's videos).

    Args:
        mat_path: path to ``original_masks.mat``.
        name: sequence name, the video's file name without ``.avi`` (``"ido_walk"``,
            ``"lena_run1"``).

    Returns:
        Boolean CPU tensor, ``True`` on the person.

    Shapes:
        - output: ``(T, H, W)`` (``(T, 144, 180)`` for the Weizmann data).

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: the file is not a Weizmann mask file; ``name`` is not one of its sequences (the
            message lists the closest and the first valid names); the field is not a 3-D array.
    """
    struct = _weizmann_struct(mat_path)
    names = sorted(struct.dtype.names)
    if name not in names:
        close = difflib.get_close_matches(str(name), names, n=_NAMES_IN_ERROR)
        shown = close or names[:_NAMES_IN_ERROR]
        raise InputError(
            f"{mat_path} has no sequence {name!r}; {len(names)} sequences, e.g. "
            f"{', '.join(shown)} (list them with list_weizmann_sequences)"
        )
    arr = np.asarray(struct[name])
    if arr.ndim != 3:
        raise InputError(
            f"{mat_path}: sequence {name!r} must be an (H, W, T) array, got shape {arr.shape}"
        )
    # (H, W, T) -> (T, H, W)
    return torch.from_numpy(np.ascontiguousarray(np.moveaxis(arr != 0, 2, 0)))


# --------------------------------------------------------------------------------------------
# GIF silhouettes (CASIA-B style)
# --------------------------------------------------------------------------------------------


def load_gif_masks(path: str | Path, threshold: float = GIF_THRESHOLD) -> torch.Tensor:
    """Read every frame of an (animated) GIF of white-on-black silhouettes as masks.

    Frames are composited by Pillow (so frames that only update part of the canvas come back
    whole), converted to grey (ITU-R 601 luma) and thresholded: foreground is grey > ``threshold``.
    The default 127 is the README's "threshold at 128" for anti-aliased edges (grey >= 128).

    Shapes:
        - output: ``(T, H, W)`` bool, ``T`` = number of GIF frames.

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: Pillow cannot read it (the message names the file).
        ConfigError: ``threshold`` is outside [0, 255].
    """
    from PIL import Image, ImageSequence, UnidentifiedImageError

    threshold = _check_threshold(threshold)
    file = Path(path)
    if not file.is_file():
        raise DataNotFoundError(f"GIF file {file} does not exist")
    try:
        with Image.open(file) as image:
            frames = [np.asarray(frame.convert("L")) for frame in ImageSequence.Iterator(image)]
    except (UnidentifiedImageError, OSError, ValueError, EOFError) as exc:
        raise InputError(f"cannot read {file} as an image: {exc}") from exc
    if not frames:
        raise InputError(f"{file} holds no frame")
    return torch.from_numpy(np.stack(frames) > threshold)


# --------------------------------------------------------------------------------------------
# clean-up
# --------------------------------------------------------------------------------------------


def _largest(frame: np.ndarray) -> np.ndarray:
    """(H, W) bool -> its largest 8-connected component; ties go to the first in raster order."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(
        frame.astype(np.uint8), connectivity=CONNECTIVITY
    )
    if count <= 1:  # label 0 is the background
        return np.zeros_like(frame, dtype=bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    tied = np.flatnonzero(areas == areas.max()) + 1
    if tied.size > 1:  # do not rely on OpenCV's labelling order for ties
        flat = labels.ravel()
        first = [int(np.argmax(flat == lab)) for lab in tied]
        best = tied[int(np.argmin(first))]
    else:
        best = tied[0]
    return labels == best


def largest_component(mask: torch.Tensor) -> torch.Tensor:
    """Keep only the largest 8-connected foreground component of every frame.

    Empty frames stay empty; when two components tie for the largest area, the one whose first
    pixel comes first in raster order is kept.

    Args:
        mask: bool or integer tensor, non-zero = foreground (any device).

    Returns:
        Bool tensor on ``mask``'s device.

    Shapes:
        - mask: ``(..., H, W)``, e.g. ``(T, H, W)`` or ``(H, W)``.
        - output: same as ``mask``.

    Raises:
        DTypeError: not a tensor, or a floating-point tensor.
        ShapeError: fewer than 2 dimensions.
    """
    arr, shape = _as_numpy_masks(mask, "mask")
    out = np.stack([_largest(f) for f in arr]) if arr.size else arr.copy()
    return torch.from_numpy(out.reshape(shape)).to(mask.device)


def _disc(radius: int) -> np.ndarray:
    """Structuring element: the pixels (dy, dx) with dx² + dy² <= radius²."""
    offsets = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(offsets, offsets, indexing="ij")
    return (dx * dx + dy * dy <= radius * radius).astype(np.uint8)


def _check_radius(radius: int, name: str) -> int:
    if isinstance(radius, bool) or not isinstance(radius, (int, np.integer)) or radius < 0:
        raise ConfigError(f"{name} must be a non-negative integer (pixels), got {radius!r}")
    return int(radius)


def clean_mask(
    mask: torch.Tensor,
    open_radius: int = 1,
    close_radius: int = 2,
    keep_largest: bool = True,
) -> torch.Tensor:
    """Morphological clean-up of silhouettes: opening, then closing, then the largest component.

    The structuring element is the disc of integer offsets with ``dx² + dy² <= r²``. Opening
    (erode, dilate) removes specks thinner than the disc; closing (dilate, erode) fills gaps and
    holes narrower than it. Pixels outside the image are ignored by both (they never erode a mask
    touching the border nor dilate into it). A radius of 0 skips that step.

    Args:
        mask: bool or integer tensor, non-zero = foreground (any device).
        open_radius: radius of the opening disc in pixels.
        close_radius: radius of the closing disc in pixels.
        keep_largest: keep only the largest 8-connected component (:func:`largest_component`).

    Returns:
        Bool tensor on ``mask``'s device.

    Shapes:
        - mask: ``(..., H, W)``, e.g. ``(T, H, W)``.
        - output: same as ``mask``.

    Raises:
        DTypeError: not a tensor, or a floating-point tensor.
        ShapeError: fewer than 2 dimensions.
        ConfigError: a negative or non-integer radius.
    """
    open_radius = _check_radius(open_radius, "open_radius")
    close_radius = _check_radius(close_radius, "close_radius")
    arr, shape = _as_numpy_masks(mask, "mask")
    if arr.size == 0:
        return torch.from_numpy(arr.reshape(shape).copy()).to(mask.device)
    out = np.empty_like(arr)
    open_k = _disc(open_radius)
    close_k = _disc(close_radius)
    for t, frame in enumerate(arr):
        f = frame.astype(np.uint8)
        # opening: A ∘ B = (A ⊖ B) ⊕ B
        if open_radius:
            f = cv2.morphologyEx(f, cv2.MORPH_OPEN, open_k)
        # closing: A • B = (A ⊕ B) ⊖ B
        if close_radius:
            f = cv2.morphologyEx(f, cv2.MORPH_CLOSE, close_k)
        out[t] = _largest(f.astype(bool)) if keep_largest else f.astype(bool)
    return torch.from_numpy(out.reshape(shape)).to(mask.device)


class MaskCleaner(nn.Module):
    """Module form of :func:`clean_mask` with fixed radii (no parameters, no buffers).

    Shapes:
        - input: ``(..., H, W)`` bool or integer.
        - output: same shape, bool.
    """

    def __init__(self, open_radius: int = 1, close_radius: int = 2, keep_largest: bool = True):
        super().__init__()
        self.open_radius = _check_radius(open_radius, "open_radius")
        self.close_radius = _check_radius(close_radius, "close_radius")
        self.keep_largest = bool(keep_largest)

    def forward(self, mask: torch.Tensor) -> torch.Tensor:
        return clean_mask(mask, self.open_radius, self.close_radius, self.keep_largest)

    def extra_repr(self) -> str:
        return (
            f"open_radius={self.open_radius}, close_radius={self.close_radius}, "
            f"keep_largest={self.keep_largest}"
        )
