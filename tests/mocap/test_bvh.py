"""Tests of the BVH reader and BVH forward kinematics against independent references."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from motionbase.errors import DataNotFoundError, DeviceError, DTypeError, InputError, ShapeError
from motionbase.mocap.bvh import (
    BvhForwardKinematics,
    BvhMotion,
    bvh_forward_kinematics,
    load_bvh,
    parse_bvh,
)
from motionbase.mocap.errors import MocapFormatError

N_JOINTS = 31
N_CHANNELS = 96
N_FRAMES = 534
FRAME_TIME = 0.008333
# Known fact (data README): BVH root position = AMC root translation x 1.0143.
BVH_OVER_AMC_SCALE = 1.0143
# Measured on 16_11: max |bvh_root - 1.0143 * amc_root| = 5.33e-4 file units (|values| <= 34.4;
# the file prints 6 decimals and the factor is given to 5 significant digits). Tolerance ~2x that.
ROOT_SCALE_ATOL = 1.0e-3
# Measured least-squares scale 1.0142845; the README's 1.0143 is that rounded.
SCALE_FIT_ATOL = 5.0e-5


# --------------------------------------------------------------------------------------------------
# independent references


def _naive_motion_section(text: str) -> tuple[int, float, np.ndarray]:
    """Frames, frame time and the value matrix by plain line splitting (no shared code)."""
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    n = int(lines[k + 1].split(":")[1])
    ft = float(lines[k + 2].split(":")[1])
    rows = [[float(v) for v in ln.split()] for ln in lines[k + 3:] if ln.strip()]
    return n, ft, np.array(rows)


def _naive_hierarchy(text: str):
    """(names, parents, offsets, channels, end parents, end offsets) with a brace stack."""
    names, parents, offsets, channels, end_par, end_off = [], [], [], [], [], []
    stack: list[int | str] = []
    pending: int | str | None = None
    for ln in text.splitlines():
        t = ln.split()
        if not t:
            continue
        if t[0] in ("ROOT", "JOINT"):
            names.append(" ".join(t[1:]))
            parent = next((s for s in reversed(stack) if isinstance(s, int)), -1)
            parents.append(parent)
            pending = len(names) - 1
        elif t[0] == "End":
            pending = "end"
        elif t[0] == "{":
            stack.append(pending)
        elif t[0] == "}":
            stack.pop()
        elif t[0] == "OFFSET":
            v = [float(x) for x in t[1:4]]
            if stack[-1] == "end":
                end_par.append(next(s for s in reversed(stack) if isinstance(s, int)))
                end_off.append(v)
            else:
                offsets.append(v)
        elif t[0] == "CHANNELS":
            channels.append(tuple(t[2:2 + int(t[1])]))
        elif t[0] == "MOTION":
            break
    return names, parents, np.array(offsets), channels, end_par, np.array(end_off).reshape(-1, 3)


def _rot_np(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _naive_fk(names, parents, offsets, channels, end_par, end_off, frames: np.ndarray) -> np.ndarray:
    """Per-frame, per-joint loop: local = T(offset + pos) · Π R(channel) in listed order."""
    T = frames.shape[0]
    J = len(names)
    out = np.zeros((T, J + len(end_par), 3))
    for f in range(T):
        G = [None] * J
        P = [None] * J
        col = 0
        for j in range(J):
            t = np.array(offsets[j], dtype=float)
            R = np.eye(3)
            for ch in channels[j]:
                v = frames[f, col]
                col += 1
                if ch.endswith("position"):
                    t["XYZ".index(ch[0])] += v
                else:
                    R = R @ _rot_np(ch[0], v)
            p = parents[j]
            if p < 0:
                G[j], P[j] = R, t
            else:
                G[j], P[j] = G[p] @ R, P[p] + G[p] @ t
            out[f, j] = P[j]
        for e, (p, o) in enumerate(zip(end_par, end_off)):
            out[f, J + e] = P[p] + G[p] @ np.asarray(o)
    return out


# --------------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def bvh_path(cmu_root):
    return cmu_root / "bvh" / "16_11.bvh"


@pytest.fixture(scope="module")
def bvh_text(bvh_path) -> str:
    return bvh_path.read_bytes().decode("ascii")


@pytest.fixture(scope="module")
def motion(bvh_path) -> BvhMotion:
    return load_bvh(bvh_path)


def _short_text(text: str, n_frames: int = 5) -> str:
    """The real hierarchy (CRLF kept) with only its first ``n_frames`` frames."""
    lines = text.split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    head = lines[: k + 1] + [f"Frames: {n_frames}\r", lines[k + 2]]
    return "\n".join(head + lines[k + 3: k + 3 + n_frames]) + "\n"


SMALL = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT a
  {
    OFFSET 1 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
"""


