"""Forward kinematics against an independent numpy implementation, batching, gradients, devices."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from motionbase.errors import ConfigError, DeviceError, DTypeError, ShapeError
from motionbase.mocap import load_amc, load_asf, read_asf
from tests._ref.numpy_fk import fk_frame, read_amc_frames

N_FRAMES = 50


def first_trial(cmu_root: Path, subject: Path) -> Path:
    return sorted(subject.glob("*.amc"))[0]


def subjects(cmu_root: Path) -> list[Path]:
    return sorted(p for p in (cmu_root / "subjects").iterdir() if p.is_dir())


def test_fk_matches_numpy_reference_on_every_subject(cmu_root):
    checked = 0
    for subj in subjects(cmu_root):
        asf_path = subj / f"{subj.name}.asf"
        amc_path = first_trial(cmu_root, subj)
        skel = load_asf(asf_path)
        motion = load_amc(amc_path, skel)
        joints = skel(motion.poses[:N_FRAMES])
        assert joints.shape == (N_FRAMES, 31, 3) and joints.dtype == torch.float64
        ref_frames = read_amc_frames(amc_path, N_FRAMES)
        for t, fr in enumerate(ref_frames):
            pos = fk_frame(asf_path, fr)
            ref = np.stack([pos[n] for n in skel.joint_names])
            np.testing.assert_allclose(joints[t].numpy(), ref, atol=1e-6, rtol=0)
        checked += 1
    # one per skeleton that trials.tsv lists (15 when written)
    lines = (cmu_root / "trials.tsv").read_text().splitlines()
    kind = lines[0].split("\t").index("kind")
    assert checked == sum(line.split("\t")[kind] == "asf" for line in lines[1:] if line.strip())
    assert checked >= 13


def test_float32_within_1e4(cmu_root):
    skel = load_asf(cmu_root / "subjects/16/16.asf")
    m = load_amc(cmu_root / "subjects/16/16_15.amc", skel)
    j64 = skel(m.poses[:N_FRAMES])
    skel32 = load_asf(cmu_root / "subjects/16/16.asf").to(torch.float32)
    j32 = skel32(m.poses[:N_FRAMES].float())
    assert j32.dtype == torch.float32
    assert (j32.double() - j64).abs().max() < 1e-4


def test_to_float32_and_back_keeps_float64_precision(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    m = load_amc(cmu_root / "subjects/07/07_01.amc", skel)
    ref = skel(m.poses[:5])
    consts = skel.directions.clone(), skel.channel_to_si.clone()
    skel.to(torch.float32).to(torch.float64)
    assert skel.lengths.dtype == torch.float64
    # constants and the chain are rebuilt from the ASF exactly; lengths are rounded like any state
    assert torch.equal(skel.directions, consts[0]) and torch.equal(skel.channel_to_si, consts[1])
    torch.testing.assert_close(skel(m.poses[:5]), ref, atol=1e-6, rtol=0)
    skel.lengths.copy_(torch.tensor([b.length * skel.metres_per_unit for b in skel.asf.bones], dtype=torch.float64))
    torch.testing.assert_close(skel(m.poses[:5]), ref, atol=1e-12, rtol=0)


def test_batched_equals_per_frame_and_any_leading_dims(cmu_root, device, dtype):
    skel = load_asf(cmu_root / "subjects/07/07.asf").to(device=device, dtype=dtype)
    poses = load_amc(cmu_root / "subjects/07/07_01.amc", skel).poses[:12].to(device, dtype)
    batched = skel(poses)
    loop = torch.stack([skel(p) for p in poses])
    torch.testing.assert_close(batched, loop)
    bt = skel(poses.reshape(3, 4, 62))
    assert bt.shape == (3, 4, 31, 3)
    torch.testing.assert_close(bt.reshape(12, 31, 3), batched)
    assert skel(poses[0]).shape == (31, 3)


def test_rotations_are_orthonormal_and_consistent(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    m = load_amc(cmu_root / "subjects/07/07_01.amc", skel)
    out = skel.forward_kinematics(m.poses[:4])
    R = out.rotations
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=1e-12, rtol=0)
    # bone end = parent end + length · G · direction  (docs/design.md §3)
    for j, p in enumerate(skel.parents):
        if p < 0:
            continue
        b = j - 1
        want = out.joints[:, p] + skel.lengths[b] * (R[:, j] @ skel.directions[b])
        torch.testing.assert_close(out.joints[:, j], want, atol=1e-12, rtol=0)


def test_si_units_equal_amc_units(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    poses = load_amc(cmu_root / "subjects/07/07_01.amc", skel).poses[:3]
    torch.testing.assert_close(skel(poses * skel.channel_to_si, units="si"), skel(poses))


def test_rescaled_body(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    poses = load_amc(cmu_root / "subjects/07/07_01.amc", skel).poses[:3].clone()
    poses[:, :3] = 0  # root at the origin: every joint scales with the lengths
    tall = skel.scaled(1.25)
    torch.testing.assert_close(tall(poses), 1.25 * skel(poses))
    torch.testing.assert_close(skel.forward_kinematics(poses, lengths=1.25 * skel.lengths).joints, tall(poses))


def test_gradcheck_float64(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    poses = load_amc(cmu_root / "subjects/07/07_01.amc", skel).poses[:2].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: skel(x), (poses,), eps=1e-6, atol=1e-6)
    lengths = skel.lengths.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda L: skel.forward_kinematics(poses.detach(), lengths=L).joints, (lengths,), eps=1e-6, atol=1e-6
    )


def test_bone_levels_equal_the_pytorch_kinematics_chain(cmu_root, dtype):
    """The default FK (one step per bone-tree depth) against the pytorch-kinematics chain on every
    subject's skeleton: perturbed poses (every channel moved, so every DOF slot is exercised), other
    bone lengths, joints and rotations, values and gradients."""
    g = torch.Generator().manual_seed(4)
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    for subj in subjects(cmu_root):
        skel = load_asf(subj / f"{subj.name}.asf").to(dtype)
        poses = load_amc(first_trial(cmu_root, subj), skel).poses[:6].to(dtype)
        poses = poses + (40 * torch.randn(poses.shape, generator=g, dtype=torch.float64)).to(dtype)
        lengths = skel.lengths * (0.8 + 0.4 * torch.rand(6, skel.lengths.shape[0], generator=g, dtype=torch.float64)).to(dtype)
        a = skel.forward_kinematics(poses, lengths=lengths)
        b = skel.forward_kinematics(poses, lengths=lengths, method="chain")
        torch.testing.assert_close(a.joints, b.joints, atol=tol, rtol=0)
        torch.testing.assert_close(a.rotations, b.rotations, atol=tol, rtol=0)
    if dtype == torch.float64:
        x = poses.clone().requires_grad_(True)
        L = lengths.clone().requires_grad_(True)
        w = torch.randn(6, skel.n_joints, 3, generator=g, dtype=torch.float64)
        grads = [torch.autograd.grad((skel.forward_kinematics(x, lengths=L, method=m).joints * w).sum(), (x, L))
                 for m in ("levels", "chain")]
        for ga, gb in zip(*grads):
            torch.testing.assert_close(ga, gb, atol=1e-10, rtol=1e-10)


def test_bone_levels_equal_the_chain_on_a_skeleton_unlike_cmus(cmu_root):
    """CMU's skeletons have the root at the origin, no root orientation and every axis XYZ: here the
    root's channels come in another order with translations between rotations, its axis is ZXY with
    a position and an orientation, and two bones list their DOFs and axes in other orders."""
    from motionbase.body import Skeleton
    from motionbase.mocap.asf import parse_asf

    text = (cmu_root / "subjects/16/16.asf").read_text()
    text = text.replace("order TX TY TZ RX RY RZ", "order RZ TZ RX TX RY TY", 1).replace("axis XYZ", "axis ZXY", 1)
    text = text.replace("position 0 0 0", "position 1 2 3", 1).replace("orientation 0 0 0", "orientation 10 -25 40", 1)
    lines = text.splitlines()
    for bone, axis, dof in (("lfemur", "5 -10 20  ZYX", "rz rx ry"), ("lhumerus", "180 -30 -90   YZX", "rz rx")):
        i = lines.index(next(line for line in lines if line.strip() == f"name {bone}"))
        j = next(k for k in range(i, i + 6) if lines[k].strip().startswith("axis"))
        lines[j] = f"     axis {axis}"
        lines[j + 1] = f"    dof {dof}"
        if bone == "lhumerus":  # two limits for two DOFs
            lines[j + 2 : j + 5] = [lines[j + 2], lines[j + 3]]
    skel = Skeleton(parse_asf("\n".join(lines), "modified 16.asf"))
    assert skel.channel_names[:6] == ("root.rz", "root.tz", "root.rx", "root.tx", "root.ry", "root.ty")
    g = torch.Generator().manual_seed(5)
    poses = 60 * torch.randn(8, skel.n_channels, generator=g, dtype=torch.float64)
    a = skel.forward_kinematics(poses)
    b = skel.forward_kinematics(poses, method="chain")
    torch.testing.assert_close(a.joints, b.joints, atol=1e-12, rtol=0)
    torch.testing.assert_close(a.rotations, b.rotations, atol=1e-12, rtol=0)


def _same_topology_other_constants(cmu_root: Path):
    """Subject 16's skeleton with another root position and orientation and other bone axes (the same
    channels, bones and DOFs: one topology, other per-skeleton constants)."""
    from motionbase.body import Skeleton
    from motionbase.mocap.asf import parse_asf

    text = (cmu_root / "subjects/16/16.asf").read_text()
    text = text.replace("position 0 0 0", "position 1 2 3", 1).replace("orientation 0 0 0", "orientation 10 -25 40", 1)
    lines = text.splitlines()
    i = lines.index(next(line for line in lines if line.strip() == "name lfemur"))
    j = next(k for k in range(i, i + 6) if lines[k].strip().startswith("axis"))
    lines[j] = "     axis 5 -10 20  XYZ"
    return Skeleton(parse_asf("\n".join(lines), "16.asf, moved and turned"))


@pytest.mark.parametrize("n", [1, 37])
def test_skeletons_in_one_batch_equal_their_own_kinematics(cmu_root, dtype, n):
    """joints_of_skeletons: subjects 07, 16, 35 and a moved and turned 16 in one batch (one topology),
    07 listed again next to itself and after the others (a run of one skeleton's rows, and the same
    skeleton apart), and a skeleton of another topology on its own, each equal to its own forward
    bit for bit."""
    from motionbase.body import Skeleton
    from motionbase.body.skeleton import _topology, joints_of_skeletons
    from motionbase.mocap.asf import parse_asf

    skels = [load_asf(cmu_root / f"subjects/{s}/{s}.asf") for s in ("07", "16", "35")]
    skels.append(_same_topology_other_constants(cmu_root))
    other_text = (cmu_root / "subjects/07/07.asf").read_text().replace("order TX TY TZ RX RY RZ", "order TX TY TZ RZ RY RX", 1)
    skels.append(Skeleton(parse_asf(other_text, "07.asf, another root order")))
    skels = [s.to(dtype) for s in skels]
    skels = [skels[0], skels[0], *skels[1:4], skels[0], skels[4]]
    assert len({_topology(s) for s in skels}) == 2
    assert not torch.equal(skels[2]._fk["position"], skels[4]._fk["position"])
    g = torch.Generator().manual_seed(3)
    poses = [(40 * torch.randn(n, 2, s.n_channels, generator=g, dtype=torch.float64)).to(dtype) for s in skels]
    got = joints_of_skeletons(skels, poses)
    for s, q, j in zip(skels, poses, got):
        assert j.shape == (n, 2, 31, 3)
        assert torch.equal(j, s(q))
    with pytest.raises(ShapeError, match="2 skeletons and 1 poses"):
        joints_of_skeletons(skels[:2], poses[:1])
    with pytest.raises(ShapeError, match="at least one"):
        joints_of_skeletons([], [])
    with pytest.raises(ShapeError, match=r"poses must have shape \(\.\.\., 62\)"):
        joints_of_skeletons(skels[:2], [poses[0], poses[1][..., :61]])
    with pytest.raises(DTypeError, match="floating-point"):
        joints_of_skeletons(skels[:2], [poses[0], poses[1].long()])


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().view(torch.int32 if t.dtype == torch.float32 else torch.int64)


def test_compiled_kinematics_equal_the_torch_path_bit_for_bit(cmu_root, dtype):
    """The numba kernel against the torch path of the bone levels on every subject's skeleton:
    joints and rotations equal to the bit (signs of zero included), on random poses with exact
    zeros and right angles among them, and on per-body constants (skeletons in one batch)."""
    from motionbase.body.skeleton import _topology, joints_of_skeletons

    g = torch.Generator().manual_seed(11)
    skels = []
    for subject in subjects(cmu_root):
        skel = load_asf(subject / f"{subject.name}.asf").to(dtype)
        skels.append(skel)
        poses = (60 * torch.randn(300, skel.n_channels, generator=g, dtype=torch.float64)).to(dtype)
        poses[:5] = 0
        poses[5:40, ::3] = 90.0
        with torch.no_grad():
            fast = skel.forward_kinematics(poses, backend="compiled")
            ref = skel.forward_kinematics(poses, backend="torch")
        assert torch.equal(_bits(fast.joints), _bits(ref.joints)), subject.name
        assert torch.equal(_bits(fast.rotations), _bits(ref.rotations)), subject.name
    # per-body constants: the batch of joints_of_skeletons on the kernel against each skeleton's torch path
    same = [s for s in skels if _topology(s) == _topology(skels[0])][:4]
    poses = [(40 * torch.randn(7, s.n_channels, generator=g, dtype=torch.float64)).to(dtype) for s in same]
    with torch.no_grad():
        got = joints_of_skeletons(same, poses)
        for s, q, j in zip(same, poses, got):
            assert torch.equal(_bits(j), _bits(s.forward_kinematics(q, backend="torch").joints))


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")  # torch.func's own import
def test_compiled_kinematics_only_where_it_applies(cmu_root):
    """"auto" takes the torch path wherever autograd of either mode or torch.func tracks the poses,
    so their derivatives flow; "compiled" says why it cannot run; the chain takes no backend."""
    import torch.autograd.forward_ad as fwAD

    from motionbase.body import _fk_cpu

    skel = load_asf(cmu_root / "subjects/07/07.asf")
    g = torch.Generator().manual_seed(2)
    p = torch.randn(2, 62, generator=g, dtype=torch.float64)
    x = p.clone().requires_grad_(True)
    (skel.forward_kinematics(x).joints.sum()).backward()
    ref = x.grad.clone()
    assert torch.isfinite(ref).all() and ref.abs().sum() > 0
    # forward mode: the tangent of "auto" is the torch path's
    tangent = torch.randn(2, 62, generator=g, dtype=torch.float64)
    with fwAD.dual_level():
        auto = fwAD.unpack_dual(skel(fwAD.make_dual(p, tangent))).tangent
        torch_path = fwAD.unpack_dual(skel.forward_kinematics(fwAD.make_dual(p, tangent), backend="torch").joints).tangent
    assert auto is not None and torch.equal(auto, torch_path)
    # torch.func: forward and reverse Jacobians agree
    jf = torch.func.jacfwd(lambda q: skel(q))(p[0])
    jr = torch.func.jacrev(lambda q: skel(q))(p[0])
    torch.testing.assert_close(jf, jr, rtol=1e-9, atol=1e-12)
    with pytest.raises(ConfigError, match=r"compiled forward kinematics has no gradient: autograd tracks the poses "
                                          r"or the lengths \(use backend='torch'\)"):
        skel.forward_kinematics(x, backend="compiled")
    with pytest.raises(DTypeError, match="compiled forward kinematics takes float32 or float64, got torch.float16"):
        raise _fk_cpu.why_not(p.half(), skel.lengths[None])
    with pytest.raises(ValueError, match="backend must be 'auto', 'torch' or 'compiled', got 'numba'"):
        skel.forward_kinematics(p, backend="numba")
    with pytest.raises(ValueError, match="backend 'compiled' is of method='levels'; the chain has one path"):
        skel.forward_kinematics(p, method="chain", backend="compiled")
    # per-body constants must be one shared row or one per body
    k = dict(skel._fk)
    k["pre"] = k["pre"].expand(3, *k["pre"].shape)
    x0 = torch.cat([p * skel.channel_to_si, p.new_zeros(2, 1)], dim=-1)
    with pytest.raises(ShapeError, match=r"constant pre has 3 rows; one shared, or one per body \(2\)"):
        _fk_cpu.levels_fk_cpu(x0, x0[:, k["slot_channel"]], skel.lengths.expand(2, -1), k)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_compiled_kinematics_refuse_another_device(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf").cuda()
    with pytest.raises(DeviceError, match="compiled forward kinematics runs on the CPU; the poses are on cuda"):
        skel.forward_kinematics(torch.zeros(1, 62, dtype=torch.float64, device="cuda"), backend="compiled")


def test_joint_names_and_channels(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    assert skel.joint_names[0] == "root" and len(skel.joint_names) == 31
    assert len(skel.channel_names) == 62 and skel.channel_names[:3] == ("root.tx", "root.ty", "root.tz")
    assert skel.parents[skel.joint_names.index("lfemur")] == skel.joint_names.index("lhipjoint")
    assert skel.joint_index(["head", "root"]).tolist() == [skel.joint_names.index("head"), 0]
    with pytest.raises(KeyError, match="unknown joint 'nose'"):
        skel.joint_index(["nose"])
    buffers = dict(skel.named_buffers())
    assert set(buffers) == {"channel_to_si", "lengths", "directions"}


def test_errors(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    with pytest.raises(ShapeError, match=r"poses must have shape \(\.\.\., 62\), got \(4, 61\)"):
        skel(torch.zeros(4, 61, dtype=torch.float64))
    with pytest.raises(DTypeError, match="floating-point"):
        skel(torch.zeros(4, 62, dtype=torch.long))
    with pytest.raises(DTypeError, match="torch.Tensor"):
        skel(np.zeros((4, 62)))
    with pytest.raises(ValueError, match="units must be"):
        skel(torch.zeros(1, 62, dtype=torch.float64), units="deg")
    with pytest.raises(ValueError, match="method must be 'levels' or 'chain', got 'euler'"):
        skel.forward_kinematics(torch.zeros(1, 62, dtype=torch.float64), method="euler")
    with pytest.raises(ShapeError, match="lengths"):
        skel.forward_kinematics(torch.zeros(1, 62, dtype=torch.float64), lengths=torch.ones(3))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_device_mismatch(cmu_root):
    skel = load_asf(cmu_root / "subjects/07/07.asf")
    with pytest.raises(DeviceError, match="call skel.to"):
        skel(torch.zeros(1, 62, dtype=torch.float64, device="cuda"))


def test_translational_dofs_are_rejected(cmu_root):
    from dataclasses import replace

    from motionbase.body import Skeleton
    from motionbase.mocap import MocapFormatError

    asf = read_asf(cmu_root / "subjects/07/07.asf")
    bones = list(asf.bones)
    bones[1] = replace(bones[1], dof=("rx", "l"), limits=())
    with pytest.raises(MocapFormatError, match="rotational DOFs only"):
        Skeleton(replace(asf, bones=tuple(bones)))
