"""The body model: ASF skeleton with batched forward kinematics, and pose vectors."""
from motionbase.body.pose import (
    CanonicalPose,
    PoseLayout,
    amc_to_canonical,
    amc_to_state,
    canonical_to_amc,
    continuous_canonical,
    root_rotation,
    state_to_amc,
    unwrap_angles,
)
from motionbase.body.skeleton import FKResult, Skeleton

__all__ = [
    "Skeleton",
    "FKResult",
    "PoseLayout",
    "CanonicalPose",
    "amc_to_state",
    "state_to_amc",
    "amc_to_canonical",
    "canonical_to_amc",
    "continuous_canonical",
    "root_rotation",
    "unwrap_angles",
]
