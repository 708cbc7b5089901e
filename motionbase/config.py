"""Typed YAML configuration: dataclass schemas, strict loading and ``key=value`` overrides.

Unknown keys, values of the wrong type and values out of range (a negative count, a NaN or infinite
rate, an integer beyond 64 bits) are a :class:`~motionbase.errors.ConfigError` that names the key
and the file; so are a file that is not UTF-8, not YAML or nested too deeply for the parser.

CMU trial names such as ``07_01`` stay strings: the YAML loader used here does not read digits with
underscores as (octal) integers, as YAML 1.1 would.
"""
from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import yaml

from motionbase.errors import ConfigError, MotionbaseError

__all__ = [
    "DataConfig",
    "ModelConfig",
    "DynamicsConfig",
    "BodyConfig",
    "OutputConfig",
    "TrainConfig",
    "BankConfig",
    "load_config",
    "load_bank_config",
    "is_bank_config",
    "config_from_dict",
    "config_to_dict",
    "apply_overrides",
    "yaml_load",
    "TrialSpec",
    "parse_trial_spec",
]


#: Integers in a config must fit in 64 bits (torch and numpy hold them as int64).
INT_MIN = -(2**63)
INT_MAX = 2**63 - 1
#: Highest ``model.fps``: above the 120 fps of the CMU data (and any camera's rate) there is nothing
#: to learn, and a typo such as 25000 would resample every trial to millions of frames.
MAX_MODEL_FPS = 1000.0


class _Loader(yaml.SafeLoader):
    """SafeLoader whose integers and floats have no underscores (``07_01`` stays a string)."""


_Loader.yaml_implicit_resolvers = {k: [r for r in v if r[0] not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
                                   for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?0|[-+]?[1-9][0-9]*|0x[0-9a-fA-F]+)$"), list("-+0123456789")
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:[0-9][0-9]*)?\.[0-9]*(?:[eE][-+]?[0-9]+)?|[-+]?[0-9]+[eE][-+]?[0-9]+|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."),
)


