"""Body geometry for rendering: one segment per bone, with a radius (half-width) in metres.

A segment runs from a bone's parent joint to its own joint (the bone's end point). Its radius is the
half-width of the limb's outline; the convolution-curve renderer turns it into the kernel width.
Defaults exist for every CMU bone (torso and head included); a single ``build`` factor makes the
body slimmer or heavier, independently of the skeleton's bone lengths (its height/proportions).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import torch
from torch import nn

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError

__all__ = ["BodyGeometry", "CMU_SEGMENT_RADII", "segment_endpoints"]

#: Default half-widths (metres) of the CMU bones, from typical adult body dimensions.
CMU_SEGMENT_RADII: Mapping[str, float] = {
    "lhipjoint": 0.08, "rhipjoint": 0.08,
    "lfemur": 0.075, "rfemur": 0.075,
    "ltibia": 0.055, "rtibia": 0.055,
    "lfoot": 0.045, "rfoot": 0.045,
    "ltoes": 0.035, "rtoes": 0.035,
    "lowerback": 0.13, "upperback": 0.13, "thorax": 0.14,
    "lowerneck": 0.06, "upperneck": 0.055, "head": 0.10,
    "lclavicle": 0.07, "rclavicle": 0.07,
    "lhumerus": 0.05, "rhumerus": 0.05,
    "lradius": 0.042, "rradius": 0.042,
    "lwrist": 0.035, "rwrist": 0.035,
    "lhand": 0.035, "rhand": 0.035,
    "lfingers": 0.025, "rfingers": 0.025,
    "lthumb": 0.02, "rthumb": 0.02,
}  # fmt: skip

#: Radius used for a bone name that has no default (non-CMU skeletons).
FALLBACK_RADIUS = 0.04


def segment_endpoints(joints: torch.Tensor, start: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Segment start and end points from joint positions.

    Shapes:
        joints: (..., J, D) with D = 2 or 3; start, end: (S,) joint indices → a, b: (..., S, D).
    """
    check_tensor(joints, "joints", min_ndim=2)
    return joints[..., start, :], joints[..., end, :]


class BodyGeometry(nn.Module):
    """Segments (parent joint → joint) and radii of a skeleton's body.

    Args:
        joint_names: the skeleton's joint names (``"root"`` first).
        parents: parent joint index per joint (-1 for the root).
        radii: optional per-bone radius overrides in metres; bones not named get the CMU defaults.
        build: overall width factor (1 = the defaults).
        exclude: bone names to leave out of the silhouette (e.g. fingers).

    Buffers:
        start, end: (S,) joint indices of each segment.
        base_radius: (S,) radii in metres at build 1.
        build: () the width factor.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        parents: Sequence[int],
        radii: Mapping[str, float] | None = None,
        build: float = 1.0,
        exclude: Sequence[str] = (),
    ):
        super().__init__()
        if len(joint_names) != len(parents):
            raise ValueError(f"{len(joint_names)} joint names but {len(parents)} parents")
        table = dict(CMU_SEGMENT_RADII)
        table.update(radii or {})
        bad = [n for n in (radii or {}) if n not in joint_names]
        if bad:
            raise KeyError(f"radius given for unknown bones {bad}")
        keep = [j for j, p in enumerate(parents) if p >= 0 and joint_names[j] not in set(exclude)]
        if not keep:
            raise ConfigError("the body has no segments: every bone is excluded (check body.exclude)")
        if not build > 0:
            raise ConfigError(f"build must be positive, got {build}")
        self.segment_names: tuple[str, ...] = tuple(joint_names[j] for j in keep)
        self.register_buffer("start", torch.tensor([parents[j] for j in keep], dtype=torch.long))
        self.register_buffer("end", torch.tensor(keep, dtype=torch.long))
        r = [table.get(joint_names[j], FALLBACK_RADIUS) for j in keep]
        self.register_buffer("base_radius", torch.tensor(r, dtype=torch.float64))
        self.register_buffer("build", torch.tensor(float(build), dtype=torch.float64))

    @classmethod
    def from_skeleton(cls, skeleton, **kwargs) -> "BodyGeometry":
        """Geometry of a :class:`~motionbase.body.skeleton.Skeleton` (``joint_names``, ``parents``)."""
        return cls(skeleton.joint_names, skeleton.parents, **kwargs)

    @property
    def n_segments(self) -> int:
        return int(self.start.numel())

    @property
    def radius(self) -> torch.Tensor:
        """(S,) radii in metres: ``build · base_radius``."""
        return self.build * self.base_radius

    def with_build(self, build: float) -> "BodyGeometry":
        """A copy with another build factor."""
        import copy

        other = copy.deepcopy(self)
        if not build > 0:
            raise ConfigError(f"build must be positive, got {build}")
        other.build.fill_(float(build))
        return other

    def forward(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Segment endpoints and radii.

        Shapes:
            joints: (..., J, D) → a, b: (..., S, D), radius: (S,) in the joints' units (metres).
        """
        a, b = segment_endpoints(joints, self.start, self.end)
        return a, b, self.radius.to(joints.dtype)
