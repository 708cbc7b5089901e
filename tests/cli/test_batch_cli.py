"""Many inputs: track.py with several mask folders, and python -m motionbase.batch (local pool, Dask, Ray)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from motionbase.batch import BATCH_FILE, input_kind, read_input_list, run_batch
from motionbase.batch.__main__ import main as batch_main
from motionbase.cli.track import input_labels, main as track_main
from motionbase.errors import ConfigError, InputError

NAMES = ["daria_walk", "denis_walk", "eli_walk", "ido_walk", "ira_walk", "lena_walk1"]
FRAMES = 8
#: fast settings: the filter only, nothing drawn
OPTIONS = ["--particles", "30", "--no-refine", "--no-overlay", "--no-viewer"]
REPO = Path(__file__).resolve().parents[2]


def _needs(module: str):
    """The optional extra ``module``: CI installs it, so there its absence fails the test."""
    try:
        return __import__(module)
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail(f"{module} is not installed (.ci/run installs the [cluster] extra)")
        pytest.skip(f"{module} is not installed (pip install -e '.[cluster]')")


@pytest.fixture(scope="module")
def clips(real_root, tmp_path_factory) -> list[Path]:
    """The first frames of six Weizmann walks as mask folders."""
    from motionbase.vision.masks import load_weizmann_masks, save_mask_folder

    root = tmp_path_factory.mktemp("clips")
    mat = real_root / "weizmann" / "original_masks.mat"
    out = []
    for n in NAMES:
        save_mask_folder(load_weizmann_masks(mat, n)[:FRAMES], root / n)
        out.append(root / n)
    return out


def _arrays(folder: Path) -> dict:
    with np.load(folder / "poses.npz") as z:
        return {k: z[k] for k in z.files}


def _same_poses(a: Path, b: Path) -> bool:
    A, B = _arrays(a), _arrays(b)
    return sorted(A) == sorted(B) and all(np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f") for k in A)


@pytest.fixture(scope="module")
def alone(clips, walk_model_path, tmp_path_factory) -> dict:
    """track.py on each of three inputs by itself: the reference every batch is held to."""
    root = tmp_path_factory.mktemp("alone")
    for c in clips[:3]:
        assert track_main(["--model", str(walk_model_path), "--masks", str(c), "--out", str(root / c.name),
                           "--no-progress", *OPTIONS]) == 0
    return {c.name: root / c.name for c in clips[:3]}


# ------------------------------------------------------------------------------------ track.py


def test_track_py_with_several_inputs_writes_each_as_alone(clips, walk_model_path, alone, tmp_path, capsys):
    out = tmp_path / "many"
    assert track_main(["--model", str(walk_model_path), "--masks", *map(str, clips[:3]), "--out", str(out),
                       "--no-progress", *OPTIONS]) == 0
    printed = capsys.readouterr().out
    for c in clips[:3]:
        assert _same_poses(out / c.name, alone[c.name])
        assert f"outputs in {out / c.name}/" in printed
        summary = json.loads((out / c.name / "summary.json").read_text())
        assert summary["frames"] == FRAMES and summary["tracked_frames"] == FRAMES and summary["timings"]["batch"] == 3


def test_track_py_refuses_the_same_input_twice(clips, walk_model_path, tmp_path, capsys):
    assert track_main(["--model", str(walk_model_path), "--masks", str(clips[0]), str(clips[0]),
                       "--out", str(tmp_path)]) == 2
    assert "the same input is given twice" in capsys.readouterr().err


def test_input_labels_tell_inputs_of_one_name_apart(tmp_path):
    a, b, c = tmp_path / "s1" / "nm" / "090", tmp_path / "s2" / "nm" / "090", tmp_path / "s2" / "nm" / "000"
    assert input_labels([a, b, c]) == ["s1_nm_090", "s2_nm_090", "000"]
    # folder names that join to the same label: numbered once the folders run out
    labels = input_labels([Path("/a_b/c"), Path("/a/b/c"), Path("/q/b/c")])
    assert labels == ["a_b_c-1", "a_b_c-2", "q_b_c"]
    assert input_labels([tmp_path / "x" / "walk.avi", tmp_path / "run"]) == ["walk", "run"]
    with pytest.raises(ConfigError, match="the same input is given twice"):
        input_labels([a, tmp_path / "s1" / "nm" / ".." / "nm" / "090"])


# ------------------------------------------------------------------------------------ inputs


def test_an_input_list(tmp_path):
    (tmp_path / "lists").mkdir()
    f = tmp_path / "lists" / "inputs.txt"
    f.write_text("# walks\n../a\n\n/abs/b   # a comment\n  c  \ntake#2\n")
    assert read_input_list(f) == [tmp_path / "lists" / ".." / "a", Path("/abs/b"), tmp_path / "lists" / "c",
                                  tmp_path / "lists" / "take#2"]
    (tmp_path / "empty.txt").write_text("# nothing\n\n")
    with pytest.raises(InputError, match="names no input"):
        read_input_list(tmp_path / "empty.txt")
    with pytest.raises(InputError, match="cannot read the input list .*missing.txt"):
        read_input_list(tmp_path / "missing.txt")


def test_input_kinds(tmp_path):
    (tmp_path / "masks").mkdir()
    (tmp_path / "v.AVI").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("x")
    assert input_kind(tmp_path / "masks") == "masks" and input_kind(tmp_path / "v.AVI") == "video"
    with pytest.raises(InputError, match="not a folder of masks nor a video"):
        input_kind(tmp_path / "notes.txt")
    with pytest.raises(InputError, match="input not found"):
        input_kind(tmp_path / "nope")


# ------------------------------------------------------------------------------------ the batch


def test_a_local_batch_reports_a_bad_input_and_completes_the_rest(clips, walk_model_path, alone, tmp_path, capsys):
    bad = tmp_path / "broken"
    bad.mkdir()
    (bad / "frame0000.png").write_bytes(b"not a png")
    lst = tmp_path / "inputs.txt"
    lst.write_text("\n".join([str(clips[0]), str(bad), str(clips[1]), str(clips[2]), str(tmp_path / "nope")]) + "\n")
    out = tmp_path / "out"
    argv = ["--model", str(walk_model_path), "--out", str(out), "--list", str(lst), "--batch-size", "2",
            "--workers", "2", "--no-progress", *OPTIONS]
    assert batch_main(argv) == 2
    io = capsys.readouterr()
    assert "batch: 3 tracked, 0 already done, 2 failed of 5 inputs" in io.out
    assert "2 of 5 inputs failed" in io.err
    rec = json.loads((out / BATCH_FILE).read_text())
    assert list(rec["inputs"]) == [clips[0].name, "broken", clips[1].name, clips[2].name, "nope"]
    assert rec["inputs"]["broken"]["status"] == "error" and "frame0000.png" in rec["inputs"]["broken"]["error"]
    assert rec["inputs"]["nope"]["status"] == "error" and "input not found" in rec["inputs"]["nope"]["error"]
    for c in clips[:3]:
        e = rec["inputs"][c.name]
        assert e["status"] == "done" and e["frames"] == FRAMES and e["seconds"] > 0 and e["error"] is None
        assert _same_poses(out / c.name, alone[c.name])  # batched with another input, in a worker
    assert not (out / "broken").exists() and not list(out.glob(".partial-*"))
    # run again: the finished inputs are skipped, untouched; the failed ones are tried again
    stamp = {c.name: (out / c.name / "summary.json").stat().st_mtime_ns for c in clips[:3]}
    assert batch_main(argv) == 2
    assert "batch: 0 tracked, 3 already done, 2 failed of 5 inputs" in capsys.readouterr().out
    assert stamp == {c.name: (out / c.name / "summary.json").stat().st_mtime_ns for c in clips[:3]}


def test_a_killed_batch_finishes_the_rest_without_redoing_any(clips, walk_model_path, tmp_path):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "motionbase.batch", "--model", str(walk_model_path), "--out", str(out),
            *map(str, clips), "--batch-size", "1", "--workers", "1", "--no-progress", *OPTIONS]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    done: list = []
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / BATCH_FILE).is_file():
                rec = json.loads((out / BATCH_FILE).read_text())  # always whole: written by rename
                done = [k for k, v in rec["inputs"].items() if v["status"] == "done"]
                if len(done) >= 2:
                    break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, at once
        proc.wait()
    assert 2 <= len(done) < len(clips), f"the batch was not caught halfway ({done})"
    # what a killed run leaves: a folder half-written by hand stands in for the worst case
    half = next(c.name for c in clips if c.name not in done)
    (out / half).mkdir(exist_ok=True)
    (out / half / "frames.jsonl").write_text('{"frame": 0')
    stamp = {n: (out / n / "summary.json").stat().st_mtime_ns for n in done}
    res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "already done" in res.stdout
    rec = json.loads((out / BATCH_FILE).read_text())
    assert all(v["status"] == "done" for v in rec["inputs"].values())
    assert stamp == {n: (out / n / "summary.json").stat().st_mtime_ns for n in done}  # not redone
    for c in clips:  # every output whole
        summary = json.loads((out / c.name / "summary.json").read_text())
        assert summary["frames"] == FRAMES and _arrays(out / c.name)["poses"].shape[0] == FRAMES
        lines = (out / c.name / "frames.jsonl").read_text().splitlines()
        assert len(lines) == FRAMES and all(json.loads(x) for x in lines)
    assert not list(out.glob(".partial-*"))


def test_a_batch_refuses_other_settings_in_its_folder(clips, walk_model_path, tmp_path):
    out = tmp_path / "out"
    run_batch(walk_model_path, clips[:1], out, OPTIONS, workers=1)
    with pytest.raises(ConfigError, match="resume it with those, or give another --out"):
        run_batch(walk_model_path, clips[:1], out, ["--particles", "31", *OPTIONS[2:]], workers=1)
    (out / BATCH_FILE).write_text("{not json")
    with pytest.raises(InputError, match="is not a batch record"):
        run_batch(walk_model_path, clips[:1], out, OPTIONS, workers=1)


@pytest.mark.parametrize("argv, message", [
    (["--engine", "local", "--address", "tcp://127.0.0.1:1"], "--address names a cluster"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--batch-size", "0"], "--batch-size must be an int >= 1"),
    (["--particles", "0"], "--particles must be at least 1"),
    (["--engine", "spark"], "invalid choice: 'spark'"),
])
def test_bad_batch_settings_are_one_line(argv, message, clips, walk_model_path, tmp_path, capsys):
    assert batch_main(["--model", str(walk_model_path), "--out", str(tmp_path / "o"), str(clips[0]), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_bad_batch_calls(clips, walk_model_path, tmp_path, capsys):
    assert batch_main(["--model", str(walk_model_path), "--out", str(tmp_path / "o")]) == 2
    assert "no input" in capsys.readouterr().err
    assert batch_main(["--model", str(tmp_path / "none.pt"), "--out", str(tmp_path / "o"), str(clips[0])]) == 2
    assert "model not found" in capsys.readouterr().err
    for opt in (["--out", "x"], ["--out=x"], ["--resume"], ["--model=other.pt"]):
        with pytest.raises(ConfigError, match="is the batch's to set, not a track option"):
            run_batch(walk_model_path, clips[:1], tmp_path / "o", opt)
    with pytest.raises(ConfigError, match="--device 'cuda:7' is not available here"):
        run_batch(walk_model_path, clips[:1], tmp_path / "o", ["--device", "cuda:7"])


def test_a_resumed_batch_keeps_its_inputs_names_and_refuses_what_it_does_not_know(clips, walk_model_path, tmp_path):
    out = tmp_path / "out"
    run_batch(walk_model_path, clips[:2], out, OPTIONS, workers=1)
    stamp = (out / clips[0].name / "summary.json").stat().st_mtime_ns
    # another input of the same name joins: the finished ones keep their folders and are not redone
    other = tmp_path / "elsewhere" / clips[0].name
    other.parent.mkdir()
    import shutil

    shutil.copytree(clips[2], other)
    res = run_batch(walk_model_path, [clips[0], other, clips[1]], out, OPTIONS, workers=1)
    assert (res.done, res.skipped, res.failed) == (1, 2, 0)
    rec = json.loads((out / BATCH_FILE).read_text())["inputs"]
    assert rec[clips[0].name]["input"] == str(clips[0].resolve()) and stamp == (
        out / clips[0].name / "summary.json").stat().st_mtime_ns
    assert rec[f"{clips[0].name}-2"]["input"] == str(other.resolve()) and (out / f"{clips[0].name}-2").is_dir()
    # a folder no record accounts for is never removed
    (out / clips[3].name).mkdir()
    with pytest.raises(ConfigError, match="is not part of this batch"):
        run_batch(walk_model_path, [clips[3]], out, OPTIONS, workers=1)
    # the same model file retrained (other bytes) is another model
    model = tmp_path / "model.pt"
    shutil.copy(walk_model_path, model)
    run_batch(model, clips[:1], tmp_path / "m", OPTIONS, workers=1)
    with open(model, "ab") as f:
        f.write(b"\0")
    with pytest.raises(ConfigError, match="resume it with those"):
        run_batch(model, clips[:1], tmp_path / "m", OPTIONS, workers=1)


def test_one_batch_at_a_time_in_a_folder(clips, walk_model_path, tmp_path):
    import fcntl

    from motionbase.batch import LOCK_FILE

    out = tmp_path / "out"
    out.mkdir()
    with open(out / LOCK_FILE, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(ConfigError, match="another batch is running in"):
            run_batch(walk_model_path, clips[:1], out, OPTIONS, workers=1)


def _die_once(marker: str) -> int:
    """Kill this worker process the first time (no marker yet), answer the second."""
    m = Path(marker)
    if not m.exists():
        m.write_text("x")
        os._exit(9)
    return os.getpid()


def test_the_local_pool_survives_a_worker_that_dies(tmp_path):
    from motionbase.batch.engine import LocalEngine

    with LocalEngine(2) as eng:
        eng.submit("a", _die_once, str(tmp_path / "a"))
        eng.submit("b", os.getpid)
        got = dict(eng.results())
    assert isinstance(got["a"], int) and isinstance(got["b"], int)


# ------------------------------------------------------------------------------------ clusters


def test_a_local_dask_cluster_gives_the_local_engines_poses(clips, walk_model_path, alone, tmp_path, monkeypatch):
    _needs("distributed")
    import motionbase.batch.engine as engine

    monkeypatch.setattr(engine, "DASK_CONNECT_TIMEOUT_S", 2)
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster:
        res = run_batch(walk_model_path, clips[:3], tmp_path / "out", OPTIONS, engine="dask",
                        address=cluster.scheduler_address, batch_size=2)
    assert (res.done, res.failed) == (3, 0)
    for c in clips[:3]:
        assert _same_poses(tmp_path / "out" / c.name, alone[c.name])
    # without an address: a local cluster of --workers started for the batch
    res = run_batch(walk_model_path, clips[:1], tmp_path / "own", OPTIONS, engine="dask", workers=2)
    assert (res.done, res.failed) == (1, 0) and _same_poses(tmp_path / "own" / clips[0].name, alone[clips[0].name])
    with pytest.raises(ConfigError, match="no Dask scheduler answers at tcp://127.0.0.1:9"):
        run_batch(walk_model_path, clips[:1], tmp_path / "out2", OPTIONS, engine="dask", address="tcp://127.0.0.1:9")


def test_a_local_ray_gives_the_local_engines_poses(clips, walk_model_path, alone, tmp_path):
    _needs("ray")
    # no address: the engine starts a Ray of its own on this machine (two CPUs) and shuts it down
    res = run_batch(walk_model_path, clips[:3], tmp_path / "out", OPTIONS, engine="ray", workers=2, batch_size=2)
    assert (res.done, res.failed) == (3, 0)
    for c in clips[:3]:
        assert _same_poses(tmp_path / "out" / c.name, alone[c.name])


def test_a_batch_with_a_bank_forwards_its_options_and_names_each_inputs_activity(clips, walk_run_bank, tmp_path, capsys):
    from motionbase.bank import save_bank

    bank = save_bank(walk_run_bank, tmp_path / "bank.pt")
    chain = ["--switch-rate", "1.5", "--still-camera"]
    for c in clips[:2]:
        assert track_main(["--model", str(bank), "--masks", str(c), "--out", str(tmp_path / "alone" / c.name),
                           "--no-progress", *OPTIONS, *chain]) == 0
    lst = tmp_path / "inputs.txt"
    lst.write_text("\n".join(str(c) for c in clips[:2]) + "\n")
    out = tmp_path / "out"
    assert batch_main(["--model", str(bank), "--out", str(out), "--list", str(lst), "--batch-size", "2",
                       "--workers", "1", "--no-progress", *OPTIONS, *chain]) == 0
    assert "batch: 2 tracked" in capsys.readouterr().out
    for c in clips[:2]:
        s, ref = (json.loads((d / c.name / "summary.json").read_text()) for d in (out, tmp_path / "alone"))
        assert s["activity_switch_rate"] == 1.5 and s["activity_speed_evidence"] is True  # the options reached it
        assert s["activity_still_camera"] is True  # the speed weighed as a still camera's
        assert s["activity"] == ref["activity"] and s["segments"] == ref["segments"]
        assert _same_poses(out / c.name, tmp_path / "alone" / c.name)
        assert (out / c.name / "activity.json").is_file()
