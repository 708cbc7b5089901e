"""Offline refinement: a gradient fit of a whole tracked trajectory to its masks.

Once a sequence is tracked (and, optionally, smoothed), every frame's estimate is the start of one
joint fit, all frames in one batch: the base coordinates ``x_t``, the heading ``h_t`` and, per frame,
the image similarity (log scale ``log s_t`` and shift ``u_t``) that places the rendered body on the
mask, and the body's shape over the sequence: a width factor per segment (left and right tied, the
default), one for the whole body, or none. The loss (:class:`RefineSettings` holds its weights) is

    L = w_sil  · mean_t (1 − IoU_soft(S(x_t, h_t + α_t; s_t, u_t), M_t))      (the soft renderer)
      + w_sc   · mean_t C_soft(x_t, h_t + α_t) / r                            (soft shape contexts)
      + w_dyn  · mean_t ½ v_tᵀ Q⁻¹ v_t / p,   v_t = x_t − M1 x_{t−1} − M2 x_{t−2}   (AR(2), eq. 6)
      + w_head · mean_t ½ ((h_t − h_{t−1}) / σ_h)²                             (the heading's walk)
      + w_prior · mean_t −log p(x_t) / p                                      (the mixture, eq. 4)
      + w_width · mean_g (log w_g)²                                            (the widths near the body's)

with ``α_t`` the line of sight's azimuth (the body as the camera sees it), ``M_t`` the mask
cropped around the person and ``w_g`` the fitted width factors (each segment's radius times its
group's; :func:`width_groups`). Frames without a usable silhouette enter the dynamics terms only. Adam
on any device (:class:`Adam`: ``torch.optim.Adam``'s update, operation by operation, without the
time that ``torch.optim``'s first use in a process spends importing ``torch._dynamo``); it stops
after ``steps`` steps or once the loss has improved by less than ``tolerance`` (relative) over
``patience`` steps, and returns the best iterate.

A pixel fit alone can raise the overlap while making the 3D pose worse (a silhouette does not see
depth); the dynamics and prior terms keep the trajectory one the motion model finds likely, and
the benchmark judges the result on 3D error first (docs/benchmarks/accuracy.md, "Offline passes").

The widths are the body's shape as the silhouettes show it, which the capsule body's fixed radii
miss: clothes, hair, a mask's blur, a torso wider than it is deep. Fitting them raises the refined
overlap with the masks while leaving the 3D error of synthetic walks and runs where it was
(docs/benchmarks/accuracy.md, "Per-segment widths"). They are 2D only: the joints do not depend on them.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

from motionbase.body.pose import unwrap_angles
from motionbase.errors import ConfigError, ShapeError
from motionbase.render.silhouette import render_silhouette
from motionbase.space.dynamics import noise_log_density
from motionbase.track.particle_filter import DEFAULT_HEADING_NOISE, wrap_angle

__all__ = ["RefineSettings", "RefineResult", "RefineProblem", "refine_trajectory", "trajectory_loss", "render_fit",
           "mean_pairwise_distance", "width_groups", "WIDTH_MODES"]

#: What :attr:`RefineSettings.width` may fit: nothing, one factor for the whole body, one per segment group.
WIDTH_MODES = ("none", "body", "segments")


def width_groups(names: Sequence[str]) -> tuple[tuple[str, ...], torch.Tensor]:
    """The segment groups that share a width factor: a segment whose name is ``l`` or ``r`` followed by
    a name that the other side's segment also has (``lfemur``, ``rfemur``) shares its factor with it
    (a body is as wide on the left as on the right); every other segment is a group of its own.

    Returns the groups' names (``femur`` for the pair, in order of first appearance) and each
    segment's group index.

    Shapes:
        names: S names → (G names, (S,) long).
    """
    names = [str(n) for n in names]
    have = set(names)
    # a pair's key is apart from every single segment's (``lfoot``, ``rfoot`` and a plain ``foot`` are two groups)
    key = [("pair", n[1:]) if len(n) > 1 and n[0] in "lr" and ("r" if n[0] == "l" else "l") + n[1:] in have
           else ("one", n) for n in names]
    order = list(dict.fromkeys(key))
    index = torch.tensor([order.index(k) for k in key], dtype=torch.long)
    return tuple(k[1] for k in order), index


def _positive(v, name: str, allow_zero: bool = True) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"RefineSettings.{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {v!r}")


class Adam:
    """Adam (Kingma & Ba 2015) over groups of parameters, each group at its own learning rate.

    The update is ``torch.optim.Adam``'s (its single-tensor path, the one it takes on the CPU, with
    β = (0.9, 0.999), ε = 1e-8, no weight decay), operation by operation, so its iterates equal
    ``torch.optim.Adam``'s bit for bit there (tested). It is written out because ``torch.optim``'s
    first use in a process imports ``torch._dynamo`` (``Optimizer.add_param_group`` is wrapped by
    ``torch._disable_dynamo``), which takes longer than the whole fit of a short clip (docs/benchmarks/speed.md,
    "Where the fixed cost goes") and would be paid by every ``track.py`` run that
    refines. As in ``torch.optim``, a parameter whose ``grad`` is
    ``None`` is not stepped, and each parameter counts its own steps.

    Args:
        groups: ``(parameters, learning rate)`` pairs.
        betas: (β₁, β₂).
        eps: ε.

    Raises:
        ConfigError: a learning rate, β or ε out of range.
    """

    def __init__(self, groups: Sequence[tuple[Sequence[torch.Tensor], float]], betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        b1, b2 = betas
        if not (0.0 <= b1 < 1.0 and 0.0 <= b2 < 1.0):
            raise ConfigError(f"Adam: betas must be in [0, 1), got {betas!r}")
        if isinstance(eps, bool) or not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps >= 0):
            raise ConfigError(f"Adam: eps must be a finite number >= 0, got {eps!r}")
        self.groups = []
        seen: set[int] = set()
        for params, lr in groups:
            if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not math.isfinite(lr) or lr <= 0:
                raise ConfigError(f"Adam: a learning rate must be a finite number > 0, got {lr!r}")
            params = list(params)
            if any(id(q) in seen for q in params) or len({id(q) for q in params}) != len(params):
                raise ConfigError("Adam: a parameter appears in more than one place of the groups")
            seen.update(id(q) for q in params)
            self.groups.append((params, float(lr)))
        self.betas, self.eps = (float(b1), float(b2)), float(eps)
        self.state: dict[int, list] = {}  # id(parameter) → [steps, m, v]

    def zero_grad(self) -> None:
        """Forget the gradients (``grad = None``, as ``torch.optim``'s default)."""
        for params, _ in self.groups:
            for q in params:
                q.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One step of every parameter that has a gradient."""
        b1, b2 = self.betas
        for params, lr in self.groups:
            for q in params:
                if q.grad is None:
                    continue
                g = q.grad
                st = self.state.get(id(q))
                if st is None:  # its first step: the moments start at 0
                    st = self.state[id(q)] = [0.0, torch.zeros_like(q), torch.zeros_like(q)]
                st[0] += 1.0
                m, v, k = st[1], st[2], st[0]
                # m ← β₁ m + (1 − β₁) g
                m.lerp_(g, 1 - b1)
                # v ← β₂ v + (1 − β₂) g²
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                # θ ← θ − lr / (1 − β₁ᵏ) · m / (√v / √(1 − β₂ᵏ) + ε)
                step_size = lr / (1 - b1**k)
                denom = (v.sqrt() / (1 - b2**k) ** 0.5).add_(self.eps)
                q.addcdiv_(m, denom, value=-step_size)


@dataclass(frozen=True)
class RefineSettings:
    """The refinement's loss weights and optimiser (see the module docstring for the loss).

    Attributes:
        steps: at most this many Adam steps.
        lr: Adam's learning rate (the parameters are base coordinates, radians and log scales,
            all of order 1; the shift is in units of the body's image height).
        placement_lr: Adam's learning rate for the image scale and shift (and the width factors);
            ``None``: ``lr``.
        silhouette_weight: ``w_sil``, the soft-IoU term.
        shape_context_weight: ``w_sc``, the soft shape-context term (0: off, and no contour is traced).
        dynamics_weight: ``w_dyn``, the AR(2) negative log-likelihood.
        heading_weight: ``w_head``, the heading random walk's negative log-likelihood.
        prior_weight: ``w_prior``, the mixture prior's negative log-likelihood.
        width_weight: ``w_width``, the pull of the fitted width factors' logs towards 0 (the body's own
            radii); read only when widths are fitted.
        heading_noise: ``σ_h``, radians per frame (default: the particle filter's default;
            :meth:`Tracker.refine <motionbase.track.tracker.Tracker.refine>` passes the tracker's).
        width: the body's shape fitted over the sequence (:data:`WIDTH_MODES`): ``"segments"`` (the
            default) a width factor per segment group (:func:`width_groups`: left and right tied),
            ``"body"`` one factor for every segment, ``"none"`` the body's radii as they are (the
            refinement before the widths were fitted, bit for bit). ``True`` and ``False`` (the
            setting's earlier form) are read as ``"body"`` and ``"none"``; the fit of ``True`` before
            then had no ``width_weight`` pull, so ``width="body", width_weight=0`` repeats it. The
            widths enter the silhouette term, the overlay and the IoU; the soft shape-context term
            (off by default) traces the body's own radii.
        margin: pixels of canvas around each mask's bounding box.
        max_height: the masks are fitted at a resolution where the person is at most this many
            pixels tall (crops averaged over f × f blocks, f an integer; 0: full resolution); the
            overlap's gradient needs no more, and the fit's cost grows with the pixels.
        tolerance: stop once the loss improved by less than this fraction over ``patience`` steps.
        patience: see ``tolerance``.
    """

    steps: int = 40
    lr: float = 0.02
    placement_lr: Optional[float] = None
    silhouette_weight: float = 1.0
    shape_context_weight: float = 0.0
    dynamics_weight: float = 0.05
    heading_weight: float = 0.01
    prior_weight: float = 0.0
    width_weight: float = 0.1
    heading_noise: Optional[float] = None
    width: str | bool = "segments"
    margin: int = 8
    max_height: int = 40
    tolerance: float = 5e-4
    patience: int = 15

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ConfigError(f"RefineSettings.steps must be an integer >= 0, got {self.steps!r}")
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 1:
            raise ConfigError(f"RefineSettings.patience must be an integer >= 1, got {self.patience!r}")
        if isinstance(self.margin, bool) or not isinstance(self.margin, int) or self.margin < 0:
            raise ConfigError(f"RefineSettings.margin must be an integer >= 0, got {self.margin!r}")
        if isinstance(self.max_height, bool) or not isinstance(self.max_height, int) or not (self.max_height == 0 or self.max_height >= 16):
            raise ConfigError(f"RefineSettings.max_height must be 0 (full resolution) or an integer >= 16, got {self.max_height!r}")
        _positive(self.lr, "lr", allow_zero=False)
        if self.placement_lr is not None:
            _positive(self.placement_lr, "placement_lr", allow_zero=False)
        for name in ("silhouette_weight", "shape_context_weight", "dynamics_weight", "heading_weight",
                     "prior_weight", "width_weight", "tolerance"):
            _positive(getattr(self, name), name)
        if self.heading_noise is not None:
            _positive(self.heading_noise, "heading_noise", allow_zero=False)
        if isinstance(self.width, bool):  # the setting's earlier form: fit one body width, or none
            object.__setattr__(self, "width", "body" if self.width else "none")
        if self.width not in WIDTH_MODES:
            raise ConfigError(f"RefineSettings.width must be one of {', '.join(WIDTH_MODES)} (or true / false), "
                              f"got {self.width!r}")
        if self.silhouette_weight == 0 and self.shape_context_weight == 0:
            raise ConfigError("RefineSettings: silhouette_weight and shape_context_weight are both 0: nothing looks at the image")


@dataclass(frozen=True)
class RefineResult:
    """A refined trajectory.

    Attributes:
        base: refined base coordinates; heading: refined headings (relative to the optical axis, as
            the tracker reports them); scale, shift: each frame's image similarity (image pixels =
            scale · the likelihood's canvas + shift, NaN where no frame was fitted), of the body
            turned by ``sight`` (the line of sight's azimuth, the body as the camera sees it: heading +
            sight); width: each segment's width factor (its radius times this; all 1 unless fitted,
            all one value for ``width="body"``).
        loss_before, loss_after: the total loss at the start and at the returned iterate;
        terms_before, terms_after: each weighted term at the start and there.
        iou_before, iou_after: mean hard IoU (model > 0.5 against the mask > 0.5) over the fitted
            frames, at the fit's resolution.
        factor: the fit's resolution, 1/factor of the masks' (see ``max_height``).
        steps: Adam steps taken; seconds: wall-clock time.

    Shapes:
        base: (T, p); heading: (T,); scale: (T,); shift: (T, 2); width: (S,); sight: (T,).
    """

    base: torch.Tensor
    heading: torch.Tensor
    scale: torch.Tensor
    shift: torch.Tensor
    width: torch.Tensor
    loss_before: float
    loss_after: float
    terms_before: dict = field(default_factory=dict)
    terms_after: dict = field(default_factory=dict)
    iou_before: float = float("nan")
    iou_after: float = float("nan")
    steps: int = 0
    seconds: float = 0.0
    factor: int = 1
    sight: Optional[torch.Tensor] = None


def mean_pairwise_distance(p: torch.Tensor) -> torch.Tensor:
    """Mean distance between the points of each set (the scale the overlays and the refinement align by).

    Shapes:
        p: (..., n, 2) → (...).
    """
    n = p.shape[-2]
    return torch.cdist(p, p).sum((-1, -2)) / (n * (n - 1))


def similarity_to(target: torch.Tensor, points: torch.Tensor, min_scale: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The scale and shift that put ``points`` on ``target`` (the overlays' and the refinement's
    alignment): their centroids matched and their mean pairwise distances, the scale at least
    ``min_scale``.

    Shapes:
        target, points: (..., n, 2) → scale (...), shift (..., 2).
    """
    # s = d̄_target / d̄_points,  t = c_target − s c_points
    scale = (mean_pairwise_distance(target) / mean_pairwise_distance(points).clamp_min(1e-9)).clamp_min(min_scale)
    return scale, target.mean(-2) - scale[..., None] * points.mean(-2)


