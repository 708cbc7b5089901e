"""YAML config schema: strict keys and types, overrides, trial specs."""
from __future__ import annotations

import pytest

from motionbase.config import (
    TrainConfig,
    apply_overrides,
    config_from_dict,
    is_bank_config,
    load_bank_config,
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

    for p in sorted(root.rglob("*.yaml")):  # configs/actions/ too
        if p.name.startswith("eval"):  # accuracy-benchmark configs (python -m motionbase.eval)
            assert isinstance(load_eval_config(p), EvalConfig)
            continue
        if is_bank_config(p):  # a bank of activities: one training config per activity
            bank = load_bank_config(p)
            assert bank.activities and all(isinstance(c, TrainConfig) and c.data.trials for _, c in bank.activities)
            continue
        cfg = load_config(p)
        assert isinstance(cfg, TrainConfig) and cfg.data.trials


def test_the_refinement_width_takes_a_mode_or_the_old_true_false(tmp_path):
    """``refine.width`` is a name (``str | bool``): a YAML true / false still loads as the setting's
    earlier form ("body", "none"), a mode by its name; another name is the settings' ConfigError."""
    from pathlib import Path

    from motionbase.eval.bench import load_eval_config

    p = Path(__file__).resolve().parents[1] / "configs" / "eval.yaml"
    assert load_eval_config(p).refine.width == "segments"
    for value, mode in (("true", "body"), ("false", "none"), ("segments", "segments"), ("body", "body"), ("none", "none")):
        assert load_eval_config(p, [f"refine.width={value}"]).refine.width == mode
    with pytest.raises(ConfigError, match=r"eval.yaml: refine.width must be one of none, body, segments \(or true / false\), got .legs."):
        load_eval_config(p, ["refine.width=legs"])
    with pytest.raises(ConfigError, match="refine.width"):
        load_eval_config(p, ["refine.width=[1, 2]"])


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


# ------------------------------------------------------------------ bad input (issue #7): one typed error each

BASE = "name: w\ndata:\n  trials: [16_15]\n"


@pytest.mark.parametrize(
    "override,match",
    [
        ("model.fps=.inf", r"model.fps must be a positive, finite number, got inf"),
        ("model.fps=1e400", r"model.fps must be a positive, finite number, got inf"),
        ("model.fps=25000", r"model.fps must be at most 1000"),
        ("model.fps=" + "9" * 400, r"model.fps must be float, got an integer too large for a float \(1329 bits\)"),
        ("model.kmeans_restarts=0", r"model.kmeans_restarts must be at least 1, got 0"),
        ("model.em_iterations=-1", r"model.em_iterations must be at least 0, got -1"),
        ("model.prior_reg=-1", r"model.prior_reg must be a finite number >= 0, got -1.0"),
        ("model.prior_reg=.nan", r"model.prior_reg must be a finite number >= 0, got nan"),
        ("dynamics.steps=-1", r"dynamics.steps must be at least 0, got -1"),
        ("dynamics.lr=0", r"dynamics.lr must be a positive, finite number, got 0.0"),
        ("dynamics.lr=.nan", r"dynamics.lr must be a positive, finite number, got nan"),
        ("dynamics.trials=[16_15]", r"dynamics.trials names 16_15, which data.trials or dynamics.trials holds"),
        ("dynamics.trials=['16_15[0:50]']", r"dynamics.trials names 16_15\[0:50\], which data.trials or"),
        ("dynamics.trials=[16_22, '16_22[9:]']", r"dynamics.trials names 16_22\[9:\], which data.trials or"),
        ("dynamics.trials=['16_22[" + "9" * 5000 + ":]']", r"the frame range has too many digits"),
        ("body.build=.inf", r"body.build must be a positive, finite number, got inf"),
        ("body.height_scale=-1", r"body.height_scale must be a positive, finite number, got -1.0"),
        ("seed=99999999999999999999", r"seed must be an integer that fits in 64 bits, got one of 67 bits"),
        ("model.n_clusters=-99999999999999999999", r"model.n_clusters must be an integer that fits in 64 bits"),
        ("seed=" + "9" * 5000, r"\(seed\): invalid YAML value \(Exceeds the limit"),
        ("body.skeleton=1.5", r"body.skeleton must be a CMU subject such as 16 or a path to an .asf file, got '1.5'"),
        ("data.trials=['16_15[" + "9" * 5000 + ":]']", r"the frame range has too many digits"),
    ],
)
def test_out_of_range_values_name_key_and_file(tmp_path, override, match):
    with pytest.raises(ConfigError, match=match) as info:
        load_config(write(tmp_path, BASE), [override])
    assert "c.yaml" in str(info.value)


@pytest.mark.parametrize("override", ["seed=-1", "seed=9223372036854775807", "model.fps=120", "model.prior_reg=0",
                                      "dynamics.steps=0", "model.em_iterations=0", "body.skeleton=07",
                                      "body.skeleton=some/where/07.asf"])
def test_values_at_the_edges_are_accepted(tmp_path, override):
    load_config(write(tmp_path, BASE), [override])


def test_non_utf8_file_names_its_line(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_bytes(BASE.encode() + b"description: caf\xe9\n")
    with pytest.raises(ConfigError, match=r"c.yaml:4: not UTF-8 text \(byte 0xe9\)"):
        load_config(p)


def test_deeply_nested_yaml_is_a_config_error(tmp_path):
    """PyYAML composes nested collections recursively: 5000 levels raise RecursionError inside it."""
    with pytest.raises(ConfigError, match=r"c.yaml: invalid YAML \(collections nested too deeply\)"):
        load_config(write(tmp_path, "data: " + "[" * 5000 + "]" * 5000 + "\n"))
    with pytest.raises(ConfigError, match=r"<string>: invalid YAML \(collections nested too deeply\)"):
        yaml_load("{a: " * 5000 + "1" + "}" * 5000)


def test_unreadable_config_is_a_config_error(tmp_path, monkeypatch):
    from pathlib import Path

    p = write(tmp_path, BASE)

    def denied(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_text", denied)
    with pytest.raises(ConfigError, match=r"cannot read config file .*c.yaml: Permission denied"):
        load_config(p)


#: the held-out CMU clips the action configs' comments name (benchmarks/actions.py tracks them)
HELDOUT_ACTION_CLIPS = ["16_32", "07_01", "16_55", "09_01", "13_39", "118_02", "118_03", "49_02[1900:2085]", "16_10", "02_04", "14_20[0:430]",
                        "02_06[1690:1881]", "14_20[2501:2682]",
                        "14_25[1807:1957]", "14_25[2037:2199]"]


def _rows(spec: str, n: int = 10**9) -> range:
    _, _, rest = spec.partition("[")
    if not rest:
        return range(n)
    a, b = rest.rstrip("]").split(":")
    return range(int(a or 0), int(b) if b else n)


def test_the_action_bank_names_weizmanns_labels_and_keeps_its_held_out_clips_out():
    from pathlib import Path

    p = Path(__file__).resolve().parents[1] / "configs" / "actions.yaml"
    bank = load_bank_config(p)
    names = [n for n, _ in bank.activities]
    weizmann = {"bend", "jack", "jump", "pjump", "run", "side", "skip", "walk", "wave1", "wave2"}
    assert set(names) <= weizmann and len(names) == 8  # side and skip have no motion capture
    trained = [(t.split("[")[0], _rows(t)) for _, c in bank.activities for t in c.data.trials]
    for clip in HELDOUT_ACTION_CLIPS:
        trial, rows = clip.split("[")[0], _rows(clip)
        overlap = [t for t, r in trained if t == trial and range(max(r.start, rows.start), min(r.stop, rows.stop))]
        assert not overlap, f"{clip} is held out but trained on"
