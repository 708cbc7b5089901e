"""Shared fixtures: device and dtype parametrisation, and the data root beside the project."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

# a bug inside a CLI called in-process should fail its test with the traceback, not as "exit 70"
os.environ.setdefault("MOTIONBASE_TRACEBACK", "1")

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


@pytest.fixture(scope="session")
def walk_model(cmu_root):
    """A walking model (five straight walks of subject 16) trained once per session."""
    from motionbase.config import config_from_dict
    from motionbase.training import train

    cfg = config_from_dict({
        "name": "walk-test",
        "data": {"trials": ["16_15", "16_16", "16_21", "16_22", "16_31"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 25},
        "output": {"figures": False},
    })
    return train(cfg, progress=False).model


@pytest.fixture(scope="session")
def walk_mirror_model(cmu_root):
    """The session's walking model trained on every clip and its left/right mirror (``model.mirror``)."""
    from motionbase.config import config_from_dict
    from motionbase.training import train

    cfg = config_from_dict({
        "name": "walk-mirror-test",
        "data": {"trials": ["16_15", "16_16", "16_21", "16_22", "16_31"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 25, "mirror": True},
        "output": {"figures": False},
    })
    return train(cfg, progress=False).model


@pytest.fixture(scope="session")
def walk_model_path(walk_model, tmp_path_factory):
    from motionbase.model import save_model

    return save_model(walk_model, tmp_path_factory.mktemp("model") / "walking.pt")


@pytest.fixture(scope="session")
def heldout_walk(cmu_root):
    """CMU 16_32 (a straight walk not used for training) at 25 fps."""
    from motionbase.training import load_trial

    return load_trial("16_32", str(cmu_root), 25)


@pytest.fixture(scope="session")
def run_model(cmu_root):
    """A running model (two straight runs of subject 16) trained once per session."""
    from motionbase.config import config_from_dict
    from motionbase.training import train

    cfg = config_from_dict({
        "name": "run-test",
        "data": {"trials": ["16_35", "16_36"], "root": str(cmu_root), "download": False},
        "model": {"n_components": 5, "n_clusters": 4, "fps": 25},
        "output": {"figures": False},
    })
    return train(cfg, progress=False).model


@pytest.fixture(scope="session")
def walk_run_bank(walk_model, run_model):
    """A bank of the two session models: walking, running."""
    from motionbase.bank import MotionBank

    return MotionBank({"walking": walk_model, "running": run_model})
