"""Seeded fuzzing of every input a user hands motionbase: mocap files, configs, masks, videos, models.

    python benchmarks/fuzz.py [--quick] [--seed 0] [--families asf,amc,...] [--cli 3] [--jobs 2]

For each family the driver writes many bad (and some valid) inputs into a temporary folder, made
from the real files by seeded random edits (``numpy.random.Generator``): byte flips, truncation,
deleted / duplicated / swapped lines, swapped tokens, odd tokens (``nan``, ``1e999``, ``²``, a
5000-digit number, braces), junk lines; plus hand-made cases of every kind the issue lists.

Every input goes through the public API in a worker process (so a decoder that aborts, or a hang,
is counted instead of ending the run) and a sample of them through the command line in a
subprocess (``train.py CONFIG``, ``track.py --masks DIR``, ``track.py --video FILE``, ``track.py
--model BAD.pt``). Each outcome is one of

- **typed**: a :class:`~motionbase.errors.MotionbaseError` whose message names the input (the
  file, folder, key or trial); from the CLI: a non-zero exit with exactly one line on stderr,
  ``PROG: error: ...``, naming it;
- **accepted**: the input is valid (a mutation that kept the file valid, or a valid variant such
  as a 16-bit PNG mask) and was read; from the CLI: exit status 0;
- **failure**: anything else: another exception type, a message that does not name the input, a
  known-bad input accepted, a traceback or more than one line on stderr, a zero exit on bad input,
  a dead worker/child or a hang.

The run prints a Markdown table (family | via | inputs tried | typed errors | accepted | failures),
the machine and the command, then every failure. Exit status 1 when there is a failure.

Downloads are pointed at a closed port on loopback (``MOTIONBASE_CMU_URL``) and the cache at the
temporary folder, so a config naming an unknown CMU trial fails fast and nothing is written outside
the temporary folder.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import shlex
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FAMILIES = ("asf", "amc", "bvh", "yaml", "masks", "video", "checkpoint")
#: Inputs per family: full run and ``--quick``.
SIZES = {"asf": 1000, "amc": 1000, "bvh": 1000, "yaml": 120, "masks": 150, "video": 60, "checkpoint": 150}
QUICK_SIZES = {"asf": 30, "amc": 30, "bvh": 30, "yaml": 12, "masks": 14, "video": 10, "checkpoint": 14}
#: CLI samples per family (full / quick); bvh has no CLI.
CLI_SAMPLES = 3
QUICK_CLI_SAMPLES = 1
CLI_FAMILIES = ("asf", "amc", "yaml", "masks", "video", "checkpoint")
#: Frames kept of the real AMC/BVH files before mutating them (the parsers are linear in length).
HEAD_FRAMES = 60
#: A worker that reports nothing for this long is stuck on its current input.
CASE_TIMEOUT_S = 90.0
#: Wall-clock limit of one CLI run.
CLI_TIMEOUT_S = 180.0
#: The decoder "hang" case: how long the fake decoder sleeps, and the timeout given to read_video.
HANG_SLEEP_S = 60.0
HANG_TIMEOUT_S = 1.0
#: Where downloads go in the run: a closed port on loopback (connection refused at once).
DEAD_URL = "http://127.0.0.1:9"
#: Odd tokens for the token-replacement edit.
ODD_TOKENS = [b"nan", b"-inf", b"inf", b"1e999", b"-1", b"0", b"1e308", b"9" * 5000, b"\xb2", b"-\xb3", b"\xb9\xb2",
              b"abc", b"", b"{", b"}", b"(", b")", b"(0 1", b"1_0", b"0x10", b"-0", b"+5", b"1e-320", b"\x00",
              b"begin", b"end", b":root", b":bonedata", b"JOINT", b"End", b"Site", b"MOTION", b"Frames:",
              b"CHANNELS", b"OFFSET", b"root", b"\xe9t\xe9", b"\xff\xfe"]
#: Extra odd tokens for YAML text.
YAML_TOKENS = [b":", b"- ", b"{", b"[", b"]", b"}", b"\t", b"&a", b"*a", b"*b", b"!!python/object:os.system", b"'",
               b'"', b"? ", b"|", b">", b"%YAML 1.1", b"---", b"...", b"!!binary", b"~", b"<<: *a", b"0o17"]
#: Values for the wrong-type edit of a config key.
ODD_VALUES: list = [-1, 0, -0.5, 0.5, 1.5, float("nan"), float("inf"), float("-inf"), 1e30, "abc", "", [], {}, None,
                    True, [1, 2], {"a": 1}, 10**20, "99_99", "16_15[5:5]"]


# ------------------------------------------------------------------------------------------ cases


@dataclass
class Case:
    """One input. ``must_fail``: True for inputs built to be invalid, False for valid variants,
    None when a random edit may or may not have kept the input valid. ``names``: strings of which
    an error message must contain one (the file, or for configs the key or trial as well)."""

    family: str
    index: int
    label: str
    path: str
    must_fail: bool | None
    names: list[str]
    extra: dict = field(default_factory=dict)


def _fixed_count(n: int, available: int) -> int:
    """How many of a family's hand-made cases a run of ``n`` inputs uses: all of them when ``n`` is at
    least twice their number, else two thirds of ``n`` (the rest are random edits)."""
    return available if n >= 2 * available else min(available, (2 * n) // 3)


def _keep(cases: list, k: int, rng: np.random.Generator) -> list:
    """``k`` of ``cases`` chosen at random, in their order."""
    if k >= len(cases):
        return cases
    return [cases[i] for i in sorted(rng.choice(len(cases), size=k, replace=False).tolist())]


def _lines(b: bytes) -> list[bytes]:
    return b.split(b"\n")


def mutate_bytes(data: bytes, rng: np.random.Generator, tokens: list[bytes] = ODD_TOKENS) -> tuple[bytes, str]:
    """1-3 random edits of a text file's bytes; returns the result and the edits' names."""
    b = bytes(data)
    names = []
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 9))
        if op == 0 and b:
            arr = bytearray(b)
            for _ in range(int(rng.integers(1, 6))):
                arr[int(rng.integers(0, len(arr)))] = int(rng.integers(0, 256))
            b, name = bytes(arr), "flip"
        elif op == 1:
            b, name = b[: int(rng.integers(0, len(b) + 1))], "truncate"
        elif op in (2, 3, 4):
            lines = _lines(b)
            i, j = (int(v) for v in rng.integers(0, len(lines), 2))
            if op == 2:
                del lines[i]
                name = "delete-line"
            elif op == 3:
                lines.insert(i, lines[j])
                name = "duplicate-line"
            else:
                lines[i], lines[j] = lines[j], lines[i]
                name = "swap-lines"
            b = b"\n".join(lines)
        elif op in (5, 6):
            import re

            parts = re.split(rb"(\s+)", b)
            words = list(range(0, len(parts), 2))
            if op == 5:
                i, j = (words[int(k)] for k in rng.integers(0, len(words), 2))
                parts[i], parts[j] = parts[j], parts[i]
                name = "swap-tokens"
            else:
                parts[words[int(rng.integers(0, len(words)))]] = tokens[int(rng.integers(0, len(tokens)))]
                name = "odd-token"
            b = b"".join(parts)
        elif op == 7:
            lines = _lines(b)
            junk = rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8).tobytes()
            lines.insert(int(rng.integers(0, len(lines) + 1)), junk)
            b, name = b"\n".join(lines), "junk-line"
        else:
            lines = _lines(b)
            i = int(rng.integers(0, len(lines)))
            lines[i] = tokens[int(rng.integers(0, len(tokens)))] + b" " + lines[i]
            b, name = b"\n".join(lines), "prefix-token"
        names.append(name)
    return b, "+".join(names)


def _file_cases(family: str, folder: Path, name: str, rng: np.random.Generator, extra: dict) -> list[Case]:
    """Inputs every file family shares, each as ``folder/NNNN-label/name``: missing, a folder,
    empty, binary junk, UTF-16 text."""
    cases = []
    for k, label in enumerate(("missing-file", "a-folder", "empty-file", "binary-junk", "utf16-text")):
        d = folder / f"{k:04d}-{label}"
        d.mkdir()
        p = d / name
        if label == "a-folder":
            p.mkdir()
        elif label == "empty-file":
            p.write_bytes(b"")
        elif label == "binary-junk":
            p.write_bytes(rng.integers(0, 256, 2048, dtype=np.uint8).tobytes())
        elif label == "utf16-text":
            p.write_bytes("HIERARCHY\n:version 1.10\nROOT x\n1\nroot 0 0 0\n".encode("utf-16"))
        cases.append(Case(family, k, label, str(p), True, [str(p)], dict(extra)))
    return cases


def _amc_head(path: Path, frames: int) -> bytes:
    """The header and first ``frames`` frames of an AMC file (a valid, shorter AMC file)."""
    out = []
    for line in _lines(path.read_bytes()):
        if line.strip() == str(frames + 1).encode():
            break
        out.append(line)
    return b"\n".join(out) + b"\n"


def _bvh_head(path: Path, frames: int) -> bytes:
    lines = _lines(path.read_bytes())
    i = next(k for k, ln in enumerate(lines) if ln.strip().lower().startswith(b"frames:"))
    head = lines[: i] + [f"Frames: {frames}".encode() + (b"\r" if lines[i].endswith(b"\r") else b"")]
    return b"\n".join(head + lines[i + 1 : i + 2 + frames]) + b"\n"


def _subjects(cmu: Path) -> list[tuple[str, Path, Path]]:
    """(subject, ASF, its first AMC) for every subject of the data root."""
    out = []
    for asf in sorted((cmu / "subjects").glob("*/*.asf")):
        amcs = sorted(asf.parent.glob("*.amc"))
        if amcs:
            out.append((asf.stem, asf, amcs[0]))
    return out


def gen_asf(n: int, rng: np.random.Generator, root: Path, cmu: Path) -> list[Case]:
    subjects = _subjects(cmu)
    cases = _file_cases("asf", root, f"{subjects[0][0]}.asf", rng, {"amc": str(subjects[0][2])})
    for i in range(len(cases), n):
        subject, asf, amc = subjects[int(rng.integers(0, len(subjects)))]
        data, label = mutate_bytes(asf.read_bytes(), rng)
        d = root / f"{i:04d}"
        d.mkdir()
        p = d / f"{subject}.asf"
        p.write_bytes(data)
        cases.append(Case("asf", i, label, str(p), None, [str(p)], {"amc": str(amc)}))
    return cases


def gen_amc(n: int, rng: np.random.Generator, root: Path, cmu: Path) -> list[Case]:
    subjects = _subjects(cmu)
    heads = {s: _amc_head(amc, HEAD_FRAMES) for s, _, amc in subjects}
    cases = _file_cases("amc", root, subjects[0][2].name, rng, {"asf": str(subjects[0][1])})
    for i in range(len(cases), n):
        subject, asf, amc = subjects[int(rng.integers(0, len(subjects)))]
        data, label = mutate_bytes(heads[subject], rng)
        d = root / f"{i:04d}"
        d.mkdir()
        p = d / amc.name
        p.write_bytes(data)
        cases.append(Case("amc", i, label, str(p), None, [str(p)], {"asf": str(asf)}))
    return cases


def gen_bvh(n: int, rng: np.random.Generator, root: Path, cmu: Path) -> list[Case]:
    files = sorted((cmu / "bvh").glob("*.bvh"))
    heads = [_bvh_head(f, HEAD_FRAMES) for f in files]
    cases = _file_cases("bvh", root, files[0].name, rng, {})
    p = root / f"{len(cases):04d}-head.bvh"
    p.write_bytes(heads[0])
    cases.append(Case("bvh", len(cases), "valid-head", str(p), False, [str(p)]))
    for i in range(len(cases), n):
        data, label = mutate_bytes(heads[int(rng.integers(0, len(heads)))], rng)
        p = root / f"{i:04d}.bvh"
        p.write_bytes(data)
        cases.append(Case("bvh", i, label, str(p), None, [str(p)]))
    return cases


def _config_keys() -> list[str]:
    from motionbase.config import TrainConfig, config_to_dict

    keys = []
    for k, v in config_to_dict(TrainConfig()).items():
        keys += [f"{k}.{kk}" for kk in v] if isinstance(v, dict) else [k]
    return keys


def _set(d: dict, key: str, value) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            d[p] = {}
        d = d[p]
    d[parts[-1]] = value


def gen_yaml(n: int, rng: np.random.Generator, root: Path, cmu: Path) -> list[Case]:
    import yaml

    from motionbase.config import yaml_load

    base_text = (REPO / "configs" / "walking.yaml").read_bytes()
    base = yaml_load(base_text.decode("utf-8"))  # not yaml.safe_load: that reads 16_15 as the integer 1615
    keys = _config_keys()
    every_bone = ["lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes",
                  "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle", "lhumerus",
                  "lradius", "lwrist", "lhand", "lfingers", "lthumb", "rclavicle", "rhumerus", "rradius", "rwrist",
                  "rhand", "rfingers", "rthumb"]
    cases: list[Case] = []

    def add(label: str, must_fail, names, text: bytes | None = None, data: dict | None = None, make=None):
        i = len(cases)
        p = root / f"{i:04d}-{label}.yaml"
        if make is not None:
            make(p)
        elif data is not None:
            p.write_text(yaml.safe_dump(data, sort_keys=False))
        elif text is not None:
            p.write_bytes(text)
        # what the message must name: the given key/file/trial, or else the config file itself
        cases.append(Case("yaml", i, label, str(p), must_fail, [str(x) for x in names] or [str(p)]))

    def with_(key, value):
        d = json.loads(json.dumps(base))
        _set(d, key, value)
        return d

    missing = root / "missing"
    subject_amc = _subjects(cmu)[0][2]
    # the file itself
    add("missing-file", True, [])
    add("a-folder", True, [], make=lambda p: p.mkdir())
    add("empty-file", True, [], text=b"")
    add("non-utf8", True, [], text=base_text + b"\n# caf\xe9 \xff\xfe\n")
    add("binary-junk", True, [], text=rng.integers(0, 256, 1024, dtype=np.uint8).tobytes())
    add("a-list", True, [], text=b"- 16_15\n- 16_16\n")
    add("a-scalar", True, [], text=b"walking\n")
    add("deep-nesting", True, [], text=b"data: " + b"[" * 5000 + b"]" * 5000 + b"\n")
    add("huge-integer", True, [], text=base_text.replace(b"seed: 0", b"seed: " + b"9" * 5000))
    add("python-tag", True, [], text=b"name: !!python/object/apply:os.system ['true']\n" + base_text)
    # missing files named by the config
    add("missing-amc", True, [missing / "16_15.amc"], data=with_("data.trials", [str(missing / "16_15.amc")]))
    lonely = root / "lonely" / subject_amc.name  # a real AMC file without its ASF beside it
    lonely.parent.mkdir()
    lonely.write_bytes(_amc_head(subject_amc, HEAD_FRAMES))
    add("missing-asf-beside-amc", True, [lonely.parent], data=with_("data.trials", [str(lonely)]))
    add("missing-skeleton", True, [missing / "16.asf"], data=with_("body.skeleton", str(missing / "16.asf")))
    add("missing-root", True, [missing / "subjects"],
        data={**base, "data": dict(base["data"], root=str(missing), download=False)})
    add("unknown-trial-download", True, ["99_99", "/99/"], data=with_("data.trials", ["99_99"]))
    add("unknown-trial-no-download", True, ["16_99"],
        data={**base, "data": dict(base["data"], trials=["16_15", "16_99"], download=False)})
    # impossible settings for the data
    add("exclude-every-bone", True, ["body.exclude", "bone"], data=with_("body.exclude", every_bone))
    add("too-many-components", True, ["model.n_components"], data=with_("model.n_components", 1000))
    add("too-many-clusters", True, ["model.n_clusters"], data=with_("model.n_clusters", 100000))
    add("empty-range", True, ["16_15"], data=with_("data.trials", ["16_15[0:2]"]))
    add("fps-typo", True, ["model.fps"], data=with_("model.fps", 25000))
    cases[:] = _keep(cases, _fixed_count(n, len(cases)), rng)
    while len(cases) < n:
        kind = int(rng.integers(0, 3))
        if kind == 0:  # an unknown key: a typo of a known one, or a new word
            key = keys[int(rng.integers(0, len(keys)))]
            parts = key.split(".")
            word = list(parts[-1])
            j = int(rng.integers(0, len(word)))
            word[j] = "xyzq"[int(rng.integers(0, 4))] if word[j] not in "xyzq" else "k"
            parts[-1] = "".join(word) if rng.random() < 0.8 else "extra_" + parts[-1]
            d = json.loads(json.dumps(base))
            _set(d, ".".join(parts), 1)
            add("unknown-key", True, [parts[-1]], data=d)
        elif kind == 1:  # a value of the wrong type or out of range
            key = keys[int(rng.integers(0, len(keys)))]
            value = ODD_VALUES[int(rng.integers(0, len(ODD_VALUES)))]
            # a download error names the URL .../SS/SS_TT.amc rather than the trial SS_TT
            said = [value, value.split("_")[0] + "/"] if isinstance(value, str) else []
            add("odd-value", None, [root, key, key.split(".")[-1], *said], data=with_(key, value))
        else:  # broken YAML text
            data, label = mutate_bytes(base_text, rng, YAML_TOKENS + ODD_TOKENS[:20])
            add("text:" + label, None, [root], text=data)
    for k, c in enumerate(cases):
        c.index = k
    return cases


def _blob(h: int, w: int, t: int) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    cx, cy = w * (0.3 + 0.1 * t), h * 0.5
    return (((xx - cx) / (w * 0.12)) ** 2 + ((yy - cy) / (h * 0.35)) ** 2 <= 1).astype(np.uint8) * 255


def _png(image: np.ndarray, ext: str = ".png") -> bytes:
    import cv2

    ok, buf = cv2.imencode(ext, image)
    if not ok:
        raise RuntimeError(f"cannot encode a {image.dtype} {image.shape} image as {ext}")
    return buf.tobytes()


def _png_header_only(w: int, h: int) -> bytes:
    """A PNG whose IHDR claims w x h 16-bit RGBA pixels and whose data is a few bytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 16))
            + chunk(b"IEND", b""))


