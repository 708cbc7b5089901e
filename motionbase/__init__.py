"""motionbase: 3D human motion from monocular silhouettes in a compact PCA base space.

After Zhao & Liu, "Tracking 3D Human Motion in Compact Base Space". See README.md and docs/design.md.
"""
from motionbase.errors import (
    ActivityError,
    CheckpointError,
    ConfigError,
    DataNotFoundError,
    DeviceError,
    DownloadError,
    DTypeError,
    InputError,
    MotionbaseError,
    ShapeError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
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


def load_model(path, device="cpu", dtype=None):
    """Load a checkpoint written by ``train.py``: a :class:`~motionbase.model.MotionModel` for a single
    model, a :class:`~motionbase.bank.MotionBank` for a bank of activities (see
    :func:`motionbase.model.load_model`), onto ``device`` and in ``dtype`` (default as saved).

    Raises:
        CheckpointError: missing, corrupted or truncated file, another format or version.
    """
    from motionbase.model import load_model as _load

    return _load(path, device=device, dtype=dtype)


__all__.append("load_model")
