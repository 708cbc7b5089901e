"""Motion-capture formats: Acclaim ASF/AMC, BVH, and CMU trial names with download."""
from motionbase.mocap.amc import CMU_FPS, Motion, format_amc, load_amc, parse_amc, save_amc
from motionbase.mocap.asf import (
    AsfBone,
    AsfData,
    AsfRoot,
    amc_channel_layout,
    amc_channel_names,
    format_asf,
    load_asf,
    parse_asf,
    read_asf,
    save_asf,
)
from motionbase.mocap.bvh import BvhForwardKinematics, BvhMotion, bvh_forward_kinematics, load_bvh, parse_bvh, save_bvh
from motionbase.mocap.cmu import data_root, parse_trial_name, subject_asf, trial_paths
from motionbase.mocap.errors import MocapFormatError

__all__ = [
    "MocapFormatError",
    "AsfBone",
    "AsfRoot",
    "AsfData",
    "parse_asf",
    "read_asf",
    "load_asf",
    "save_asf",
    "format_asf",
    "amc_channel_layout",
    "amc_channel_names",
    "Motion",
    "parse_amc",
    "load_amc",
    "save_amc",
    "format_amc",
    "CMU_FPS",
    "BvhMotion",
    "parse_bvh",
    "load_bvh",
    "save_bvh",
    "bvh_forward_kinematics",
    "BvhForwardKinematics",
    "data_root",
    "parse_trial_name",
    "subject_asf",
    "trial_paths",
]