def _crops(masks: Sequence, valid: torch.Tensor, margin: int):
    """Each usable mask cropped around its box (with ``margin``), padded to one canvas size.

    Returns (frames kept, (K, H, W) float crops, (K, 2) crop origins (x0, y0))."""
    keep, boxes, parts = [], [], []
    for t in range(len(masks)):
        if not bool(valid[t]):
            continue
        m = np.asarray(masks[t].cpu() if isinstance(masks[t], torch.Tensor) else masks[t]) != 0
        ys, xs = np.nonzero(m)
        if ys.size == 0:
            continue
        keep.append(t)
        boxes.append((max(xs.min() - margin, 0), max(ys.min() - margin, 0), xs.max() + margin + 1, ys.max() + margin + 1))
        parts.append(m[boxes[-1][1] : boxes[-1][3], boxes[-1][0] : boxes[-1][2]])
    if not keep:
        return keep, None, None
    H = max(b[3] - b[1] for b in boxes)
    W = max(b[2] - b[0] for b in boxes)
    crops = np.zeros((len(keep), H, W), np.float32)
    for k, part in enumerate(parts):
        crops[k, : part.shape[0], : part.shape[1]] = part
    origins = np.array([(b[0], b[1]) for b in boxes], np.float64)
    return keep, crops, origins


