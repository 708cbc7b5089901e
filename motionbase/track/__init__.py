"""Tracking: likelihood, automatic initialisation, the particle filter and the tracker (paper Sec. 4–5)."""
from motionbase.track.init import InitResult, InitSettings, auto_initialise
from motionbase.track.likelihood import (
    LikelihoodSettings,
    Query,
    ShapeContextLikelihood,
    cost_of_models,
    cost_of_segment_sets,
    temperature_from_costs,
)
from motionbase.track.particle_filter import FilterRun, FilterSettings, FilterState, FilterStep, ParticleFilter
from motionbase.track.resampling import (
    RESAMPLERS,
    Resampler,
    effective_sample_size,
    get_resampler,
    multinomial,
    normalise_log_weights,
    residual,
    stratified,
    systematic,
)
from motionbase.track.observation import Observation, observe
from motionbase.track.modes import CloudModes, ModeSettings, cloud_modes
from motionbase.track.readings import decode_readings, path_log_probability
from motionbase.track.depth_order import (DepthOrder, DepthOrderChoice, LegsOrderChoice, choose_depth_order,
                                          choose_legs_order, depth_order_of)
from motionbase.track.smoother import ParticleCloud, SmoothedDraws, SmootherSettings
from motionbase.track.refine import RefineResult, RefineSettings, refine_trajectory
from motionbase.track.tracker import (Reading, Tracker, TrackedFrame, TrackerSettings, TrackerState, TrackResult,
                                      step_models)
from motionbase.track.bank_tracker import (UNKNOWN, BankResult, BankSettings, BankTracker, activity_posterior,
                                          relative_lead)
from motionbase.track.open_set import LevelSettings, LevelTrack, UsualLevels, calibrate_levels, calibration_clips
from motionbase.track.trajectory import (
    BodyExtent,
    LocomotionStats,
    TravelEstimate,
    body_extent,
    locomotion_stats,
    root_from_box,
    root_of_box,
    theil_sen_slope,
    travel_direction,
)

__all__ = [
    "ShapeContextLikelihood", "LikelihoodSettings", "Query", "temperature_from_costs", "cost_of_models",
    "cost_of_segment_sets",
    "InitSettings", "InitResult", "auto_initialise",
    "Observation", "observe",
    "BodyExtent", "body_extent", "root_from_box", "root_of_box", "TravelEstimate", "travel_direction", "theil_sen_slope",
    "LocomotionStats", "locomotion_stats",
    "ParticleFilter", "FilterSettings", "FilterState", "FilterStep", "FilterRun",
    "RESAMPLERS", "Resampler", "get_resampler", "effective_sample_size", "normalise_log_weights",
    "systematic", "stratified", "multinomial", "residual",
    "Tracker", "TrackerSettings", "TrackerState", "TrackedFrame", "TrackResult", "Reading", "step_models",
    "CloudModes", "ModeSettings", "cloud_modes", "decode_readings", "path_log_probability",
    "DepthOrder", "DepthOrderChoice", "choose_depth_order", "depth_order_of", "LegsOrderChoice", "choose_legs_order",
    "ParticleCloud", "SmootherSettings", "SmoothedDraws", "RefineSettings", "RefineResult", "refine_trajectory",
    "BankTracker", "BankSettings", "BankResult", "activity_posterior", "relative_lead", "UNKNOWN",
    "LevelSettings", "LevelTrack", "UsualLevels", "calibrate_levels", "calibration_clips",
]
