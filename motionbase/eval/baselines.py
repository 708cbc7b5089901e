"""Baselines tracked on the same frames as the tracker (docs/design.md §6).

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
from motionbase.render.camera import ImageCamera
from motionbase.space import AR2Dynamics
from motionbase.track.particle_filter import FilterSettings, ParticleFilter
from motionbase.track.tracker import Tracker, root_relative_joints, unwrap_heading
from motionbase.track.trajectory import travel_log_prior

__all__ = ["Estimate", "track_no_dynamics", "track_full_state", "oracle_joints", "random_walk_dynamics"]


@dataclass(frozen=True)
class Estimate:
    """A tracked sequence in the evaluation's terms.

    Shapes:
        heading (T,), poses (T, C) AMC degrees, joints (T, J, 3) root-relative camera frame, cost (T,);
        root (T, 3) camera frame and root_measured (T,) when the method places the person (the tracker).
    """

    heading: torch.Tensor
    poses: torch.Tensor
    joints: torch.Tensor
    cost: torch.Tensor
    seconds: float
    root: torch.Tensor | None = None
    root_measured: torch.Tensor | None = None

    @property
    def fps(self) -> float:
        return self.heading.shape[0] / self.seconds if self.seconds > 0 else float("inf")


def _camera_joints(model, poses: torch.Tensor) -> torch.Tensor:
    return root_relative_joints(model, poses)[1]


def _travel(tracker: Tracker, observations, t: int, camera):
    """The direction of travel as the tracker would have it at frame ``t``, read from the silhouettes
    of the last ``travel_window`` (or of the first frames, while fewer have passed) with the body's
    nominal size (None when silent or off)."""
    start = max(0, t - tracker.travel_frames + 1)
    return tracker.lookahead_travel(observations[start : start + tracker.travel_frames], start, camera)


def _observations(tracker: Tracker, masks, camera):
    obs = [tracker.observe(masks[t]) for t in range(len(masks))]
    if camera is None and obs:
        camera = ImageCamera.for_input(obs[0].image_size)
    return obs, camera


def track_no_dynamics(tracker: Tracker, masks, generator: torch.Generator, camera: ImageCamera | None = None) -> Estimate:
    """Baseline (a): re-initialise (paper Sec. 5.1) on every frame; blank frames repeat the last pose.

    Every initialisation searches the direction of travel's heading window the tracker would have
    (unless its settings turn it off) and draws its candidates at the tracker's place
    (:meth:`Tracker.place`), so that (a) differs from the tracker by the dynamics alone.
    """
    model = tracker.model
    xs, hs, cs = [], [], []
    x = torch.zeros(model.n_components, dtype=model.dtype)
    h = torch.zeros((), dtype=model.dtype)
    t0 = time.perf_counter()
    observations, camera = _observations(tracker, masks, camera)
    for t, obs in enumerate(observations):
        c = float("nan")
        if obs.present:
            window = tracker.travel_window_of(_travel(tracker, observations, t, camera))
            res = tracker.initialise(obs.query, generator, None, window, tracker.line_of_sight(obs, camera),
                                     tracker.place(obs, camera))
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
                     n_particles: int, camera: ImageCamera | None = None) -> Estimate:
    """Baseline (b): particles over the full heading-canonical vector with a random walk.

    Starts from the same automatic initialisation as the tracker (lifted out of the base space, in
    the same heading window of the direction of travel), scores particles with the same likelihood
    and temperature, drawn at the tracker's place (:meth:`Tracker.place`), and, where the direction
    of travel speaks, the same heading term; no base space constrains the pose.
    """
    model, lk = tracker.model, tracker.likelihood
    dyn = dynamics.to(model.device, model.dtype)
    pf = ParticleFilter(dyn, FilterSettings(n_particles=n_particles, rls=False,
                                            heading_noise=tracker.filter.settings.heading_noise))
    layout = model.layout
    state = None
    lam = None
    s_est = torch.zeros(layout.canonical_dim, dtype=model.dtype, device=model.device)
    h_est = torch.zeros((), dtype=model.dtype, device=model.device)
    hs, ss, cs = [], [], []

    def joints_of(s, h):
        return model.skeleton(canonical_to_amc(h, s, layout))

    t0 = time.perf_counter()
    observations, camera = _observations(tracker, masks, camera)
    for t, obs in enumerate(observations):
        q = obs.query
        c = float("nan")
        travel = _travel(tracker, observations, t, camera)
        sight = tracker.line_of_sight(obs, camera)
        at = tracker.place(obs, camera) if q is not None else None
        if q is not None and state is None:
            init = tracker.initialise(q, generator, None, tracker.travel_window_of(travel), sight, at)
            lam = init.temperature
            s0 = model.base.reconstruct(init.x.to(model.device, model.dtype))
            state = pf.init(s0.unsqueeze(0), init.heading.to(model.device, model.dtype).reshape(1), generator=generator)
            s_est, h_est, c = s0, init.heading.to(model.device, model.dtype), float(init.cost)
        elif state is not None:
            if q is None:
                def loglik(s, h):
                    return torch.full(s.shape[:2], -math.inf, dtype=s.dtype, device=s.device)
            else:
                def loglik(s, h, _q=q, _tr=travel, _a=sight, _at=at):
                    ll = lk.log_likelihood(lk.cost_of_joints(joints_of(s[0], h[0] + _a), _q, _at), lam).unsqueeze(0)
                    if _tr is not None:
                        ll = ll + travel_log_prior(h, float(_tr.heading), float(_tr.sigma), model.locomotion).to(ll)
                    return ll
            step = pf.step(state, loglik, generator)
            state = step.state
            s_est, h_est = step.mean[0], step.heading_mean[0]
            if q is not None:
                c = float(lk.cost_of_joints(joints_of(s_est[None], (h_est + sight).reshape(1)), q, at)[0])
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