@dataclass(frozen=True)
class RefineProblem:
    """What a refinement fits against, fixed during the fit.

    Attributes:
        frames: indices of the frames with a usable silhouette; crops: their masks, cropped and
            padded to one canvas; area: each crop's mask area; alpha: every frame's line of sight;
        M1, M2, noise_tril: the AR(2) matrices and the Cholesky factor of ``Q``;
        sigma_h: the heading walk's std; unit: pixels per unit of the shift parameter;
        query_points: the silhouettes' contour points in crop pixels (for the shape-context term).
        width_group: each segment's width group (:func:`width_groups`; all 0 for one body width),
            ``None`` where no width is fitted.

    Shapes:
        frames: (K,); crops: (K, H, W); area: (K,); alpha: (T,); M1, M2, noise_tril: (p, p);
        query_points: (K, r, 2); width_group: (S,).
    """

    frames: torch.Tensor
    crops: torch.Tensor
    area: torch.Tensor
    alpha: torch.Tensor
    M1: torch.Tensor
    M2: torch.Tensor
    noise_tril: torch.Tensor
    sigma_h: float
    unit: float
    query_points: Optional[torch.Tensor]
    width_group: Optional[torch.Tensor] = None


def render_fit(likelihood, problem: RefineProblem, x: torch.Tensor, h: torch.Tensor, log_s: torch.Tensor,
               u: torch.Tensor, log_w: torch.Tensor) -> torch.Tensor:
    """The soft silhouettes of the fitted frames on their crops (differentiable in every argument).

    Shapes:
        x: (T, p); h: (T,); log_s: (K,); u: (K, 2); log_w: () or (S,) (each segment's) → (K, H, W).
    """
    k = problem.frames
    a, b, r = likelihood.segments(x[k], h[k] + problem.alpha[k])
    sc = log_s.exp()[:, None, None]
    off = (u * problem.unit)[:, None, :]
    # image = s · canvas + shift; the radii scale with s and the body-width factor
    # the compiled field and its analytic backward where they apply (CPU), the torch path elsewhere
    return render_silhouette(a * sc + off, b * sc + off, r * sc[..., 0] * log_w.exp(), tuple(problem.crops.shape[-2:]),
                             backend="auto")


