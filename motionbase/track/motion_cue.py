"""The depth-motion cue: whether the person walks towards the camera or away from it.

A silhouette cannot tell a heading ``h`` from its depth mirror ``π − h``: reflecting the body through
the image plane (and so swapping its left and right) leaves every outline as it was. The person's
motion can. Seen by a perspective camera, a walker's image height is ``f · height / Z``; one who
faces the camera (``cos h > 0``, heading 0 = facing it) walks towards it and grows,

    d log(image height) / dt = −(dZ/dt) / Z = v cos h / Z,

and one who faces away shrinks. Over a window of frames the robust (Theil–Sen) slope of the log
image height therefore gives the sign of ``cos h`` once the change it implies is well above what
the gait's own bob fakes (up to about 5 % over 20 frames of a side view); that sign is the
hemisphere the initialisation searches (:func:`motionbase.track.init.auto_initialise`). The cue assumes people walk forwards, as the walking
and running models' training data do; it says nothing for a side view (``cos h ≈ 0``, where
``π − h ≈ h`` anyway), under a weak-perspective camera, or for silhouettes cut by the top or bottom
of the image, whose heights are not measured.
"""
from __future__ import annotations

from collections import deque
from typing import Optional

import torch

from motionbase._validation import check_tensor
from motionbase.errors import ConfigError, ShapeError
from motionbase.vision.contour import MaskLike, largest_contour

__all__ = ["silhouette_height", "theil_sen_slope", "DepthCue"]


def silhouette_height(mask: MaskLike, min_area: float = 0.0) -> Optional[int]:
    """Rows spanned by the mask's person: the blob whose outline the tracker matches.

    That blob is the one of largest enclosed area (:func:`motionbase.vision.contour.largest_contour`,
    as in :meth:`~motionbase.track.likelihood.ShapeContextLikelihood.encode_mask`), so specks and
    shadows apart from the person do not count and ``min_area`` (pixels², enclosed by the outline)
    means what it means for the tracker's query. ``None`` when there is no such blob of at least
    ``min_area``, or when it touches the top or bottom row (a cut silhouette has no measurable height).

    Shapes:
        mask: (H, W) tensor or array, non-zero = person → an int (pixels) or None.

    Raises:
        ShapeError: not (H, W). DTypeError: neither a tensor nor a numeric or boolean array.
    """
    curve, area = largest_contour(mask)  # checks the mask
    if curve is None or area < min_area:
        return None
    top, bottom = int(curve[:, 1].min()), int(curve[:, 1].max())
    if top == 0 or bottom == mask.shape[0] - 1:
        return None
    return bottom - top + 1


def theil_sen_slope(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Median of the pairwise slopes ``(y_j − y_i) / (t_j − t_i)`` over ``i < j`` (Theil–Sen).

    Robust to a minority of bad samples (a frame whose mask lost the feet). Pairs with equal ``t``
    are skipped; NaN when every pair has equal ``t``. An even number of pairs gives the lower median.

    Shapes:
        t, y: (..., n) with n ≥ 2 → (...,).

    Raises:
        ShapeError: ``t`` and ``y`` differ in shape, or ``n < 2``.
        DTypeError: not tensors.
    """
    check_tensor(t, "t")
    check_tensor(y, "y")
    if t.shape != y.shape:
        raise ShapeError(f"t and y must have the same shape, got {tuple(t.shape)} and {tuple(y.shape)}")
    if t.ndim < 1 or t.shape[-1] < 2:
        raise ShapeError(f"need at least 2 samples along the last dimension, got shape {tuple(t.shape)}")
    n = t.shape[-1]
    i, j = torch.triu_indices(n, n, offset=1, device=t.device)
    dt = t[..., j] - t[..., i]
    # s_ij = (y_j − y_i) / (t_j − t_i)
    s = (y[..., j] - y[..., i]) / dt
    s = torch.where(dt != 0, s, torch.full_like(s, float("nan")))
    return torch.nanmedian(s, dim=-1).values


class DepthCue:
    """A sliding window of silhouette heights and the hemisphere its trend implies.

    Args:
        window: heights (frames with a measurable silhouette) the trend is fitted to.
        threshold: the fitted change of log height across the window needed to call the trend
            (0.08, the tracker's default: an 8 % change; over 20 frames side views of walks and
            runs, on CMU renders and the Weizmann masks, stayed within ±0.05, and the Weizmann runs
            reached 0.09).
        max_span: the window covers at most this many frames (older heights are dropped, so a long
            gap does not mix the motion before and after it); default ``2 · window``.

    Raises:
        ConfigError: a window below 2, a non-positive threshold, or ``max_span < window``.
    """

    def __init__(self, window: int = 20, threshold: float = 0.08, max_span: int | None = None):
        if isinstance(window, bool) or not isinstance(window, int) or window < 2:
            raise ConfigError(f"window must be an int >= 2, got {window!r}")
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not threshold > 0:
            raise ConfigError(f"threshold must be a positive number, got {threshold!r}")
        span = 2 * window if max_span is None else max_span
        if isinstance(span, bool) or not isinstance(span, int) or span < window:
            raise ConfigError(f"max_span must be an int >= window ({window}), got {max_span!r}")
        self.window = window
        self.threshold = float(threshold)
        self.max_span = span
        self._frames: deque[int] = deque(maxlen=window)
        self._heights: deque[float] = deque(maxlen=window)

    def push(self, frame: int, height: Optional[int]) -> None:
        """Record frame ``frame``'s silhouette height (``None``: not measurable, nothing recorded).

        Raises:
            ValueError: ``frame`` not after the last recorded one.
        """
        if height is None or height <= 0:
            return
        if self._frames and frame <= self._frames[-1]:
            raise ValueError(f"frames must increase: got {frame} after {self._frames[-1]}")
        self._frames.append(int(frame))
        self._heights.append(float(height))

    @property
    def n_heights(self) -> int:
        """Heights in the window."""
        return len(self._frames)

    def reset(self) -> None:
        """Forget every height."""
        self._frames.clear()
        self._heights.clear()

    def change(self, frame: int) -> Optional[float]:
        """Fitted change of log height across the window as of ``frame`` (None until the window is full).

        ``Δ = slope · (t_last − t_first)``, the Theil–Sen slope of ``log height`` against the frame.
        """
        while self._frames and frame - self._frames[0] >= self.max_span:
            self._frames.popleft()
            self._heights.popleft()
        if len(self._frames) < self.window:
            return None
        t = torch.tensor(list(self._frames), dtype=torch.float64)
        y = torch.log(torch.tensor(list(self._heights), dtype=torch.float64))
        # Δ = slope · (t_last − t_first)
        return float(theil_sen_slope(t, y) * (t[-1] - t[0]))

    def hemisphere(self, frame: int) -> Optional[int]:
        """``+1`` (growing: facing the camera), ``−1`` (shrinking: facing away) or ``None`` (no clear trend)."""
        d = self.change(frame)
        if d is None or not abs(d) >= self.threshold:  # NaN calls nothing
            return None
        return 1 if d > 0 else -1