# --------------------------------------------------------------------------------------------------
# parsing the real file


def test_real_file_counts(motion, bvh_path):
    assert motion.num_joints == N_JOINTS
    assert len(motion.parents) == N_JOINTS
    assert motion.num_channels == N_CHANNELS == sum(len(c) for c in motion.channels)
    assert motion.num_frames == N_FRAMES
    assert motion.frames.shape == (N_FRAMES, N_CHANNELS)
    assert motion.frames.dtype == torch.float64
    assert motion.offsets.shape == (N_JOINTS, 3) and motion.offsets.dtype == torch.float64
    assert motion.frame_time == pytest.approx(FRAME_TIME, abs=0)
    assert motion.fps == pytest.approx(1 / FRAME_TIME)
    assert motion.path == str(bvh_path)
    assert motion.joint_names[0] == "Hips" and motion.parents[0] == -1
    assert all(p >= 0 for p in motion.parents[1:])
    assert all(p < j for j, p in enumerate(motion.parents))
    assert motion.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c in motion.channels[1:])
    assert motion.channel_names[:4] == ["Hips.Xposition", "Hips.Yposition", "Hips.Zposition", "Hips.Zrotation"]
    assert motion.channel_names[6] == "LHipJoint.Zrotation"
    assert motion.channel_index("Hips", "xposition") == 0
    assert motion.channel_starts[:3] == [0, 6, 9]
    with pytest.raises(KeyError, match="no channel 'Hips.Wrotation'"):
        motion.channel_index("Hips", "Wrotation")
    assert len(motion.end_site_names) == 7 and "Head_end" in motion.end_site_names
    assert motion.end_site_offsets.shape == (7, 3)


def test_real_file_values_match_naive_split(motion, bvh_text):
    n, ft, rows = _naive_motion_section(bvh_text)
    assert n == N_FRAMES and ft == FRAME_TIME and rows.shape == (N_FRAMES, N_CHANNELS)
    np.testing.assert_array_equal(motion.frames[0].numpy(), rows[0])
    np.testing.assert_array_equal(motion.frames.numpy(), rows)
    assert motion.frames[0, 0].item() == -9.043563  # first value printed in the file


def test_real_file_hierarchy_matches_naive(motion, bvh_text):
    names, parents, offsets, channels, end_par, end_off = _naive_hierarchy(bvh_text)
    assert motion.joint_names == names
    assert motion.parents == parents
    assert motion.channels == channels
    np.testing.assert_array_equal(motion.offsets.numpy(), offsets)
    assert motion.end_site_parents == end_par
    np.testing.assert_array_equal(motion.end_site_offsets.numpy(), end_off)
    assert motion.end_site_names == [names[p] + "_end" for p in end_par]


def test_root_positions_are_amc_root_times_scale(motion, cmu_root):
    # Tiny ad-hoc AMC reader: the 'root' line of every frame, first three values = TX TY TZ.
    amc = cmu_root / "subjects" / "16" / "16_11.amc"
    root = np.array(
        [[float(v) for v in ln.split()[1:4]] for ln in amc.read_text().splitlines() if ln.split()[:1] == ["root"]]
    )
    assert root.shape == (N_FRAMES, 3)
    bvh_root = motion.frames[:, :3].numpy()
    err = np.abs(bvh_root - BVH_OVER_AMC_SCALE * root)
    assert err.max() < ROOT_SCALE_ATOL, err.max()
    # The fit scale is the README's factor; a wrong reader (e.g. shifted columns) would be far off.
    fit = float((bvh_root * root).sum() / (root * root).sum())
    assert abs(fit - BVH_OVER_AMC_SCALE) < SCALE_FIT_ATOL
    assert np.abs(bvh_root - root).max() > 10 * ROOT_SCALE_ATOL  # the scale is not 1: test can fail