def trajectory_loss(likelihood, problem: RefineProblem, settings: RefineSettings, x: torch.Tensor, h: torch.Tensor,
                    log_s: torch.Tensor, u: torch.Tensor, log_w: torch.Tensor) -> dict:
    """Each weighted term of the refinement's loss (the module docstring gives them), as 0-d tensors.

    Shapes:
        x: (T, p); h: (T,); log_s: (K,); u: (K, 2); log_w: () or (S,) (each segment's) → dict of ().
    """
    s, pr = settings, problem
    T, p = x.shape
    K = int(pr.frames.numel())
    out = {}
    if K and s.silhouette_weight > 0:
        sil = render_fit(likelihood, pr, x, h, log_s, u, log_w)
        inter = (sil * pr.crops).sum((-1, -2))
        # 1 − IoU_soft = 1 − Σ S·M / (Σ S + Σ M − Σ S·M), per frame
        out["silhouette"] = s.silhouette_weight * (1 - inter / (sil.sum((-1, -2)) + pr.area - inter)).mean()
    if K and s.shape_context_weight > 0:
        from motionbase.match.shape_context import shape_context_loss

        k = pr.frames
        pts = likelihood.contour(x[k], h[k] + pr.alpha[k])
        c = shape_context_loss(pr.query_points, pts, reduction="none")
        out["shape_context"] = s.shape_context_weight * (c / pts.shape[-2]).mean()
    if T >= 3 and s.dynamics_weight > 0:
        # v_t = x_t − M1 x_{t−1} − M2 x_{t−2};  ½ v_tᵀ Q⁻¹ v_t = ½ |L⁻¹ v_t|²
        v = x[2:] - x[1:-1] @ pr.M1.T - x[:-2] @ pr.M2.T
        out["dynamics"] = s.dynamics_weight * (-noise_log_density(v, pr.noise_tril)).mean() / p
    if T >= 2 and s.heading_weight > 0:
        # ½ ((h_t − h_{t−1}) / σ_h)²
        out["heading"] = s.heading_weight * 0.5 * ((h.diff() / pr.sigma_h) ** 2).mean()
    if s.prior_weight > 0:
        # −log p(x_t) / p  (eq. 4)
        out["prior"] = s.prior_weight * (-likelihood.model.prior.log_prob(x)).mean() / p
    if s.width != "none" and s.width_weight > 0 and pr.width_group is not None:
        # mean_g (log w_g)² = Σ_s (log w_s)² / (n_g(s) G): each group once (its segments share its log width)
        g = pr.width_group
        n = torch.bincount(g)
        lw = log_w.expand(g.shape[0]).to(x)
        out["width"] = s.width_weight * (lw ** 2 / n[g].to(x)).sum() / int((n > 0).sum())
    return out


