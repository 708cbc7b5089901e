"""Checkpoints of earlier layouts, written for tests that read them."""
from __future__ import annotations

from pathlib import Path

import torch


def version_1_checkpoint(path: Path, out: Path) -> Path:
    """The model checkpoint at ``path`` as version 1 wrote it (before the locomotion statistics and
    the retiming data), with its own checksum, saved to ``out``."""
    from motionbase.model import _checksum

    v1 = torch.load(path, weights_only=True)
    for k in ("locomotion", "retime"):
        del v1[k]
    v1["version"] = 1
    v1["checksum"] = _checksum(v1)
    torch.save(v1, out)
    return out
