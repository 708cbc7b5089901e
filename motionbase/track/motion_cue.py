"""The depth-motion cue: whether the person walks towards the camera or away from it.

A silhouette cannot tell a heading ``h`` from its depth mirror ``π − h``: reflecting the body through
the image plane (and so swapping its left and right) leaves every outline as it was. The person's
motion can. Seen by a perspective camera, a walker's image height is ``f · height / Z``; one who
faces the camera (``cos h > 0``, heading 0 = facing it) walks towards it and grows,

    d log(image height) / dt = −(dZ/dt) / Z = v cos h / Z,

and one who faces away shrinks. Over a window of frames the robust (Theil–Sen) slope of the log
image height therefore gives the sign of ``cos h`` once the change it implies is well above the
gait's own bob of a few per cent; that sign is the hemisphere the initialisation searches
(:func:`motionbase.track.init.auto_initialise`). The cue assumes people walk forwards, as the walking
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

__all__ = ["silhouette_height", "theil_sen_slope", "DepthCue"]


def silhouette_height(mask: torch.Tensor) -> Optional[int]:
    """Rows spanned by the mask's pixels, or ``None`` when it is blank or touches the top or bottom row.

    Shapes:
        mask: (H, W), non-zero = person → an int (pixels) or None.
    """
    check_tensor(mask, "mask", shape=(None, None))
    rows = torch.nonzero((mask != 0).any(dim=1)).flatten()
    if rows.numel() == 0:
        return None
    top, bottom = int(rows[0]), int(rows[-1])
    if top == 0 or bottom == mask.shape[0] - 1:
        return None
    return bottom - top + 1


def theil_sen_slope(t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Median of the pairwise slopes ``(y_j − y_i) / (t_j − t_i)`` over ``i < j`` (Theil–Sen).

    Robust to a minority of bad samples (a frame whose mask lost the feet). Pairs with equal ``t``
    are skipped.

    Shapes:
        t, y: (..., n) with n ≥ 2 → (...,).

    Raises:
        ShapeError: ``t`` and ``y`` differ in shape, or ``n < 2``.
    """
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
            (0.06: a 6 % change, twice the gait's bob).
        max_span: the window covers at most this many frames (older heights are dropped, so a long
            gap does not mix the motion before and after it); default ``2 · window``.
    """

    def __init__(self, window: int = 20, threshold: float = 0.06, max_span: int | None = None):
        if isinstance(window, bool) or not isinstance(window, int) or window < 2:
            raise ConfigError(f"window must be an int >= 2, got {window!r}")
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not threshold > 0:
            raise ConfigError(f"threshold must be a positive number, got {threshold!r}")
        self.window = window
        self.threshold = float(threshold)
        self.max_span = 2 * window if max_span is None else max_span
        self._frames: deque[int] = deque(maxlen=window)
        self._heights: deque[float] = deque(maxlen=window)

    def push(self, frame: int, height: Optional[int]) -> None:
        """Record frame ``frame``'s silhouette height (``None``: not measurable, nothing recorded)."""
        if height is None or height <= 0:
            return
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
        if d is None or abs(d) < self.threshold:
            return None
        return 1 if d > 0 else -1
