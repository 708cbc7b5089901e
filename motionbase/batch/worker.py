"""What a worker does with a group of inputs: track them in one batch and hand back their output files.

A worker (a process of the local pool, a Dask or a Ray worker) reads its inputs at the paths it
is given (a filesystem every worker sees, or the same paths on every machine), tracks them with
``track.py``'s own pipeline into a folder of its own, and returns each input's files as bytes, so
the driver alone writes the output folder: nothing a worker does can leave a half-written folder
there, and no shared filesystem is needed for the outputs.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from motionbase.cli._common import error_message

__all__ = ["InputSpec", "InputOutcome", "track_group", "set_threads"]

#: The model loaded last in this process, (path, modification time, device, dtype) → model: a
#: worker tracks group after group with the same model, and loads it once (one entry, under a lock:
#: a Dask worker may run several groups in threads of one process).
_MODEL_CACHE: dict = {}
_MODEL_LOCK = threading.Lock()
#: Prefix of a worker's scratch folders (its process id follows).
WORK_PREFIX = "motionbase-batch-"


@dataclass(frozen=True)
class InputSpec:
    """One input of a batch.

    Attributes:
        label: its output folder's name (unique in the batch).
        kind: ``"masks"`` (a folder of silhouettes) or ``"video"``.
        path: where the worker reads it.
    """

    label: str
    kind: str
    path: str


@dataclass(frozen=True)
class InputOutcome:
    """What became of one input.

    Attributes:
        label: the input's label.
        ok: tracked and every output written.
        frames: frames tracked (0 on failure).
        seconds: the worker's wall clock for it (its share of its group's).
        error: one line saying what went wrong (``None`` when ok).
        files: its output files, relative path → contents.
    """

    label: str
    ok: bool
    frames: int = 0
    seconds: float = 0.0
    error: str | None = None
    files: dict = field(default_factory=dict, repr=False)


def set_threads(threads: int | None) -> None:
    """Threads of torch and numba in this process (``None``: ``OMP_NUM_THREADS``'s, if set; else leave them).

    A cluster's worker processes are often told how many threads they may use through
    ``OMP_NUM_THREADS`` (Dask's nanny sets it to 1, Ray to the task's CPUs), which torch follows and
    numba's compiled kernels do not: workers whose kernels keep more threads than their share of
    the cores oversubscribe them and track far slower per input than the local pool (docs/benchmarks/speed.md,
    "``motionbase.batch`` over 40 Weizmann sequences"). The count is read from the environment
    rather than from ``torch.get_num_threads()``: calling that in the worker slowed down workers
    running side by side.
    """
    if threads is None:
        env = os.environ.get("OMP_NUM_THREADS", "").strip()
        threads = int(env) if env.isdigit() and int(env) > 0 else None
    if threads is None:
        return
    import torch  # before numba, as everywhere else in motionbase

    import numba

    torch.set_num_threads(int(threads))
    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


def _model(path: str, device: str, dtype: str):
    from motionbase.run import load_model_or_bank

    key = (str(Path(path).resolve()), os.stat(path).st_mtime_ns, device, dtype)
    with _MODEL_LOCK:
        model = _MODEL_CACHE.get(key)
        if model is None:
            model = load_model_or_bank(Path(path), device, dtype)
            _MODEL_CACHE.clear()
            _MODEL_CACHE[key] = model
        return model


def remove_work_folders(pid: int) -> None:
    """Remove the scratch folders of process ``pid`` (a worker ending without its ``finally``)."""
    for d in Path(tempfile.gettempdir()).glob(f"{WORK_PREFIX}{pid}-*"):
        shutil.rmtree(d, ignore_errors=True)


def _collect(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def track_group(model: str, inputs: Sequence[InputSpec], options: Sequence[str], threads: int | None = None
                ) -> list[InputOutcome]:
    """Track a group of inputs as ``track.py --model MODEL OPTIONS`` would, in one batch of the filter.

    An input that cannot be read fails alone; if the batch itself fails, each readable input is
    tracked again on its own, so one bad input never takes the others with it.

    Args:
        model: the model (or bank) file.
        inputs: the group.
        options: ``track.py`` options (``--particles 200``, ``--no-overlay``, …).
        threads: torch and numba threads of this worker (``None``: as they are).
    """
    from motionbase.cli import track as cli
    from motionbase.run import read_input, track_inputs

    set_threads(threads)
    args = cli.parser().parse_args(["--model", model, *options])
    run_options = cli.options_from_args(args)  # its clock starts now
    work = Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-"))
    outcomes: dict[str, InputOutcome] = {}
    try:
        loaded = _model(model, args.device, args.dtype)
        bank = None
        from motionbase.bank import MotionBank

        if isinstance(loaded, MotionBank):  # a bank of one tracks as its model, and names its activity
            bank, loaded = loaded, loaded.models[0]
        read = []
        for spec in inputs:
            try:
                inp = read_input(run_options, spec.kind, Path(spec.path), loaded, work / spec.label)
                inp.out.mkdir(parents=True)
                read.append((spec, inp))
            except Exception as e:  # noqa: BLE001 - reported for this input, the others go on
                outcomes[spec.label] = InputOutcome(spec.label, False, error=error_message(e))
        clock = time.perf_counter()
        try:
            if read:
                track_inputs(run_options, loaded, [inp for _, inp in read], {"start_s": 0.0, "model_s": 0.0}, bank=bank)
        except Exception as e:  # noqa: BLE001 - one of them broke the batch: each on its own
            print(f"motionbase.batch: a group of {len(read)} failed together ({error_message(e)}); tracking each alone",
                  file=sys.stderr)
            clock = None
            for spec, inp in read:
                shutil.rmtree(inp.out, ignore_errors=True)
                inp.out.mkdir(parents=True)
                t0 = time.perf_counter()
                try:
                    track_inputs(run_options, loaded, [inp], {"start_s": 0.0, "model_s": 0.0}, bank=bank)
                    outcomes[spec.label] = _done(spec, inp, time.perf_counter() - t0)
                except Exception as e:  # noqa: BLE001
                    outcomes[spec.label] = InputOutcome(spec.label, False, error=error_message(e))
        if clock is not None and read:
            total = time.perf_counter() - clock
            n = sum(len(inp.masks) for _, inp in read) or 1
            for spec, inp in read:
                outcomes[spec.label] = _done(spec, inp, total * len(inp.masks) / n)
    except Exception as e:  # noqa: BLE001 - the model or the options: every input of the group fails
        for spec in inputs:
            outcomes.setdefault(spec.label, InputOutcome(spec.label, False, error=error_message(e)))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return [outcomes[spec.label] for spec in inputs]


def _done(spec: InputSpec, inp, seconds: float) -> InputOutcome:
    import json

    summary = json.loads((inp.out / "summary.json").read_text())
    return InputOutcome(spec.label, True, frames=int(summary["frames"]), seconds=round(seconds, 3),
                        files=_collect(inp.out))
