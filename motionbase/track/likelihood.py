"""The image likelihood of the paper (Sec. 4): pose → convolution-curve contour → shape contexts → χ².

A batch of particle states (base coordinates + heading) is turned into root-relative joints by the
model, projected by an upright camera, reduced to body segments with pixel radii, and outlined by
``r`` points on the iso-curve of the convolution field — without rendering an image (docs/design.md §4).
Their shape contexts are matched against the query silhouette's with the cost of eq. 3,
``C = Σ_j min_u χ²(SC_query^j, SC_i^u)``, and ``log p(O | x) = −C / λ``.

Shape contexts are normalised by the mean pairwise distance of each point set, so the cost does not
depend on where the person stands in the image or how large they appear: the model is rendered on
a fixed canvas and only the articulation and the heading matter.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
import torch
from torch import nn

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError
from motionbase.match.shape_context import matching_cost, shape_context
from motionbase.render.camera import WeakPerspectiveCamera, perspective_segments, project_segments, upright_camera
from motionbase.render.contour import model_contour_points
from motionbase.vision.contour import mask_contour_points

__all__ = [
    "LikelihoodSettings",
    "Query",
    "ShapeContextLikelihood",
    "temperature_from_costs",
    "cost_of_models",
    "cost_of_segment_sets",
    "MAD_TO_SIGMA",
]

#: Scale of the median absolute deviation that gives the standard deviation of a normal sample.
MAD_TO_SIGMA = 1.4826
#: Smallest temperature allowed, relative to the median cost (guards a degenerate cost spread).
MIN_RELATIVE_TEMPERATURE = 1e-3


@dataclass(frozen=True)
class LikelihoodSettings:
    """How poses are rendered and matched.

    Attributes:
        n_points: r, contour points per shape (query and candidates).
        canvas: (H, W) of the virtual image the model is rendered in.
        camera_distance: metres from the camera to the body's vertical axis.
        focal: pinhole focal length in pixels; ``None`` renders with weak perspective.
        samples_per_segment: capsule-outline samples per body segment (contour step i).
        newton_steps: Newton steps onto the iso-curve F = T.
        chunk_size: particles processed together (bounds memory).
        temperature: λ of ``log p = −C/λ``; ``None``: set from the data by the caller
            (:func:`temperature_from_costs`).
    """

    n_points: int = 64
    canvas: tuple[int, int] = (256, 256)
    camera_distance: float = 5.0
    focal: Optional[float] = None
    samples_per_segment: int = 12
    newton_steps: int = 2
    chunk_size: int = 512
    temperature: Optional[float] = None

    def __post_init__(self) -> None:
        if self.n_points < 8:
            raise ConfigError(f"n_points must be at least 8, got {self.n_points}")
        if self.chunk_size < 1:
            raise ConfigError(f"chunk_size must be positive, got {self.chunk_size}")
        if self.temperature is not None and not self.temperature > 0:
            raise ConfigError(f"temperature must be positive, got {self.temperature}")


@dataclass(frozen=True)
class Query:
    """The observed shape of one frame (or a batch of frames).

    Attributes:
        points: (..., r, 2) contour points of the silhouette, pixels.
        descriptors: (..., r, K) their shape contexts.
        area: (...,) silhouette area in pixels² (0 for a blank frame).
    """

    points: torch.Tensor
    descriptors: torch.Tensor
    area: torch.Tensor


def temperature_from_costs(costs: torch.Tensor, scale: float = 1.0) -> float:
    """λ from a sample of costs: ``scale`` × the robust standard deviation (MAD · 1.4826).

    Shapes:
        costs: (N,) → a float.
    """
    c = costs.detach().flatten()
    c = c[torch.isfinite(c)]
    if c.numel() < 2:
        raise ValueError("need at least two finite costs to set the temperature")
    med = c.median()
    # σ ≈ 1.4826 · median |C − median C|
    sigma = MAD_TO_SIGMA * (c - med).abs().median()
    return float(scale * torch.clamp(sigma, min=MIN_RELATIVE_TEMPERATURE * med.abs().clamp_min(1e-12)))


class ShapeContextLikelihood(nn.Module):
    """Score particle poses against a silhouette with shape contexts (paper eq. 3).

    Args:
        model: a :class:`~motionbase.model.MotionModel` (skeleton, geometry, base space).
        settings: rendering and matching settings.

    Shapes:
        contour: x (N, p), heading (N,) → (N, r, 2) pixels on the canvas.
        cost: x (N, p), heading (N,), query with descriptors (r, K) → (N,).
    """

    def __init__(self, model, settings: LikelihoodSettings = LikelihoodSettings()):
        super().__init__()
        self.model = model
        self.settings = settings
        H, W = settings.canvas
        self.camera = upright_camera(
            0.0, settings.camera_distance, 0.0, (H, W), settings.focal, dtype=model.dtype, device=model.device
        )

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        H, W = self.settings.canvas
        self.camera = upright_camera(0.0, self.settings.camera_distance, 0.0, (H, W), self.settings.focal,
                                     dtype=self.model.dtype, device=self.model.device)
        return out

    # ------------------------------------------------------------------------------------ query

    def encode_points(self, points: torch.Tensor, area: torch.Tensor | float | None = None) -> Query:
        """Shape contexts of given contour points (e.g. from another tracker or a test).

        Shapes:
            points: (..., r, 2) → Query.
        """
        check_tensor(points, "points", trailing=(None, 2))
        pts = points.to(self.model.dtype)
        a = torch.as_tensor(0.0 if area is None else area, dtype=pts.dtype)
        return Query(points=pts, descriptors=shape_context(pts), area=a)

    def encode_mask(self, mask, min_area: float = 50.0) -> Query:
        """Contour points (OpenCV, largest external contour) and shape contexts of a binary mask.

        Raises:
            EmptySilhouetteError: blank or tiny mask (callers that track sequences check ``area``
                first or catch it).

        Shapes:
            mask: (H, W) → Query with points (r, 2), descriptors (r, K).
        """
        pts = mask_contour_points(mask, r=self.settings.n_points, min_area=min_area, dtype=self.model.dtype)
        pts = pts.to(self.model.device)
        m = mask.detach().cpu().numpy() if isinstance(mask, torch.Tensor) else np.asarray(mask)
        return self.encode_points(pts, float((m != 0).sum()))

    # ----------------------------------------------------------------------------------- render

    def segments(self, x: torch.Tensor, heading: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Projected segments of particle poses: a, b (N, S, 2) and radii (N, S) in canvas pixels."""
        return self.segments_of_joints(self.model.joints(x, heading))

    def segments_of_joints(self, joints: torch.Tensor, at: Optional[torch.Tensor] = None,
                           radius: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Projected segments of world joints (N, J, 3) (root-relative, the body's yaw included).

        ``at``: where a pinhole camera sees each body, ``(D, Y)`` in metres: its root's distance
        ``D`` along the line of sight and its height ``Y`` below the optical axis (the camera's
        ``y``, down). The body is then drawn with that camera's perspective at that place, at the
        canvas's scale ``s`` at the root, so its near limbs are larger and, below the axis, lower
        (:func:`perspective_segments`); ``D = inf`` (or ``at`` None) is weak perspective, the limit.
        Only for the weak-perspective canvas (``settings.focal`` None). ``radius``: each body's
        own segment radii in metres, with ``at`` (default this model's; bodies of other models that
        share :attr:`projection_key` are drawn in one call so, :func:`segment_sets`).

        Shapes:
            joints: (N, J, 3), at: (N, 2) or (2,), radius: (N, S) → a, b: (N, S, 2), radius: (N, S).

        Raises:
            ShapeError: ``at`` of another shape. ConfigError: ``at`` with a pinhole canvas, or a
                distance that is not positive or a height that is not finite.
        """
        g = self.model.geometry
        joints = joints - joints[:, :1]
        if at is None:
            return project_segments(joints, g.start, g.end, g.radius.to(joints.dtype), self.camera)
        if not isinstance(self.camera, WeakPerspectiveCamera):
            raise ConfigError("a body's place (at) is drawn on the weak-perspective canvas; this likelihood "
                              f"renders with a pinhole camera of focal {self.settings.focal}")
        rho = g.radius if radius is None else radius
        return perspective_segments(joints, g.start, g.end, rho.to(joints.dtype), self.camera, at)

    def contour(self, x: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """Model contour points of particle poses (differentiable in x and heading).

        Shapes:
            x: (N, p), heading: (N,) → (N, r, 2).
        """
        return self.contour_of_joints(self.model.joints(x, heading))

    def contour_of_joints(self, joints: torch.Tensor) -> torch.Tensor:
        """Model contour points of world joints (N, J, 3), e.g. of ground-truth poses.

        Shapes:
            joints: (N, J, 3) → (N, r, 2).
        """
        return self.contour_of_segments(*self.segments_of_joints(joints))

    def contour_of_segments(self, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
        """Model contour points of projected segments (:meth:`segments`), with this likelihood's
        contour settings. Each body's points depend on its own segments alone.

        Shapes:
            a, b: (N, S, 2), radius: (N, S) canvas pixels → (N, r, 2).
        """
        s = self.settings
        cp = model_contour_points(a, b, radius, r=s.n_points, samples_per_segment=s.samples_per_segment,
                                  newton_steps=s.newton_steps)
        return cp.points

    @property
    def projection_key(self) -> tuple:
        """What drawing world joints at a place depends on besides the joints, the place and the
        radii: likelihoods with equal keys draw their bodies in one call (:func:`segment_sets`)."""
        s, g = self.settings, self.model.geometry
        return (tuple(s.canvas), s.camera_distance, s.focal, tuple(g.start.tolist()), tuple(g.end.tolist()),
                self.model.dtype, self.model.device)

    @property
    def contour_key(self) -> tuple:
        """What the contour and the match of projected segments depend on besides the segments:
        likelihoods with equal keys and segment counts can outline and match their bodies in one
        batch (:func:`cost_of_models`)."""
        s = self.settings
        return (s.n_points, s.samples_per_segment, s.newton_steps, s.chunk_size, int(self.model.geometry.start.shape[0]),
                self.model.dtype, self.model.device)

    # ------------------------------------------------------------------------------------- cost

    def cost(self, x: torch.Tensor, heading: torch.Tensor, query: Query, at: Optional[torch.Tensor] = None
             ) -> torch.Tensor:
        """Matching cost of eq. 3 of every particle against the query, in chunks (``at``: the
        bodies' place under a pinhole camera, :meth:`segments_of_joints`).

        Shapes:
            x: (N, p), heading: (N,), query.descriptors: (r, K), at: (2,) → (N,).
        """
        check_tensor(x, "x", trailing=(self.model.n_components,))
        if x.ndim != 2:
            raise ShapeError(f"x must have shape (N, {self.model.n_components}), got {tuple(x.shape)}")
        if heading.shape != x.shape[:1]:
            raise ShapeError(f"heading must have shape ({x.shape[0]},), got {tuple(heading.shape)}")
        if query.descriptors.ndim != 2:
            raise ShapeError(f"query.descriptors must have shape (r, K), got {tuple(query.descriptors.shape)}")
        return self.cost_batch(x[None], heading[None], query.descriptors[None], None if at is None else at[None])[0]

    def cost_batch(self, x: torch.Tensor, heading: torch.Tensor, descriptors: torch.Tensor,
                   at: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Matching cost of eq. 3 of the particles of ``B`` sequences, each against its own query.

        Each sequence's particles are rendered and matched in chunks of ``chunk_size`` as
        :meth:`cost` would on it alone, so its costs are those of :meth:`cost`, bit for bit, by
        construction (a chunk never mixes sequences, whose matrix products could round otherwise).

        Shapes:
            x: (B, N, p), heading: (B, N), descriptors: (B, r, K) (the queries'), at: (B, 2) each
            sequence's place (:meth:`segments_of_joints`; None: weak perspective) → (B, N).
        """
        return self.cost_of_segments_batch(*self.segments_batch(x, heading, at), descriptors)

    def cost_of_joints(self, joints: torch.Tensor, query: Query, at: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Matching cost of eq. 3 of arbitrary world joints (N, J, 3) against the query → (N,),
        drawn at ``at`` (2,) (:meth:`segments_of_joints`; None: weak perspective)."""
        check_tensor(joints, "joints", trailing=(self.model.skeleton.n_joints, 3))
        if joints.ndim != 3:
            raise ShapeError(f"joints must have shape (N, J, 3), got {tuple(joints.shape)}")
        return self.cost_of_joints_batch(joints[None], query.descriptors[None], None if at is None else at[None])[0]

    def cost_of_joints_batch(self, joints: torch.Tensor, descriptors: torch.Tensor,
                             at: Optional[torch.Tensor] = None) -> torch.Tensor:
        """:meth:`cost_of_joints` of the bodies of ``B`` sequences, each against its own query
        (``at``: each sequence's place, :meth:`segments_of_joints_batch`).

        Shapes:
            joints: (B, N, J, 3), descriptors: (B, r, K), at: (B, 2) → (B, N).
        """
        check_tensor(joints, "joints", trailing=(self.model.skeleton.n_joints, 3))
        if joints.ndim != 4:
            raise ShapeError(f"joints must have shape (B, N, J, 3), got {tuple(joints.shape)}")
        B = joints.shape[0]
        if descriptors.ndim != 3 or descriptors.shape[0] != B:
            raise ShapeError(f"descriptors must have shape ({B}, r, K), got {tuple(descriptors.shape)}")
        return self.cost_of_segments_batch(*self.segments_of_joints_batch(joints, at), descriptors)

    def segments_of_joints_batch(self, joints: torch.Tensor, at: Optional[torch.Tensor] = None
                                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Projected segments (:meth:`segments_of_joints`) of the bodies of ``B`` sequences (``at``:
        each sequence's place under a pinhole camera, None: weak perspective).

        Shapes:
            joints: (B, N, J, 3), at: (B, 2) → a, b: (B, N, S, 2), radius: (B, N, S).
        """
        B, N, J = joints.shape[:3]
        if at is not None:
            check_tensor(at, "at", shape=(B, 2))
            at = at[:, None].expand(B, N, 2).reshape(B * N, 2)
        a, b, r = self.segments_of_joints(joints.reshape(B * N, J, 3).to(self.model.dtype), at)
        return a.reshape(B, N, *a.shape[1:]), b.reshape(B, N, *b.shape[1:]), r.reshape(B, N, -1)

    def segments_batch(self, x: torch.Tensor, heading: torch.Tensor, at: Optional[torch.Tensor] = None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Projected segments (:meth:`segments`) of the particles of ``B`` sequences, each sequence's
        bodies put through the kinematics in chunks of ``chunk_size`` as :meth:`cost_batch` does.

        Shapes:
            x: (B, N, p), heading: (B, N), at: (B, 2) (:meth:`segments_of_joints_batch`) → a, b:
            (B, N, S, 2), radius: (B, N, S).
        """
        return segment_sets([self], [x], [heading], None if at is None else [at])[0]

    def _particles(self, x: torch.Tensor, heading: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked particles (B, N, p) and headings (B, N) in the model's dtype."""
        p = self.model.n_components
        check_tensor(x, "x", trailing=(p,))
        if x.ndim != 3:
            raise ShapeError(f"x must have shape (B, N, {p}), got {tuple(x.shape)}")
        B, N = x.shape[:2]
        if heading.shape != (B, N):
            raise ShapeError(f"heading must have shape ({B}, {N}), got {tuple(heading.shape)}")
        return x.to(self.model.dtype), heading.to(self.model.dtype)

    def cost_of_segments_batch(self, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor,
                               descriptors: torch.Tensor) -> torch.Tensor:
        """Matching cost of eq. 3 of projected bodies of ``B`` sequences, each against its own query,
        outlined and matched in chunks of ``chunk_size`` (a body's cost depends on its own segments
        and its query alone, whatever else shares its chunk).

        Shapes:
            a, b: (B, N, S, 2), radius: (B, N, S), descriptors: (B, r, K) → (B, N).
        """
        check_tensor(a, "a", trailing=(None, 2))
        if a.ndim != 4 or b.shape != a.shape or radius.shape != a.shape[:3]:
            raise ShapeError(f"segments must be a, b (B, N, S, 2) and radius (B, N, S), got {tuple(a.shape)}, "
                             f"{tuple(b.shape)} and {tuple(radius.shape)}")
        B, N, S = radius.shape
        if descriptors.ndim != 3 or descriptors.shape[0] != B:
            raise ShapeError(f"descriptors must have shape ({B}, r, K), got {tuple(descriptors.shape)}")
        cs = self.settings.chunk_size
        out = []
        for k in range(B):
            for i in range(0, N, cs):
                sc = shape_context(self.contour_of_segments(a[k, i : i + cs], b[k, i : i + cs], radius[k, i : i + cs]))
                out.append(matching_cost(descriptors[k], sc, chunk_size=None))
        return torch.cat(out).reshape(B, N) if out else descriptors.new_zeros(B, N)

    def log_likelihood(self, cost: torch.Tensor, temperature: float | None = None) -> torch.Tensor:
        """``log p(O | x) = −C / λ`` (λ from the argument, else the settings).

        Shapes:
            cost: (...) → (...).
        """
        lam = temperature if temperature is not None else self.settings.temperature
        if lam is None:
            raise ConfigError("no temperature: pass one, set LikelihoodSettings.temperature, or use temperature_from_costs")
        if not lam > 0:
            raise ConfigError(f"temperature must be positive, got {lam}")
        # log p(O | x) = −C / λ
        return -cost / lam

    def forward(self, x: torch.Tensor, heading: torch.Tensor, query: Query) -> torch.Tensor:
        """The costs (N,) of :meth:`cost`."""
        return self.cost(x, heading, query)

    def with_settings(self, **changes) -> "ShapeContextLikelihood":
        """The same model with some settings changed."""
        return ShapeContextLikelihood(self.model, replace(self.settings, **changes))


def cost_of_models(likelihoods, xs, headings, descriptors: torch.Tensor) -> list[torch.Tensor]:
    """Matching costs of several models' particles (a bank's activities) against the same queries,
    outlined and matched in one batch.

    Each model's bodies go through its own base space and body geometry, the kinematics of all of
    them in one batch (:func:`segment_sets`); the projected segments of all the models whose
    likelihoods share a :attr:`~ShapeContextLikelihood.contour_key` are then outlined and matched
    together, so K models cost one pass of the contour, histogram and χ² kernels instead of K. Every
    body's cost is the one its own likelihood's :meth:`~ShapeContextLikelihood.cost_batch` gives,
    bit for bit (a body's outline and match depend on its own segments and query alone).

    Raises:
        ShapeError: lists of different lengths, or models with different numbers of sequences.

    Shapes:
        xs: K of (B, N_k, p_k), headings: K of (B, N_k), descriptors: (B, r, K') → K of (B, N_k).
    """
    likelihoods, xs, headings = list(likelihoods), list(xs), list(headings)
    if not (len(likelihoods) == len(xs) == len(headings)) or not likelihoods:
        raise ShapeError(f"cost_of_models: {len(likelihoods)} likelihoods, {len(xs)} particle sets and "
                         f"{len(headings)} heading sets; one of each per model, at least one")
    for k, x in enumerate(xs):
        if x.ndim != 3 or x.shape[0] != descriptors.shape[0]:
            raise ShapeError(f"cost_of_models: model {k}'s particles must have shape (B, N, p) with "
                             f"B = {descriptors.shape[0]} (the queries), got {tuple(x.shape)}")
    return cost_of_segment_sets(likelihoods, segment_sets(likelihoods, xs, headings), descriptors)


def segment_sets(likelihoods, xs, headings, ats=None) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """:meth:`ShapeContextLikelihood.segments_batch` of several likelihoods (a bank's activities), each
    on its own particles, their bodies through one batch of the forward kinematics.

    Every chunk of ``chunk_size`` particles (as :meth:`~ShapeContextLikelihood.segments_batch` takes
    them) gets its state vectors from its own model's base space, turned into AMC poses in one batch
    for the models of one pose layout (:func:`~motionbase.model.poses_of_models`); the bodies of all
    the models whose skeletons share a topology then go through one batch of the bone-level kinematics
    (:func:`~motionbase.body.skeleton.joints_of_skeletons`, each row with its own skeleton), and each
    chunk is projected with its own model's body geometry (and its sequence's place under a pinhole
    camera, ``ats``: K of (B_k, 2) or None, :meth:`~ShapeContextLikelihood.segments_of_joints`; None
    or a None entry: weak perspective); consecutive chunks share a pass while
    their rows fit in the largest ``chunk_size``, so memory stays bounded, and the consecutive
    chunks of a pass that are drawn at places by likelihoods of one
    :attr:`~ShapeContextLikelihood.projection_key` are drawn in one call (each row with its own
    radii and place). Each model's segments equal its own ``segments_batch``'s bit for bit (their
    gradients, to rounding).

    Raises:
        ShapeError: lists of different lengths, or empty; particles that are not (B, N, p) of their
            model, or headings that are not (B, N).

    Shapes:
        xs: K of (B_k, N_k, p_k), headings: K of (B_k, N_k) → K of (a (B_k, N_k, S_k, 2),
        b (B_k, N_k, S_k, 2), radius (B_k, N_k, S_k)).
    """
    from motionbase.body.skeleton import joints_of_skeletons
    from motionbase.model import poses_of_models

    likelihoods, xs, headings = list(likelihoods), list(xs), list(headings)
    ats = [None] * len(likelihoods) if ats is None else list(ats)
    if not (len(likelihoods) == len(xs) == len(headings) == len(ats)) or not likelihoods:
        raise ShapeError(f"segment_sets: {len(likelihoods)} likelihoods, {len(xs)} particle sets, "
                         f"{len(headings)} heading sets and {len(ats)} places; one of each per model, at least one")
    chunks: list[tuple] = []  # (model, the chunk's particles, headings, place)
    checked = []
    for k, (lk, x, h, at) in enumerate(zip(likelihoods, xs, headings, ats)):
        x, h = lk._particles(x, h)
        checked.append(x)
        B, N = x.shape[:2]
        if at is not None:
            check_tensor(at, f"model {k}'s places", shape=(B, 2))
        cs = lk.settings.chunk_size
        chunks.extend((k, x[b, i : i + cs], h[b, i : i + cs], None if at is None else at[b])
                      for b in range(B) for i in range(0, N, cs))
    parts: list[list] = [[] for _ in likelihoods]
    keys = [lk.projection_key for lk in likelihoods]
    # consecutive chunks share a pass while their rows fit in the largest chunk_size (memory stays bounded)
    bound = max(lk.settings.chunk_size for lk in likelihoods)
    passes: list[list] = []
    for c in chunks:
        if passes and sum(q[1].shape[0] for q in passes[-1]) + c[1].shape[0] <= bound:
            passes[-1].append(c)
        else:
            passes.append([c])
    for batch in passes:
        models = [likelihoods[k].model for k, _, _, _ in batch]
        poses = poses_of_models(models, [x for _, x, _, _ in batch], [h for _, _, h, _ in batch])
        drawn = [(k, at, j) for (k, _, _, at), j in zip(batch, joints_of_skeletons([m.skeleton for m in models], poses))]
        # consecutive chunks drawn at places with one projection go through one call; the others alone
        for key, run in itertools.groupby(drawn, lambda c: None if c[1] is None else keys[c[0]]):
            run = list(run)
            if key is None:
                for k, _, j in run:
                    parts[k].append(likelihoods[k].segments_of_joints(j))
            else:
                for (k, _, _), seg in zip(run, _segments_at_places(likelihoods, run)):
                    parts[k].append(seg)
    out = []
    for lk, x, part in zip(likelihoods, checked, parts):
        B, N = x.shape[:2]
        if B * N == 0:
            S = int(lk.model.geometry.start.shape[0])
            z = x.new_zeros(B, N, S, 2)
            out.append((z, z.clone(), x.new_zeros(B, N, S)))
            continue
        a, e, r = (torch.cat([q[i] for q in part]) for i in range(3))
        out.append((a.reshape(B, N, *a.shape[1:]), e.reshape(B, N, *e.shape[1:]), r.reshape(B, N, -1)))
    return out


def segments_of_joint_sets(likelihoods, joints, ats=None) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """:meth:`ShapeContextLikelihood.segments_of_joints_batch` of several likelihoods (a bank's
    activities), each on its own bodies: consecutive likelihoods that draw at places and share a
    :attr:`~ShapeContextLikelihood.projection_key` are drawn in one call, each row with its own
    model's radii and its sequence's place, so each set's segments are those of its own call bit
    for bit and the call's fixed cost is paid once a run, not once a likelihood (the readings' and
    estimates' bodies of a bank's activities on one frame). A likelihood without places (``ats``
    None or its entry None: weak perspective) is drawn by its own call.

    Shapes:
        joints: K of (B_k, N_k, J_k, 3), ats: K of (B_k, 2) or None → K of (a (B_k, N_k, S_k, 2),
        b (B_k, N_k, S_k, 2), radius (B_k, N_k, S_k)).

    Raises:
        ShapeError: lists of different lengths, or empty; bodies that are not (B, N, J, 3) of their
            model's skeleton, or places that are not (B, 2).
    """
    likelihoods, joints = list(likelihoods), list(joints)
    ats = [None] * len(likelihoods) if ats is None else list(ats)
    if not (len(likelihoods) == len(joints) == len(ats)) or not likelihoods:
        raise ShapeError(f"segments_of_joint_sets: {len(likelihoods)} likelihoods, {len(joints)} body sets and "
                         f"{len(ats)} places; one of each per model, at least one")
    for k, (lk, j, at) in enumerate(zip(likelihoods, joints, ats)):
        check_tensor(j, f"model {k}'s joints", trailing=(lk.model.skeleton.n_joints, 3))
        if j.ndim != 4:
            raise ShapeError(f"model {k}'s joints must have shape (B, N, J, 3), got {tuple(j.shape)}")
        if at is not None:
            check_tensor(at, f"model {k}'s places", shape=(j.shape[0], 2))
    out: list = [None] * len(likelihoods)
    keys = [None if at is None else lk.projection_key for lk, at in zip(likelihoods, ats)]
    for key, run in itertools.groupby(range(len(likelihoods)), lambda k: keys[k]):
        run = list(run)
        if key is None or len(run) == 1:
            for k in run:
                out[k] = likelihoods[k].segments_of_joints_batch(joints[k], ats[k])
            continue
        # one chunk a sequence: (model, its place (2,), its bodies (N, J, 3))
        chunks = [(k, ats[k][b], joints[k][b].to(likelihoods[k].model.dtype))
                  for k in run for b in range(joints[k].shape[0])]
        segs = iter(_segments_at_places(likelihoods, chunks))
        for k in run:
            part = [next(segs) for _ in range(joints[k].shape[0])]
            out[k] = tuple(torch.stack([q[i] for q in part]) for i in range(3))
    return out


def _segments_at_places(likelihoods, chunks) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """:meth:`ShapeContextLikelihood.segments_of_joints` of consecutive chunks ``(k, place, joints)``
    of likelihoods that share :attr:`~ShapeContextLikelihood.projection_key`, in one call: each row
    drawn at its chunk's place with its own model's radii. Every row's arithmetic is its own, so each
    chunk's segments are those of its own call, bit for bit; the call's fixed cost is paid once
    instead of once a chunk (a bank's activities).

    Shapes:
        chunks: C of (int, (2,), (n_c, J, 3)) → C of (a (n_c, S, 2), b (n_c, S, 2), radius (n_c, S)).
    """
    if len(chunks) == 1:  # one chunk: its own call, nothing to gather
        k, at, joints = chunks[0]
        return [likelihoods[k].segments_of_joints(joints, at)]
    sizes = [int(j.shape[0]) for _, _, j in chunks]
    joints = torch.cat([j for _, _, j in chunks])
    at = torch.cat([a.to(joints.dtype).expand(n, 2) for (_, a, _), n in zip(chunks, sizes)])
    radius = torch.cat([likelihoods[k].model.geometry.radius.to(joints.dtype).expand(n, -1)
                        for (k, _, _), n in zip(chunks, sizes)])
    segs = likelihoods[chunks[0][0]].segments_of_joints(joints, at, radius)
    return list(zip(*(s.split(sizes) for s in segs)))


def cost_of_segment_sets(likelihoods, segments, descriptors: torch.Tensor) -> list[torch.Tensor]:
    """:func:`cost_of_models` of bodies already projected: model k's segments ``(a, b, radius)``
    (:meth:`ShapeContextLikelihood.segments_batch`) outlined and matched together with those of every
    model whose likelihood has the same :attr:`~ShapeContextLikelihood.contour_key`.

    Shapes:
        segments: K of (a (B, N_k, S, 2), b (B, N_k, S, 2), radius (B, N_k, S)), descriptors: (B, r, K')
        → K of (B, N_k).

    Raises:
        ShapeError: lists of different lengths, or a segment set of other shapes than the queries'.
    """
    likelihoods, segments = list(likelihoods), list(segments)
    if len(likelihoods) != len(segments) or not likelihoods:
        raise ShapeError(f"cost_of_segment_sets: {len(likelihoods)} likelihoods and {len(segments)} segment sets; "
                         "one of each per model, at least one")
    if descriptors.ndim != 3:
        raise ShapeError(f"cost_of_segment_sets: descriptors must have shape (B, r, K), got {tuple(descriptors.shape)}")
    B = descriptors.shape[0]
    for k, seg in enumerate(segments):
        a, b, r = seg
        if a.ndim != 4 or a.shape[0] != B or a.shape[-1] != 2 or b.shape != a.shape or r.shape != a.shape[:3]:
            raise ShapeError(f"cost_of_segment_sets: model {k}'s segments must be a, b (B, N, S, 2) and radius "
                             f"(B, N, S) with B = {B} (the queries), got {tuple(a.shape)}, {tuple(b.shape)} and "
                             f"{tuple(r.shape)}")
    groups: dict[tuple, list[int]] = {}
    for k, lk in enumerate(likelihoods):
        groups.setdefault(lk.contour_key, []).append(k)
    out: list = [None] * len(likelihoods)
    for members in groups.values():
        a, b, r = (torch.cat([segments[k][i] for k in members], dim=1) for i in range(3))
        c = likelihoods[members[0]].cost_of_segments_batch(a, b, r, descriptors)
        for k, part in zip(members, c.split([segments[k][2].shape[1] for k in members], dim=1)):
            out[k] = part
    return out
