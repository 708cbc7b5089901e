"""A bank of activities: its checkpoint, its config, train.py writing one."""
from __future__ import annotations

import copy
import json

import pytest
import torch

from motionbase.bank import MotionBank, as_bank, save_bank
from motionbase.cli.train import main as train_main
from motionbase.config import is_bank_config, load_bank_config
from motionbase.errors import CheckpointError, ConfigError
from motionbase.model import MotionModel, load_model, save_model


def _same_model(a: MotionModel, b: MotionModel) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    assert a.skeleton.channel_names == b.skeleton.channel_names and a.fps == b.fps


def test_a_bank_round_trips_and_a_single_model_still_loads_as_one(walk_run_bank, walk_model, tmp_path):
    path = save_bank(walk_run_bank, tmp_path / "bank.pt")
    back = load_model(path)
    assert isinstance(back, MotionBank) and back.names == ("walking", "running") and len(back) == 2
    for (na, a), (nb, b) in zip(walk_run_bank, back):
        assert na == nb
        _same_model(a, b)
    assert back["running"] is back.models[1]
    single = load_model(save_model(walk_model, tmp_path / "walk.pt"))
    assert isinstance(single, MotionModel)
    _same_model(single, walk_model)
    f32 = load_model(path, dtype=torch.float32)
    assert all(m.dtype == torch.float32 for _, m in f32)
    with pytest.raises(KeyError, match=r"no activity 'boxing' in the bank; it holds \['walking', 'running'\]"):
        back["boxing"]


def test_a_bank_of_one_from_a_model(walk_model):
    b = as_bank(walk_model)
    assert b.names == ("walk-test",) and b.models[0] is walk_model
    assert as_bank(b) is b
    assert as_bank(walk_model, "stroll").names == ("stroll",)


def test_bank_errors(walk_model, walk_run_bank, tmp_path):
    with pytest.raises(ConfigError, match="at least one model"):
        MotionBank({})
    with pytest.raises(ConfigError, match="activity names are a letter"):
        MotionBank({"1walk": walk_model})
    with pytest.raises(ConfigError, match="activity names are a letter"):
        MotionBank({"walk ing": walk_model})
    with pytest.raises(ConfigError, match="bank component 'x' is a str, not a MotionModel"):
        MotionBank({"x": "model.pt"})
    other = copy.deepcopy(walk_model)
    other.skeleton.channel_names = other.skeleton.channel_names[:-1]  # a skeleton of another joint-angle layout
    with pytest.raises(ConfigError, match="bank components 'walking' and 'other' have different AMC channels"):
        MotionBank({"walking": walk_model, "other": other})
    other = copy.deepcopy(walk_model).to(torch.float32 if walk_model.dtype == torch.float64 else torch.float64)
    with pytest.raises(ConfigError, match=r"bank components 'walking' \(torch.float(32|64), cpu\) and 'other' .* differ "
                                          r"in dtype or device"):
        MotionBank({"walking": walk_model, "other": other})
    with pytest.raises(ConfigError, match="save_bank takes a MotionBank, got MotionModel"):
        save_bank(walk_model, tmp_path / "b.pt")
    path = save_bank(walk_run_bank, tmp_path / "bank.pt")
    payload = torch.load(path, weights_only=True)
    payload["names"] = ["walking", "jogging"]
    torch.save(payload, tmp_path / "renamed.pt")
    with pytest.raises(CheckpointError, match="renamed.pt: checksum mismatch"):
        load_model(tmp_path / "renamed.pt")
    payload = torch.load(path, weights_only=True)
    payload["names"] = ["walking", "walking"]
    torch.save(payload, tmp_path / "twice.pt")
    with pytest.raises(CheckpointError, match="names must be distinct strings"):
        load_model(tmp_path / "twice.pt")
    payload = torch.load(path, weights_only=True)
    del payload["components"][0]["checksum"]
    torch.save(payload, tmp_path / "unsigned.pt")
    with pytest.raises(CheckpointError, match="every component of a bank checkpoint must carry its checksum"):
        load_model(tmp_path / "unsigned.pt")
    payload = torch.load(path, weights_only=True)
    payload["version"] = 9
    torch.save(payload, tmp_path / "v9.pt")
    with pytest.raises(CheckpointError, match="v9.pt: bank checkpoint version 9 is not supported"):
        load_model(tmp_path / "v9.pt")
    payload = torch.load(path, weights_only=True)
    payload["components"] = payload["components"][:1]
    torch.save(payload, tmp_path / "short.pt")
    with pytest.raises(CheckpointError, match="as many names as components"):
        load_model(tmp_path / "short.pt")
    payload = torch.load(path, weights_only=True)
    payload["components"][1]["state_dict"]["prior.weights"] = payload["components"][1]["state_dict"]["prior.weights"] * 2
    payload["checksum"] = __import__("motionbase.bank", fromlist=["_bank_checksum"])._bank_checksum(
        payload["names"], payload["components"])
    torch.save(payload, tmp_path / "altered.pt")
    with pytest.raises(CheckpointError, match=r"altered.pt \(activity 'running'\): checksum mismatch"):
        load_model(tmp_path / "altered.pt")