def _pil_png(mode: str, image: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    img = Image.fromarray(image)
    img = img.convert(mode) if mode != "LA" else Image.merge("LA", (img, Image.fromarray(np.full_like(image, 255))))
    img.save(buf, format="PNG")
    return buf.getvalue()


#: Mask-folder variants: (label, must_fail).
MASK_VARIANTS = [
    ("valid-8bit", False), ("valid-16bit", False), ("rgb", False), ("rgba", False), ("grey-alpha", False),
    ("palette", False), ("one-bit", False), ("jpeg", False), ("bmp", False), ("upper-case-ext", False),
    ("with-non-images", False), ("all-black", False), ("one-pixel", False),
    ("empty-folder", True), ("only-non-images", True), ("missing-folder", True), ("path-is-a-file", True),
    ("mixed-sizes", True), ("zero-byte-png", True), ("random-bytes-png", True), ("random-bytes-jpg", True),
    ("text-as-png", True), ("float-tiff-as-png", True), ("huge-header-png", True), ("corrupt-png", None),
    ("truncated-png", True), ("gif-as-png", None),
]


def _mask_folder(d: Path, label: str, rng: np.random.Generator) -> Path:
    """Write one mask-folder variant under ``d``; returns the path to hand the loader."""
    if label == "missing-folder":
        return d / "nothing-here"
    if label == "path-is-a-file":
        d.mkdir()
        (d / "frame0000.png").write_bytes(_png(_blob(24, 32, 0)))
        return d / "frame0000.png"
    d.mkdir()
    h, w, t = 24, 32, 3
    frames = [_blob(h, w, k) for k in range(t)]
    files: list[tuple[str, bytes]] = []
    if label in ("valid-8bit", "with-non-images"):
        files = [(f"f{k}.png", _png(f)) for k, f in enumerate(frames)]
    elif label == "valid-16bit":
        files = [(f"f{k}.png", _png(f.astype(np.uint16) * 257)) for k, f in enumerate(frames)]
    elif label == "rgb":
        files = [(f"f{k}.png", _png(np.dstack([f, f // 2, np.zeros_like(f)]))) for k, f in enumerate(frames)]
    elif label == "rgba":
        files = [(f"f{k}.png", _png(np.dstack([f, f, f, np.full_like(f, 255)]))) for k, f in enumerate(frames)]
    elif label in ("grey-alpha", "palette", "one-bit"):
        mode = {"grey-alpha": "LA", "palette": "P", "one-bit": "1"}[label]
        files = [(f"f{k}.png", _pil_png(mode, f)) for k, f in enumerate(frames)]
    elif label == "jpeg":
        files = [(f"f{k}.jpg", _png(f, ".jpg")) for k, f in enumerate(frames)]
    elif label == "bmp":
        files = [(f"f{k}.bmp", _png(f, ".bmp")) for k, f in enumerate(frames)]
    elif label == "upper-case-ext":
        files = [(f"F{k}.PNG", _png(f)) for k, f in enumerate(frames)]
    elif label == "all-black":
        files = [(f"f{k}.png", _png(np.zeros((h, w), np.uint8))) for k in range(t)]
    elif label == "one-pixel":
        files = [(f"f{k}.png", _png(np.full((1, 1), 255, np.uint8))) for k in range(t)]
    elif label == "mixed-sizes":
        files = [(f"f{k}.png", _png(f)) for k, f in enumerate(frames)] + [("f9.png", _png(_blob(h + 2, w, 0)))]
    else:  # a good sequence with one bad frame in the middle
        files = [(f"f{k}.png", _png(f)) for k, f in enumerate(frames)]
        bad = {
            "zero-byte-png": lambda: b"",
            "random-bytes-png": lambda: rng.integers(0, 256, 500, dtype=np.uint8).tobytes(),
            "random-bytes-jpg": lambda: rng.integers(0, 256, 500, dtype=np.uint8).tobytes(),
            "text-as-png": lambda: b"this is not an image\n",
            "float-tiff-as-png": lambda: _png(frames[0].astype(np.float32) / 255, ".tiff"),
            "huge-header-png": lambda: _png_header_only(40000, 40000),
            "corrupt-png": lambda: _flip(files[1][1], rng),
            "truncated-png": lambda: files[1][1][: int(rng.integers(8, len(files[1][1]) - 12))],
            "gif-as-png": lambda: _gif(frames[0]),
            "empty-folder": None, "only-non-images": None,
        }[label]
        if label in ("empty-folder", "only-non-images"):
            files = []
        else:
            name = "f1.jpg" if label == "random-bytes-jpg" else "f1.png"
            files[1] = (name, bad())
    if label in ("with-non-images", "only-non-images"):
        (d / "notes.txt").write_text("frames of a walk\n")
        (d / ".DS_Store").write_bytes(b"\x00\x00\x00\x01Bud1")
        (d / "meta.json").write_text("{}")
        (d / "sub.png").mkdir()
    for name, data in files:
        (d / name).write_bytes(data)
    return d


def _flip(data: bytes, rng: np.random.Generator) -> bytes:
    arr = bytearray(data)
    for _ in range(int(rng.integers(1, 6))):
        arr[int(rng.integers(8, len(arr)))] = int(rng.integers(0, 256))
    return bytes(arr)


def _gif(image: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="GIF")
    return buf.getvalue()


def gen_masks(n: int, rng: np.random.Generator, root: Path, cmu: Path) -> list[Case]:
    cases = []
    order = rng.permutation(len(MASK_VARIANTS))  # every variant once (a random few of them in a short run)
    for i in range(n):
        label, must_fail = MASK_VARIANTS[order[i] if i < len(order) else int(rng.integers(0, len(MASK_VARIANTS)))]
        p = _mask_folder(root / f"{i:04d}-{label}", label, rng)
        cases.append(Case("masks", i, label, str(p), must_fail, [str(p)]))
    return cases


def _synthetic_video(path: Path, frames: int) -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for k in range(frames):
        f = np.full((48, 64, 3), 200, np.uint8)
        cv2.circle(f, (10 + 4 * k, 24), 6, (20, 20, 20), -1)
        writer.write(f)
    writer.release()
    return path


#: Video variants: (label, must_fail).
VIDEO_VARIANTS = [
    ("valid-synthetic", False), ("random-bytes.mp4", True), ("random-bytes.avi", True), ("random-bytes.mkv", True),
    ("zero-byte", True), ("text-as-avi", True), ("zero-frames", True), ("riff-junk", True), ("missing-file", True),
    ("a-folder", True), ("decoder-crash", True), ("decoder-hang", True), ("truncated-real", None),
    ("truncated-header", None), ("flipped-real", None), ("truncated-synthetic", None),
]


def gen_video(n: int, rng: np.random.Generator, root: Path, real: Path) -> list[Case]:
    reals = sorted(real.glob("weizmann/videos/*/*.avi")) if real.is_dir() else []
    synthetic = _synthetic_video(root / "base-synthetic.avi", 10)
    cases = []
    order = rng.permutation(len(VIDEO_VARIANTS))
    for i in range(n):
        label, must_fail = VIDEO_VARIANTS[order[i] if i < len(order) else int(rng.integers(0, len(VIDEO_VARIANTS)))]
        if label.endswith("-real") and not reals:
            label = label.replace("-real", "-synthetic")
        src = reals[int(rng.integers(0, len(reals)))] if reals else synthetic
        ext = label.split(".")[-1] if "." in label else "avi"
        p = root / f"{i:04d}-{label.split('.')[0]}.{ext}"
        extra: dict = {}
        if label == "valid-synthetic":
            _synthetic_video(p, 10)
        elif label.startswith("random-bytes"):
            p.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
        elif label == "zero-byte":
            p.write_bytes(b"")
        elif label == "text-as-avi":
            p.write_text("not a video\n")
        elif label == "zero-frames":
            _synthetic_video(p, 0)
        elif label == "riff-junk":
            p.write_bytes(b"RIFF\x00\x10\x00\x00AVI LIST" + rng.integers(0, 256, 2000, dtype=np.uint8).tobytes())
        elif label == "a-folder":
            p.mkdir()
        elif label in ("decoder-crash", "decoder-hang"):
            shutil.copy(synthetic, p)
            code = "import os; os.abort()" if label == "decoder-crash" else f"import time; time.sleep({HANG_SLEEP_S})"
            # read_video's hook for the decoder process; the CLI has none, so these are API-only
            extra = {"read_video": {"decoder_command": [sys.executable, "-c", code]}, "api_only": True}
            if label == "decoder-hang":
                extra["read_video"]["timeout_s"] = HANG_TIMEOUT_S
        elif label.startswith("truncated-header"):
            p.write_bytes(src.read_bytes()[: int(rng.integers(16, 8192))])
        elif label.startswith("truncated"):
            data = (synthetic if label.endswith("synthetic") else src).read_bytes()
            p.write_bytes(data[: int(rng.integers(0, len(data)))])
        elif label == "flipped-real":
            arr = np.frombuffer(src.read_bytes(), np.uint8).copy()
            idx = rng.integers(0, arr.size, int(rng.integers(1, 200)))
            arr[idx] = rng.integers(0, 256, idx.size, dtype=np.uint8)
            p.write_bytes(arr.tobytes())
        cases.append(Case("video", i, label, str(p), must_fail, [str(p)], extra))
    return cases


def _devices_missing() -> list[str]:
    import torch

    out = ["bogus", "", "cuda:99"]
    if not torch.cuda.is_available():
        out += ["cuda", "cuda:0"]
    if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        out.append("mps")
    return out


def gen_checkpoint(n: int, rng: np.random.Generator, root: Path, model: Path) -> list[Case]:
    import torch

    src = model.read_bytes()
    payload = torch.load(model, map_location="cpu", weights_only=False)
    cases: list[Case] = []

    def add(label: str, must_fail, raw: bytes | None = None, obj=None, device: str = "cpu", make=None):
        i = len(cases)
        p = root / f"{i:04d}-{label}.pt"
        if make is not None:
            make(p)
        elif raw is not None:
            p.write_bytes(raw)
        elif obj is not None:
            torch.save(obj, p)
        # track.py checks --device before it reads the model: its message names the device
        names = [str(p)] + ([repr(device)] if device != "cpu" else [])
        cases.append(Case("checkpoint", i, label, str(p), must_fail, names,
                          {"device": device, "reference": str(model)}))

    def with_(**kw):
        q = dict(payload)
        q.update(kw)
        return q

    def without(key):
        return {k: v for k, v in payload.items() if k != key}

    sd = payload["state_dict"]
    first_float = next(k for k, v in sd.items() if v.is_floating_point())
    fixed = [
        ("missing-file", True, {}), ("a-folder", True, {"make": lambda p: p.mkdir()}),
        ("zero-byte", True, {"raw": b""}),
        ("valid", False, {"raw": src}),
        ("version-0", True, {"obj": with_(version=0)}), ("version-99", True, {"obj": with_(version=99)}),
        ("version-str", True, {"obj": with_(version=str(payload["version"]))}),
        ("version-missing", True, {"obj": without("version")}), ("format-wrong", True, {"obj": with_(format="other")}),
        ("pickle-dict", True, {"raw": pickle.dumps({"a": 1})}), ("pickle-list", True, {"raw": pickle.dumps([1, 2, 3])}),
        ("torch-list", True, {"obj": [1, 2]}), ("torch-tensor", True, {"obj": torch.zeros(3)}),
        ("torch-none", True, {"obj": {"format": None}}),
        ("no-state-dict", True, {"obj": without("state_dict")}), ("no-asf", True, {"obj": without("asf")}),
        ("asf-garbage", True, {"obj": with_(asf="garbage")}), ("asf-number", True, {"obj": with_(asf=3)}),
        ("n-components-str", True, {"obj": with_(n_components="x")}),
        ("n-components-0", True, {"obj": with_(n_components=0)}),
        ("state-weird", True, {"obj": with_(state="weird")}), ("segments-int", True, {"obj": with_(segment_names=5)}),
        ("fps-str", True, {"obj": with_(fps="fast")}), ("fps-nan", True, {"obj": with_(fps=float("nan"))}),
        ("fps-negative", True, {"obj": with_(fps=-25.0)}),
        ("state-dict-missing-key", True, {"obj": with_(state_dict={k: v for k, v in sd.items() if k != first_float})}),
        ("state-dict-extra-key", True, {"obj": with_(state_dict=dict(sd, extra=torch.zeros(2)))}),
        ("state-dict-nan", True, {"obj": with_(state_dict={k: (torch.full_like(v, float("nan")) if v.is_floating_point()
                                                               else v) for k, v in sd.items()})}),
    ]
    fixed += [(f"device-{d or 'empty'}", True, {"raw": src, "device": d}) for d in _devices_missing()]
    for key, v in sd.items():  # every tensor of the state dict, one column too wide
        if v.is_floating_point() and v.ndim >= 1 and v.numel() > 0:
            shape = list(v.shape[:-1]) + [v.shape[-1] + 1]
            fixed.append((f"wrong-shape:{key}", True, {"obj": with_(state_dict=dict(sd, **{key: torch.zeros(shape,
                                                                                               dtype=v.dtype)}))}))
    for label, must_fail, kw in _keep(fixed, _fixed_count(n, len(fixed)), rng):
        add(label, must_fail, **kw)
    while len(cases) < n:
        kind = int(rng.integers(0, 4))
        if kind == 0:
            add("truncated", True, raw=src[: int(rng.integers(0, len(src)))])
        elif kind == 1:
            add("random-bytes", True, raw=rng.integers(0, 256, int(rng.integers(1, 30000)), dtype=np.uint8).tobytes())
        elif kind == 2:
            add("flipped", None, raw=_flip(src, rng))
        else:
            arr = bytearray(src)
            j, k = int(rng.integers(0, len(arr))), int(rng.integers(1, 2000))
            arr[j : j + k] = rng.integers(0, 256, len(arr[j : j + k]), dtype=np.uint8).tobytes()
            add("overwritten-span", None, raw=bytes(arr))
    return cases


#: Each family's generator: (n, rng, folder, source) -> cases; the source is the CMU data root, the
#: folder of real footage (videos) or a valid checkpoint.
GENERATORS = {"asf": gen_asf, "amc": gen_amc, "bvh": gen_bvh, "yaml": gen_yaml, "masks": gen_masks, "video": gen_video,
              "checkpoint": gen_checkpoint}


# ----------------------------------------------------------------------------------- API checks


def _check_asf(case: Case) -> None:
    from motionbase.mocap.asf import load_asf

    load_asf(case.path)


_ASF_CACHE: dict = {}


def _check_amc(case: Case) -> None:
    from motionbase.mocap.amc import load_amc
    from motionbase.mocap.asf import read_asf

    asf = _ASF_CACHE.get(case.extra["asf"]) or _ASF_CACHE.setdefault(case.extra["asf"], read_asf(case.extra["asf"]))
    load_amc(case.path, asf).resample(25.0)


def _check_bvh(case: Case) -> None:
    from motionbase.mocap.bvh import bvh_forward_kinematics, load_bvh

    bvh_forward_kinematics(load_bvh(case.path))


def _check_yaml(case: Case) -> None:
    from motionbase.config import load_config
    from motionbase.training import train

    train(load_config(case.path), progress=False)


def _check_masks(case: Case) -> None:
    from motionbase.vision.masks import clean_mask, load_mask_folder

    clean_mask(load_mask_folder(case.path))


def _check_video(case: Case) -> None:
    from motionbase.vision.video import masks_from_frames, read_video

    video = read_video(case.path, **case.extra.get("read_video", {}))
    masks_from_frames(video.frames)


_REFERENCE: dict = {}


def _check_checkpoint(case: Case) -> str | None:
    import torch

    from motionbase.model import load_model

    model = load_model(case.path, device=case.extra["device"])
    ref = _REFERENCE.get("sd")
    if ref is None:
        ref = _REFERENCE.setdefault("sd", load_model(case.extra["reference"]).state_dict())
    sd = model.state_dict()
    same = sd.keys() == ref.keys() and all(
        sd[k].shape == ref[k].shape and torch.equal(sd[k].cpu(), ref[k]) for k in ref)
    return None if same else "loaded, but with other parameter values than the original"


#: The API path of each family; a check returns None, or a note about an accepted input.
API_CHECKS: dict[str, Callable[[Case], str | None]] = {
    "asf": _check_asf, "amc": _check_amc, "bvh": _check_bvh, "yaml": _check_yaml, "masks": _check_masks,
    "video": _check_video, "checkpoint": _check_checkpoint,
}


def classify_api(case: Case) -> dict:
    """Run one case through its API check in this process; returns the outcome record."""
    from motionbase.errors import MotionbaseError

    t0 = time.perf_counter()
    note = None
    try:
        note = API_CHECKS[case.family](case)
    except MotionbaseError as e:
        msg = str(e)
        if case.names and not any(n in msg for n in case.names):
            out = {"outcome": "failure", "detail": f"{type(e).__name__} does not name the input: {msg[:300]}"}
        else:
            out = {"outcome": "typed", "detail": f"{type(e).__name__}: {msg[:300]}"}
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - this is what the fuzzer looks for
        import traceback

        where = traceback.extract_tb(e.__traceback__)[-1]
        out = {"outcome": "failure",
               "detail": f"{type(e).__name__} at {Path(where.filename).name}:{where.lineno}: {str(e)[:300]}"}
    else:
        out = ({"outcome": "failure", "detail": "a known-bad input was accepted" + (f" ({note})" if note else "")}
               if case.must_fail else {"outcome": "accepted", "detail": note or "", "note": note})
    out["seconds"] = round(time.perf_counter() - t0, 3)
    return out


def worker(cases_file: Path, start: int, results_file: Path) -> int:
    """Run cases ``start:`` of ``cases_file``, appending one JSON line per case to ``results_file``."""
    import warnings

    warnings.simplefilter("ignore")
    cases = [Case(**c) for c in json.loads(cases_file.read_text())]
    with results_file.open("a") as out:
        for i in range(start, len(cases)):
            rec = {"i": i, **classify_api(cases[i])}
            out.write(json.dumps(rec) + "\n")
            out.flush()
    return 0


def run_api(cases: list[Case], work: Path, env: dict, log: Callable[[str], None]) -> list[dict]:
    """All cases through the API in worker processes; a worker that dies or hangs costs one case."""
    cases_file = work / "cases.json"
    cases_file.write_text(json.dumps([asdict(c) for c in cases]))
    results_file = work / "results.jsonl"
    results_file.write_text("")
    results: dict[int, dict] = {}
    start = 0
    while start < len(cases):
        stderr = open(work / f"worker-{start}.stderr", "wb")
        proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker", str(cases_file),
                                 "--start", str(start), "--results", str(results_file)],
                                cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=stderr)
        last_count, last_change = len(results), time.monotonic()
        while True:
            rc = proc.poll()
            for line in results_file.read_text().splitlines():
                rec = json.loads(line)
                results[rec["i"]] = rec
            if len(results) != last_count:
                last_count, last_change = len(results), time.monotonic()
            if rc is not None:
                break
            if time.monotonic() - last_change > CASE_TIMEOUT_S:
                proc.kill()
                proc.wait()
                rc = "hang"
                break
            time.sleep(0.05)
        stderr.close()
        nxt = next((i for i in range(start, len(cases)) if i not in results), None)
        if nxt is None:
            break
        why = (f"hang: no result within {CASE_TIMEOUT_S:g} s" if rc == "hang"
               else f"the worker process died (exit status {rc})")
        results[nxt] = {"i": nxt, "outcome": "failure", "detail": why, "seconds": None}
        with results_file.open("a") as f:
            f.write(json.dumps(results[nxt]) + "\n")
        log(f"  {cases[nxt].family} #{nxt} ({cases[nxt].label}): {why}; restarting the worker")
        start = nxt + 1
    return [results[i] for i in range(len(cases))]


# ----------------------------------------------------------------------------------- CLI checks

_MOCAP_CONFIG = """name: fuzz
data:
  trials: [{amc}]
  download: false
model:
  n_components: 3
  n_clusters: 2
output:
  dir: {out}
  figures: false
"""


def cli_command(case: Case, work: Path, model: Path, cmu: Path, quick_track: list[str]) -> tuple[list[str], list[str]]:
    """The command line that hands ``case`` to a CLI (writing what it needs under ``work``), and
    further strings its error line may name instead of the input (the mocap partner file)."""
    out = work / "cli-out" / f"{case.family}-{case.index:04d}"
    py = [sys.executable]
    if case.family in ("asf", "amc"):
        p = Path(case.path)
        if case.family == "asf":  # the mutated SS.asf, and a real SS_TT.amc beside it
            amc_src = Path(case.extra["amc"])
            amc = p.parent / amc_src.name
            amc.write_bytes(_amc_head(amc_src, HEAD_FRAMES))
        else:  # the mutated SS_TT.amc, and the real SS.asf beside it
            amc = p
            shutil.copy(case.extra["asf"], p.parent / Path(case.extra["asf"]).name)
        cfg = work / "cli-configs" / f"{case.family}-{case.index:04d}.yaml"
        cfg.parent.mkdir(parents=True, exist_ok=True)
        cfg.write_text(_MOCAP_CONFIG.format(amc=json.dumps(str(amc)), out=json.dumps(str(out))))
        return py + ["train.py", str(cfg), "--no-progress"], [str(amc), str(p.parent)]
    if case.family == "yaml":
        return py + ["train.py", case.path, f"output.dir={out}", "output.figures=false", "--no-progress"], []
    if case.family == "masks":
        return py + ["track.py", "--masks", case.path, "--model", str(model), "--out", str(out)] + quick_track, []
    if case.family == "video":
        return py + ["track.py", "--video", case.path, "--model", str(model), "--out", str(out)] + quick_track, []
    if case.family == "checkpoint":
        dev = case.extra.get("device", "cpu")
        return py + ["track.py", "--model", case.path, "--trial", "16_32", "--data", str(cmu), "--out", str(out),
                     "--device", dev] + quick_track, []
    raise ValueError(f"no CLI for the family {case.family!r}")


def classify_cli(case: Case, api: dict, command: tuple[list[str], list[str]], env: dict) -> dict:
    """Run one CLI command; the outcome record (see the module docstring for the rules)."""
    cmd, also_names = command
    names = case.names + also_names
    prog = Path(cmd[1]).name
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, timeout=CLI_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"outcome": "failure", "detail": f"hang: still running after {CLI_TIMEOUT_S:g} s", "seconds": None}
    seconds = round(time.perf_counter() - t0, 2)
    err = done.stderr.decode("utf-8", errors="replace")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    expect_bad = bool(case.must_fail) or api["outcome"] == "typed"

    def fail(why: str) -> dict:
        return {"outcome": "failure", "detail": f"{why} (exit {done.returncode}); stderr: {err.strip()[-400:]!r}",
                "seconds": seconds}

    if "Traceback" in err:
        return fail("a traceback on stderr")
    if done.returncode < 0:
        return fail("the process was killed by a signal")
    if done.returncode == 0:
        if expect_bad:
            return fail("exit status 0 on a bad input")
        return {"outcome": "accepted", "detail": "", "seconds": seconds}
    if len(lines) != 1:
        return fail(f"{len(lines)} lines on stderr, not 1")
    if not lines[0].startswith(f"{prog}: error: "):
        return fail("the line is not 'PROG: error: ...'")
    if names and not any(n in lines[0] for n in names):
        return fail("the line does not name the input")
    return {"outcome": "typed", "detail": lines[0][:300], "seconds": seconds}


def pick_cli_cases(cases: list[Case], api: list[dict], k: int, rng: np.random.Generator) -> list[int]:
    """Per CLI family: up to k-1 API-typed cases of distinct labels and one API-accepted case."""
    chosen = []
    for fam in CLI_FAMILIES:
        idx = [i for i, c in enumerate(cases) if c.family == fam and not c.extra.get("api_only")]
        if not idx or k <= 0:
            continue
        typed = [i for i in idx if api[i]["outcome"] == "typed"]
        accepted = [i for i in idx if api[i]["outcome"] == "accepted"]
        rng.shuffle(typed)
        picked, labels = [], set()
        for i in typed:
            base = cases[i].label.split("+")[0]
            if base not in labels:
                picked.append(i)
                labels.add(base)
            if len(picked) >= (k - 1 if accepted and k > 1 else k):
                break
        if accepted and len(picked) < k:
            picked.append(accepted[int(rng.integers(0, len(accepted)))])
        chosen += picked
    return chosen


# ----------------------------------------------------------------------------------------- report


def table(cases: list[Case], api: list[dict], cli: dict[int, dict]) -> str:
    rows = ["| family | via | inputs tried | typed errors | accepted | failures |", "|---|---|---:|---:|---:|---:|"]
    totals = np.zeros(4, dtype=int)
    via_cli = {"asf": "train.py (trial beside)", "amc": "train.py (trial)", "yaml": "train.py CONFIG",
               "masks": "track.py --masks", "video": "track.py --video", "checkpoint": "track.py --model"}
    for fam in FAMILIES:
        idx = [i for i, c in enumerate(cases) if c.family == fam]
        if not idx:
            continue
        for via, recs in (("API", [api[i] for i in idx]), (via_cli.get(fam, ""), [cli[i] for i in idx if i in cli])):
            if not recs:
                continue
            n = [len(recs)] + [sum(r["outcome"] == o for r in recs) for o in ("typed", "accepted", "failure")]
            totals += n
            rows.append(f"| {fam} | {via} | {n[0]} | {n[1]} | {n[2]} | {n[3]} |")
    rows.append(f"| **all** | | **{totals[0]}** | **{totals[1]}** | **{totals[2]}** | **{totals[3]}** |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small run (about a tenth of the inputs, one CLI sample)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every random edit (default 0)")
    ap.add_argument("--families", default=",".join(FAMILIES), help=f"comma-separated subset of {','.join(FAMILIES)}")
    ap.add_argument("--cli", type=int,
                    help=f"CLI samples per family (default {CLI_SAMPLES}, --quick {QUICK_CLI_SAMPLES})")
    ap.add_argument("--jobs", type=int, default=2, help="CLI subprocesses at a time (default 2)")
    ap.add_argument("--model", type=Path, default=REPO / "runs" / "walking" / "model.pt", help="a valid checkpoint")
    ap.add_argument("--json", type=Path, help="also write every case and outcome to this JSON file")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (its path is printed)")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--start", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--results", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        return worker(args.worker, args.start, args.results)

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import machine

    families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        ap.error(f"unknown families {unknown}; choose from {', '.join(FAMILIES)}")
    sizes = QUICK_SIZES if args.quick else SIZES
    n_cli = args.cli if args.cli is not None else (QUICK_CLI_SAMPLES if args.quick else CLI_SAMPLES)
    cmu = Path(os.environ.get("MOTIONBASE_DATA") or REPO.parent / "shared" / "data" / "cmu")
    real = REPO.parent / "shared" / "data" / "real"
    if not (cmu / "subjects").is_dir():
        ap.error(f"no CMU data at {cmu}: set MOTIONBASE_DATA")
    if not args.model.is_file():
        ap.error(f"no model at {args.model}: run python train.py configs/walking.yaml first, or pass --model")
    t_start = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="motionbase-fuzz-"))
    env = dict(os.environ, MOTIONBASE_DATA=str(cmu), MOTIONBASE_CMU_URL=DEAD_URL, XDG_CACHE_HOME=str(work / "cache"),
               PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
               OMP_NUM_THREADS="1")
    env.pop("MOTIONBASE_TRACEBACK", None)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        rng = np.random.default_rng(args.seed)
        cases: list[Case] = []
        # what each generator builds from: the CMU data, the real videos, a valid checkpoint
        sources = {"video": real, "checkpoint": args.model}
        for fam in FAMILIES:
            if fam in families:
                d = work / fam
                d.mkdir()
                fam_rng = np.random.default_rng([args.seed, FAMILIES.index(fam)])
                new = GENERATORS[fam](sizes[fam], fam_rng, d, sources.get(fam, cmu))
                offset = len(cases)
                for c in new:
                    c.index += offset
                cases += new
        log(f"fuzz: {len(cases)} inputs in {work}; API pass ...")
        t_api = time.perf_counter()
        api = run_api(cases, work, env, log)
        t_api = time.perf_counter() - t_api
        picked = pick_cli_cases(cases, api, n_cli, rng)
        log(f"fuzz: API pass {t_api:.0f} s; {len(picked)} CLI runs ...")
        quick_track = ["--particles", "20", "--frames", "0:2", "--no-overlay", "--no-progress"]
        t_cli = time.perf_counter()
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = {i: pool.submit(classify_cli, cases[i], api[i],
                                      cli_command(cases[i], work, args.model, cmu, quick_track), env) for i in picked}
            cli = {i: f.result() for i, f in futures.items()}
        t_cli = time.perf_counter() - t_cli
        total = time.perf_counter() - t_start
        cmd = shlex.join(["python", "benchmarks/fuzz.py", *(sys.argv[1:] if argv is None else argv)])
        print(f"`{cmd}` (seed {args.seed}) — machine: {machine()}; {total:.0f} s in all "
              f"(API {t_api:.0f} s, CLI {t_cli:.0f} s, {max(1, args.jobs)} at a time)\n")
        print(table(cases, api, cli))
        notes: dict[tuple[str, str], int] = {}
        for c, r in zip(cases, api):
            if r.get("note"):
                notes[(c.family, r["note"])] = notes.get((c.family, r["note"]), 0) + 1
        for (fam, note), k in sorted(notes.items()):
            print(f"\nNote: {k} accepted {fam} input(s) {note}.")
        failures = [(cases[i], api[i], "API") for i in range(len(cases)) if api[i]["outcome"] == "failure"]
        failures += [(cases[i], r, "CLI") for i, r in cli.items() if r["outcome"] == "failure"]
        if failures:
            print(f"\n{len(failures)} failure(s):\n")
            for c, r, via in failures:
                print(f"- {c.family} #{c.index} `{c.label}` ({via}): {r['detail']}")
        if args.json:
            args.json.write_text(json.dumps([{**asdict(c), "api": api[i], "cli": cli.get(i)}
                                             for i, c in enumerate(cases)], indent=1))
        return 1 if failures else 0
    finally:
        if args.keep:
            log(f"fuzz: kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
