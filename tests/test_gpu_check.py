"""benchmarks/gpu.py, the prepared check of a GPU against the CPU: it refuses a device the machine
lacks in one line, and its sections run (against the CPU itself, every difference zero)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def _gpu_module():
    spec = importlib.util.spec_from_file_location("motionbase_gpu_check", REPO / "benchmarks" / "gpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_gpu_check_refuses_a_device_it_does_not_have(capsys):
    assert _gpu_module().main(["--device", "nodevice"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--device 'nodevice' is not available here" in err[0]


def test_the_gpu_checks_likelihood_and_batch_sections_against_the_cpu_itself(walk_model_path, cmu_root):
    gpu = _gpu_module()
    rows = gpu.likelihood_section(str(walk_model_path), torch.device("cpu"), [16, 40], cmu_root)
    assert [r["particles"] for r in rows] == [16, 40]
    assert all(r["max_abs_vs_cpu"] == 0.0 and r["max_rel_vs_cpu"] == 0.0 for r in rows)
    assert all(r["cpu_per_s"] > 0 and r["device_per_s"] > 0 and r["mean_cost"] > 0 for r in rows)
    batch = gpu.batch_section(str(walk_model_path), torch.device("cpu"), sequences=2, frames=4, data=cmu_root)
    assert set(batch) == {"cpu", "device"} and all(v["frames_per_s"] > 0 for v in batch.values())