def refine_trajectory(
    likelihood,
    dynamics,
    base: torch.Tensor,
    heading: torch.Tensor,
    masks: Sequence,
    valid: torch.Tensor,
    queries: Sequence,
    sight: Optional[torch.Tensor] = None,
    settings: RefineSettings = RefineSettings(),
    progress: bool = False,
) -> RefineResult:
    """Fit a tracked trajectory to its masks (the module docstring gives the loss).

    Args:
        likelihood: the tracker's :class:`~motionbase.track.likelihood.ShapeContextLikelihood`
            (its model, camera canvas and contour settings).
        dynamics: the :class:`~motionbase.space.dynamics.AR2Dynamics` at the input's rate.
        base, heading: the trajectory to refine (the tracker's or the smoother's).
        masks: the silhouettes, one per frame.
        valid: frames whose silhouette is used.
        queries: each frame's :class:`~motionbase.track.likelihood.Query` (``None`` where there is no
            silhouette): its contour points place the model on the mask at the start, and the
            shape-context term compares against them.
        sight: the line of sight's azimuth per frame (radians; default 0).
        settings: loss weights and optimiser.
        progress: show a progress bar.

    Shapes:
        base: (T, p); heading: (T,); masks: T × (H, W); valid: (T,) bool; sight: (T,).

    Raises:
        ShapeError: inconsistent lengths, or no frame with a finite estimate.
    """
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    model = likelihood.model
    s = settings
    T, p = base.shape if base.ndim == 2 else (None, None)
    if T is None or p != model.n_components or tuple(heading.shape) != (T,) or len(masks) != T or tuple(valid.shape) != (T,):
        raise ShapeError(f"refine_trajectory needs base (T, {model.n_components}), heading (T,), T masks and valid (T,), "
                         f"got base {tuple(base.shape)}, heading {tuple(heading.shape)}, {len(masks)} masks, "
                         f"valid {tuple(valid.shape)}")
    if sight is not None and tuple(sight.shape) != (T,):
        raise ShapeError(f"sight must have shape ({T},), got {tuple(sight.shape)}")
    if len(queries) != T:
        raise ShapeError(f"refine_trajectory needs one query per frame ({T}), got {len(queries)}")
    valid = torch.as_tensor(valid, dtype=torch.bool).cpu() & torch.tensor([q is not None for q in queries])
    dtype, device = model.dtype, model.device
    keep, crops, origins = _crops(masks, valid, s.margin)
    alpha = (sight if sight is not None else torch.zeros(T)).to(device, dtype)

    x0 = base.detach().to(device, dtype).clone()
    h0 = heading.detach().to(device, dtype).clone()
    ok = torch.isfinite(x0).all(-1) & torch.isfinite(h0)
    if not bool(ok.all()):  # frames without an estimate take their neighbours' (as the dynamics see them)
        idx = torch.arange(T)
        good = idx[ok.cpu()]
        if good.numel() == 0:
            raise ShapeError("refine_trajectory: no frame has a finite estimate")
        near = good[torch.argmin((idx[:, None] - good[None, :]).abs(), dim=1)]
        x0, h0 = x0[near.to(device)], h0[near.to(device)]
    h0 = unwrap_angles(wrap_angle(h0), 0)  # one continuous branch, starting in [−π, π)

    K = len(keep)
    kidx = torch.tensor(keep, dtype=torch.long, device=device)
    f = 1
    query_points = None
    if K:
        M = torch.as_tensor(crops, dtype=dtype, device=device)
        orig = torch.as_tensor(origins, dtype=dtype, device=device)
        rows = torch.arange(M.shape[1], dtype=dtype, device=device)
        filled = M.sum(-1) > 0
        tall = float((torch.where(filled, rows, -math.inf).amax(-1) - torch.where(filled, rows, math.inf).amin(-1) + 1).max())
        f = max(1, math.ceil(tall / s.max_height)) if s.max_height else 1
        if f > 1:
            # the crops averaged over f × f blocks: a soft mask at 1/f resolution, whose pixel (i, j)
            # covers the full-resolution pixels f·i … f·i + f − 1
            M = torch.nn.functional.pad(M, (0, (-M.shape[2]) % f, 0, (-M.shape[1]) % f))
            M = torch.nn.functional.avg_pool2d(M[:, None], f)[:, 0]
        area = M.sum((-1, -2))
        # the similarity that puts each frame's model on its mask, as the overlays align it: the
        # contour points' centroid and mean pairwise distance matched to the silhouette's
        with torch.no_grad():
            pts = likelihood.contour(x0[kidx], h0[kidx] + alpha[kidx])
            # the silhouettes' contour points in the fitted pixels: crop pixel centre c ↦ (c + ½)/f − ½
            query_points = (torch.stack([queries[t].points for t in keep]).to(device, dtype) - orig[:, None, :] + 0.5) / f - 0.5
            scale0, shift0 = similarity_to(query_points, pts, min_scale=1e-6)
        unit = max(tall / f, 1.0)  # the shift's unit: the person's height in the fitted pixels
    x = nn.Parameter(x0.clone())
    h = nn.Parameter(h0.clone())
    params, placing = [x, h], []
    if K:
        log_s = nn.Parameter(scale0.log())
        u = nn.Parameter(shift0 / unit)
        placing += [log_s, u]
    # the width factors: one per group of segments (left and right tied), one for the body, or none
    # (a body has at least one segment: BodyGeometry refuses none)
    S = int(model.geometry.start.shape[0])
    if s.width == "segments":
        group = width_groups(model.geometry.segment_names)[1].to(device)
    else:
        group = torch.zeros(S, dtype=torch.long, device=device)
    log_wg = nn.Parameter(torch.zeros(int(group.max()) + 1, dtype=dtype, device=device))
    if s.width != "none":
        placing.append(log_wg)
    params += placing

    def seg_log_w() -> torch.Tensor:
        # each segment's log width is its group's
        return log_wg[group]

    # AR(2) terms: Q⁻¹ through its Cholesky factor
    problem = RefineProblem(
        frames=kidx, crops=M if K else torch.zeros(0, 1, 1, dtype=dtype, device=device),
        area=area if K else torch.zeros(0, dtype=dtype, device=device), alpha=alpha,
        M1=dynamics.M1.detach().to(device, dtype), M2=dynamics.M2.detach().to(device, dtype),
        noise_tril=dynamics.noise_tril().to(device, dtype),
        sigma_h=float(s.heading_noise if s.heading_noise is not None else DEFAULT_HEADING_NOISE), unit=unit if K else 1.0,
        query_points=query_points if s.shape_context_weight > 0 else None,
        width_group=group if s.width != "none" else None)
    if not K:
        log_s = torch.zeros(0, dtype=dtype, device=device)
        u = torch.zeros(0, 2, dtype=dtype, device=device)

    def terms() -> dict:
        return trajectory_loss(likelihood, problem, s, x, h, log_s, u, seg_log_w())

    def hard_iou() -> float:
        if not K:
            return float("nan")
        with torch.no_grad():
            sil = render_fit(likelihood, problem, x, h, log_s, u, seg_log_w()) > 0.5
            m = M > 0.5
            return float(((sil & m).sum((-1, -2)) / (sil | m).sum((-1, -2)).clamp_min(1)).mean())

    def snapshot():
        return [q.detach().clone() for q in params]

    with torch.no_grad():
        first = terms()
    before = {k: float(v) for k, v in first.items()}
    loss_before = sum(before.values())
    iou_before = hard_iou()
    best, best_loss, history = snapshot(), loss_before, [loss_before]
    groups = [([x, h], s.lr)]
    if placing:  # the image similarity (and the widths) at their own rate
        groups.append((placing, s.lr if s.placement_lr is None else s.placement_lr))
    opt = Adam(groups)
    steps = 0
    bar = tqdm(total=s.steps, desc="refine", unit="step", disable=not progress, leave=False)
    for steps in range(1, s.steps + 1):
        opt.zero_grad()
        tot = sum(terms().values())
        if not torch.isfinite(tot):
            break  # a degenerate step: keep the best iterate so far
        tot.backward()
        for q in params:  # a NaN gradient (a degenerate segment) must not poison the parameters
            if q.grad is not None:
                q.grad.nan_to_num_(0.0, 0.0, 0.0)
        value = float(tot.detach())  # the loss of the parameters before this step
        if value < best_loss:
            best, best_loss = snapshot(), value
        opt.step()
        history.append(value)
        bar.update(1)
        if len(history) > s.patience and history[-1 - s.patience] - min(history[-s.patience:]) < s.tolerance * abs(history[-1 - s.patience]):
            break
    bar.close()
    with torch.no_grad():
        for q, b in zip(params, best):
            q.copy_(b)
        after = {k: float(v) for k, v in terms().items()}
    iou_after = hard_iou()
    scale = torch.full((T,), float("nan"), dtype=dtype, device=device)
    shift = torch.full((T, 2), float("nan"), dtype=dtype, device=device)
    if K:
        # back to full-resolution image pixels: p = f · (p_reduced + ½) − ½ + origin
        scale[kidx] = f * log_s.detach().exp()
        shift[kidx] = f * (u.detach() * unit + 0.5) - 0.5 + orig
    return RefineResult(base=x.detach().clone(), heading=wrap_angle(h.detach()), scale=scale, shift=shift, width=seg_log_w().detach().exp(),
                        loss_before=loss_before, loss_after=sum(after.values()), terms_before=before,
                        terms_after=after, iou_before=iou_before, iou_after=iou_after, steps=steps,
                        seconds=time.perf_counter() - t_start, factor=f, sight=alpha.detach().clone())
