"""motionbase: 3D human motion from monocular silhouettes in a compact PCA base space.

After Zhao & Liu, "Tracking 3D Human Motion in Compact Base Space". See README.md and DESIGN notes.
"""
from motionbase.errors import (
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
]


def load_model(path, device="cpu", dtype=None):
    """Load a trained :class:`~motionbase.model.MotionModel` checkpoint (see :func:`motionbase.model.load_model`)."""
    from motionbase.model import load_model as _load

    return _load(path, device=device, dtype=dtype)


__all__.append("load_model")
