"""Tracking: likelihood, automatic initialisation, the particle filter and the tracker (paper Sec. 4–5)."""
from motionbase.track.init import InitResult, InitSettings, auto_initialise
from motionbase.track.motion_cue import DepthCue, silhouette_height, theil_sen_slope
from motionbase.track.likelihood import LikelihoodSettings, Query, ShapeContextLikelihood, temperature_from_costs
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
from motionbase.track.tracker import Tracker, TrackerSettings, TrackResult

__all__ = [
    "ShapeContextLikelihood", "LikelihoodSettings", "Query", "temperature_from_costs",
    "InitSettings", "InitResult", "auto_initialise",
    "DepthCue", "silhouette_height", "theil_sen_slope",
    "ParticleFilter", "FilterSettings", "FilterState", "FilterStep", "FilterRun",
    "RESAMPLERS", "Resampler", "get_resampler", "effective_sample_size", "normalise_log_weights",
    "systematic", "stratified", "multinomial", "residual",
    "Tracker", "TrackerSettings", "TrackResult",
]
