"""The BVH writer: read back by the project's reader and by an independent numpy parser, FK = the ASF/AMC FK."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, ShapeError
from motionbase.mocap import load_amc, load_asf
from motionbase.mocap.asf import read_asf
from motionbase.mocap.bvh import BVH_ROTATION_ORDER, bvh_forward_kinematics, format_bvh, parse_bvh, save_bvh


def _numpy_bvh(text: str):
    """A tiny independent BVH reader and FK: joint/end-site world positions per frame (metres)."""
    tokens = text.split()
    i = 0
    names, parents, offsets, channels, stack = [], [], [], [], []
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            names.append(names[stack[-1]] + "_end")
            parents.append(stack[-1])
            channels.append([])
            i += 2
        elif t == "{":
            stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            offsets.append([float(x) for x in tokens[i + 1 : i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            channels.append(tokens[i + 2 : i + 2 + n])
            i += 2 + n
        else:
            i += 1
    n_frames = int(tokens[tokens.index("Frames:") + 1])
    start = tokens.index("Time:") + 2
    values = np.array([float(x) for x in tokens[start:]]).reshape(n_frames, -1)

    def rot(axis, deg):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]

    out = np.zeros((n_frames, len(names), 3))
    for f in range(n_frames):
        col, G, P = 0, {}, {}
        for j, (p, off, chs) in enumerate(zip(parents, offsets, channels)):
            R, t = np.eye(3), np.array(off)
            for ch in chs:
                v = values[f, col]
                col += 1
                if ch.endswith("position"):
                    t = t + v * np.eye(3)["XYZ".index(ch[0])]
                else:
                    R = R @ rot(ch[0], v)
            G[j] = R if p < 0 else G[p] @ R
            P[j] = t if p < 0 else P[p] + G[p] @ t
            out[f, j] = P[j]
    return names, out


def _bone_ends(asf, names, positions):
    """Each ASF joint (the root, every bone's end) in BVH terms: its first child joint, or its End Site."""
    children = {}
    for parent, kids in asf.hierarchy:
        children.setdefault(parent, []).extend(kids)
    idx = {n: i for i, n in enumerate(names)}
    return lambda joint: positions[..., idx[children[joint][0]] if children.get(joint) else idx[joint + "_end"], :] \
        if joint != "root" else positions[..., idx["root"], :]


@pytest.mark.parametrize("trial, frames", [("16_15", slice(0, 60)), ("07_01", slice(100, 140))])
def test_bvh_joints_equal_the_amc_joints(cmu_root, trial, frames):
    subject = trial.split("_")[0]
    asf_path = cmu_root / "subjects" / subject / f"{subject}.asf"
    asf, skel = read_asf(asf_path), load_asf(asf_path)
    poses = load_amc(cmu_root / "subjects" / subject / f"{trial}.amc", skel).poses[frames]
    text = format_bvh(asf, poses, 120.0)
    truth = skel(poses).numpy()  # (T, 31, 3) metres
    # the project's reader and FK
    b = parse_bvh(text)
    assert b.num_frames == poses.shape[0] and b.frame_time == pytest.approx(1 / 120, rel=1e-6)
    assert b.channels[0] == ("Xposition", "Yposition", "Zposition") + BVH_ROTATION_ORDER
    assert all(c == BVH_ROTATION_ORDER for c in b.channels[1:])
    pos = bvh_forward_kinematics(b, b.frames, include_end_sites=True).numpy()
    end = _bone_ends(asf, list(b.joint_names) + list(b.end_site_names), pos)
    err = max(np.abs(end(n) - truth[:, k]).max() for k, n in enumerate(skel.joint_names))
    assert err < 1e-4, err
    # an independent numpy parser agrees
    names, npos = _numpy_bvh(text)
    end2 = _bone_ends(asf, names, npos)
    err2 = max(np.abs(end2(n) - truth[:, k]).max() for k, n in enumerate(skel.joint_names))
    assert err2 < 1e-4, err2
    # rotation channels are continuous: no ±360° jumps between frames
    assert np.abs(np.diff(b.frames.numpy()[:, 3:], axis=0)).max() < 180


def test_channels_stay_continuous_for_a_walker_seen_from_the_side(cmu_root):
    """A walk turned to face the camera's side (yaw ±90°, where Z·Y·X Euler angles lock) gives smooth
    channel curves: yaw comes first."""
    from motionbase.body.pose import PoseLayout, amc_to_canonical, canonical_to_amc

    asf_path = cmu_root / "subjects/16/16.asf"
    asf, skel = read_asf(asf_path), load_asf(asf_path)
    poses = load_amc(cmu_root / "subjects/16/16_15.amc", skel).poses[10:130]  # (its first arm channels are zeros)
    layout = PoseLayout.from_skeleton(skel)
    cp = amc_to_canonical(poses, layout)
    for yaw in (math.pi / 2, -math.pi / 2, math.pi):
        turned = canonical_to_amc(torch.full_like(cp.heading, yaw) + 0.05 * torch.sin(torch.arange(120.0, dtype=cp.heading.dtype) / 8),
                                  cp.state, layout, cp.translation)
        b = parse_bvh(format_bvh(asf, turned, 120.0))
        step = np.abs(np.diff(b.frames.numpy()[:, 3:], axis=0))
        assert step.max() < 20, (yaw, step.max())  # degrees per 1/120 s: no branch flips
        np.testing.assert_allclose(b.frames.numpy()[:, 3], np.degrees(yaw) + np.degrees(0.05 * np.sin(np.arange(120) / 8)),
                                   atol=1.5)  # the root's Yrotation is the heading


def test_bones_without_dofs_get_zero_channels_and_the_file_is_written(cmu_root, tmp_path):
    asf_path = cmu_root / "subjects/16/16.asf"
    asf, skel = read_asf(asf_path), load_asf(asf_path)
    poses = load_amc(cmu_root / "subjects/16/16_15.amc", skel).poses[:5]
    p = save_bvh(tmp_path / "m.bvh", asf, poses, 25.0)
    b = parse_bvh(p.read_text())
    hip = b.joint_names.index("lhipjoint")  # no dof in the CMU skeleton
    start = b.channel_starts[hip]
    assert torch.equal(b.frames[:, start : start + 3], torch.zeros(5, 3, dtype=b.frames.dtype))
    assert b.frame_time == pytest.approx(0.04) and not (tmp_path / "m.bvh.tmp").exists()
    with pytest.raises(ShapeError, match="poses"):
        format_bvh(asf, poses[:, :10], 25.0)
    for bad in (0, -1, math.nan, True):
        with pytest.raises(ConfigError, match="fps"):
            format_bvh(asf, poses, bad)
