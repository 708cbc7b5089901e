"""Shared fixtures: device and dtype parametrisation, and the data root beside the project."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def _devices() -> list[str]:
    devs = ["cpu"]
    if torch.cuda.is_available():
        devs.append("cuda")
    return devs


@pytest.fixture(params=_devices())
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


def _data_dir(sub: str) -> Path:
    """Data under ../shared/data; under CI a missing folder fails the test instead of skipping it."""
    path = SHARED / "data" / sub
    if not path.is_dir():
        msg = f"test data not found at {path} (expected ../shared beside the repository)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def cmu_root() -> Path:
    """``../shared/data/cmu`` (the CMU subset with subjects/ and bvh/)."""
    return _data_dir("cmu")


@pytest.fixture(scope="session")
def real_root() -> Path:
    """``../shared/data/real`` (Weizmann and CASIA-B-style silhouettes)."""
    return _data_dir("real")
