"""Many sequences: track a list of inputs, a batch of the filter per worker, on this machine or a cluster.

:func:`run_batch` (``python -m motionbase.batch``) splits the inputs into groups, sends each group
to a worker of an :mod:`~motionbase.batch.engine` (a local process pool, Dask or Ray), where
:func:`~motionbase.batch.worker.track_group` tracks it as ``track.py`` would (one batch of the
filter, each input exactly as alone), and writes each input's folder under ``OUT`` as
``track.py`` writes it, plus ``OUT/batch.json``: per input its status, frames, seconds and error.

It is resumable: an input whose folder is complete (recorded done in ``batch.json`` and holding
its ``summary.json``) is skipped; an input's folder that is not (a run was killed while tracking
it) is removed and the input tracked again; an input keeps the name its first run gave it. A folder
under ``OUT`` that no record accounts for is never removed: the batch refuses to start. A folder appears under ``OUT`` only complete: the driver writes it as
``OUT/.partial-LABEL`` and renames it, and rewrites ``batch.json`` the same way.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from motionbase.batch.engine import ENGINES, available_cores, check_engine, make_engine
from motionbase.batch.worker import InputOutcome, InputSpec, track_group
from motionbase.cli._common import error_message
from motionbase.run import VIDEO_SUFFIXES
from motionbase.errors import ConfigError, InputError

__all__ = ["run_batch", "BatchResult", "read_input_list", "input_kind", "available_cores", "BATCH_FILE",
           "DEFAULT_BATCH_SIZE", "ENGINES"]

#: The record of a batch, in its output folder.
BATCH_FILE = "batch.json"
#: Inputs a worker tracks in one batch of the filter (a group is also the unit that is redone after a kill).
DEFAULT_BATCH_SIZE = 4
#: Held (flock) by the batch running in OUT.
LOCK_FILE = ".batch.lock"
#: A folder being written under OUT, renamed to its label once complete.
PARTIAL_PREFIX = ".partial-"


_COMMENT = re.compile(r"(?:^|\s)#")


@dataclass(frozen=True)
class BatchResult:
    """What a batch did.

    Attributes:
        out: its output folder. record: its ``batch.json``.
        done: inputs tracked by this run; skipped: inputs already complete; failed: inputs that
            failed (their errors in the record).
        seconds: the run's wall clock.
    """

    out: Path
    record: Path
    done: int
    skipped: int
    failed: int
    seconds: float


def read_input_list(path: str | Path) -> list[Path]:
    """The inputs of a list file: one path a line (blank lines skipped; ``#`` at a line's start or
    after a blank starts a comment), a relative path taken from the list file's folder.

    Raises:
        InputError: the file is missing or unreadable, or lists nothing.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read the input list {path}: {e}") from None
    out = []
    for line in text.splitlines():
        line = _COMMENT.split(line, 1)[0].strip()
        if line:
            p = Path(line).expanduser()
            out.append(p if p.is_absolute() else path.parent / p)
    if not out:
        raise InputError(f"the input list {path} names no input")
    return out


def input_kind(path: Path) -> str:
    """``"masks"`` for a folder, ``"video"`` for a video file.

    Raises:
        InputError: it does not exist, or is a file of another kind.
    """
    if path.is_dir():
        return "masks"
    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        return "video"
    if path.exists():
        raise InputError(f"{path}: not a folder of masks nor a video ({', '.join(VIDEO_SUFFIXES)})")
    raise InputError(f"input not found: {path}")


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _read_record(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path} is not a batch record ({e}); move it away to start the batch afresh") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("inputs"), dict):
        raise InputError(f"{path} is not a batch record (no 'inputs'); move it away to start the batch afresh")
    return rec


def _complete(out: Path, label: str, entry: dict | None) -> bool:
    return bool(entry and entry.get("status") == "done" and (out / label / "summary.json").is_file())


def _install(out: Path, outcome: InputOutcome) -> None:
    """Write an input's files as ``OUT/.partial-LABEL``, then rename it ``OUT/LABEL``."""
    part = out / f"{PARTIAL_PREFIX}{outcome.label}"
    shutil.rmtree(part, ignore_errors=True)
    for rel, data in outcome.files.items():
        f = part / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(data)
    part.mkdir(exist_ok=True)
    final = out / outcome.label
    shutil.rmtree(final, ignore_errors=True)
    os.replace(part, final)


def _model_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _labels(paths: Sequence[Path], old: dict) -> list[str]:
    """Each input's label: the one recorded for its path in an earlier run of this batch, else a new
    one (:func:`~motionbase.run.input_labels` over the new inputs) that no recorded input has."""
    from motionbase.run import input_labels

    resolved = [str(p.resolve()) for p in paths]
    recorded = {e.get("input"): lab for lab, e in old.items() if isinstance(e, dict)}
    fresh = [p for p, r in zip(paths, resolved) if r not in recorded]
    taken = set(old)
    new = iter(input_labels(fresh)) if fresh else iter(())
    labels = []
    for r in resolved:
        if r in recorded:
            labels.append(recorded[r])
            continue
        base = next(new)
        lab, k = base, 1
        while lab in taken:  # an earlier run gave this name to another input
            k += 1
            lab = f"{base}-{k}"
        taken.add(lab)
        labels.append(lab)
    input_labels([Path(r) for r in resolved])  # refuses the same input twice
    return labels


