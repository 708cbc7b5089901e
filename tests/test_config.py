"""YAML config schema: strict keys and types, overrides, trial specs."""
from __future__ import annotations

import pytest

from motionbase.config import (
    TrainConfig,
    apply_overrides,
    config_from_dict,
    load_config,
    parse_trial_spec,
    yaml_load,
)
from motionbase.errors import ConfigError


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_cmu_names_stay_strings():
    assert yaml_load("[07_01, 16_15, 127_03, 1, 2.5, 1e-3, true, null]") == ["07_01", "16_15", "127_03", 1, 2.5, 0.001, True, None]


def test_shipped_configs_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "configs"
    names = sorted(p.name for p in root.glob("*.yaml"))
    assert {"walking.yaml", "running.yaml", "boxing.yaml"} <= set(names)
    from motionbase.eval.bench import EvalConfig, load_eval_config

    for p in root.glob("*.yaml"):
        if p.name.startswith("eval"):  # accuracy-benchmark configs (python -m motionbase.eval)
            assert isinstance(load_eval_config(p), EvalConfig)
            continue
        cfg = load_config(p)
        assert isinstance(cfg, TrainConfig) and cfg.data.trials


def test_overrides(tmp_path):
    p = write(tmp_path, "name: w\ndata:\n  trials: [16_15]\n")
    cfg = load_config(p, ["data.trials=[07_01,16_15]", "model.n_components=4", "output.dir=/tmp/x", "model.fps=30"])
    assert cfg.data.trials == ["07_01", "16_15"]
    assert cfg.model.n_components == 4 and cfg.model.fps == 30.0 and cfg.output.dir == "/tmp/x"
    cfg = load_config(p, ["model.variance=0.9"])
    assert cfg.model.variance == 0.9


@pytest.mark.parametrize(
    "text,match",
    [
        ("name: w\ndata:\n  trials: [16_15]\n  trails: [1]\n", r"c.yaml: unknown key data.trails"),
        ("name: w\nmodle: {}\ndata:\n  trials: [16_15]\n", r"unknown key modle"),
        ("name: w\ndata:\n  trials: [16_15]\nmodel:\n  n_clusters: four\n", r"model.n_clusters must be int, got 'four'"),
        ("name: w\ndata:\n  trials: [16_15]\nmodel:\n  fps: true\n", r"model.fps must be float"),
        ("name: w\ndata:\n  trials: [16_15]\ndata2: 1\n", r"unknown key data2"),
        ("name: w\ndata:\n  trials: []\n", r"data.trials is empty"),
        ("name: w\ndata:\n  trials: [16-15]\n", r"neither a CMU name SS_TT"),
        ("name: w\ndata:\n  trials: [16_15]\nmodel:\n  state: cartesian\n", r"model.state must be 'canonical' or 'raw'"),
        ("name: w\ndata:\n  trials: [16_15]\nmodel:\n  n_components: 0\n", r"n_components must be at least 1"),
        ("name: w\ndata:\n  trials: [16_15]\nmodel:\n  variance: 1.5\n", r"variance must be a fraction"),
        ("name: w\ndata: [1, 2]\n", r"data must be a mapping"),
        ("- a\n- b\n", r"must be a mapping of keys"),
        ("name: [unclosed\n", r"c.yaml:\d+: invalid YAML"),
    ],
)
def test_bad_configs_name_key_and_file(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_config(write(tmp_path, text))


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "none.yaml")
    p = write(tmp_path, "name: w\ndata:\n  trials: [16_15]\n")
    with pytest.raises(ConfigError, match="must look like key=value"):
        load_config(p, ["model.n_components"])
    with pytest.raises(ConfigError, match="unknown key model.n_comp"):
        load_config(p, ["model.n_comp=3"])
    with pytest.raises(ConfigError, match="name is not a section"):
        apply_overrides({"name": "x"}, ["name.first=1"])


@pytest.mark.parametrize(
    "text,name,path,start,stop",
    [
        ("07_01", "07_01", None, None, None),
        ("09_10[4:]", "09_10", None, 4, None),
        ("127_03[:100]", "127_03", None, None, 100),
        ("a/b/07_01.amc[10:20]", "07_01", "a/b/07_01.amc", 10, 20),
    ],
)
def test_trial_specs(text, name, path, start, stop):
    s = parse_trial_spec(text)
    assert (s.name, s.path, s.start, s.stop) == (name, path, start, stop)
    assert str(s) == text


def test_bad_trial_range():
    with pytest.raises(ConfigError, match=r"frame range is written \[start:stop\]"):
        parse_trial_spec("07_01[3]")


def test_defaults_round_trip():
    from motionbase.config import config_to_dict

    cfg = config_from_dict({"data": {"trials": ["16_15"]}})
    assert config_from_dict(config_to_dict(cfg)) == cfg