def test_line_endings_and_whitespace_do_not_matter(motion, bvh_text):
    short = _short_text(bvh_text, 7)
    ref = parse_bvh(short)
    lf = short.replace("\r\n", "\n")
    # Re-indent with spaces, add blank lines, put '{' on the JOINT line, keywords in other case.
    messy = re.sub(r"^\s+", "    ", lf, flags=re.M)
    messy = re.sub(r"(JOINT \w+)\n\s*\{", r"\1 {", messy)
    messy = messy.replace("CHANNELS 3 Zrotation", "channels   3\tZROTATION")
    messy = messy.replace("\n", "\n\n", 40).replace("Frame Time:", "Frame  Time :")
    for text in (lf, messy, "\ufeff" + short):
        m = parse_bvh(text)
        assert m.joint_names == ref.joint_names and m.parents == ref.parents
        assert m.channels == ref.channels
        assert torch.equal(m.offsets, ref.offsets) and torch.equal(m.frames, ref.frames)
        assert torch.equal(m.end_site_offsets, ref.end_site_offsets)
    torch.testing.assert_close(ref.frames, motion.frames[:7], rtol=0, atol=0)


def test_load_bvh_missing_and_binary(tmp_path):
    with pytest.raises(DataNotFoundError, match="BVH file not found: .*nope.bvh"):
        load_bvh(tmp_path / "nope.bvh")
    bad = tmp_path / "bad.bvh"
    bad.write_bytes(b"HIERARCHY\nROOT a\n\xff\xfe\n")
    with pytest.raises(MocapFormatError, match=r"bad\.bvh:3: expected UTF-8/ASCII text, got byte 0xff") as e:
        load_bvh(bad)
    assert e.value.path == str(bad) and e.value.line == 3


def test_load_bvh_of_a_folder_is_an_input_error(tmp_path):
    (tmp_path / "take.bvh").mkdir()
    with pytest.raises(InputError, match=r"cannot read BVH file .*take\.bvh"):
        load_bvh(tmp_path / "take.bvh")


# --------------------------------------------------------------------------------------------------
# error paths (message and line)

_OK_HEAD = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 2 Xposition Zrotation\n}\n"
_OK_MOTION = "MOTION\nFrames: 2\nFrame Time: 0.1\n1 2\n3 4\n"

