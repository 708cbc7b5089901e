"""Bad input everywhere a user hands motionbase something (issue #7).

A small seeded fuzz of every family of ``benchmarks/fuzz.py`` (ASF, AMC, BVH, YAML configs, mask
folders, videos, checkpoints) through the public API, in this process: every input either raises a
:class:`~motionbase.errors.MotionbaseError` whose message names the input, or is accepted (and then
it must not be one built to be invalid). Then the CLIs in subprocesses: a non-zero exit, exactly
one line on stderr, no traceback. And :func:`motionbase.cli._common.run_cli` itself.

Inputs the first full fuzz run found accepted or answered with an untyped error are kept as
regression cases (:data:`FOUND_BY_FUZZING`).
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motionbase.cli._common import EXIT_ERROR, EXIT_INTERNAL, EXIT_INTERRUPTED, TRACEBACK_ENV, one_line, run_cli
from motionbase.errors import CheckpointError, ConfigError, MotionbaseError

REPO = Path(__file__).resolve().parents[1]


def _load_fuzz():
    spec = importlib.util.spec_from_file_location("motionbase_fuzz_driver", REPO / "benchmarks" / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


fuzz = _load_fuzz()

#: Inputs per family here (the driver's default run uses ten times as many and more).
SIZES = {"asf": 60, "amc": 60, "bvh": 60, "yaml": 24, "masks": len(fuzz.MASK_VARIANTS),
         "video": len(fuzz.VIDEO_VARIANTS), "checkpoint": 110}
#: (family, label) of bad inputs the first fuzz run found accepted or answered with an untyped error
#: (fixed in model.load_model's content checks and body.geometry): regression cases.
FOUND_BY_FUZZING = [("yaml", "exclude-every-bone"), ("checkpoint", "fps-nan"), ("checkpoint", "fps-negative"),
                    ("checkpoint", "state-dict-nan")] + [
    ("checkpoint", f"wrong-shape:{k}") for k in ("key_frames", "key_frame_poses", "base.mean", "base.basis",
                                                 "base.explained_variance", "base.explained_variance_ratio",
                                                 "prior.weights", "prior.means", "prior.covariances")]


@pytest.fixture
def offline(monkeypatch, tmp_path, cmu_root):
    """The data root, downloads pointed at a closed port on loopback, the cache in tmp_path."""
    monkeypatch.setenv("MOTIONBASE_DATA", str(cmu_root))
    monkeypatch.setenv("MOTIONBASE_CMU_URL", fuzz.DEAD_URL)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def _cases(family: str, root: Path, cmu_root: Path, real_root: Path, model: Path, seed: int = 7, n: int | None = None):
    source = {"video": real_root, "checkpoint": model}.get(family, cmu_root)
    d = root / family
    d.mkdir()
    return fuzz.GENERATORS[family](n or SIZES[family], np.random.default_rng(seed), d, source)


def _outcome(case) -> tuple[str, str]:
    """("typed", message) or ("accepted", ""); any other exception propagates (and fails the test)."""
    try:
        fuzz.API_CHECKS[case.family](case)
    except MotionbaseError as e:
        return "typed", str(e)
    return "accepted", ""


# a flipped byte can turn a checkpoint's pickle header into another protocol's, which torch.load warns of
# before load_model's typed error; the warning is the fuzz's doing, not a finding
@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
@pytest.mark.parametrize("family", fuzz.FAMILIES)
def test_api_fuzz_gives_typed_errors_that_name_the_input(family, tmp_path, offline, cmu_root, real_root,
                                                          walk_model_path):
    cases = _cases(family, tmp_path, cmu_root, real_root, walk_model_path)
    assert len(cases) == SIZES[family]
    counts = {"typed": 0, "accepted": 0}
    for case in cases:
        outcome, msg = _outcome(case)
        counts[outcome] += 1
        if outcome == "typed":
            assert any(name in msg for name in case.names), (case.label, case.names, msg)
            assert "\n" not in msg or family == "checkpoint", (case.label, msg)  # the CLI joins a checkpoint's lines
        else:
            assert case.must_fail is not True, f"{family} {case.label}: a bad input ({case.path}) was accepted"
    # the fuzz is not vacuous: most inputs are bad, and the valid variants are read
    assert counts["typed"] > len(cases) // 3
    if family in ("bvh", "masks", "video", "checkpoint"):
        assert counts["accepted"] >= 1


@pytest.mark.parametrize("family,label", FOUND_BY_FUZZING)
def test_inputs_found_by_fuzzing_give_typed_errors(family, label, tmp_path, offline, cmu_root, real_root, walk_model_path):
    # enough inputs that every hand-made case is among them (a short run keeps a random subset)
    cases = _cases(family, tmp_path, cmu_root, real_root, walk_model_path, n=300)
    case = next(c for c in cases if c.label == label)
    outcome, msg = _outcome(case)
    assert outcome == "typed" and any(name in msg for name in case.names), (outcome, msg)


def test_edits_are_seeded():
    data = (REPO / "configs" / "walking.yaml").read_bytes()
    a = [fuzz.mutate_bytes(data, np.random.default_rng(3)) for _ in range(3)]
    b = [fuzz.mutate_bytes(data, np.random.default_rng(3)) for _ in range(3)]
    assert a == b and a[0][0] != data
    c = [fuzz.mutate_bytes(data, np.random.default_rng(4))[0] for _ in range(5)]
    assert len(set(c)) > 1 or c[0] != a[0][0]


# --------------------------------------------------------------------------------------------------
# the CLIs, in subprocesses


def _png(image: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".png", image)[1].tobytes()


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory, cmu_root, walk_model_path):
    """Start every CLI case at once (each pays for importing torch), then collect them."""
    import torch

    root = tmp_path_factory.mktemp("cli")
    model = str(walk_model_path)
    track = ["track.py", "--model", model, "--particles", "10", "--frames", "0:2", "--no-overlay", "--no-progress",
             "--out", str(root / "out")]
    runs: dict[str, tuple[list[str], str]] = {}

    broken = root / "broken.yaml"
    broken.write_text("name: w\ndata:\n  trials: [16_15\n")
    runs["train: broken YAML"] = (["train.py", str(broken)], "broken.yaml")

    amc_dir = root / "trial"  # a CMU trial whose frame number is a superscript '²' (a ValueError once)
    amc_dir.mkdir()
    (amc_dir / "16.asf").write_bytes((cmu_root / "subjects/16/16.asf").read_bytes())
    head = fuzz._amc_head(cmu_root / "subjects/16/16_15.amc", 30).replace(b"\n2\n", b"\n\xb2\n", 1)
    (amc_dir / "16_15.amc").write_bytes(head)
    cfg = root / "trial.yaml"
    cfg.write_text(f"name: t\ndata:\n  trials: ['{amc_dir / '16_15.amc'}']\n  download: false\n"
                   f"output:\n  dir: '{root / 'train-out'}'\n  figures: false\n")
    runs["train: bad AMC"] = (["train.py", str(cfg), "--no-progress"], "16_15.amc")

    masks = root / "masks"  # a truncated PNG: libpng prints to fd 2 unless the loader stops it
    masks.mkdir()
    frame = np.zeros((24, 32), np.uint8)
    frame[4:20, 10:20] = 255
    for k in range(3):
        (masks / f"f{k}.png").write_bytes(_png(frame))
    (masks / "f1.png").write_bytes(_png(frame)[:-20])
    runs["track: truncated PNG"] = (track + ["--masks", str(masks)], "f1.png")

    riff = root / "riff.avi"  # OpenCV's AVI reader prints a line before failing
    riff.write_bytes(b"RIFF\x00\x00\x00\x00AVI LIST" + b"\x00" * 100)
    runs["track: broken AVI"] = (track + ["--video", str(riff)], "riff.avi")

    extra = root / "extra-key.pt"  # load_state_dict's message has one line per key: joined into one
    payload = torch.load(walk_model_path, weights_only=False)
    payload["state_dict"]["unexpected"] = torch.zeros(2)
    torch.save(payload, extra)
    runs["track: model with an extra key"] = (["track.py", "--model", str(extra), "--trial", "16_32", "--data",
                                               str(cmu_root), "--no-progress"], "extra-key.pt")

    env = dict(os.environ, MOTIONBASE_DATA=str(cmu_root), MOTIONBASE_CMU_URL=fuzz.DEAD_URL, OMP_NUM_THREADS="1",
               XDG_CACHE_HOME=str(root / "cache"), PYTHONPATH=str(REPO))
    env.pop(TRACEBACK_ENV, None)
    procs = {name: subprocess.Popen([sys.executable, *cmd], cwd=REPO, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE) for name, (cmd, _) in runs.items()}
    results = {}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=fuzz.CLI_TIMEOUT_S)
        results[name] = (proc.returncode, err.decode("utf-8", errors="replace"), runs[name][1])
    return results


@pytest.mark.parametrize("name", ["train: broken YAML", "train: bad AMC", "track: truncated PNG", "track: broken AVI",
                                  "track: model with an extra key"])
def test_cli_bad_input_is_one_line_and_a_nonzero_exit(cli_runs, name):
    rc, err, names = cli_runs[name]
    prog = name.split(":")[0] + ".py"
    assert "Traceback" not in err, err
    assert rc == EXIT_ERROR, (rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: ") and names in lines[0], lines[0]


# --------------------------------------------------------------------------------------------------
# run_cli


def _raising(exc: BaseException):
    def main(argv):
        raise exc

    return main


def test_run_cli_user_errors_are_one_line(capsys):
    err = CheckpointError("m.pt: does not fit\n\tsize mismatch for a\n\tsize mismatch for b\n")
    assert run_cli(_raising(err), [], "prog") == EXIT_ERROR
    assert capsys.readouterr().err == "prog: error: m.pt: does not fit | size mismatch for a | size mismatch for b\n"
    assert run_cli(_raising(PermissionError(13, "Permission denied", "out/x")), [], "prog") == EXIT_ERROR
    assert capsys.readouterr().err == "prog: error: [Errno 13] Permission denied: 'out/x'\n"
    assert run_cli(_raising(MemoryError()), [], "prog") == EXIT_ERROR
    assert capsys.readouterr().err.startswith("prog: error: out of memory")
    assert run_cli(_raising(KeyboardInterrupt()), [], "prog") == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "prog: interrupted\n"
    assert run_cli(lambda argv: 0, [], "prog") == 0 and capsys.readouterr().err == ""


def test_run_cli_bug_is_one_line_with_its_own_status(capsys, monkeypatch):
    monkeypatch.delenv(TRACEBACK_ENV, raising=False)
    assert run_cli(_raising(ValueError("bad\nthing")), [], "prog") == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert err.startswith("prog: internal error: ValueError at test_bad_input.py:")
    assert ": bad | thing (a bug in motionbase" in err
    assert err.count("\n") == 1 and TRACEBACK_ENV in err
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    with pytest.raises(ValueError, match="bad"):
        run_cli(_raising(ValueError("bad")), [], "prog")
    with pytest.raises(SystemExit):  # argparse's own exits pass through
        run_cli(_raising(SystemExit(2)), [], "prog")


def test_one_line():
    assert one_line("a\r\n  b\n\n\tc  ") == "a | b | c"
    assert one_line(ConfigError("x")) == "x"