def test_bank_config_files_inline_and_overrides(tmp_path, cmu_root):
    (tmp_path / "walk.yaml").write_text(f"data: {{trials: [16_15], root: {cmu_root}}}\nmodel: {{n_components: 4}}\n")
    (tmp_path / "bank.yaml").write_text(
        "name: mine\nactivities:\n  walking: walk.yaml\n"
        f"  running: {{data: {{trials: [16_35], root: {cmu_root}}}, model: {{n_components: 3}}}}\n"
        "output: {dir: somewhere}\n")
    assert is_bank_config(tmp_path / "bank.yaml") and not is_bank_config(tmp_path / "walk.yaml")
    cfg = load_bank_config(tmp_path / "bank.yaml", ["activities.walking.model.n_components=3", "output.figures=false"])
    assert cfg.name == "mine" and cfg.output_dir == "somewhere"
    names = [n for n, _ in cfg.activities]
    assert names == ["walking", "running"]
    walk, run = (c for _, c in cfg.activities)
    assert walk.name == "walking" and walk.model.n_components == 3 and [str(t) for t in walk.data.trials] == ["16_15"]
    assert run.model.n_components == 3 and not walk.output.figures and not run.output.figures
    bad = {
        "activities: []\n": "activities must map each activity's name",
        "activities: {walking: 3}\n": "activities.walking must be a config file name or a section",
        "activities: {walking: nothere.yaml}\n": "config file not found",
        "activities: {walking: walk.yaml}\nfoo: 1\n": "unknown key foo in a bank config",
        "activities: {walking: walk.yaml}\noutput: {figures: false, bogus: 1}\n": "output section takes only dir and figures",
        "activities: {walking: {model: {n_components: 0}}}\n": "n_components",
        "activities: {walk ing: walk.yaml}\n": "activity names are a letter.*got 'walk ing'",
        "activities: {../up: walk.yaml}\n": "activity names are a letter",
        "activities: {walking: walk.yaml}\noutput: {dir: 3}\n": "output.dir must be a folder name, got 3",
        "activities: {walking: walk.yaml}\nname: [a]\n": "name must be text",
    }
    for text, match in bad.items():
        (tmp_path / "b.yaml").write_text(text)
        with pytest.raises(ConfigError, match=match):
            load_bank_config(tmp_path / "b.yaml")
    for override, match in (("outptu.dir=/tmp/x", "unknown key outptu in a bank config"),
                            ("activities.jogging.model.n_components=3", "names activity 'jogging', which the config")):
        with pytest.raises(ConfigError, match=match):
            load_bank_config(tmp_path / "bank.yaml", [override])


def _two_activities(tmp_path, cmu_root):
    """A bank config of two small activities (a walk's first 400 rows, one run)."""
    (tmp_path / "bank.yaml").write_text(
        "name: two\nactivities:\n"
        f"  walking: {{data: {{trials: ['16_15[0:400]'], root: {cmu_root}}}, model: {{n_components: 3, n_clusters: 2}}}}\n"
        f"  running: {{data: {{trials: ['16_35'], root: {cmu_root}}}, model: {{n_components: 3, n_clusters: 2}}}}\n")
    return tmp_path / "bank.yaml"


def test_train_cli_writes_a_bank(cmu_root, tmp_path, capsys):
    _two_activities(tmp_path, cmu_root)
    out = tmp_path / "run"
    rc = train_main([str(tmp_path / "bank.yaml"), f"output.dir={out}", "output.figures=false", "--no-progress"])
    assert rc == 0
    assert "bank of 2 activities (walking, running) written to" in capsys.readouterr().out
    bank = load_model(out / "model.pt")
    assert isinstance(bank, MotionBank) and bank.names == ("walking", "running")
    for name in bank.names:
        rep = json.loads((out / name / "report.json").read_text())
        assert rep["name"] == name and (out / name / "model.pt").is_file()
        _same_model(load_model(out / name / "model.pt"), bank[name])
    rc = train_main([str(tmp_path / "bank.yaml"), "activities.walking.model.n_components=0", "--no-progress"])
    assert rc == 2 and capsys.readouterr().err.startswith("train.py: error: ")


def test_train_cli_levels(cmu_root, tmp_path, capsys):
    """train.py --levels: the bank's usual levels measured, kept in it and listed in levels.md."""
    _two_activities(tmp_path, cmu_root)
    out = tmp_path / "run"
    rc = train_main([str(tmp_path / "bank.yaml"), f"output.dir={out}", "output.figures=false", "--no-progress",
                     "--levels"])
    assert rc == 0
    said = capsys.readouterr().out
    assert f"usual levels: {out / 'levels.md'}" in said
    bank = load_model(out / "model.pt")
    assert bank.levels is not None and len(bank.levels) == 2 and all(v >= 0 for v in bank.levels)
    text = (out / "levels.md").read_text()
    assert text.startswith("# two: usual levels") and "| activity | right | level |" in text
    for name, v in zip(bank.names, bank.levels):
        assert f"| {name} | " in text and f"| {v:.3f} |" in text
    (tmp_path / "one.yaml").write_text(f"name: one\ndata: {{trials: ['16_15[0:400]'], root: {cmu_root}}}\n")
    rc = train_main([str(tmp_path / "one.yaml"), "--levels", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("train.py: error: --levels is for a bank config") and err.count("\n") == 1
