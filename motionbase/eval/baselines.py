"""Baselines tracked on the same frames as the tracker (DESIGN §6).

* :func:`track_no_dynamics` — (a) no dynamics: the automatic initialisation on every frame.
* :func:`track_full_state` — (b) a particle filter in the full heading-canonical joint space (no
  base space) with a random-walk model, at the same particle count.
* :func:`oracle_joints` — (c) the ground truth projected into the base space and back.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from motionbase.body.pose import canonical_to_amc
from motionbase.space import AR2Dynamics
from motionbase.track.init import auto_initialise
from motionbase.track.particle_filter import FilterSettings, ParticleFilter
from motionbase.track.tracker import Tracker, root_relative_joints, unwrap_heading

__all__ = ["Estimate", "track_no_dynamics", "track_full_state", "oracle_joints", "random_walk_dynamics"]


@dataclass(frozen=True)
class Estimate:
    """A tracked sequence in the evaluation's terms.

    Shapes:
        heading (T,), poses (T, C) AMC degrees, joints (T, J, 3) root-relative camera frame, cost (T,).
    """

    heading: torch.Tensor
    poses: torch.Tensor
    joints: torch.Tensor
    cost: torch.Tensor
    seconds: float

    @property
    def fps(self) -> float:
        return self.heading.shape[0] / self.seconds if self.seconds > 0 else float("inf")


def _camera_joints(model, poses: torch.Tensor) -> torch.Tensor:
    return root_relative_joints(model, poses)[1]


def _hemisphere(tracker: Tracker, masks, t: int, heights):
    """The depth-motion cue as the tracker would have it at frame ``t``: the window of the last
    ``cue_window`` frames, or of the first ones while fewer have passed (None when the cue is off).
    ``heights``: the sequence's ``tracker.silhouette_heights(masks)``, each frame measured once."""
    if not tracker.settings.motion_cue:
        return None
    return tracker.lookahead_hemisphere(masks, max(0, t - tracker.settings.cue_window + 1), heights)


def track_no_dynamics(tracker: Tracker, masks, generator: torch.Generator) -> Estimate:
    """Baseline (a): re-initialise (paper Sec. 5.1) on every frame; blank frames repeat the last pose.

    Every initialisation gets the depth-motion cue the tracker would have (unless its settings turn
    the cue off), so that (a) differs from the tracker by the dynamics alone.
    """
    model = tracker.model
    xs, hs, cs = [], [], []
    x = torch.zeros(model.n_components, dtype=model.dtype)
    h = torch.zeros((), dtype=model.dtype)
    heights = tracker.silhouette_heights(masks)
    t0 = time.perf_counter()
    for t in range(len(masks)):
        q = tracker.query(masks[t])
        c = float("nan")
        if q is not None:
            res = tracker.initialise(q, generator, _hemisphere(tracker, masks, t, heights))
            x, h, c = res.x, res.heading, float(res.cost)
        xs.append(x)
        hs.append(h)
        cs.append(c)
    seconds = time.perf_counter() - t0
    base = torch.stack(xs).to(model.device, model.dtype)
    heading = unwrap_heading(torch.stack(hs).to(model.device, model.dtype))
    with torch.no_grad():
        poses = model.base_to_amc(base, heading)
    return Estimate(heading=heading, poses=poses, joints=_camera_joints(model, poses),
                    cost=torch.tensor(cs, dtype=torch.float64), seconds=seconds)


def random_walk_dynamics(train_states: list[torch.Tensor]) -> AR2Dynamics:
    """``s_t = s_{t−1} + v_t`` as an AR(2) model (M1 = I, M2 = 0), ``Q`` = covariance of the steps.

    Shapes:
        train_states: list of (T_i, D) → AR2Dynamics over D.
    """
    d = torch.cat([s[1:] - s[:-1] for s in train_states if s.shape[0] > 1])
    D = d.shape[1]
    var = d.var(dim=0) + 1e-10
    eye = torch.eye(D, dtype=d.dtype)
    return AR2Dynamics(D, M1=eye, M2=torch.zeros_like(eye), noise_cov=torch.diag(var))


def track_full_state(tracker: Tracker, masks, generator: torch.Generator, dynamics: AR2Dynamics,
                     n_particles: int) -> Estimate:
    """Baseline (b): particles over the full heading-canonical vector with a random walk.

    Starts from the same automatic initialisation as the tracker (lifted out of the base space, with
    the same depth-motion cue) and scores particles with the same likelihood and temperature; no
    base space constrains the pose.
    """
    model, lk = tracker.model, tracker.likelihood
    dyn = dynamics.to(model.device, model.dtype)
    pf = ParticleFilter(dyn, FilterSettings(n_particles=n_particles, rls=False,
                                            heading_noise=tracker.settings.filter.heading_noise))
    layout = model.layout
    state = None
    lam = None
    s_est = torch.zeros(layout.canonical_dim, dtype=model.dtype, device=model.device)
    h_est = torch.zeros((), dtype=model.dtype, device=model.device)
    hs, ss, cs = [], [], []

    def joints_of(s, h):
        return model.skeleton(canonical_to_amc(h, s, layout))

    heights = tracker.silhouette_heights(masks)
    t0 = time.perf_counter()
    for t in range(len(masks)):
        q = tracker.query(masks[t])
        c = float("nan")
        if q is not None and state is None:
            init = tracker.initialise(q, generator, _hemisphere(tracker, masks, t, heights))
            lam = init.temperature
            s0 = model.base.reconstruct(init.x.to(model.device, model.dtype))
            state = pf.init(s0.unsqueeze(0), init.heading.to(model.device, model.dtype).reshape(1), generator=generator)
            s_est, h_est, c = s0, init.heading.to(model.device, model.dtype), float(init.cost)
        elif state is not None:
            if q is None:
                def loglik(s, h):
                    return torch.full(s.shape[:2], -math.inf, dtype=s.dtype, device=s.device)
            else:
                def loglik(s, h, _q=q):
                    return lk.log_likelihood(lk.cost_of_joints(joints_of(s[0], h[0]), _q), lam).unsqueeze(0)
            step = pf.step(state, loglik, generator)
            state = step.state
            s_est, h_est = step.mean[0], step.heading_mean[0]
            if q is not None:
                c = float(lk.cost_of_joints(joints_of(s_est[None], h_est.reshape(1)), q)[0])
        hs.append(h_est)
        ss.append(s_est)
        cs.append(c)
    seconds = time.perf_counter() - t0
    heading = unwrap_heading(torch.stack(hs))
    with torch.no_grad():
        poses = canonical_to_amc(heading, torch.stack(ss), layout)
    return Estimate(heading=heading, poses=poses, joints=_camera_joints(model, poses),
                    cost=torch.tensor(cs, dtype=torch.float64), seconds=seconds)


def oracle_joints(model, true_poses: torch.Tensor, true_heading: torch.Tensor) -> Estimate:
    """Baseline (c): the ground truth projected into the base space and reconstructed."""
    with torch.no_grad():
        x, _ = model.amc_to_base(true_poses.to(model.dtype))
        poses = model.base_to_amc(x, true_heading.to(model.dtype))
    return Estimate(heading=true_heading.to(model.dtype), poses=poses, joints=_camera_joints(model, poses),
                    cost=torch.full((poses.shape[0],), float("nan"), dtype=torch.float64), seconds=0.0)
