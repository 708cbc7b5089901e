"""Streaming tracking results to disk, so an interrupted run keeps every finished frame.

:class:`TrackStream` appends one JSON line per tracked frame to ``frames.jsonl`` and the frame to
``motion.amc`` (readable at any time: every frame is complete before the next starts; both flushed
on every frame, fsynced with a frame once :data:`SYNC_SECONDS` have passed since their last fsync,
and at the end) and rewrites ``poses.npz`` atomically every ``npz_every`` frames (less often on a
long run, so that the rewrites stay O(T) in all: see :data:`NPZ_GROWTH`). A later run with
``resume=True`` reads the finished frames back and continues after them, with the same model:
``stream.json`` keeps the fingerprint of the model that tracked the frames
(:func:`~motionbase.model.model_fingerprint`), and a resume with another is refused
(:func:`check_resume`).
"""
from __future__ import annotations

import bisect
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from motionbase._fs import fsync_dir
from motionbase.errors import ConfigError, InputError, ShapeError
from motionbase.mocap.amc import format_amc
from motionbase.track.trajectory import camera_height, camera_to_world, fill_path

__all__ = ["TrackStream", "check_resume", "STREAM_FILE", "STREAM_MODEL_FILE", "NPZ_EVERY", "SYNC_SECONDS"]

#: Per-frame records of a tracking run.
STREAM_FILE = "frames.jsonl"
#: Which model a tracking run's frames came from (its fingerprint and name).
STREAM_MODEL_FILE = "stream.json"
#: The arrays of ``poses.npz`` the stream writes itself.
_OWN_ARRAYS = frozenset({"joints", "joint_names", "poses", "channel_names", "base", "heading", "root", "root_measured",
                         "root_world", "travel", "cost", "valid", "lost", "reinit", "clipped", "spread",
                         "image_scale", "image_shift", "image_sight", "body_width", "body_segments",
                         "alt_joints", "alt_base", "alt_heading", "reading_prob", "reading_evidence", "ambiguous"})
#: Frames between two rewrites of ``poses.npz`` while tracking (on a short run).
NPZ_EVERY = 25
#: The frames' files are flushed on every frame (a process that dies loses none) and fsynced once
#: this many seconds have passed since their last fsync, and when the stream finishes: a machine
#: that loses power loses at most this much of the run, and a disk whose fsync is slow (a network
#: folder: milliseconds each) does not slow every frame.
SYNC_SECONDS = 1.0
#: On a long run ``poses.npz`` is rewritten once the frames have grown by ``1 / NPZ_GROWTH`` since
#: the last rewrite (when that is more than ``npz_every``): each rewrite holds every frame, so a
#: fixed interval would write O(T²) bytes over a run, this schedule O(T).
NPZ_GROWTH = 8


def _model_name(model) -> str | None:
    cfg = getattr(model, "config", None)
    name = cfg.get("name") if isinstance(cfg, dict) else None
    return str(name) if name else None


def _holds_frames(path: Path) -> bool:
    """Whether a ``frames.jsonl`` has at least one line with something on it."""
    with open(path, encoding="utf-8") as f:
        return any(line.strip() for line in f)