def _check_options(model: Path, options: Sequence[str]):
    """``track.py``'s parse of the options (what it would refuse, refused)."""
    from motionbase.cli import track as cli
    from motionbase.run import check_device

    ns = cli.parser().parse_args(["--model", str(model), *options])
    given = {"--model": len(ns.model) > 1, **{f"--{d}": getattr(ns, d) not in (None, False)
                                              for d in ("masks", "video", "trial", "out", "resume")}}
    for flag, set_ in given.items():
        if set_:
            raise ConfigError(f"{flag} is the batch's to set, not a track option")
    if ns.particles < 1:
        raise ConfigError(f"--particles must be at least 1, got {ns.particles}")
    check_device(ns.device)
    return ns


def run_batch(model: str | Path, inputs: Sequence[str | Path], out: str | Path, options: Sequence[str] = (),
              engine: str = "local", address: str | None = None, workers: int | None = None,
              batch_size: int = DEFAULT_BATCH_SIZE, progress: bool = False) -> BatchResult:
    """Track every input with ``model`` into ``out`` (see the module docstring).

    Args:
        model: the model (or bank) file.
        inputs: mask folders and video files.
        out: the output folder: one folder per input (named by :func:`~motionbase.run.input_labels`;
            an input keeps the name an earlier run of the batch gave it) and ``batch.json``.
        options: ``track.py`` options for every input (``["--particles", "500", "--no-overlay"]``).
        engine: ``"local"``, ``"dask"`` or ``"ray"``; address: the cluster's (``None``: one
            started on this machine for the batch); workers: parallel workers of a pool or local
            cluster (default: the cores this process may use; 1 on a GPU).
        batch_size: inputs per group.
        progress: a progress bar over the inputs.

    Raises:
        ConfigError: bad settings, options ``track.py`` refuses, an ``out`` made with another model
            (or the same file retrained) or other options, another batch running in ``out``, or a
            folder there that no record of this batch accounts for. InputError: an unreadable
            ``batch.json``, a missing model.
    """
    import fcntl

    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError(f"--batch-size must be an int >= 1, got {batch_size!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be at least 1, got {workers!r}")
    if not inputs:
        raise ConfigError("no input: give mask folders or videos, or --list FILE")
    check_engine(engine, address)
    model = Path(model)
    if not model.is_file():
        raise InputError(f"model not found: {model}")
    options = [str(o) for o in options]
    ns = _check_options(model, options)
    if workers is None and ns.device != "cpu":
        workers = 1  # one process on the device, not one a core
    from motionbase.cli.track import tracking_argv

    options = tracking_argv(ns)  # one spelling of the same options, as recorded
    paths = [Path(p) for p in inputs]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK_FILE, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ConfigError(f"another batch is running in {out} (it holds {out / LOCK_FILE})") from None
        return _run_locked(model, paths, out, options, engine, address, workers, batch_size, progress, t0, tqdm)


def _run_locked(model: Path, paths: list[Path], out: Path, options: list[str], engine: str, address, workers,
                batch_size: int, progress: bool, t0: float, tqdm) -> BatchResult:
    record_path = out / BATCH_FILE
    record = _read_record(record_path)
    settings = {"model": str(model.resolve()), "model_sha256": _model_digest(model), "options": options}
    if record is not None and {k: record.get(k) for k in settings} != settings:
        raise ConfigError(f"{out} holds a batch of model {record.get('model')} (sha256 "
                          f"{str(record.get('model_sha256'))[:12]}) with options {record.get('options')}; resume it "
                          "with those, or give another --out")
    old = record["inputs"] if record is not None else {}
    labels = _labels(paths, old)
    for label in labels:
        if label not in old and (out / label).exists():
            raise ConfigError(f"{out / label} is not part of this batch (not in {record_path}): move it away, or "
                              "give another --out")
    entries: dict = dict(old)  # inputs of earlier runs that this one does not list are kept
    todo: list[InputSpec] = []
    skipped = failed = 0
    for p in out.glob(f"{PARTIAL_PREFIX}*"):  # what a killed run was writing
        shutil.rmtree(p, ignore_errors=True)
    for label, p in zip(labels, paths):
        entry = old.get(label)
        if _complete(out, label, entry):
            skipped += 1
            continue
        shutil.rmtree(out / label, ignore_errors=True)  # half-written by a killed run, or failed
        entries[label] = {"input": str(p.resolve()), "status": "pending", "frames": 0, "seconds": None, "error": None}
        try:
            todo.append(InputSpec(label, input_kind(p), str(p.resolve())))
        except InputError as e:
            entries[label].update(status="error", error=str(e))
            failed += 1
    record = {**settings, "engine": engine, "inputs": entries}
    _write_json(record_path, record)
    done = 0
    if todo:
        groups = [todo[i : i + batch_size] for i in range(0, len(todo), batch_size)]
        with make_engine(engine, address, workers) as eng:
            local = engine == "local" or not address
            threads = max(1, available_cores() // min(eng.workers, len(groups))) if local else None
            for k, group in enumerate(groups):
                eng.submit(k, track_group, str(model.resolve()), group, options, threads)
            with tqdm(total=len(todo), desc="batch", unit="input", disable=not progress) as bar:
                for k, result in eng.results():
                    group = groups[k]
                    if isinstance(result, BaseException):  # the worker itself died
                        result = [InputOutcome(s.label, False, error=f"worker failed: {error_message(result)}")
                                  for s in group]
                    for oc in result:
                        if oc.ok:
                            _install(out, oc)
                            entries[oc.label].update(status="done", frames=oc.frames, seconds=oc.seconds, error=None)
                            done += 1
                        else:
                            entries[oc.label].update(status="error", error=oc.error)
                            failed += 1
                    _write_json(record_path, record)
                    bar.update(len(group))
    return BatchResult(out=out, record=record_path, done=done, skipped=skipped, failed=failed,
                       seconds=time.perf_counter() - t0)
