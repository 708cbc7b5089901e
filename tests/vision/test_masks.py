"""Tests of motionbase.vision.masks: mask folders, Weizmann .mat, GIFs, morphology, components."""
from __future__ import annotations

import re
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from motionbase.errors import (
    ConfigError,
    DataNotFoundError,
    DTypeError,
    InputError,
    MotionbaseError,
    ShapeError,
)
from motionbase.vision import masks as M
from motionbase.vision.masks import (
    MaskCleaner,
    clean_mask,
    largest_component,
    list_weizmann_sequences,
    load_gif_masks,
    load_mask_folder,
    load_weizmann_masks,
    natural_sort_key,
    save_mask_folder,
)


def _random_masks(shape, p, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) < p


def _write(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(path.suffix, image)
    assert ok
    buf.tofile(path)


# --------------------------------------------------------------------------------------------
# natural order
# --------------------------------------------------------------------------------------------


def test_natural_sort_key_orders_numbers_numerically():
    names = ["frame10.png", "frame2.png", "frame1.png", "frame100.png", "frame21.png"]
    got = sorted(names, key=natural_sort_key)
    # reference: sort by the integer in the name
    want = sorted(names, key=lambda n: int(re.search(r"\d+", n).group()))
    assert got == want
    assert sorted(names) != want  # plain string order differs, so the test can fail


def test_natural_sort_key_mixed_text_and_ties():
    names = ["b2.png", "a10.png", "A3.png", "a3_1.png", "frame01.png", "frame1.png", "x.png"]
    got = sorted(names, key=natural_sort_key)
    assert got.index("A3.png") < got.index("a10.png") < got.index("b2.png")
    assert got.index("A3.png") < got.index("a3_1.png")
    # "frame01" and "frame1" have the same number: the full name decides, deterministically
    assert got.index("frame01.png") < got.index("frame1.png")
    assert sorted(reversed(names), key=natural_sort_key) == got


# --------------------------------------------------------------------------------------------
# folders: round trip, order, formats
# --------------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path):
    masks = _random_masks((5, 9, 13), 0.4, seed=0)
    files = save_mask_folder(masks, tmp_path / "out")
    assert [f.name for f in files] == [f"frame{t:04d}.png" for t in range(5)]
    back = load_mask_folder(tmp_path / "out")
    assert back.dtype == torch.bool and back.shape == (5, 9, 13)
    assert torch.equal(back, masks)
    # the files are 8-bit 0/255 single-channel PNGs
    img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.ndim == 2
    assert set(np.unique(img)) <= {0, 255}
    assert np.array_equal(img == 255, masks[0].numpy())


def test_save_integer_masks_prefix_and_many_frames(tmp_path, device):
    masks = _random_masks((12, 4, 5), 0.5, seed=1).to(torch.uint8).to(device)
    files = save_mask_folder(masks, tmp_path / "a" / "b", prefix="sil_")
    assert files[0].name == "sil_0000.png" and files[-1].name == "sil_0011.png"
    assert torch.equal(load_mask_folder(tmp_path / "a" / "b"), masks.cpu().bool())


def test_save_index_width_grows_with_length(tmp_path, monkeypatch):
    masks = _random_masks((12, 3, 3), 0.5, seed=12)
    files = save_mask_folder(masks[:3], tmp_path / "short")
    assert [f.name for f in files] == ["frame0000.png", "frame0001.png", "frame0002.png"]
    # width = max(MIN_INDEX_DIGITS, digits of T - 1): with a minimum of 1, 12 frames need 2 digits
    monkeypatch.setattr(M, "MIN_INDEX_DIGITS", 1)
    files = save_mask_folder(masks, tmp_path / "long")
    assert files[0].name == "frame00.png" and files[-1].name == "frame11.png"
    assert sorted(f.name for f in files) == [f.name for f in files]
    assert torch.equal(load_mask_folder(tmp_path / "long"), masks)


def test_save_refuses_folder_with_images_unless_exist_ok(tmp_path):
    masks = _random_masks((3, 4, 4), 0.5, seed=2)
    save_mask_folder(masks, tmp_path)
    with pytest.raises(InputError, match=r"already holds 3 image file\(s\).*exist_ok=True"):
        save_mask_folder(masks[:2], tmp_path)
    save_mask_folder(~masks, tmp_path, exist_ok=True)
    assert torch.equal(load_mask_folder(tmp_path), ~masks)


def test_save_errors(tmp_path):
    with pytest.raises(ShapeError, match=r"masks must have shape \(T, H, W\), got \(4, 4\)"):
        save_mask_folder(torch.zeros(4, 4, dtype=torch.bool), tmp_path)
    with pytest.raises(DTypeError, match="bool or integer tensor.*torch.float32"):
        save_mask_folder(torch.zeros(1, 4, 4), tmp_path)
    with pytest.raises(DTypeError, match="must be a torch.Tensor, got ndarray"):
        save_mask_folder(np.zeros((1, 4, 4), bool), tmp_path)
    with pytest.raises(InputError, match="plain file-name prefix"):
        save_mask_folder(torch.zeros(1, 4, 4, dtype=torch.bool), tmp_path, prefix="a/b")
    file = tmp_path / "file.txt"
    file.write_text("x")
    with pytest.raises(InputError, match="it is a file, not a folder"):
        save_mask_folder(torch.zeros(1, 4, 4, dtype=torch.bool), file)


def test_load_uses_natural_order(tmp_path):
    # frame t has exactly t foreground pixels; names unpadded so string order is wrong
    order = [7, 1, 12, 3, 10, 2, 11, 5, 9, 4, 8, 6]
    for t in order:
        img = np.zeros((4, 4), np.uint8)
        img.flat[:t] = 255
        _write(tmp_path / f"frame{t}.png", img)
    masks = load_mask_folder(tmp_path)
    assert masks.sum(dim=(1, 2)).tolist() == list(range(1, 13))


def test_non_image_files_ignored(tmp_path):
    save_mask_folder(_random_masks((3, 5, 6), 0.5, seed=3), tmp_path)
    (tmp_path / "README.txt").write_text("not an image")
    (tmp_path / "meta.json").write_text("{}")
    (tmp_path / ".DS_Store").write_bytes(b"\x00\x01junk")
    (tmp_path / "._frame0000.png").write_bytes(b"AppleDouble junk")  # hidden: ignored
    (tmp_path / "sub.png").mkdir()  # a folder with an image name: ignored
    _write(tmp_path / "sub.png" / "frame9.png", np.zeros((2, 2), np.uint8))
    assert load_mask_folder(tmp_path).shape == (3, 5, 6)


def test_upper_case_extensions_read(tmp_path):
    _write(tmp_path / "a1.PNG", np.full((3, 3), 255, np.uint8))
    _write(tmp_path / "a2.png", np.zeros((3, 3), np.uint8))
    got = load_mask_folder(tmp_path)
    assert got.shape == (2, 3, 3) and got[0].all() and not got[1].any()


def test_sixteen_bit_png(tmp_path):
    values = np.array([[0, 1, 200, 25700], [25701, 40000, 65535, 256]], np.uint16)
    _write(tmp_path / "m.png", values)
    assert cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    got = load_mask_folder(tmp_path)[0].numpy()
    assert np.array_equal(got, values > 0)
    # an 8-bit threshold of 100 is 100 * 257 = 25700 on the 16-bit scale
    got = load_mask_folder(tmp_path, threshold=100)[0].numpy()
    want = np.array([[v > 25700 for v in row] for row in values.tolist()])
    assert np.array_equal(got, want)


def test_rgb_and_rgba_masks(tmp_path):
    rng = np.random.default_rng(4)
    bgr = rng.integers(0, 3, size=(6, 7, 3)).astype(np.uint8) * 100  # values 0, 100, 200
    _write(tmp_path / "c1.png", bgr)
    bgra = np.concatenate([bgr, rng.integers(0, 2, size=(6, 7, 1)).astype(np.uint8) * 255], axis=2)
    bgra[0, 0] = (0, 0, 0, 255)  # opaque black: background
    bgra[0, 1] = (255, 255, 255, 0)  # transparent white: background
    _write(tmp_path / "c2.png", bgra)
    for threshold in (None, 150):
        got = load_mask_folder(tmp_path, threshold=threshold).numpy()
        level = 0 if threshold is None else threshold
        # reference: per-pixel loop, any colour channel above the level; alpha 0 is background
        want1 = np.zeros((6, 7), bool)
        want2 = np.zeros((6, 7), bool)
        for y in range(6):
            for x in range(7):
                want1[y, x] = any(int(c) > level for c in bgr[y, x])
                want2[y, x] = any(int(c) > level for c in bgra[y, x, :3]) and bgra[y, x, 3] > 0
        assert np.array_equal(got[0], want1)
        assert np.array_equal(got[1], want2)


def test_jpeg_default_threshold(tmp_path):
    truth = np.zeros((40, 48), np.uint8)
    truth[8:30, 12:35] = 255
    ok, buf = cv2.imencode(".jpg", truth, [cv2.IMWRITE_JPEG_QUALITY, 75])
    buf.tofile(tmp_path / "f1.jpg")
    decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    got = load_mask_folder(tmp_path)[0].numpy()
    assert np.array_equal(got, decoded > M.JPEG_THRESHOLD)
    inter = (got & (truth > 0)).sum()
    union = (got | (truth > 0)).sum()
    assert inter / union > 0.97
    # with threshold 0 the compression ringing leaks into the background
    loose = load_mask_folder(tmp_path, threshold=0)[0].numpy()
    assert loose.sum() > (truth > 0).sum()


def test_mixed_grey_and_colour_same_size_ok(tmp_path):
    _write(tmp_path / "f1.png", np.full((3, 4), 9, np.uint8))
    _write(tmp_path / "f2.png", np.zeros((3, 4, 3), np.uint8))
    got = load_mask_folder(tmp_path)
    assert got.shape == (2, 3, 4) and got[0].all() and not got[1].any()


# --------------------------------------------------------------------------------------------
# folders: errors
# --------------------------------------------------------------------------------------------


def test_mixed_sizes_error_names_sizes_and_file(tmp_path):
    _write(tmp_path / "f1.png", np.zeros((4, 5), np.uint8))
    _write(tmp_path / "f2.png", np.zeros((4, 5), np.uint8))
    _write(tmp_path / "f3.png", np.zeros((6, 5), np.uint8))
    _write(tmp_path / "f4.png", np.zeros((7, 5), np.uint8))
    with pytest.raises(InputError, match=r"f1\.png is 4x5 \(HxW\) but .*f3\.png is 6x5"):
        load_mask_folder(tmp_path)


def test_missing_folder(tmp_path):
    with pytest.raises(DataNotFoundError, match="nope does not exist"):
        load_mask_folder(tmp_path / "nope")
    with pytest.raises(FileNotFoundError):  # the builtin family still catches it
        load_mask_folder(tmp_path / "nope")


def test_path_is_a_file(tmp_path):
    file = tmp_path / "f.png"
    _write(file, np.zeros((2, 2), np.uint8))
    with pytest.raises(InputError, match="is not a folder"):
        load_mask_folder(file)


def test_empty_folder_and_folder_without_images(tmp_path):
    with pytest.raises(InputError, match="holds no image file"):
        load_mask_folder(tmp_path)
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(InputError, match=r"holds no image file \(looked for .*\.png"):
        load_mask_folder(tmp_path)


def test_corrupt_png_error_names_file(tmp_path):
    save_mask_folder(_random_masks((2, 4, 4), 0.5, seed=5), tmp_path)
    (tmp_path / "frame0001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    with pytest.raises(InputError, match=r"cannot decode mask image .*frame0001\.png"):
        load_mask_folder(tmp_path)


def test_truncated_png_prints_nothing_and_quotes_the_decoder(tmp_path, capfd):
    """libpng writes "libpng error: ..." straight to file descriptor 2: the loader keeps that off
    the terminal (a CLI prints exactly one line) and quotes it in the error instead."""
    save_mask_folder(_random_masks((3, 8, 8), 0.5, seed=6), tmp_path)
    whole = (tmp_path / "frame0001.png").read_bytes()
    (tmp_path / "frame0001.png").write_bytes(whole[: len(whole) - 20])
    capfd.readouterr()
    with pytest.raises(InputError, match=r"frame0001\.png: not a valid \.png image \(the decoder said: libpng error: "
                                         r"PNG input buffer is incomplete\)"):
        load_mask_folder(tmp_path)
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")
    # file descriptor 2 works again afterwards (it was restored, not left pointing at a file)
    import os

    os.write(2, b"still here\n")
    assert capfd.readouterr().err == "still here\n"


def test_image_too_large_for_opencv_is_an_input_error(tmp_path, capfd):
    """A 100-byte PNG whose header claims 40000 x 40000 pixels: OpenCV refuses it (cv2.error)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", 40000, 40000, 8, 0, 0, 0, 0)
    (tmp_path / "f.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0"))
                                     + chunk(b"IEND", b""))
    with pytest.raises(InputError, match=r"f\.png: not a valid \.png image \(the decoder said: .*CV_IO_MAX_IMAGE_PIXELS"):
        load_mask_folder(tmp_path)
    assert capfd.readouterr().err == ""


def test_empty_image_file_error(tmp_path):
    (tmp_path / "frame5.jpg").write_bytes(b"")
    with pytest.raises(InputError, match=r"frame5\.jpg: the file is empty"):
        load_mask_folder(tmp_path)


def test_threshold_errors(tmp_path):
    _write(tmp_path / "f.png", np.zeros((2, 2), np.uint8))
    with pytest.raises(ConfigError, match=r"threshold must lie in \[0, 255\].*got -1"):
        load_mask_folder(tmp_path, threshold=-1)
    with pytest.raises(ConfigError, match="threshold must be a number.*'x'"):
        load_mask_folder(tmp_path, threshold="x")


def test_errors_are_motionbase_errors():
    assert issubclass(InputError, MotionbaseError) and issubclass(InputError, ValueError)


# --------------------------------------------------------------------------------------------
# Weizmann
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def weizmann_mat(real_root) -> Path:
    return real_root / "weizmann" / "original_masks.mat"


def test_weizmann_daria_walk(weizmann_mat):
    import scipy.io

    masks = load_weizmann_masks(weizmann_mat, "daria_walk")
    assert masks.shape == (84, 144, 180) and masks.dtype == torch.bool
    raw = scipy.io.loadmat(str(weizmann_mat))["original_masks"][0, 0]["daria_walk"]
    assert raw.shape == (144, 180, 84)
    for t in range(raw.shape[2]):  # reference: frame by frame from the (H, W, T) layout
        assert np.array_equal(masks[t].numpy(), raw[:, :, t] == 1)
    # the README: the actor is 65-76 px tall
    rows = masks.any(dim=2)
    heights = [int(r.nonzero().max() - r.nonzero().min() + 1) for r in rows if r.any()]
    assert 55 <= np.median(heights) <= 85


def test_weizmann_list(weizmann_mat):
    names = list_weizmann_sequences(weizmann_mat)
    assert len(names) == 93
    assert names == sorted(names)
    assert {"daria_walk", "ido_walk", "lena_run1", "lena_run2", "eli_jack"} <= set(names)
    assert sum(n.endswith("_walk") or n.startswith("lena_walk") for n in names) == 10


def test_weizmann_unknown_name(weizmann_mat):
    msg = r"no sequence 'ido_wlak'; 93 sequences, e\.g\. .*ido_walk"
    with pytest.raises(InputError, match=msg):
        load_weizmann_masks(weizmann_mat, "ido_wlak")


def test_weizmann_missing_and_bad_files(tmp_path):
    with pytest.raises(DataNotFoundError, match="missing.mat does not exist"):
        load_weizmann_masks(tmp_path / "missing.mat", "ido_walk")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"this is not a MAT file at all" * 10)
    with pytest.raises(InputError, match=r"cannot read .*bad\.mat as a MATLAB \.mat file"):
        list_weizmann_sequences(bad)


def test_weizmann_wrong_mat_content(tmp_path):
    import scipy.io

    other = tmp_path / "other.mat"
    scipy.io.savemat(str(other), {"something": np.zeros((2, 2))})
    with pytest.raises(InputError, match="has no variable 'original_masks'"):
        list_weizmann_sequences(other)
    flat = tmp_path / "flat.mat"
    scipy.io.savemat(str(flat), {"original_masks": np.zeros((2, 2))})
    with pytest.raises(InputError, match=r"must be a 1x1 struct of sequences, got .*\(2, 2\)"):
        list_weizmann_sequences(flat)
    two_d = tmp_path / "two_d.mat"
    scipy.io.savemat(str(two_d), {"original_masks": {"a_walk": np.ones((3, 4), np.uint8)}})
    msg = r"'a_walk' must be an \(H, W, T\) array, got shape \(3, 4\)"
    with pytest.raises(InputError, match=msg):
        load_weizmann_masks(two_d, "a_walk")


def test_weizmann_synthetic_struct_round_trip(tmp_path):
    import scipy.io

    rng = np.random.default_rng(6)
    seq = (rng.random((5, 6, 3)) < 0.5).astype(np.uint8)  # (H, W, T)
    path = tmp_path / "mini.mat"
    scipy.io.savemat(str(path), {"original_masks": {"zz_walk": seq, "aa_run": seq[:, :, :1]}})
    assert list_weizmann_sequences(path) == ["aa_run", "zz_walk"]
    got = load_weizmann_masks(path, "zz_walk")
    assert got.shape == (3, 5, 6)
    for t in range(3):
        assert np.array_equal(got[t].numpy(), seq[:, :, t] == 1)


# --------------------------------------------------------------------------------------------
# GIF
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name,frames", [("nm", 60), ("bg", 47), ("cl", 63)])
def test_casia_gifs(real_root, name, frames):
    masks = load_gif_masks(real_root / "casia_b_opengait" / f"{name}.gif")
    assert masks.shape == (frames, 128, 128) and masks.dtype == torch.bool
    assert masks.any(dim=(1, 2)).all()  # a person in every frame
    # README: aligned silhouettes, centroid x about 62-66, the body spans the full height
    ys, xs = torch.meshgrid(torch.arange(128.0), torch.arange(128.0), indexing="ij")
    area = masks.sum(dim=(1, 2)).double()
    cx = (masks * xs).sum(dim=(1, 2)) / area
    assert ((cx > 58) & (cx < 70)).all()
    rows = masks.any(dim=2)
    assert (rows.sum(dim=1) > 110).all()


def test_gif_threshold_against_reference(tmp_path):
    rng = np.random.default_rng(7)
    levels = np.array([0, 60, 127, 128, 129, 200, 255], np.uint8)
    frames = [levels[rng.integers(0, len(levels), size=(9, 11))] for _ in range(4)]
    frames[2][:] = 0  # a frame that differs only partly from the others
    frames[2][0, 0] = 255
    path = tmp_path / "anim.gif"
    images = [Image.fromarray(f, mode="L") for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=40, loop=0)
    masks = load_gif_masks(path)
    assert masks.shape == (4, 9, 11)
    for t, f in enumerate(frames):  # reference: per-pixel grey >= 128
        want = np.array([[int(v) >= 128 for v in row] for row in f])
        assert np.array_equal(masks[t].numpy(), want)
    strict = load_gif_masks(path, threshold=200)
    assert np.array_equal(strict[0].numpy(), frames[0] > 200)


def test_gif_errors(tmp_path):
    with pytest.raises(DataNotFoundError, match="x.gif does not exist"):
        load_gif_masks(tmp_path / "x.gif")
    bad = tmp_path / "bad.gif"
    bad.write_bytes(b"GIF89a but then nothing sensible")
    with pytest.raises(InputError, match=r"cannot read .*bad\.gif as an image"):
        load_gif_masks(bad)
    with pytest.raises(ConfigError, match=r"threshold must lie in \[0, 255\]"):
        load_gif_masks(bad, threshold=300)


# --------------------------------------------------------------------------------------------
# connected components and morphology: references written here
# --------------------------------------------------------------------------------------------


def _ref_largest(frame: np.ndarray) -> np.ndarray:
    """BFS flood fill with 8-connectivity; ties go to the component met first in raster order."""
    h, w = frame.shape
    seen = np.zeros_like(frame, dtype=bool)
    best: list[tuple[int, int]] = []
    for y in range(h):
        for x in range(w):
            if not frame[y, x] or seen[y, x]:
                continue
            comp = []
            queue = deque([(y, x)])
            seen[y, x] = True
            while queue:
                cy, cx = queue.popleft()
                comp.append((cy, cx))
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        ny, nx = cy + dy, cx + dx
                        if 0 <= ny < h and 0 <= nx < w and frame[ny, nx] and not seen[ny, nx]:
                            seen[ny, nx] = True
                            queue.append((ny, nx))
            if len(comp) > len(best):
                best = comp
    out = np.zeros_like(frame, dtype=bool)
    for y, x in best:
        out[y, x] = True
    return out


def _ref_disc(r):
    span = range(-r, r + 1)
    return [(dy, dx) for dy in span for dx in span if dy * dy + dx * dx <= r * r]


def _ref_erode(frame, r):
    h, w = frame.shape
    out = np.zeros_like(frame)
    for y in range(h):
        for x in range(w):
            # all in-image neighbours under the disc are set (outside pixels are ignored)
            out[y, x] = all(
                frame[y + dy, x + dx]
                for dy, dx in _ref_disc(r)
                if 0 <= y + dy < h and 0 <= x + dx < w
            )
    return out


def _ref_dilate(frame, r):
    h, w = frame.shape
    out = np.zeros_like(frame)
    for y in range(h):
        for x in range(w):
            out[y, x] = any(
                frame[y + dy, x + dx]
                for dy, dx in _ref_disc(r)
                if 0 <= y + dy < h and 0 <= x + dx < w
            )
    return out


def _ref_clean(frame, open_r, close_r, keep_largest):
    f = frame.copy()
    if open_r:
        f = _ref_dilate(_ref_erode(f, open_r), open_r)
    if close_r:
        f = _ref_erode(_ref_dilate(f, close_r), close_r)
    return _ref_largest(f) if keep_largest else f


def test_largest_component_against_flood_fill(device):
    masks = _random_masks((4, 12, 15), 0.35, seed=8)
    masks[3] = False  # an empty frame stays empty
    got = largest_component(masks.to(device))
    assert got.device.type == device.type and got.dtype == torch.bool
    for t in range(4):
        assert np.array_equal(got[t].cpu().numpy(), _ref_largest(masks[t].numpy()))
    assert not got[3].any()


def test_largest_component_batched_equals_per_frame_and_shapes():
    masks = _random_masks((2, 3, 10, 11), 0.4, seed=9)
    got = largest_component(masks)
    assert got.shape == masks.shape
    for i in range(2):
        for j in range(3):
            assert torch.equal(got[i, j], largest_component(masks[i, j]))  # (H, W) input
    ints = largest_component(masks.to(torch.int32))
    assert torch.equal(ints, got)


def test_largest_component_tie_and_diagonal():
    frame = torch.zeros(6, 8, dtype=torch.bool)
    frame[4:6, 5:7] = True  # 4 pixels, later in raster order
    frame[0, 0] = frame[1, 1] = frame[2, 2] = frame[3, 3] = True  # 4 pixels diagonally connected
    got = largest_component(frame)
    assert np.array_equal(got.numpy(), _ref_largest(frame.numpy()))
    assert got[0, 0] and got[3, 3] and not got[4, 5]


@pytest.mark.parametrize(
    "open_r,close_r,keep",
    [(0, 0, False), (1, 0, False), (0, 1, False), (1, 2, False), (2, 1, True), (1, 2, True)],
)
def test_clean_mask_against_naive_morphology(open_r, close_r, keep):
    masks = _random_masks((3, 13, 14), 0.55, seed=10 + open_r + 3 * close_r)
    masks[0, :, 0] = True  # touching the border
    got = clean_mask(masks, open_r, close_r, keep_largest=keep)
    for t in range(3):
        want = _ref_clean(masks[t].numpy(), open_r, close_r, keep)
        assert np.array_equal(got[t].numpy(), want), (open_r, close_r, keep, t)


def test_clean_mask_removes_specks_and_fills_holes(device):
    frame = torch.zeros(1, 20, 20, dtype=torch.bool)
    frame[0, 4:16, 6:14] = True  # the body
    frame[0, 9, 9] = False  # a pin hole
    frame[0, 1, 1] = True  # a speck
    frame[0, 18, 2:5] = True  # a thin line
    got = clean_mask(frame.to(device), open_radius=1, close_radius=1)
    assert got.device.type == device.type
    want = torch.zeros_like(frame)
    want[0, 4:16, 6:14] = True
    # the radius-1 disc is a plus sign: opening with it rounds off the four corners
    want[0, 4, 6] = want[0, 4, 13] = want[0, 15, 6] = want[0, 15, 13] = False
    assert torch.equal(got.cpu(), want)


def test_mask_cleaner_module_equals_function():
    masks = _random_masks((2, 10, 12), 0.5, seed=11)
    module = MaskCleaner(open_radius=1, close_radius=2)
    assert torch.equal(module(masks), clean_mask(masks, 1, 2))
    assert "open_radius=1, close_radius=2" in repr(module)
    assert list(module.parameters()) == []


def test_clean_and_components_errors():
    with pytest.raises(ConfigError, match="open_radius must be a non-negative integer.*-1"):
        clean_mask(torch.zeros(3, 3, dtype=torch.bool), open_radius=-1)
    with pytest.raises(ConfigError, match="close_radius must be a non-negative integer.*1.5"):
        clean_mask(torch.zeros(3, 3, dtype=torch.bool), close_radius=1.5)
    with pytest.raises(ConfigError, match="open_radius"):
        MaskCleaner(open_radius=-2)
    with pytest.raises(DTypeError, match=r"mask must be a bool or integer tensor.*torch\.float64"):
        largest_component(torch.zeros(3, 3, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"mask must have at least 2 dimensions, got shape \(5,\)"):
        clean_mask(torch.zeros(5, dtype=torch.bool))
    with pytest.raises(DTypeError, match="mask must be a torch.Tensor, got list"):
        largest_component([[1, 0]])


def test_empty_spatial_size():
    masks = torch.zeros(2, 0, 5, dtype=torch.bool)
    assert largest_component(masks).shape == (2, 0, 5)
    assert clean_mask(masks).shape == (2, 0, 5)