def check_resume(out: str | Path, model, fingerprint: str | None = None) -> None:
    """Refuse to resume the frames in ``out`` with ``model`` if another model tracked them.

    Compares ``model``'s fingerprint (:func:`~motionbase.model.model_fingerprint`) with the one in
    ``out/stream.json``. Nothing to check (returns) when ``out`` holds no tracked frame, or no
    ``stream.json`` (a folder from before the fingerprint was kept: resumed unchecked). Reads only:
    ``track.py`` checks every input before it tracks any.

    Raises:
        ConfigError: the frames were tracked with another model.
        InputError: a ``stream.json`` that is not one this program wrote.
    """
    out = Path(out)
    frames, stamp = out / STREAM_FILE, out / STREAM_MODEL_FILE
    if not frames.is_file() or not _holds_frames(frames):
        return
    if not stamp.exists():
        return
    if fingerprint is None:
        from motionbase.model import model_fingerprint

        fingerprint = model_fingerprint(model)
    try:
        rec = json.loads(stamp.read_text(encoding="utf-8"))
        if not isinstance(rec, dict):
            raise ValueError(f"a {type(rec).__name__}, not a mapping")
        theirs, name = rec["model_fingerprint"], rec.get("model_name")
        if not (isinstance(theirs, str) and len(theirs) == 64 and all(c in "0123456789abcdef" for c in theirs)):
            raise ValueError(f"model_fingerprint {theirs!r} is not a SHA-256 hex digest")
        if name is not None and not isinstance(name, str):
            raise ValueError(f"model_name {name!r} is not a string")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{stamp}: not a stream record this program wrote ({type(e).__name__}: {e}); "
                         "track again without --resume") from None
    if theirs != fingerprint:
        which = f"the model {name!r}" if name else "another model"
        mine = _model_name(model)
        raise ConfigError(f"{out}: its frames were tracked with {which} (fingerprint {theirs[:12]}), not with "
                          f"{repr(mine) if mine else 'this one'} ({fingerprint[:12]}): resume with that model, "
                          "or give another --out")


def _write_stamp(out: Path, fingerprint: str, name: str | None) -> None:
    """``stream.json`` atomically and durably (the file and its folder fsynced)."""
    path = out / STREAM_MODEL_FILE
    if path.exists() and not path.is_file():
        raise InputError(f"{path}: not a file; give another --out")
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps({"model_fingerprint": fingerprint, "model_name": name}))
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    fsync_dir(out)  # the rename itself on disk


