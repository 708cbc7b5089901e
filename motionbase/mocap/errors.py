"""The one exception type of the mocap parsers."""
from __future__ import annotations

from pathlib import Path

from motionbase.errors import MotionbaseError

__all__ = ["MocapFormatError"]


class MocapFormatError(MotionbaseError, ValueError):
    """A motion-capture file (ASF, AMC, BVH) is malformed.

    Attributes:
        path: the file (or ``"<string>"`` for text parsed from memory).
        line: 1-based line number where the problem was found (``None`` when it concerns the
            whole file, e.g. a missing section).
        expected: what the parser expected to find there.
    """

    def __init__(self, path: str | Path | None, line: int | None, expected: str):
        self.path = str(path) if path is not None else "<string>"
        self.line = line
        self.expected = expected
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {expected}")

    def __reduce__(self):  # keep picklable (used across processes)
        return (type(self), (self.path, self.line, self.expected))
