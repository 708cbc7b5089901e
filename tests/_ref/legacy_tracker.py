"""The tracking loop as it was before the tracker became a step function (commit c50be6b), with
the depth-motion cue off: the reference the step-function tracker must equal bit for bit when its
direction-of-travel term is off.

Kept verbatim but for the cue's branches (``motion_cue=False`` never entered them) and for reading
the tracker's pieces (likelihood, filter, settings) from a current :class:`Tracker`.
"""
from __future__ import annotations

import math

import torch

from motionbase.vision.contour import EmptySilhouetteError

CLIPPED_MIN_POINTS = 2
COST_LEVEL_RATE = 0.1


def _query(tracker, mask):
    try:
        return tracker.likelihood.encode_mask(mask, min_area=tracker.settings.min_area)
    except EmptySilhouetteError:
        return None


def _is_clipped(tracker, query, image_size):
    H, W = image_size
    x, y = query.points[:, 0], query.points[:, 1]
    b = tracker.settings.border
    tests = {"left": x <= b, "right": x >= W - 1 - b, "top": y <= b, "bottom": y >= H - 1 - b}
    return any(int(tests[side].sum()) >= CLIPPED_MIN_POINTS for side in tracker.settings.clip_sides)


def legacy_track(tracker, masks, generator):
    """Per frame: base (p,), heading (), cost, best cost, ESS, valid, lost, reinit, clipped; and the inits."""
    g = generator
    model, lk, pf = tracker.model, tracker.likelihood, tracker.filter
    dtype, device = model.dtype, model.device
    T = len(masks)
    p = model.n_components
    out = {k: [] for k in ("base", "heading", "cost", "best_cost", "ess", "valid", "lost", "reinit", "clipped")}
    st = {"state": None, "lam": None, "level": None, "need_init": True, "n_lost": 0,
          "last_x": torch.zeros(p, dtype=dtype, device=device), "last_h": torch.zeros((), dtype=dtype, device=device),
          "cost": float("nan"), "best": float("nan"), "ess": float("nan"), "reinit": False}
    gap = 0
    inits = []
    blank_loglik = lambda x, h: torch.full(x.shape[:2], -math.inf, dtype=dtype, device=device)  # noqa: E731

    def adopt(init, t, reason):
        inits.append({"frame": t, "reason": reason, "bin": init.bin, "cost": float(init.cost),
                      "temperature": init.temperature, "evaluations": init.n_evaluations})
        st["lam"] = init.temperature
        x0, h0 = init.x.to(device, dtype), init.heading.to(device, dtype)
        st["state"] = pf.init(x0.unsqueeze(0), h0.reshape(1), generator=g)
        st["level"] = float(init.cost)
        st["need_init"], st["reinit"], st["n_lost"] = False, True, 0
        st["last_x"], st["last_h"] = x0, h0
        st["cost"], st["best"] = float(init.cost), float(init.shortlist_cost.min())
        st["ess"] = float(pf.settings.n_particles)

    for t in range(T):
        mask = masks[t]
        q = _query(tracker, mask)
        clipped = q is not None and _is_clipped(tracker, q, tuple(mask.shape[-2:]))
        usable = q is not None and not (clipped and tracker.settings.skip_clipped)
        st["reinit"] = False
        if not usable:
            lost, st["cost"], st["best"] = True, float("nan"), float("nan")
            if st["state"] is not None:
                step = pf.step(st["state"], blank_loglik, g)
                st["state"] = step.state
                st["last_x"], st["last_h"] = step.mean[0], step.heading_mean[0]
                st["ess"] = float(step.ess[0])
            else:
                st["ess"] = float("nan")
            gap += 1
        else:
            if st["need_init"] or gap > tracker.settings.max_gap:
                init = tracker.initialise(q, g, None)
                adopt(init, t, "lost" if inits else "start")
                lost = False
            else:
                pred = pf.predict(st["state"], g)
                c = lk.cost(pred.x_prev[0], pred.heading[0], q)
                st["best"] = float(c.min())
                lost = bool(st["best"] > tracker.settings.lost_factor * st["level"])
                if lost:
                    st["n_lost"] += 1
                    st["need_init"] = st["n_lost"] >= tracker.settings.lost_patience
                    step = pf.update(pred, blank_loglik(pred.x_prev, pred.heading), g)
                else:
                    step = pf.update(pred, lk.log_likelihood(c, st["lam"]).unsqueeze(0), g)
                st["state"] = step.state
                st["last_x"], st["last_h"] = step.mean[0], step.heading_mean[0]
                st["cost"] = float(lk.cost(st["last_x"].unsqueeze(0), st["last_h"].reshape(1), q)[0])
                st["ess"] = float(step.ess[0])
                if not lost:
                    st["n_lost"] = 0
                    st["level"] = (1 - COST_LEVEL_RATE) * st["level"] + COST_LEVEL_RATE * st["best"]
                    every = tracker.settings.propose_every
                    if every and (t - inits[-1]["frame"]) % every == 0:
                        proposal = tracker.initialise(q, g, None)
                        if float(proposal.cost) < tracker.settings.propose_ratio * st["cost"]:
                            adopt(proposal, t, "proposal")
            gap = 0
        out["base"].append(st["last_x"].detach().clone())
        out["heading"].append(st["last_h"].detach().clone())
        out["cost"].append(st["cost"])
        out["best_cost"].append(st["best"])
        out["ess"].append(st["ess"])
        out["valid"].append(usable)
        out["lost"].append(lost)
        out["reinit"].append(st["reinit"])
        out["clipped"].append(clipped)
    return out, inits
