"""The documentation's code runs, and its links lead somewhere: README.md, docs/ and BENCHMARKS.md."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", REPO / "BENCHMARKS.md", *sorted((REPO / "docs").rglob("*.md"))]


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    s = re.sub(r"[`*_]", "", heading.strip().lower())
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_slug(m) for m in re.findall(r"^#+ (.+)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_links_lead_to_files_and_headings_that_exist(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        file, _, anchor = target.partition("#")
        dest = (page.parent / file).resolve() if file else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


def test_no_page_points_outside_the_repository():
    for page in PAGES:
        assert "../shared/DESIGN" not in page.read_text(), page


@pytest.fixture()
def weizmann_pngs(real_root, tmp_path):
    from motionbase.vision import load_weizmann_masks, save_mask_folder

    masks = load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_walk")[:6]
    save_mask_folder(masks, tmp_path / "pngs")
    return tmp_path / "pngs", masks


def test_readme_quick_start_for_torch_code_runs(walk_model_path, weizmann_pngs, capsys):
    folder, masks = weizmann_pngs
    (code,) = _python_blocks(REPO / "README.md")
    code = code.replace('"runs/walking/model.pt"', repr(str(walk_model_path))).replace('"path/to/pngs"', repr(str(folder)))
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    H, W = ns["likelihood"].settings.canvas
    assert ns["images"].shape == (8, H, W) and ns["cost"].shape == (8,) and bool(torch.isfinite(ns["cost"]).all())
    assert ns["joints"].shape[0] == 8 and ns["joints"].shape[-1] == 3
    # the fit through the prior reaches the joints it was given (within 2 cm at every joint)
    fitted = ns["model"].joints(ns["fit"].detach(), ns["heading"][:1])
    assert float((fitted - ns["joints"][:1]).norm(dim=-1).max()) < 0.02
    assert len(capsys.readouterr().out.strip().splitlines()) == len(masks)  # one line a frame


def test_library_page_examples_run(walk_model_path, walk_run_bank, cmu_root, weizmann_pngs, tmp_path, monkeypatch):
    from motionbase.bank import save_bank

    _, masks = weizmann_pngs
    mocap, track, bank, levels, run, train = _python_blocks(REPO / "docs/library.md")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(mocap.replace('"subjects/', f'"{cmu_root}/subjects/'), "library.md", "exec"), ns)
    assert ns["joints"].shape == (ns["motion"].poses.shape[0], 31, 3) and (tmp_path / "07_01.bvh").is_file()

    ns = {"masks": masks}
    track = track.replace('"runs/walking/model.pt"', repr(str(walk_model_path))).replace("(480, 640)", repr(tuple(masks.shape[-2:])))
    exec(compile(track, "library.md", "exec"), ns)
    assert ns["refined"].n_frames == len(masks) and len(ns["ious"]) == len(masks)

    save_bank(walk_run_bank, tmp_path / "bank.pt")
    exec(compile(bank.replace('"runs/activities/model.pt"', repr(str(tmp_path / "bank.pt"))), "library.md", "exec"), ns)
    assert ns["res"].main_name in ("walking", "running") and ns["walking_track"].n_frames == len(masks)
    small = levels.replace("LevelSettings(trials=4, frames=40)", "LevelSettings(trials=1, frames=12, particles=48)")
    assert small != levels
    exec(compile(small, "library.md", "exec"), ns)
    assert ns["bank"].levels == ns["found"].levels and ns["res"].levels == ns["found"].levels
    assert ns["res"].verdict in ("walking", "running", "unknown")


def test_library_page_run_example_writes_what_track_py_writes(walk_model_path, real_root, tmp_path, monkeypatch):
    from motionbase.vision import load_weizmann_masks, save_mask_folder

    for name in ("a", "b"):
        save_mask_folder(load_weizmann_masks(real_root / "weizmann/original_masks.mat", "daria_walk")[:5],
                         tmp_path / "in" / name)
    run = _python_blocks(REPO / "docs/library.md")[4]
    monkeypatch.chdir(tmp_path)
    run = run.replace('"runs/walking/model.pt"', repr(str(walk_model_path))).replace('"path/to/a"', '"in/a"')
    exec(compile(run.replace('"path/to/b"', '"in/b"').replace("particles=300", "particles=20"), "library.md", "exec"), {})
    for name in ("a", "b"):
        out = tmp_path / "runs/mine" / name
        assert {"poses.npz", "motion.bvh", "summary.json", "viewer.html"} <= {p.name for p in out.iterdir()}
        assert not (out / "overlay.mp4").exists()  # overlay=False


def test_library_page_training_example_runs(cmu_root, tmp_path, monkeypatch):
    train = _python_blocks(REPO / "docs/library.md")[-1]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MOTIONBASE_DATA", str(cmu_root))
    train = train.replace('"configs/walking.yaml"', repr(str(REPO / "configs/walking.yaml")))
    train = train.replace('["model.n_components=4"]', '["model.n_components=4", "data.trials=[16_15]", "dynamics.fine_tune=false"]')
    train = train.replace('out=Path("runs/walk4")', 'out=Path("runs/walk4"), progress=False')
    exec(compile(train, "library.md", "exec"), {})
    assert (tmp_path / "runs/walk4/model.pt").is_file()