def yaml_load(text: str, source: str = "<string>") -> Any:
    """Parse YAML with the project's loader; syntax errors become a ConfigError naming ``source``."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        raise ConfigError(f"{where}: invalid YAML ({getattr(e, 'problem', None) or e})") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise ConfigError(f"{source}: invalid YAML (collections nested too deeply)") from None
    except ValueError as e:  # e.g. an integer with more digits than int() accepts
        raise ConfigError(f"{source}: invalid YAML value ({e})") from None


# ------------------------------------------------------------------------------------------ schema


@dataclass
class DataConfig:
    """Where the training motion comes from.

    ``trials`` are CMU names ``SS_TT`` or paths to ``.amc`` files (their ASF is ``SS.asf`` beside
    them), each optionally followed by a row range ``[start:stop]`` at the source rate, e.g.
    ``09_10[4:]`` (skips the placeholder frames of that trial).
    """

    trials: list[str] = field(default_factory=list)
    root: Optional[str] = None
    download: bool = True
    heldout_fraction: float = 0.2


@dataclass
class ModelConfig:
    """Base space, phases and prior.

    ``state`` is ``"canonical"`` (heading-free, used for tracking; docs/design.md §3) or ``"raw"`` (the
    paper's 59-D vector, as in its Table 1). p is ``n_components``, or, when ``variance`` (a
    fraction of the variance to keep) is given, the smallest p that reaches it. ``mirror``: learn
    from every clip and its left/right mirror as well (:mod:`motionbase.body.mirror`), so that the
    exchange of the legs is an exact linear map of the base space onto itself (what the tracker's
    two readings of a silhouette need); off, the model is the paper's.
    """

    state: str = "canonical"
    n_components: Optional[int] = 5
    variance: Optional[float] = None
    n_clusters: int = 4
    kmeans_restarts: int = 10
    prior_reg: float = 1e-3
    em_iterations: int = 0
    fps: float = 25.0
    mirror: bool = False


@dataclass
class DynamicsConfig:
    """AR(2) dynamics: least squares, optional k-step fine-tuning, RLS forgetting factor.

    ``trials``: more trials (specs as ``data.trials``, none of them there or twice here) whose
    motion the dynamics learn from too, each projected onto the base space that ``data.trials``
    alone span (their own last ``data.heldout_fraction`` held out likewise, and their mirrors
    added with ``model.mirror``): more cycles of the motion for the AR(2) fit without widening the
    space the poses are drawn from.
    """

    fine_tune: bool = False
    horizon: int = 10
    steps: int = 200
    lr: float = 1e-3
    forgetting: float = 0.995
    trials: list[str] = field(default_factory=list)


@dataclass
class BodyConfig:
    """The tracker's body: which subject's skeleton, a length scale, a width (build) factor, and
    the bones left out of its silhouette (fingers and thumbs are too thin to see)."""

    skeleton: Optional[str] = None
    height_scale: float = 1.0
    build: float = 1.0
    exclude: list[str] = field(default_factory=lambda: ["lfingers", "rfingers", "lthumb", "rthumb"])


@dataclass
class OutputConfig:
    """Where training writes (default ``runs/<name>``) and whether it draws figures."""

    dir: Optional[str] = None
    figures: bool = True


@dataclass
class TrainConfig:
    """A whole training run (``configs/*.yaml``)."""

    name: str = "model"
    description: str = ""
    seed: int = 0
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    body: BodyConfig = field(default_factory=BodyConfig)
    output: OutputConfig = field(default_factory=OutputConfig)


# ---------------------------------------------------------------------------------------- coercion


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + " or null"
    if origin is list:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        # each arm in turn (``str | bool``: a name, or true / false); the first arm's error if none takes it
        first = None
        for arm in inner:
            try:
                return _coerce(value, arm, key, source)
            except ConfigError as e:
                first = first or e
        raise first
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            value = [value] if isinstance(value, (str, int, float)) and item is str else value
        if not isinstance(value, list):
            raise ConfigError(f"{source}: {key} must be {_type_name(tp)}, got {value!r}")
        return [_coerce(v, item, f"{key}[{i}]", source) for i, v in enumerate(value)]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {key} must be a mapping, got {value!r}")
        args = typing.get_args(tp)
        if not args:
            return dict(value)
        return {_coerce(k, args[0], f"{key} (key)", source): _coerce(v, args[1], f"{key}.{k}", source)
                for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {key} must be a mapping, got {value!r}")
        return dataclass_from_dict(tp, value, source, key + ".")
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not INT_MIN <= value <= INT_MAX:
                raise ConfigError(f"{source}: {key} must be an integer that fits in 64 bits, got one of "
                                  f"{value.bit_length()} bits")
            return value
    elif tp is float:
        if isinstance(value, float):
            return value
        if isinstance(value, int) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:
                raise ConfigError(f"{source}: {key} must be {_type_name(tp)}, got an integer too large for a "
                                  f"float ({value.bit_length()} bits)") from None
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
    raise ConfigError(f"{source}: {key} must be {_type_name(tp)}, got {value!r}")


def dataclass_from_dict(cls: type, data: dict, source: str, prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(f"{source}: unknown key {prefix}{unknown[0]} (known: {', '.join(sorted(names))})")
    kwargs = {k: _coerce(v, hints[k], prefix + k, source) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:  # a section's own checks (``RefineSettings.lr must …``): name the file and key
        msg, own = str(e), cls.__name__ + "."
        raise ConfigError(f"{source}: {prefix + msg[len(own):] if msg.startswith(own) else msg}") from None


def config_from_dict(data: dict | None, source: str = "<dict>") -> TrainConfig:
    """A validated :class:`TrainConfig` from a plain mapping."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the config must be a mapping of keys, got {type(data).__name__}")
    cfg = dataclass_from_dict(TrainConfig, data, source)
    _validate(cfg, source)
    return cfg


def config_to_dict(cfg: Any) -> dict:
    """A plain mapping (for YAML/JSON) of a config dataclass."""
    return dataclasses.asdict(cfg)


def _validate(cfg: TrainConfig, source: str) -> None:
    def positive_finite(value: float, key: str) -> None:
        if not (value > 0 and math.isfinite(value)):
            raise ConfigError(f"{source}: {key} must be a positive, finite number, got {value}")

    def at_least(value: int, low: int, key: str) -> None:
        if value < low:
            raise ConfigError(f"{source}: {key} must be at least {low}, got {value}")

    m = cfg.model
    if m.state not in ("canonical", "raw"):
        raise ConfigError(f"{source}: model.state must be 'canonical' or 'raw', got {m.state!r}")
    if m.n_components is None and m.variance is None:
        raise ConfigError(f"{source}: give model.n_components or model.variance")
    if m.n_components is not None:
        at_least(m.n_components, 1, "model.n_components")
    if m.variance is not None and not 0 < m.variance <= 1:
        raise ConfigError(f"{source}: model.variance must be a fraction in (0, 1], got {m.variance}")
    at_least(m.n_clusters, 1, "model.n_clusters")
    at_least(m.kmeans_restarts, 1, "model.kmeans_restarts")
    if not (m.prior_reg >= 0 and math.isfinite(m.prior_reg)):
        raise ConfigError(f"{source}: model.prior_reg must be a finite number >= 0, got {m.prior_reg}")
    at_least(m.em_iterations, 0, "model.em_iterations")
    positive_finite(m.fps, "model.fps")
    if m.fps > MAX_MODEL_FPS:
        raise ConfigError(f"{source}: model.fps must be at most {MAX_MODEL_FPS:g} (the tracking frame rate), "
                          f"got {m.fps}")
    if not 0 <= cfg.data.heldout_fraction < 1:
        raise ConfigError(f"{source}: data.heldout_fraction must be in [0, 1), got {cfg.data.heldout_fraction}")
    if not cfg.data.trials:
        raise ConfigError(f"{source}: data.trials is empty: name at least one trial (e.g. 16_15)")
    for t in cfg.data.trials:
        parse_trial_spec(t, source)
    d = cfg.dynamics
    if not 0 < d.forgetting <= 1:
        raise ConfigError(f"{source}: dynamics.forgetting must be in (0, 1], got {d.forgetting}")
    at_least(d.horizon, 1, "dynamics.horizon")
    at_least(d.steps, 0, "dynamics.steps")
    positive_finite(d.lr, "dynamics.lr")
    # (a trial in both lists, or twice in dynamics.trials, would count its frames twice: by name, any range)
    named = {parse_trial_spec(t, source).name for t in cfg.data.trials}
    for t in d.trials:
        name = parse_trial_spec(t, source).name
        if name in named:
            raise ConfigError(f"{source}: dynamics.trials names {t}, which data.trials or dynamics.trials holds already")
        named.add(name)
    sk = cfg.body.skeleton
    if sk is not None and not sk.lower().endswith(".asf"):
        from motionbase.mocap.cmu import parse_subject

        try:
            parse_subject(sk)
        except MotionbaseError as e:
            raise ConfigError(f"{source}: body.skeleton must be a CMU subject such as 16 or a path to an .asf "
                              f"file, got {sk!r} ({e})") from None
    positive_finite(cfg.body.height_scale, "body.height_scale")
    positive_finite(cfg.body.build, "body.build")


# ------------------------------------------------------------------------------------------ trials


@dataclass(frozen=True)
class TrialSpec:
    """A training trial: a CMU name or a path to an AMC file, and a row range."""

    name: str
    path: Optional[str]
    start: Optional[int]
    stop: Optional[int]

    def __str__(self) -> str:
        rng = "" if self.start is None and self.stop is None else f"[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"
        return (self.path or self.name) + rng


_RANGE = re.compile(r"^(?P<body>.+?)\[(?P<start>-?[0-9]*):(?P<stop>-?[0-9]*)\]$")
_CMU = re.compile(r"^[0-9]{2,3}_[0-9]{2}$")


def parse_trial_spec(text: str, source: str = "<config>") -> TrialSpec:
    """``"07_01"``, ``"09_10[4:]"``, ``"path/to/07_01.amc[0:200]"`` → :class:`TrialSpec`."""
    s = text.strip()
    start = stop = None
    m = _RANGE.match(s)
    if m:
        s = m["body"]
        try:
            start = int(m["start"]) if m["start"] else None
            stop = int(m["stop"]) if m["stop"] else None
        except ValueError:  # more digits than int() accepts
            raise ConfigError(f"{source}: trial {text[:60]!r}…: the frame range has too many digits") from None
    elif "[" in s or "]" in s:
        raise ConfigError(f"{source}: trial {text!r}: a frame range is written [start:stop], e.g. 09_10[4:]")
    if _CMU.match(s):
        return TrialSpec(name=s, path=None, start=start, stop=stop)
    if s.lower().endswith(".amc"):
        return TrialSpec(name=Path(s).stem, path=s, start=start, stop=stop)
    raise ConfigError(f"{source}: trial {text!r} is neither a CMU name SS_TT (e.g. 07_01) nor a path to an .amc file")


# ------------------------------------------------------------------------------------ loading files


def apply_overrides(data: dict, overrides: Sequence[str], source: str = "command line") -> dict:
    """Apply ``a.b.c=value`` overrides (values parsed as YAML) to a nested mapping, in place."""
    for ov in overrides:
        if "=" not in ov:
            raise ConfigError(f"{source}: override {ov!r} must look like key=value (e.g. model.n_components=4)")
        key, raw = ov.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"{source}: override {ov!r} has an empty key")
        value = yaml_load(raw, f"{source} ({key})") if raw.strip() else None
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            if p not in node or node[p] is None:
                node[p] = {}
            if not isinstance(node[p], dict):
                raise ConfigError(f"{source}: override {key}: {p} is not a section")
            node = node[p]
        node[parts[-1]] = value
    return data


@dataclass(frozen=True)
class BankConfig:
    """A bank of activities (``configs/activities.yaml``): one training config per activity.

    Attributes:
        name: the bank's name.
        description: free text.
        activities: ``(name, TrainConfig)`` in the bank's order.
        output_dir: where the bank's ``model.pt`` (and one folder per activity) go; ``None``: runs/<name>.
    """

    name: str
    description: str
    activities: tuple[tuple[str, TrainConfig], ...]
    output_dir: Optional[str] = None


_BANK_KEYS = ("name", "description", "activities", "output")
#: What an activity of a bank may be called (it names a folder and appears in outputs).
ACTIVITY_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")


def _read_yaml_mapping(p: Path) -> dict:
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        line = e.object[: e.start].count(b"\n") + 1
        raise ConfigError(f"{p}:{line}: not UTF-8 text (byte 0x{e.object[e.start]:02x})") from None
    except OSError as e:  # no permission, an I/O error
        raise ConfigError(f"cannot read config file {p}: {e.strerror or e}") from None
    data = yaml_load(text, str(p))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the config must be a mapping of keys, got {type(data).__name__}")
    return data


def is_bank_config(path: str | Path) -> bool:
    """Whether a YAML config describes a bank (it has an ``activities`` section)."""
    return "activities" in _read_yaml_mapping(Path(path))


def load_bank_config(path: str | Path, overrides: Sequence[str] = ()) -> BankConfig:
    """Read a bank config: ``activities`` maps each activity's name to a training config, given as a
    file (relative to this one) or inline. Overrides address the bank (``output.dir=…``) or one
    activity (``activities.walking.model.n_components=4``).

    Raises:
        ConfigError: as :func:`load_config`, for the bank's file and each activity's.
    """
    p = Path(path)
    data = _read_yaml_mapping(p)
    acts = data.get("activities")
    if not isinstance(acts, dict) or not acts:
        raise ConfigError(f"{p}: activities must map each activity's name to a config file or section")
    sources = {}
    for name, spec in list(acts.items()):
        if not isinstance(name, str) or not ACTIVITY_NAME.match(name):
            raise ConfigError(f"{p}: activity names are a letter, then letters, digits, '_' or '-' (at most 64); "
                              f"got {name!r}")
        if isinstance(spec, str):
            sub = p.parent / spec
            acts[name] = _read_yaml_mapping(sub)
            sources[name] = str(sub)
        elif isinstance(spec, dict):
            sources[name] = f"{p} (activities.{name})"
        else:
            raise ConfigError(f"{p}: activities.{name} must be a config file name or a section, got {spec!r}")
    apply_overrides(data, overrides, f"{p} (override)")
    unknown = sorted(set(data) - set(_BANK_KEYS))
    if unknown:
        raise ConfigError(f"{p}: unknown key {unknown[0]} in a bank config (keys: {', '.join(_BANK_KEYS)})")
    for key in ("name", "description"):
        if data.get(key) is not None and not isinstance(data[key], str):
            raise ConfigError(f"{p}: {key} must be text, got {data[key]!r}")
    out = data.get("output") or {}
    if not isinstance(out, dict) or set(out) - {"dir", "figures"}:
        raise ConfigError(f"{p}: a bank's output section takes only dir and figures")
    if out.get("dir") is not None and not isinstance(out["dir"], str):
        raise ConfigError(f"{p}: output.dir must be a folder name, got {out['dir']!r}")
    if set(data["activities"]) != set(sources):
        new_names = sorted(set(data["activities"]) - set(sources), key=str)
        raise ConfigError(f"{p}: an override names activity {new_names[0]!r}, which the config does not have "
                          f"(activities: {', '.join(sources)})")
    configs = []
    for name, d in data["activities"].items():
        if not isinstance(d, dict):
            raise ConfigError(f"{p}: activities.{name} must be a section")
        d = dict(d)
        d["name"] = str(name)
        if "figures" in out:  # the bank's choice holds for every activity
            d["output"] = {**(d.get("output") or {}), "figures": out["figures"]}
        configs.append((str(name), config_from_dict(d, sources.get(name, f"{p} (activities.{name})"))))
    bank_name = data.get("name") or p.stem
    return BankConfig(name=str(bank_name), description=str(data.get("description") or ""),
                      activities=tuple(configs), output_dir=out.get("dir"))


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> TrainConfig:
    """Read a YAML config, apply ``key=value`` overrides and validate it.

    Raises:
        ConfigError: missing or unreadable file, text that is not UTF-8, invalid YAML, unknown key,
            wrong type or invalid value; the message names the file (and the key or line).
    """
    p = Path(path)
    data = _read_yaml_mapping(p)
    apply_overrides(data, overrides, f"{p} (override)")
    return config_from_dict(data, str(p))