ERROR_CASES = [
    # (id, text, 1-based line, message regex)
    ("empty", "", 1, r"expected 'HIERARCHY' at the start of the file, got an empty file"),
    ("no-hierarchy", "ROOT r\n{\n}\n", 1, r"expected 'HIERARCHY' .* got 'ROOT'"),
    ("no-motion", _OK_HEAD, 6, r"expected a MOTION section, reached end of file"),
    ("no-root", "HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 1\n", 2, r"expected at least one ROOT before MOTION"),
    ("junk-before-root", "HIERARCHY\nJOINT r\n", 2, r"expected ROOT, got 'JOINT'"),
    ("extra-close", _OK_HEAD + "}\n" + _OK_MOTION, 7, r"expected ROOT or MOTION, got '}' \(unbalanced braces\?\)"),
    ("unclosed-eof", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 0\n", 5,
     r"expected '}' closing joint 'r' opened at line 2 \(unbalanced braces\), reached end of file"),
    ("unclosed-motion", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 0\n" + _OK_MOTION, 6,
     r"expected '}' closing joint 'r' opened at line 2 \(unbalanced braces\), got MOTION"),
    ("no-open-brace", "HIERARCHY\nROOT r\nOFFSET 0 0 0\n", 3, r"expected '\{', got 'OFFSET'"),
    ("no-name", "HIERARCHY\nROOT\n{\n", 2, r"expected a name after ROOT"),
    ("dup-name", _OK_HEAD.replace("}\n", "JOINT r\n{\n", 1), 6,
     r"expected a unique joint name, 'r' was already defined at line 2"),
    ("no-offset", "HIERARCHY\nROOT r\n{\nCHANNELS 0\n}\n", 4, r"expected 'OFFSET', got 'CHANNELS'"),
    ("offset-nan", "HIERARCHY\nROOT r\n{\nOFFSET 0 nan 0\n", 4, r"expected y value of the OFFSET of joint 'r' \(a finite number\), got 'nan'"),
    ("offset-text", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 zz\n", 4, r"expected z value of the OFFSET of joint 'r' \(a number\), got 'zz'"),
    ("offset-short", "HIERARCHY\nROOT r\n{\nOFFSET 0 0\nCHANNELS 0\n", 5, r"z value .* \(a number\), got 'CHANNELS'"),
    ("no-channels", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n}\n", 5, r"expected 'CHANNELS', got '}'"),
    ("count-text", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS x\n", 5, r"channel count of joint 'r' \(an integer 0..6\), got 'x'"),
    ("count-fullwidth", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS \uff13\n", 5, r"\(an integer 0..6\), got '\uff13'"),
    ("count-big", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 7\n", 5, r"expected a channel count of 0..6 for joint 'r', got 7"),
    ("count-negative", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS -1\n", 5, r"channel count of 0..6 .* got -1"),
    ("count-too-high", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation\n}\n", 6,
     r"expected channel 3 of 3 of joint 'r' to be one of Xposition, .* got '}' \(bad channel count"),
    ("unknown-channel", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n", 5,
     r"to be one of Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation, got 'Wrotation'"),
    ("repeated-channel", "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 2 Xrotation xrotation\n", 5,
     r"expected distinct channels for joint 'r', Xrotation is repeated"),
    ("bad-keyword", _OK_HEAD.replace("}\n", "OFFSET 1 2 3\n}\n"), 6,
     r"expected JOINT, End Site or '}' inside joint 'r', got 'OFFSET'"),
    ("end-no-site", _OK_HEAD.replace("}\n", "End Zone\n}\n"), 6, r"expected 'Site', got 'Zone'"),
    ("end-no-close", _OK_HEAD.replace("}\n", "End Site\n{\nOFFSET 0 0 0\nJOINT x\n"), 9, r"expected '}', got 'JOINT'"),
    ("motion-junk", _OK_HEAD + "MOTION 3\n", 7, r"expected nothing after MOTION on its line, got '3'"),
    ("frames-missing", _OK_HEAD + "MOTION\n", 7, r"expected 'Frames:', reached end of file"),
    ("frames-wrong-line", _OK_HEAD + "MOTION\nFrame Time: 0.1\n", 8, r"expected 'Frames: <value>', got 'Frame Time: 0.1'"),
    ("frames-text", _OK_HEAD + "MOTION\nFrames: two\n", 8, r"non-negative integer after 'Frames:', got 'two'"),
    ("frames-negative", _OK_HEAD + "MOTION\nFrames: -2\n", 8, r"non-negative integer after 'Frames:', got -2"),
    ("frame-time-missing", _OK_HEAD + "MOTION\nFrames: 2\n", 8, r"expected 'Frame Time:', reached end of file"),
    ("frame-time-text", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: fast\n", 9, r"positive number after 'Frame Time:', got 'fast'"),
    ("frame-time-zero", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: 0\n", 9, r"positive number after 'Frame Time:', got '0'"),
    ("frame-time-negative", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: -0.1\n", 9, r"got '-0.1'"),
    ("frame-time-inf", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: inf\n", 9, r"got 'inf'"),
    ("frame-time-wrong-line", _OK_HEAD + "MOTION\nFrames: 2\n1 2\n", 9, r"expected 'Frame Time: <value>', got '1 2'"),
    ("value-text", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: 0.1\n1 2\n3 x4\n", 11, r"expected a number in frame 2, got 'x4'"),
    ("value-underscore", _OK_HEAD + "MOTION\nFrames: 1\nFrame Time: 0.1\n1_0 2\n", 10, r"expected a number in frame 1, got '1_0'"),
    ("value-non-ascii-digit", _OK_HEAD + "MOTION\nFrames: 1\nFrame Time: 0.1\n1 \u0663\n", 10,
     r"expected a number in frame 1, got '\u0663'"),
    ("value-nan", _OK_HEAD + "MOTION\nFrames: 1\nFrame Time: 0.1\n1 NaN\n", 10, r"expected a finite number in frame 1, got 'NaN'"),
    ("too-few-values", _OK_HEAD + "MOTION\nFrames: 2\nFrame Time: 0.1\n1 2\n3\n", 11, r"expected 2 values in frame 2, got 1"),
    ("too-many-values", _OK_HEAD + "MOTION\nFrames: 1\nFrame Time: 0.1\n1 2 3\n", 10, r"expected 2 values in frame 1, got 3"),
    ("too-few-frames", _OK_HEAD + "MOTION\nFrames: 3\nFrame Time: 0.1\n1 2\n3 4\n", 11,
     r"expected 3 frames as 'Frames:' declares, found 2 \(file truncated\?\)"),
    ("too-many-frames", _OK_HEAD + "MOTION\nFrames: 1\nFrame Time: 0.1\n1 2\n3 4\n", 11,
     r"expected end of file after the 1 frames declared by 'Frames:', got more"),
]


@pytest.mark.parametrize("text,line,pattern", [c[1:] for c in ERROR_CASES], ids=[c[0] for c in ERROR_CASES])
def test_error_paths(text, line, pattern):
    with pytest.raises(MocapFormatError, match=pattern) as e:
        parse_bvh(text, path="demo.bvh")
    assert e.value.path == "demo.bvh"
    assert e.value.line == line
    assert str(e.value).startswith(f"demo.bvh:{line}: ")
    # CRLF gives the same error on the same line.
    with pytest.raises(MocapFormatError, match=pattern) as e2:
        parse_bvh(text.replace("\n", "\r\n"), path="demo.bvh")
    assert e2.value.line == line


def test_valid_minimal_cases():
    m = parse_bvh(_OK_HEAD + _OK_MOTION)
    assert m.channel_names == ["r.Xposition", "r.Zrotation"]
    assert m.frames.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert m.frame_time == 0.1 and m.end_site_names == []
    assert m.end_site_offsets.shape == (0, 3)
    # zero frames, zero channels, name with a space, two End Sites, blank trailing lines
    text = ("HIERARCHY\nROOT my root {\nOFFSET 0 0 0\nCHANNELS 0\nEnd Site\n{\nOFFSET 1 0 0\n}\n"
            "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 0\nFrame Time: 0.5\n\n\n")
    m = parse_bvh(text)
    assert m.joint_names == ["my root"] and m.frames.shape == (0, 0) and m.fps == 2.0
    assert m.end_site_names == ["my root_end", "my root_end1"]
    assert bvh_forward_kinematics(m, include_end_sites=True).shape == (0, 3, 3)


def test_not_a_string():
    with pytest.raises(MocapFormatError, match=r"expected the BVH text as str, got bytes"):
        parse_bvh(b"HIERARCHY")  # type: ignore[arg-type]


def test_deep_nesting_is_not_recursive():
    depth = 3000  # beyond Python's default recursion limit
    text = "HIERARCHY\n"
    for k in range(depth):
        text += f"{'ROOT' if k == 0 else 'JOINT'} j{k}\n{{\nOFFSET 0 1 0\nCHANNELS 0\n"
    text += "}\n" * depth + "MOTION\nFrames: 1\nFrame Time: 1\n\n"
    with pytest.raises(MocapFormatError, match=r"expected 1 frames .* found 0"):
        parse_bvh(text)
    m = parse_bvh(text.replace("Frames: 1", "Frames: 0"))
    assert m.num_joints == depth and m.parents[-1] == depth - 2


# --------------------------------------------------------------------------------------------------
# forward kinematics


def _naive_fk_of(m: BvhMotion, frames: np.ndarray) -> np.ndarray:
    return _naive_fk(m.joint_names, m.parents, m.offsets.numpy(), m.channels,
                     m.end_site_parents, m.end_site_offsets.numpy(), frames)


def test_fk_known_answer():
    m = parse_bvh(SMALL)
    pos = bvh_forward_kinematics(m, include_end_sites=True)
    assert pos.shape == (2, 3, 3)
    # frame 1: rest pose; frame 2: root at (1, 2, 3) turned 90 deg about Z: x -> y.
    expected = torch.tensor([
        [[0, 0, 0], [1, 0, 0], [1, 2, 0]],
        [[1, 2, 3], [1, 3, 3], [-1, 3, 3]],
    ], dtype=torch.float64)
    torch.testing.assert_close(pos, expected, atol=1e-12, rtol=0)
    assert bvh_forward_kinematics(m).shape == (2, 2, 3)


def test_fk_equals_naive_loop_real(motion):
    idx = torch.arange(0, N_FRAMES, 7)  # 77 frames spread over the take
    frames = motion.frames[idx]
    ours = bvh_forward_kinematics(motion, frames, include_end_sites=True)
    ref = _naive_fk_of(motion, frames.numpy())
    assert ours.shape == (len(idx), N_JOINTS + 7, 3)
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-10, rtol=0)
    # default frames = all of the motion; joints only
    full = bvh_forward_kinematics(motion)
    assert full.shape == (N_FRAMES, N_JOINTS, 3)
    torch.testing.assert_close(full[idx], ours[:, :N_JOINTS], atol=1e-12, rtol=0)
    # root joint = root position channels (root offset is zero in this file)
    torch.testing.assert_close(full[:, 0], motion.frames[:, :3], atol=1e-12, rtol=0)


MIXED = """HIERARCHY
ROOT base
{
  OFFSET 0.5 -1 2
  CHANNELS 4 Yrotation Zposition Xrotation Xposition
  JOINT one
  {
    OFFSET 1 2 3
    CHANNELS 2 Xrotation Zrotation
    JOINT two
    {
      OFFSET 0 -1.5 0.25
      CHANNELS 0
      JOINT three
      {
        OFFSET 2 0 1
        CHANNELS 6 Zposition Yrotation Xrotation Zrotation Yposition Xposition
        End Site
        {
          OFFSET 0.3 0.2 0.1
        }
      }
    }
  }
  JOINT side
  {
    OFFSET -1 0 0
    CHANNELS 1 Yrotation
  }
}
ROOT second
{
  OFFSET 3 3 3
  CHANNELS 3 Xrotation Yrotation Zrotation
  End Site
  {
    OFFSET 0 0 1
  }
}
MOTION
Frames: 0
Frame Time: 0.01
"""


def test_fk_equals_naive_loop_mixed_orders():
    m = parse_bvh(MIXED)
    assert m.parents == [-1, 0, 1, 2, 0, -1]
    assert m.num_channels == 16
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(9, m.num_channels, generator=g, dtype=torch.float64) * 360 - 180
    ours = bvh_forward_kinematics(m, frames, include_end_sites=True)
    ref = _naive_fk_of(m, frames.numpy())
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-10, rtol=0)


def test_fk_batched_equals_per_item(motion):
    frames = motion.frames[:6].reshape(2, 3, N_CHANNELS)
    fk = BvhForwardKinematics(motion, include_end_sites=True)
    batched = fk(frames)
    assert batched.shape == (2, 3, N_JOINTS + 7, 3)
    for b in range(2):
        for t in range(3):
            torch.testing.assert_close(batched[b, t], fk(frames[b, t]), atol=1e-12, rtol=0)


def test_fk_device_dtype(motion, device, dtype):
    frames = motion.frames[:10]
    ref = bvh_forward_kinematics(motion, frames)
    fk = BvhForwardKinematics(motion).to(device)
    out = fk(frames.to(device=device, dtype=dtype))
    assert out.device.type == device.type and out.dtype == dtype
    atol = 1e-9 if dtype == torch.float64 else 5e-4  # |positions| <= ~60 file units
    torch.testing.assert_close(out.cpu().double(), ref, atol=atol, rtol=0)
    # the function follows the frames' device as well
    out2 = bvh_forward_kinematics(motion, frames.to(device=device, dtype=dtype))
    assert out2.device.type == device.type
    torch.testing.assert_close(out2, out, atol=atol, rtol=0)


def test_fk_gradcheck():
    m = parse_bvh(MIXED)
    g = torch.Generator().manual_seed(1)
    frames = (torch.rand(2, m.num_channels, generator=g, dtype=torch.float64) * 120 - 60).requires_grad_()
    fk = BvhForwardKinematics(m, include_end_sites=True)
    assert torch.autograd.gradcheck(fk, (frames,), eps=1e-6, atol=1e-6)


def test_fk_gradient_on_real_motion(motion):
    frames = motion.frames[:2].clone().requires_grad_()
    bvh_forward_kinematics(motion, frames).sum().backward()
    assert frames.grad is not None and torch.isfinite(frames.grad).all()
    # root X position moves every joint by +1 in x: d(sum of all x, y, z)/d Xposition = J
    assert frames.grad[0, 0].item() == pytest.approx(N_JOINTS)


def test_fk_errors(motion):
    fk = BvhForwardKinematics(motion)
    with pytest.raises(ShapeError, match=r"frames must have shape \(\.\.\., 96\), got \(4, 95\)"):
        fk(torch.zeros(4, 95, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"frames must have at least 1 dimensions, got shape \(\)"):
        fk(torch.tensor(1.0))
    with pytest.raises(DTypeError, match=r"frames must be a floating-point tensor, got torch.int64"):
        fk(torch.zeros(4, 96, dtype=torch.long))
    with pytest.raises(DTypeError, match=r"frames must be a torch.Tensor, got ndarray"):
        bvh_forward_kinematics(motion, np.zeros((4, 96)))  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match=r"frames must have shape \(\.\.\., 96\), got \(3,\)"):
        bvh_forward_kinematics(motion, torch.zeros(3, dtype=torch.float64))
    with pytest.raises(DeviceError, match=r"frames is on meta but BvhForwardKinematics buffers is on cpu"):
        BvhForwardKinematics(motion)(torch.zeros(2, 96, device="meta"))


def test_fk_module_moves_buffers(motion):
    fk = BvhForwardKinematics(motion).to(torch.float32)
    assert fk.offsets.dtype == torch.float32
    assert fk.level0_joints.dtype == torch.long  # index buffers keep their dtype
    out = fk(motion.frames[:3].float())
    assert out.dtype == torch.float32 and out.shape == (3, N_JOINTS, 3)


# --------------------------------------------------------------------------------------------------
# fuzzing: only MocapFormatError (or success) may ever come out of the parser

_TOKENS = ["{", "}", "JOINT", "ROOT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "HIERARCHY",
           "Frames:", "Frame Time:", "7", "-1", "0", "3", "nan", "1e999", "Xrotation", "Wrotation",
           "1_0", "abc", "\uff13", "\u0663", "", "\t", "\r", "\x0c", "\u2028", "\x00"]


@pytest.fixture(scope="module")
def short_text(bvh_text) -> str:
    return _short_text(bvh_text, 5)


def _check_parse(text: str) -> None:
    try:
        m = parse_bvh(text, path="fuzz.bvh")
    except MocapFormatError as e:
        assert e.path == "fuzz.bvh"
        n_lines = text.count("\n") + 1
        assert e.line is None or 1 <= e.line <= n_lines
        assert str(e).startswith("fuzz.bvh")
        return
    # success must be self-consistent and usable
    assert m.frames.shape == (m.num_frames, sum(len(c) for c in m.channels))
    assert len(m.parents) == len(m.joint_names) == m.offsets.shape[0]
    out = bvh_forward_kinematics(m, include_end_sites=True)
    assert out.shape == (m.num_frames, m.num_joints + len(m.end_site_names), 3)


_FUZZ = settings(max_examples=50, derandomize=True, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])


@_FUZZ
@given(data=st.data())
def test_fuzz_truncation(short_text, data):
    k = data.draw(st.integers(0, len(short_text)))
    _check_parse(short_text[:k])


@_FUZZ
@given(data=st.data())
def test_fuzz_line_deletion(short_text, data):
    lines = short_text.split("\n")
    drop = data.draw(st.sets(st.integers(0, len(lines) - 1), min_size=1, max_size=4))
    _check_parse("\n".join(ln for i, ln in enumerate(lines) if i not in drop))


@_FUZZ
@given(data=st.data())
def test_fuzz_garbage_lines(short_text, data):
    lines = short_text.split("\n")
    garbage = st.one_of(
        st.text(max_size=30),
        st.lists(st.sampled_from(_TOKENS), max_size=6).map(" ".join),
    )
    for _ in range(data.draw(st.integers(1, 3))):
        at = data.draw(st.integers(0, len(lines)))
        lines.insert(at, data.draw(garbage))
    _check_parse("\n".join(lines))


@_FUZZ
@given(data=st.data())
def test_fuzz_token_replacement(short_text, data):
    toks = re.split(r"(\s+)", short_text)
    words = [i for i, t in enumerate(toks) if t and not t.isspace()]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.sampled_from(words))
        toks[i] = data.draw(st.sampled_from(_TOKENS))
    _check_parse("".join(toks))


def test_fuzz_base_text_parses(short_text, motion):
    m = parse_bvh(short_text)
    assert m.num_frames == 5 and torch.equal(m.frames, motion.frames[:5])
