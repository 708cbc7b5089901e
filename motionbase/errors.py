"""Typed errors raised by motionbase.

Every error a user can cause derives from :class:`MotionbaseError`, so a caller can catch the whole
family with one ``except``; each also derives from the matching builtin (``ValueError``,
``TypeError``, ``OSError``) so generic handlers keep working.
"""
from __future__ import annotations

__all__ = [
    "MotionbaseError",
    "ShapeError",
    "DeviceError",
    "DTypeError",
    "ConfigError",
    "CheckpointError",
    "DataNotFoundError",
    "DownloadError",
    "InputError",
    "ActivityError",
]


class MotionbaseError(Exception):
    """Base class of every error motionbase raises on purpose."""


class ShapeError(MotionbaseError, ValueError):
    """A tensor has the wrong shape; the message names the argument and its actual shape."""


class DeviceError(MotionbaseError, ValueError):
    """Tensors that must share a device do not."""


class DTypeError(MotionbaseError, TypeError):
    """A tensor has a dtype the function does not accept."""


class ConfigError(MotionbaseError, ValueError):
    """A configuration file or override is invalid (unknown key, wrong type, bad value)."""


class CheckpointError(MotionbaseError, ValueError):
    """A checkpoint is corrupted, truncated or from an incompatible version."""


class DataNotFoundError(MotionbaseError, FileNotFoundError):
    """A data file (mocap trial, mask folder, video) does not exist where it was looked for."""


class DownloadError(MotionbaseError, OSError):
    """A file could not be downloaded; the message names the URL."""


class InputError(MotionbaseError, ValueError):
    """User input (masks, video, images) cannot be used; the message says why."""


class ActivityError(MotionbaseError, KeyError):
    """A bank of activities holds no activity of that name; the message names the ones it holds."""

    def __str__(self) -> str:  # the message as given, not KeyError's repr of it
        return str(self.args[0]) if self.args else ""
