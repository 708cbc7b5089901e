"""``python -m motionbase.batch`` over Weizmann mask sequences: killed halfway and restarted, then the
same list on a local Dask (or Ray) cluster of two workers, poses compared.

    python benchmarks/dataset.py [--model runs/walking/model.pt] [--sequences 40] [--workers 2]
                                 [--cluster dask|ray] [--work /tmp/motionbase-dataset] [-- TRACK OPTIONS]

1. The first ``--sequences`` Weizmann sequences (sorted by name) are written as mask folders under
   ``--work`` and listed in a file.
2. ``--engine local`` runs over the list as a command; once half of the inputs are recorded done,
   the command and its workers are killed (SIGKILL to the process group). It is started again and
   finishes; the inputs done before the kill must be untouched (their ``summary.json`` not rewritten)
   and every output whole.
3. The same list on a local cluster of ``--workers`` single-threaded workers (``--cluster``), started
   here and given to the batch by address; every input's ``poses.npz`` must equal the local run's.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"


def _record(out: Path) -> dict:
    return json.loads((out / "batch.json").read_text())["inputs"] if (out / "batch.json").is_file() else {}


def _poses(folder: Path) -> dict:
    with np.load(folder / "poses.npz") as z:
        return {k: z[k] for k in z.files}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/walking/model.pt")
    ap.add_argument("--real", type=Path, default=REAL)
    ap.add_argument("--sequences", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--cluster", default="dask", choices=("dask", "ray"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/motionbase-dataset"))
    ap.add_argument("--cluster-only", action="store_true", help="compare with the local run already in --work")
    args, track_options = ap.parse_known_args()
    track_options = [o for o in track_options if o != "--"]
    from motionbase.vision.masks import list_weizmann_sequences, load_weizmann_masks, save_mask_folder

    mat = args.real / "weizmann" / "original_masks.mat"
    names = list_weizmann_sequences(mat)[: args.sequences]
    masks_root = args.work / "masks"
    for n in names:
        if not (masks_root / n).is_dir():
            save_mask_folder(load_weizmann_masks(mat, n), masks_root / n)
    lst = args.work / "inputs.txt"
    lst.write_text("".join(f"masks/{n}\n" for n in names))
    frames = sum(len(list((masks_root / n).glob("*.png"))) for n in names)
    print(f"machine: {machine()}")
    print(f"{len(names)} Weizmann sequences, {frames} frames; track options {track_options or '(defaults)'}; "
          f"{args.workers} workers, {args.batch_size} inputs a group\n")

    local = args.work / "local"
    if args.cluster_only:
        _cluster(args, names, track_options, _record(local), local)
        return
    cmd = [sys.executable, "-m", "motionbase.batch", "--model", str(Path(args.model).resolve()), "--out", str(local),
           "--list", str(lst), "--workers", str(args.workers), "--batch-size", str(args.batch_size), "--no-progress",
           *track_options]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run(["rm", "-rf", str(local)], check=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while proc.poll() is None:
        done = [k for k, v in _record(local).items() if v["status"] == "done"]
        if len(done) >= len(names) // 2:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = time.perf_counter() - t0
    done = [k for k, v in _record(local).items() if v["status"] == "done"]
    leftovers = sorted(p.name for p in local.iterdir() if p.is_dir() and p.name not in done)
    stamps = {n: (local / n / "summary.json").stat().st_mtime_ns for n in done}
    t0 = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    rest = time.perf_counter() - t0
    rec = _record(local)
    redone = [n for n in done if (local / n / "summary.json").stat().st_mtime_ns != stamps[n]]
    whole = all(json.loads((local / n / "summary.json").read_text())["frames"] == _poses(local / n)["poses"].shape[0]
                for n in rec if rec[n]["status"] == "done")
    print(f"local: killed after {killed_at:.1f} s with {len(done)} of {len(names)} done and {len(leftovers)} folder(s) "
          f"half-written or partial ({', '.join(leftovers) or 'none'}); restarted: exit {res.returncode} after "
          f"{rest:.1f} s, {sum(v['status'] == 'done' for v in rec.values())} of {len(names)} done, "
          f"{len(redone)} redone, every output whole: {whole}")
    print(f"  its last line: {res.stdout.strip().splitlines()[-1] if res.stdout.strip() else res.stderr.strip()}")
    _cluster(args, names, track_options, rec, local)


def _cluster(args, names: list, track_options: list, rec: dict, local: Path) -> None:
    from motionbase.batch import run_batch

    other = args.work / args.cluster
    subprocess.run(["rm", "-rf", str(other)], check=True)
    t0 = time.perf_counter()
    if args.cluster == "dask":
        from distributed import LocalCluster

        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          host="127.0.0.1") as cluster:
            r = run_batch(args.model, [args.work / "masks" / n for n in names], other, track_options, engine="dask",
                          address=cluster.scheduler_address, batch_size=args.batch_size)
    else:
        r = run_batch(args.model, [args.work / "masks" / n for n in names], other, track_options, engine="ray",
                      workers=args.workers, batch_size=args.batch_size)
    took = time.perf_counter() - t0
    same = [n for n in names if rec[n]["status"] == "done" and (other / n).is_dir()
            and all(np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
                    for a, b in zip(_poses(local / n).values(), _poses(other / n).values()))]
    print(f"{args.cluster}: {r.done} done, {r.failed} failed in {took:.1f} s (cluster start included); poses.npz equal "
          f"to the local run's for {len(same)} of {len(names)}")


if __name__ == "__main__":
    main()
