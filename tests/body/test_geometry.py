"""Body segments and radii."""
from __future__ import annotations

import pytest
import torch

from motionbase.body.geometry import CMU_SEGMENT_RADII, BodyGeometry
from motionbase.mocap import load_asf


@pytest.fixture(scope="module")
def skel(cmu_root):
    return load_asf(cmu_root / "subjects/16/16.asf")


def test_every_cmu_bone_has_a_default(skel):
    assert set(skel.joint_names[1:]) == set(CMU_SEGMENT_RADII)
    g = BodyGeometry.from_skeleton(skel)
    assert g.n_segments == 30
    for name, s, e in zip(g.segment_names, g.start.tolist(), g.end.tolist()):
        assert skel.joint_names[e] == name and skel.parents[e] == s


def test_segments_follow_joints(skel):
    g = BodyGeometry.from_skeleton(skel, exclude=["lfingers", "rfingers"])
    assert g.n_segments == 28
    joints = torch.randn(4, 31, 3, dtype=torch.float64)
    a, b, r = g(joints)
    assert a.shape == b.shape == (4, 28, 3) and r.shape == (28,)
    for k, (s, e) in enumerate(zip(g.start.tolist(), g.end.tolist())):
        assert torch.equal(a[:, k], joints[:, s]) and torch.equal(b[:, k], joints[:, e])


def test_build_scales_radii(skel):
    g = BodyGeometry.from_skeleton(skel)
    heavy = g.with_build(1.3)
    torch.testing.assert_close(heavy.radius, 1.3 * g.radius)
    assert float(g.build) == 1.0
    custom = BodyGeometry.from_skeleton(skel, radii={"head": 0.2})
    assert custom.radius[custom.segment_names.index("head")].item() == pytest.approx(0.2)


def test_errors(skel):
    with pytest.raises(KeyError, match="unknown bones"):
        BodyGeometry.from_skeleton(skel, radii={"tail": 0.1})
    with pytest.raises(ValueError, match="build must be positive"):
        BodyGeometry.from_skeleton(skel, build=0)
    with pytest.raises(ValueError, match="no segments"):
        BodyGeometry.from_skeleton(skel, exclude=list(skel.joint_names))