class TrackStream:
    """Per-frame writer of a tracking run in ``out``.

    Args:
        out: the output folder.
        model: the :class:`~motionbase.model.MotionModel` tracking (for AMC poses and joints).
        resume: keep the frames already in ``out`` (else start a new stream); they must have been
            tracked by ``model`` (:func:`check_resume`: the fingerprint in ``stream.json``; a folder
            from before it was kept resumes unchecked, and is stamped with ``model`` now).
        npz_every: rewrite ``poses.npz`` every this many frames, or once the frames have grown by
            an eighth (:data:`NPZ_GROWTH`) since the last rewrite when that is more (a long run's
            rewrites stay O(T) in all); 0: only at :meth:`finish`.

    Raises:
        ConfigError: resuming frames that another model tracked.
        InputError: resuming a broken ``stream.json`` or ``frames.jsonl``.
    """

    def __init__(self, out: str | Path, model, resume: bool = False, npz_every: int = NPZ_EVERY):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.model = model
        self.npz_every = int(npz_every)
        self.path = self.out / STREAM_FILE
        self.amc = self.out / "motion.amc"
        self.records: list[dict] = []
        self._poses: list[torch.Tensor] = []
        self._ground: list[float] = []
        self._last_root: list[float] | None = None
        self._frame_extra: dict[str, np.ndarray] = {}
        self._fixed_extra: dict[str, np.ndarray] = {}
        self._synced: dict[str, float] = {}  # each file's last fsync (time.monotonic)
        from motionbase.model import model_fingerprint

        fingerprint = model_fingerprint(model)
        if resume and self.path.is_file():
            check_resume(self.out, model, fingerprint)
            self.records = self._read()
        if self.records:
            for rec in self.records:
                self._note_root(rec)
                # each pose on the root Euler branch of the one before, as when it was first written
                self._poses.append(self._pose(rec, self._poses[-1] if self._poses else None))
            self._rewrite_records()
            self._rewrite_amc()
        else:
            self.path.write_text("")
            self.amc.write_text(format_amc(torch.zeros(0, model.layout.n_channels, dtype=torch.float64), model.skeleton.asf))
        # stamped once the folder holds this model's frames only (none yet, or the resumed ones), and
        # before the next frame is written: no crash leaves one model's frames under another's stamp
        _write_stamp(self.out, fingerprint, _model_name(model))
        self._next_npz = self._npz_due(len(self.records))

    # ------------------------------------------------------------------------------------- read

    def _read(self) -> list[dict]:
        records = []
        p = self.model.n_components
        S = int(self.model.geometry.start.shape[0])  # the body's segments: a placement record's widths
        with open(self.path, encoding="utf-8") as f:
            for n, line in enumerate(f, 1):
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    # an interrupted write leaves at most one partial last line: drop it
                    break
                if rec.get("frame") != len(records):
                    raise InputError(f"{self.path}:{n}: frame {len(records)} expected, got {rec.get('frame')!r}")
                if not isinstance(rec.get("base"), list) or len(rec["base"]) != p:
                    got = len(rec["base"]) if isinstance(rec.get("base"), list) else rec.get("base")
                    raise InputError(f"{self.path}:{n}: base coordinates of {got!r} dimensions, but this model's base "
                                     f"space has {p}: the run was tracked with another model (resume with it, or "
                                     "give another --out)")
                image = rec.get("image")
                if image is not None and not (isinstance(image, list) and len(image) in (5, 4 + S)
                                              and all(isinstance(v, (int, float)) for v in image)):
                    raise InputError(f"{self.path}:{n}: a placement ('image') of scale, shift x and y, line of sight "
                                     f"and 1 or {S} body widths was expected, got {image!r}")
                records.append(rec)
        return records

    def _rewrite_records(self) -> None:
        """``frames.jsonl`` with the finished records only (a torn last line dropped), atomically,
        so that the frames appended next start on a line of their own."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in self.records), encoding="utf-8")
        tmp.replace(self.path)

    @property
    def n_frames(self) -> int:
        """Frames finished so far."""
        return len(self.records)

    # ------------------------------------------------------------------------------------ write

    def _pose(self, rec: dict, previous: torch.Tensor | None) -> torch.Tensor:
        m = self.model
        x = torch.tensor(rec["base"], dtype=m.dtype, device=m.device).unsqueeze(0)
        h = torch.tensor([rec["heading"]], dtype=m.dtype, device=m.device)
        with torch.no_grad():
            return m.base_to_amc(x, h, reference=previous)[0].detach().cpu().to(torch.float64)

    def write(self, frame: dict) -> None:
        """Append one finished frame.

        Keys: base, heading, cost, valid, lost, reinit; optional clipped, root (camera frame,
        metres, or None), down (metres below the root to the ground, or None) and travel (the
        direction of travel used, radians, or None), as :meth:`~motionbase.track.tracker.TrackedFrame.record`
        gives them.
        """
        rec = self._record(frame, len(self.records))
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")
            self._flush(f)
        pose = self._pose(rec, self._poses[-1] if self._poses else None)
        self.records.append(rec)
        self._poses.append(pose)
        self._note_root(rec)
        self._append_amc(len(self.records), self._with_translation(pose, self._running_translation()))
        if self.npz_every > 0 and len(self.records) >= self._next_npz:
            self.write_npz()
            self._next_npz = self._npz_due(len(self.records))

    def replace_frames(self, first: int, frames: list[dict]) -> None:
        """Replace frames ``first, first + 1, …`` by another track's (every field, as :meth:`write`
        takes them), for the frames written so far: ``frames.jsonl`` and ``motion.amc`` are
        rewritten atomically, one after the other, and ``poses.npz`` with them unless the stream
        writes it only at :meth:`finish` (``npz_every`` 0).

        Raises:
            ShapeError: another number of frames than those written from ``first``.
        """
        n = len(self.records) - first
        if first < 0 or n < 0 or len(frames) != n:
            raise ShapeError(f"replace_frames from frame {first} of {len(self.records)} needs {max(n, 0)} frames, "
                             f"got {len(frames)}")
        self.records, self._poses = self.records[:first], self._poses[:first]
        self._ground, self._last_root = [], None
        for rec in self.records:
            self._note_root(rec)
        for frame in frames:
            rec = self._record(frame, len(self.records))
            self._poses.append(self._pose(rec, self._poses[-1] if self._poses else None))
            self.records.append(rec)
            self._note_root(rec)
        self._rewrite_records()
        self._rewrite_amc()
        if self.npz_every > 0:
            self.write_npz()

    def _record(self, frame: dict, number: int) -> dict:
        """The JSON record of one frame (:meth:`write`'s keys) as frame ``number``."""
        root = frame.get("root")
        rec = {
            "frame": number,
            "base": [float(v) for v in torch.as_tensor(frame["base"]).flatten().tolist()],
            "heading": float(frame["heading"]),
            "cost": None if frame["cost"] is None or not math.isfinite(frame["cost"]) else float(frame["cost"]),
            "valid": bool(frame["valid"]),
            "lost": bool(frame["lost"]),
            "reinit": bool(frame["reinit"]),
            "clipped": bool(frame.get("clipped", False)),
            "root": [float(v) for v in root] if root is not None else None,
            "down": _finite_or_none(frame.get("down")),
            "travel": _finite_or_none(frame.get("travel")),
        }
        if frame.get("alt_base") is not None:  # the other reading of the silhouette
            rec["alt_base"] = [float(v) for v in torch.as_tensor(frame["alt_base"]).flatten().tolist()]
            rec["alt_heading"] = float(frame["alt_heading"])
        for key in ("reading_prob", "reading_evidence"):
            v = frame.get(key)
            if v is not None:
                rec[key] = _finite_or_none(v)
        return rec

    def _npz_due(self, n: int) -> int:
        """The frame count at which ``poses.npz`` is next rewritten, after a rewrite at ``n`` frames."""
        # n + max(npz_every, n / NPZ_GROWTH): every npz_every frames, geometric on a long run
        return n + max(self.npz_every, n // NPZ_GROWTH)

    def _append_amc(self, number: int, pose: torch.Tensor) -> None:
        body = format_amc(pose.unsqueeze(0), self.model.skeleton.asf).split("\n")
        start = next(i for i, ln in enumerate(body) if ln.strip() == "1")
        lines = [str(number)] + [ln for ln in body[start + 1 :] if ln]
        with open(self.amc, "a", encoding="latin-1") as f:
            f.write("\n".join(lines) + "\n")
            self._flush(f)

    def _flush(self, f, sync: bool = False) -> None:
        """Flush an open file of the stream, and fsync it where :data:`SYNC_SECONDS` have passed
        since its last fsync (or ``sync``)."""
        f.flush()
        now = time.monotonic()
        if sync or now - self._synced.get(f.name, -math.inf) >= SYNC_SECONDS:
            os.fsync(f.fileno())
            self._synced[f.name] = now

    def _rewrite_amc(self) -> None:
        poses = self.arrays()["poses"]
        tmp = self.amc.with_name(self.amc.name + ".tmp")
        tmp.write_text(format_amc(torch.as_tensor(poses), self.model.skeleton.asf), encoding="latin-1")
        tmp.replace(self.amc)

    # ---------------------------------------------------------------------------------- the path

    def _measured(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n = len(self.records)
        nan3 = [math.nan] * 3
        raw = torch.tensor([r.get("root") or nan3 for r in self.records], dtype=torch.float64).reshape(n, 3)
        down = torch.tensor([math.nan if r.get("down") is None else r["down"] for r in self.records], dtype=torch.float64)
        return raw, torch.isfinite(raw).all(-1), down

    def _note_root(self, rec: dict) -> None:
        """Keep the running camera height (a sorted list of ``Y_root + down``) and the last measured root."""
        root, down = rec.get("root"), rec.get("down")
        if root is None:
            return
        self._last_root = root
        if down is not None:
            bisect.insort(self._ground, root[1] + down)

    def _running_translation(self) -> torch.Tensor | None:
        """The world root of the last frame as known now (None before any measurement)."""
        if self._last_root is None or not self._ground:
            return None
        # the median of the frames so far, as camera_height takes it over the whole run
        n = len(self._ground)
        h = self._ground[(n - 1) // 2]
        return camera_to_world(torch.tensor(self._last_root, dtype=torch.float64), h)

    def root_path(self) -> dict[str, torch.Tensor | float | None]:
        """The root's path of the finished frames: camera frame (filled), measured flags, world frame
        (Y up, ground at 0) and the camera height."""
        raw, measured, down = self._measured()
        h = camera_height(raw, down, measured)
        root = fill_path(raw, measured)
        world = camera_to_world(root, h) if h is not None else torch.full_like(root, math.nan)
        return {"root": root, "measured": measured, "world": world, "camera_height": h}

    def _with_translation(self, poses: torch.Tensor, world: torch.Tensor | None) -> torch.Tensor:
        if world is None or not bool(torch.isfinite(world).all()):
            return poses
        out = poses.clone()
        out[..., list(self.model.layout.translation)] = (world / self.model.skeleton.metres_per_unit).to(out)
        return out

    # -------------------------------------------------------------------------------- summaries

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything finished so far as arrays (poses, joints in the camera frame, base, heading, the
        root's path, …)."""
        from motionbase.track.tracker import root_relative_joints, unwrap_heading

        m = self.model
        n = len(self.records)
        poses = torch.stack(self._poses) if n else torch.zeros(0, m.layout.n_channels, dtype=torch.float64)
        path = self.root_path()
        poses = self._with_translation(poses, path["world"])
        _, cam = root_relative_joints(m, poses)
        heading = unwrap_heading(torch.tensor([r["heading"] for r in self.records], dtype=torch.float64)).numpy()
        return {
            "joints": cam.cpu().numpy(),
            "joint_names": np.array(m.skeleton.joint_names),
            "poses": poses.numpy(),
            "channel_names": np.array(m.skeleton.channel_names),
            "base": np.array([r["base"] for r in self.records], dtype=float).reshape(n, m.n_components),
            "heading": heading,
            "root": path["root"].numpy(),
            "root_measured": path["measured"].numpy(),
            "root_world": path["world"].numpy(),
            "travel": np.array([np.nan if r.get("travel") is None else r["travel"] for r in self.records], dtype=float),
            "cost": np.array([np.nan if r["cost"] is None else r["cost"] for r in self.records], dtype=float),
            "valid": np.array([r["valid"] for r in self.records], dtype=bool),
            "lost": np.array([r["lost"] for r in self.records], dtype=bool),
            "reinit": np.array([r["reinit"] for r in self.records], dtype=bool),
            "clipped": np.array([r.get("clipped", False) for r in self.records], dtype=bool),
            # the smoother's joint spread over its draws (mm); NaN where no smoother ran
            "spread": np.array([np.nan if r.get("spread") is None else r["spread"] for r in self.records], dtype=float),
            **self._image_arrays(),
            **self._reading_arrays(heading),
            **{k: v[:n] for k, v in self._frame_extra.items()},
            **self._fixed_extra,
        }

    def _reading_arrays(self, heading: np.ndarray) -> dict[str, np.ndarray]:
        """The other reading of each frame's silhouette (:meth:`~motionbase.track.tracker.Tracker.readings_of`):
        ``alt_joints`` (T, J, 3) root-relative in the camera frame, ``alt_base`` (T, p),
        ``alt_heading`` (T,) (on the branch of 2π nearest the estimate's), NaN where none was
        weighed; ``reading_prob`` (T,), the estimate's probability against it; ``reading_evidence``
        (T,), the log-odds the silhouette and the cloud alone gave; ``ambiguous`` (T,), the frames
        whose silhouette did not tell the two apart. Nothing when no frame weighed readings."""
        from motionbase.track.tracker import AMBIGUOUS_LOG_ODDS, root_relative_joints

        if not any("reading_prob" in r or "alt_base" in r for r in self.records):
            return {}
        m = self.model
        n, p, J = len(self.records), m.n_components, m.skeleton.n_joints
        alt = np.full((n, p), np.nan)
        alt_h = np.full(n, np.nan)
        joints = np.full((n, J, 3), np.nan)
        have = [k for k, r in enumerate(self.records) if r.get("alt_base") is not None]
        if have:
            alt[have] = np.array([self.records[k]["alt_base"] for k in have], dtype=float)
            h = np.array([self.records[k]["alt_heading"] for k in have], dtype=float)
            alt_h[have] = heading[have] + np.remainder(h - heading[have] + np.pi, 2 * np.pi) - np.pi
            # one row at a time, as the estimates' poses (the base space's product takes another BLAS
            # path for several rows, whose bits depend on the threads)
            poses = torch.stack([self._pose({"base": list(alt[k]), "heading": float(alt_h[k])}, None) for k in have])
            _, cam = root_relative_joints(m, poses)
            joints[have] = cam.cpu().numpy()
        num = lambda key: np.array([np.nan if r.get(key) is None else r[key] for r in self.records], dtype=float)  # noqa: E731
        evidence = num("reading_evidence")
        return {"alt_joints": joints, "alt_base": alt, "alt_heading": alt_h, "reading_prob": num("reading_prob"),
                "reading_evidence": evidence, "ambiguous": np.nan_to_num(evidence, nan=np.inf) < AMBIGUOUS_LOG_ODDS}

    def _image_arrays(self) -> dict[str, np.ndarray]:
        """Where a refinement placed the body (:meth:`replace_estimates`): ``image_scale`` (T,),
        ``image_shift`` (T, 2), ``image_sight`` (T,) (NaN on frames it did not place) and
        ``body_width``, the body's width factors (S,) over the sequence, with ``body_segments`` (S,)
        their segments' names (a single factor, (), from a run written before they were fitted per
        segment); nothing when no refinement placed any frame."""
        if not any("image" in r for r in self.records):
            return {}
        rows = np.array([r["image"][:4] if r.get("image") else [np.nan] * 4 for r in self.records], dtype=float)
        widths = [r["image"][4:] for r in self.records if r.get("image")]
        # one refinement placed them all (a resumed run is not refined), so every placed record has the same
        w = np.asarray(widths[0] if widths else [1.0], dtype=np.float64)
        out = {"image_scale": rows[:, 0], "image_shift": rows[:, 1:3], "image_sight": rows[:, 3],
               "body_width": w if w.size > 1 else np.float64(w[0])}
        if w.size > 1:
            out["body_segments"] = np.array(self.model.geometry.segment_names)
        return out

    def add_arrays(self, frames: dict | None = None, fixed: dict | None = None) -> None:
        """Arrays written into ``poses.npz`` beside the tracked ones (a bank's ``activity``):
        ``frames``, one row per input frame (written up to the frames finished so far), and ``fixed``
        ones as they are. A name the stream writes itself is refused.

        Raises:
            ConfigError: a name ``poses.npz`` already holds.
        """
        new = {**(frames or {}), **(fixed or {})}
        clash = sorted(set(new) & _OWN_ARRAYS)
        if clash:
            raise ConfigError(f"poses.npz already holds {clash[0]!r}")
        self._frame_extra.update({k: np.asarray(v) for k, v in (frames or {}).items()})
        self._fixed_extra.update({k: np.asarray(v) for k, v in (fixed or {}).items()})

    def write_npz(self) -> Path:
        """Rewrite ``poses.npz`` atomically with the frames finished so far."""
        tmp = self.out / "poses.tmp.npz"
        np.savez(tmp, **self.arrays())
        target = self.out / "poses.npz"
        tmp.replace(target)
        return target

    def replace_estimates(self, first: int, base: torch.Tensor, heading: torch.Tensor,
                          spread: torch.Tensor | None = None, fit=None, readings: dict | None = None) -> None:
        """Replace the estimates of frames ``first, first + 1, …`` by an offline pass's (smoothed or
        refined base coordinates and headings, and the smoother's spread in mm), keeping every other
        field; ``frames.jsonl`` is rewritten atomically and :meth:`finish` writes ``motion.amc`` and
        ``poses.npz`` from them. With ``fit`` (the refinement's
        :class:`~motionbase.track.refine.RefineResult` of those frames) each record also keeps where
        the fit placed the body (``image``: scale, shift x and y, line of sight, then the body's
        width factors, one per segment (one value in a run written before the widths were fitted per
        segment); null where it placed none), so a resumed run draws the body there too. With
        ``readings`` (``alt_base`` (n, p), ``alt_heading``, ``reading_prob``, ``reading_evidence`` (n,),
        after :meth:`~motionbase.track.tracker.Tracker.decode_readings`) each record's other reading
        is replaced too (and dropped where ``alt_base`` is NaN: a frame that took its depth mirror,
        :meth:`~motionbase.track.tracker.Tracker.mirror_frames`).

        Shapes:
            base: (n, p); heading: (n,); spread: (n,) with ``first + n`` the frames written so far;
            fit.scale: (n,), fit.shift: (n, 2), fit.sight: (n,), fit.width: (S,).

        Raises:
            ShapeError: another number of frames or of base coordinates.
        """
        n = len(self.records) - first
        p = self.model.n_components
        if first < 0 or n < 0 or tuple(base.shape) != (n, p) or tuple(heading.shape) != (n,):
            raise ShapeError(f"replace_estimates from frame {first} of {len(self.records)} needs base ({max(n, 0)}, {p}) "
                             f"and heading ({max(n, 0)},), got {tuple(base.shape)} and {tuple(heading.shape)}")
        if spread is not None and tuple(spread.shape) != (n,):
            raise ShapeError(f"replace_estimates from frame {first} needs spread ({n},), got {tuple(spread.shape)}")
        image = None
        if fit is not None:
            sight = fit.sight if fit.sight is not None else torch.zeros(n, dtype=fit.scale.dtype)
            if tuple(fit.scale.shape) != (n,) or tuple(fit.shift.shape) != (n, 2) or tuple(sight.shape) != (n,):
                raise ShapeError(f"replace_estimates from frame {first} needs a fit of {n} frames, got scale "
                                 f"{tuple(fit.scale.shape)}, shift {tuple(fit.shift.shape)}, sight {tuple(sight.shape)}")
            image = torch.cat([fit.scale[:, None], fit.shift, sight[:, None]], dim=1).detach().cpu().double()
            widths = [float(v) for v in torch.as_tensor(fit.width, dtype=torch.float64).reshape(-1)]
        if readings is not None and any(tuple(readings[k].shape[:1]) != (n,) for k in
                                        ("alt_base", "alt_heading", "reading_prob", "reading_evidence")):
            raise ShapeError(f"replace_estimates from frame {first} needs readings of {n} frames")
        for k in range(n):
            rec = self.records[first + k]
            rec["base"] = [float(v) for v in base[k].detach().cpu().flatten().tolist()]
            rec["heading"] = float(heading[k])
            if readings is not None:
                alt = readings["alt_base"][k].detach().cpu().flatten()
                if "alt_base" in rec and bool(torch.isfinite(alt).all()):
                    rec["alt_base"] = [float(v) for v in alt.tolist()]
                    rec["alt_heading"] = float(readings["alt_heading"][k])
                elif "alt_base" in rec:  # the frame keeps no other reading (Tracker.mirror_frames)
                    rec.pop("alt_base")
                    rec.pop("alt_heading", None)
                for key in ("reading_prob", "reading_evidence"):
                    if key in rec or math.isfinite(float(readings[key][k])):
                        rec[key] = _finite_or_none(readings[key][k])
            if spread is not None:
                rec["spread"] = _finite_or_none(spread[k])
            if image is not None:
                row = image[k]
                rec["image"] = [float(v) for v in row] + widths if bool(torch.isfinite(row).all()) else None
        for t in range(first, len(self.records)):  # the poses on one Euler branch again
            self._poses[t] = self._pose(self.records[t], self._poses[t - 1] if t > 0 else None)
        self._rewrite_records()

    def finish(self) -> Path:
        """Rewrite ``motion.amc`` with the whole path (and ``poses.npz``) once tracking ended; the
        frames' records fsynced."""
        with open(self.path, "a", encoding="utf-8") as f:
            self._flush(f, sync=True)
        self._rewrite_amc()
        return self.write_npz()


def _finite_or_none(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None
