"""Evaluation: metrics, baselines and the accuracy benchmark (docs/design.md §6)."""
from motionbase.eval.metrics import (
    EVAL_JOINTS,
    MIRROR_THRESHOLD,
    heading_error,
    joint_angle_error,
    mirror_rate,
    mpjpe,
    pa_mpjpe,
    procrustes_align,
)

__all__ = ["EVAL_JOINTS", "MIRROR_THRESHOLD", "mpjpe", "pa_mpjpe", "procrustes_align", "joint_angle_error",
           "heading_error", "mirror_rate"]
