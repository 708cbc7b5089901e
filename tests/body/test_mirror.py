"""The left/right exchange and the depth mirror: exact on a symmetric body, linear in the base space
of a model trained with the mirrors, and its errors."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from motionbase.body.mirror import (
    base_mirror,
    channel_mirror,
    depth_mirror_heading,
    mirror_canonical_sequence,
)
from motionbase.body.pose import PoseLayout, amc_to_canonical
from motionbase.body.skeleton import Skeleton
from motionbase.errors import ConfigError, ShapeError
from motionbase.mocap.asf import read_asf
from motionbase.mocap.cmu import subject_asf


@pytest.fixture(scope="module")
def asf16(cmu_root):
    return read_asf(subject_asf("16", root=str(cmu_root), download=False))


def _symmetric(asf):
    """Subject 16's skeleton made exactly left/right symmetric: every ``r`` bone the mirror of its
    ``l`` partner (direction's x negated, same length), the bones between them in the sagittal plane."""
    bones = {b.name: b for b in asf.bones}
    out = []
    for b in asf.bones:
        if b.name.startswith("r") and ("l" + b.name[1:]) in bones:
            left = bones["l" + b.name[1:]]
            d = (-left.direction[0], left.direction[1], left.direction[2])
            out.append(replace(b, direction=d, length=left.length))
        elif b.name.startswith("l") and ("r" + b.name[1:]) in bones:
            out.append(b)
        else:
            d = np.array([0.0, b.direction[1], b.direction[2]])
            d = d / max(np.linalg.norm(d), 1e-12) if np.linalg.norm(d) > 0 else np.array(b.direction)
            out.append(replace(b, direction=tuple(float(v) for v in d)))
    return replace(asf, bones=tuple(out))


def _joint_swap(skeleton) -> list[int]:
    names = list(skeleton.joint_names)
    pos = {n: i for i, n in enumerate(names)}
    out = []
    for n in names:
        other = ("r" if n[0] == "l" else "l") + n[1:] if n[:1] in ("l", "r") else n
        out.append(pos.get(other, pos[n]))
    return out


def _poses(heldout_walk, n=12):
    return heldout_walk.motion.poses[:: max(1, heldout_walk.motion.n_frames // n)][:n].to(torch.float64)


@pytest.mark.parametrize("kind", ["amc", "raw", "canonical"])
def test_the_exchange_is_a_signed_permutation_and_an_involution(asf16, kind):
    sk = Skeleton(asf16)
    m = channel_mirror(sk, kind)
    E = m.matrix()
    assert torch.equal(E @ E, torch.eye(m.dim, dtype=torch.float64))
    assert torch.equal(E.abs().sum(0), torch.ones(m.dim, dtype=torch.float64))  # one ±1 per column
    x = torch.randn(4, m.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(m(x), x @ E.T)
    # partners swap; ry and rz change sign, rx keeps it
    names = list(m.names)
    if "lfemur.rx" in names:
        i, j = names.index("lfemur.rx"), names.index("rfemur.rx")
        assert E[j, i] == 1.0 and E[i, j] == 1.0
        i, j = names.index("lfemur.ry"), names.index("rfemur.ry")
        assert E[j, i] == -1.0


def test_mirrored_poses_are_the_reflected_body_on_a_symmetric_skeleton(asf16, heldout_walk):
    sym = Skeleton(_symmetric(asf16))
    m = channel_mirror(sym, "amc")
    poses = _poses(heldout_walk)
    joints = sym(poses)
    mirrored = sym(m(poses))
    # the reflection in the world's x = 0 plane with left and right joints relabelled
    reflected = (joints * torch.tensor([-1.0, 1.0, 1.0], dtype=joints.dtype))[:, _joint_swap(sym)]
    assert torch.allclose(mirrored, reflected, atol=1e-9)


def test_the_real_skeleton_is_nearly_symmetric(asf16, heldout_walk):
    sk = Skeleton(asf16)
    poses = _poses(heldout_walk)
    joints = sk(poses)
    reflected = (joints * torch.tensor([-1.0, 1.0, 1.0], dtype=joints.dtype))[:, _joint_swap(sk)]
    err = (sk(channel_mirror(sk, "amc")(poses)) - reflected).norm(dim=-1).max()
    assert 0 < float(err) < 0.06  # subject 16's left and right bones differ by a few centimetres


def test_the_canonical_exchange_agrees_with_the_amc_one(asf16, heldout_walk):
    sk = Skeleton(asf16)
    layout = PoseLayout.from_skeleton(sk)
    poses = _poses(heldout_walk)
    cp = amc_to_canonical(poses, layout)
    cm = amc_to_canonical(channel_mirror(sk, "amc")(poses), layout)
    h, s, t = mirror_canonical_sequence(cp.heading, cp.state, cp.translation, channel_mirror(sk, "canonical"))
    d = torch.remainder(cm.heading - h + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(d, torch.zeros_like(d), atol=1e-9)
    assert torch.allclose(cm.state, s, atol=1e-9)
    assert torch.allclose(cm.translation, t, atol=1e-9)


def test_the_depth_mirror_casts_the_same_orthographic_silhouette(asf16, heldout_walk):
    """(E s, π − h) is the body reflected through the image plane (camera z), left and right relabelled."""
    sym = Skeleton(_symmetric(asf16))
    layout = PoseLayout.from_skeleton(sym)
    from motionbase.body.pose import canonical_to_amc

    poses = _poses(heldout_walk)
    cp = amc_to_canonical(poses, layout)
    E = channel_mirror(sym, "canonical")
    for h in (0.0, 0.7, math.pi / 2, 2.5):
        hh = torch.full_like(cp.heading, h)
        a = sym(canonical_to_amc(hh, cp.state, layout))
        b = sym(canonical_to_amc(depth_mirror_heading(hh), E(cp.state), layout))
        a, b = a - a[:, :1], b - b[:, :1]
        # the world's z is the camera's line of sight at azimuth 0: reflect it, relabel left and right
        want = (a * torch.tensor([1.0, 1.0, -1.0], dtype=a.dtype))[:, _joint_swap(sym)]
        assert torch.allclose(b, want, atol=1e-9), h


def test_depth_mirror_heading_formula_and_wrap():
    h = torch.tensor([0.0, 0.3, -2.0, math.pi / 2, 3.0], dtype=torch.float64)
    for a in (0.0, 0.2, -0.4):
        got = depth_mirror_heading(h, a)
        want = np.remainder(np.pi - h.numpy() - 2 * a + np.pi, 2 * np.pi) - np.pi
        assert np.allclose(got.numpy(), want)
        assert bool(((got >= -math.pi) & (got < math.pi)).all())
        # an involution (up to the wrap)
        back = depth_mirror_heading(got, a)
        assert np.allclose(np.cos(back.numpy()), np.cos(h.numpy())) and np.allclose(np.sin(back.numpy()), np.sin(h.numpy()))


def test_base_mirror_against_a_numpy_reference(walk_model):
    m = channel_mirror(walk_model.skeleton, "canonical")
    bm = walk_model.base_mirror()
    B = walk_model.base.basis.double().numpy()
    mu = walk_model.base.mean.double().numpy()
    E = m.matrix().numpy()
    assert np.allclose(bm.matrix.double().numpy(), B @ E.T @ B.T, atol=1e-6)
    assert np.allclose(bm.offset.double().numpy(), (mu @ E.T - mu) @ B.T, atol=1e-6)
    # x' = project(E reconstruct(x)) for this space
    x = torch.randn(3, walk_model.n_components, generator=torch.Generator().manual_seed(1)).to(walk_model.dtype)
    want = walk_model.base.project(m(walk_model.base.reconstruct(x).double()).to(walk_model.dtype))
    assert torch.allclose(bm(x), want, atol=1e-5)
    # the paper's space (learnt without the mirrors) is far from mapped onto itself
    assert bm.residual > 0.1


def test_a_model_trained_with_the_mirrors_has_the_exact_exchange(cmu_root):
    from motionbase.config import config_from_dict
    from motionbase.training import train

    cfg = config_from_dict({
        "name": "walk-mirror-test",
        "data": {"trials": ["16_15", "16_16", "16_21"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 25, "mirror": True},
        "output": {"figures": False},
    })
    res = train(cfg, progress=False)
    bm = res.model.base_mirror()
    M = bm.matrix.double()
    eye = torch.eye(M.shape[0], dtype=torch.float64)
    assert bm.residual < 1e-9
    assert torch.allclose(M @ M, eye, atol=1e-9) and torch.allclose(M.T @ M, eye, atol=1e-9)
    assert float(bm.offset.abs().max()) < 1e-9
    assert res.report["mirror"]["residual"] < 1e-9
    # the report's trials and Table 1 are the clips as recorded, not their mirrors
    assert [t["trial"] for t in res.report["trials"]] == ["16_15", "16_16", "16_21"]
    assert all(isinstance(k["mirrored"], bool) for k in res.report["clusters"]["key_frames"])


def test_errors_name_the_problem(asf16, walk_model):
    sk = Skeleton(asf16)
    with pytest.raises(ShapeError, match="kind must be"):
        channel_mirror(sk, "mirror")
    bones = list(asf16.bones)
    k = next(i for i, b in enumerate(bones) if b.name == "rfemur")
    lopsided = replace(asf16, bones=tuple(bones[:k] + [replace(bones[k], dof=bones[k].dof[:2])] + bones[k + 1:]))
    with pytest.raises(ShapeError, match="rfemur.*no left/right mirror|no left/right mirror"):
        channel_mirror(type("S", (), {"asf": lopsided, "channel_names": Skeleton(lopsided).channel_names})(), "amc")
    k = next(i for i, b in enumerate(bones) if b.name == "rhumerus")
    twisted = replace(asf16, bones=tuple(bones[:k] + [replace(bones[k], axis=(10.0, 0.0, 0.0))] + bones[k + 1:]))
    with pytest.raises(ShapeError, match="is not the mirror"):
        channel_mirror(Skeleton(twisted), "amc")
    m = channel_mirror(sk, "canonical")
    with pytest.raises(ShapeError, match="x must have"):
        m(torch.zeros(3, m.dim + 1, dtype=torch.float64))
    with pytest.raises(ShapeError, match="cannot take a mirror"):
        base_mirror(torch.zeros(4, dtype=torch.float64), torch.zeros(2, 4, dtype=torch.float64), m)
    with pytest.raises(ShapeError, match="share their leading shape"):
        mirror_canonical_sequence(torch.zeros(3), torch.zeros(4, m.dim, dtype=torch.float64), torch.zeros(3, 3), m)


def test_a_raw_model_has_no_base_mirror(walk_model):
    raw = type(walk_model).__new__(type(walk_model))
    raw.__dict__.update(walk_model.__dict__)
    raw.state = "raw"
    with pytest.raises(ConfigError, match="needs a canonical model"):
        raw.base_mirror()
