"""A bank of motion models: several trained activities (walking, running, boxing, …) in one checkpoint.

The paper builds one base space per activity and names recognising the activity and switching
between base spaces as future work. A :class:`MotionBank` holds the trained
:class:`~motionbase.model.MotionModel` of each activity under its name; :func:`save_bank` writes
them to one file and :func:`motionbase.model.load_model` reads either kind of checkpoint (a single
model still loads as a :class:`~motionbase.model.MotionModel`). Tracking with a bank is
:class:`motionbase.track.bank_tracker.BankTracker`.

Every component keeps its own skeleton, base space, phases, prior and dynamics; the bank only
requires that their joint-angle vectors mean the same thing (the same AMC channel names), so that
a pose can be compared, or carried, across them.

A bank may also carry each activity's *usual level* (:attr:`MotionBank.levels`): the lowest lead
over the other activities at which it was named right on motion of its own that it did not train
on (:func:`motionbase.track.open_set.calibrate_levels`). A sequence whose named activity leads by
less than that is reported as none of the bank's activities (:attr:`~motionbase.track.bank_tracker.BankResult.verdict`).
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Iterator, Mapping, Optional, Union

import torch
from torch import nn

from motionbase.config import ACTIVITY_NAME
from motionbase.errors import ActivityError, CheckpointError, ConfigError
from motionbase.model import BANK_FORMAT, MotionModel, write_payload, model_from_payload, model_payload

__all__ = ["MotionBank", "save_bank", "bank_from_payload", "BANK_VERSION", "as_bank", "with_levels"]

#: Version of the bank checkpoint layout written.
BANK_VERSION = 1
_NAME = ACTIVITY_NAME


class MotionBank(nn.Module):
    """Named motion models, in order.

    Args:
        models: ``{name: MotionModel}`` in the bank's order (names: a letter, then letters, digits,
            ``_`` or ``-``; at most 64 characters).
        levels: ``{name: level}`` for every activity, each a finite number ≥ 0: the relative lead
            (:func:`motionbase.track.open_set.relative_lead`) below which a sequence named that
            activity is reported as none of the bank's; None (the default) never says so.

    Raises:
        ConfigError: no model, a bad or repeated name, a component that is not a MotionModel,
            components whose AMC channels, dtypes or devices differ, or levels that are not one
            finite number ≥ 0 per activity.
    """

    def __init__(self, models: Mapping[str, MotionModel], levels: Optional[Mapping[str, float]] = None):
        super().__init__()
        if not models:
            raise ConfigError("a bank needs at least one model")
        names = list(models)
        for n in names:
            if not isinstance(n, str) or not _NAME.match(n):
                raise ConfigError(f"activity names are a letter, then letters, digits, '_' or '-'; got {n!r}")
        for n, m in models.items():
            if not isinstance(m, MotionModel):
                raise ConfigError(f"bank component {n!r} is a {type(m).__name__}, not a MotionModel")
        first = names[0]
        for n in names[1:]:
            a, b = models[first], models[n]
            if b.skeleton.channel_names != a.skeleton.channel_names:
                raise ConfigError(f"bank components {first!r} and {n!r} have different AMC channels; "
                                  "a bank's models must share the joint-angle layout")
            if (a.dtype, a.device) != (b.dtype, b.device):
                raise ConfigError(f"bank components {first!r} ({a.dtype}, {a.device}) and {n!r} ({b.dtype}, "
                                  f"{b.device}) differ in dtype or device; move them to one with .to(...)")
        self.names: tuple[str, ...] = tuple(names)
        self.models = nn.ModuleList([models[n] for n in names])
        #: each activity's usual level, in the bank's order (None: not calibrated)
        self.levels: Optional[tuple[float, ...]] = _checked_levels(levels, self.names)

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[tuple[str, MotionModel]]:
        return iter(zip(self.names, self.models))

    def __getitem__(self, key: Union[int, str]) -> MotionModel:
        return self.models[self.index(key) if isinstance(key, str) else key]

    def index(self, name: str) -> int:
        """The position of activity ``name`` in the bank.

        Raises:
            ActivityError: no activity of that name (the message names the ones the bank holds).
        """
        if name not in self.names:
            raise ActivityError(f"no activity {name!r} in the bank; it holds {list(self.names)}")
        return self.names.index(name)

    @property
    def dtype(self) -> torch.dtype:
        return self.models[0].dtype

    @property
    def device(self) -> torch.device:
        return self.models[0].device

    def extra_repr(self) -> str:
        return f"activities={list(self.names)}" + ("" if self.levels is None else f", levels={list(self.levels)}")


def _checked_levels(levels: Optional[Mapping[str, float]], names: tuple[str, ...]) -> Optional[tuple[float, ...]]:
    """``levels`` as a tuple in the bank's order, or None.

    Raises:
        ConfigError: not a mapping of exactly the bank's names to finite numbers ≥ 0.
    """
    if levels is None:
        return None
    if not isinstance(levels, Mapping):
        raise ConfigError(f"levels must map each activity to a number, got {type(levels).__name__}")
    if set(levels) != set(names):
        missing, extra = sorted(set(names) - set(levels)), sorted(set(levels) - set(names))
        raise ConfigError(f"levels must name every activity of the bank and no other: missing {missing}, "
                          f"unknown {extra}")
    out = []
    for n in names:
        v = levels[n]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"the level of activity {n!r} must be a finite number >= 0, got {v!r}")
        out.append(float(v))
    return tuple(out)


def with_levels(bank: "MotionBank", levels: Optional[Mapping[str, float]]) -> "MotionBank":
    """The same models with other usual levels (None: none); the models are shared, not copied.

    Raises:
        ConfigError: levels that are not one finite number ≥ 0 per activity.
    """
    return MotionBank(dict(zip(bank.names, bank.models)), levels)


def as_bank(model: Union[MotionModel, MotionBank], name: str | None = None) -> MotionBank:
    """A bank as it is, or a bank of one model named ``name``, else by its config's name (when that
    is a valid activity name), else ``"model"``.

    Raises:
        ConfigError: ``name`` given but not a valid activity name.
    """
    if isinstance(model, MotionBank):
        return model
    if name is not None:
        return MotionBank({name: model})
    label = str((model.config or {}).get("name") or "")
    return MotionBank({label if _NAME.match(label) else "model": model})


def _bank_checksum(names: list, components: list, levels: object = None) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"names": names, "version": BANK_VERSION}).encode())
    for c in components:
        h.update(str(c.get("checksum") if isinstance(c, dict) else repr(c)).encode())
    if levels is not None:  # (a bank without levels keeps the checksum it had before levels existed)
        h.update(json.dumps({"levels": levels}, sort_keys=True).encode())
    return h.hexdigest()


def save_bank(bank: MotionBank, path: str | Path) -> Path:
    """Write a bank: each component's record as :func:`~motionbase.model.save_model` writes it, the
    names in order, the usual levels where the bank has them, and a checksum over the names, the
    components' checksums and the levels.

    The file is written to a temporary name and renamed.
    """
    if not isinstance(bank, MotionBank):
        raise ConfigError(f"save_bank takes a MotionBank, got {type(bank).__name__}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    components = [model_payload(m) for _, m in bank]
    names = list(bank.names)
    levels = None if bank.levels is None else dict(zip(names, bank.levels))
    payload = {"format": BANK_FORMAT, "version": BANK_VERSION, "names": names, "components": components,
               "checksum": _bank_checksum(names, components, levels)}
    if levels is not None:
        payload["levels"] = levels
    write_payload(payload, p)
    return p


def bank_from_payload(p: Path, payload: dict, device: torch.device | str = "cpu",
                      dtype: torch.dtype | None = None) -> MotionBank:
    """The bank of a checkpoint record written by :func:`save_bank`; ``p`` names the file in errors."""
    if payload.get("version") != BANK_VERSION:
        raise CheckpointError(f"{p}: bank checkpoint version {payload.get('version')!r} is not supported by this "
                              f"motionbase (reads version {BANK_VERSION}); retrain it with train.py")
    names, components = payload.get("names"), payload.get("components")
    if (not isinstance(names, list) or not isinstance(components, list) or len(names) != len(components)
            or not names):
        raise CheckpointError(f"{p}: a bank checkpoint needs as many names as components (at least one)")
    if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
        raise CheckpointError(f"{p}: a bank checkpoint's names must be distinct strings, got {names!r}")
    if not all(isinstance(c, dict) and isinstance(c.get("checksum"), str) for c in components):
        raise CheckpointError(f"{p}: every component of a bank checkpoint must carry its checksum")
    levels = payload.get("levels")
    if payload.get("checksum") != _bank_checksum(names, components, levels):
        raise CheckpointError(f"{p}: checksum mismatch: the file was altered or corrupted after it was saved; "
                              "retrain the bank with train.py")
    models = {}
    for n, c in zip(names, components):
        models[n] = model_from_payload(Path(f"{p} (activity {n!r})"), c, device, dtype)
    try:
        return MotionBank(models, levels)
    except ConfigError as e:
        raise CheckpointError(f"{p}: {e}") from None
