"""ASF/AMC readers and writers on the real CMU data, their error paths and a fuzzer."""
from __future__ import annotations

import random
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from motionbase.errors import ConfigError, DataNotFoundError, InputError, ShapeError
from motionbase.mocap import (
    MocapFormatError,
    amc_channel_names,
    format_amc,
    format_asf,
    load_amc,
    parse_amc,
    parse_asf,
    read_asf,
    save_amc,
    save_asf,
)
from tests._ref.numpy_fk import read_amc_frames


def all_trials(cmu_root: Path):
    for asf in sorted((cmu_root / "subjects").glob("*/*.asf")):
        yield asf, sorted(asf.parent.glob("*.amc"))


def tsv_counts(cmu_root: Path) -> tuple[int, int]:
    """(skeletons, AMC trials) as ``trials.tsv`` lists them (its ``kind`` column)."""
    lines = (cmu_root / "trials.tsv").read_text().splitlines()
    kind = lines[0].split("\t").index("kind")
    kinds = [line.split("\t")[kind] for line in lines[1:] if line.strip()]
    return kinds.count("asf"), kinds.count("amc")


def test_every_cmu_file_loads(cmu_root):
    n_asf = n_amc = 0
    for asf_path, amcs in all_trials(cmu_root):
        asf = read_asf(asf_path)
        n_asf += 1
        assert len(asf.bones) == 30
        assert len(amc_channel_names(asf)) == 62
        for amc in amcs:
            m = load_amc(amc, asf)
            n_amc += 1
            assert m.poses.dtype == torch.float64 and m.poses.shape[1] == 62
            assert m.first_frame == 1 and m.fps == 120.0
            assert torch.isfinite(m.poses).all()
    # every file trials.tsv lists is there and loads (15 skeletons and 139 trials when written)
    assert (n_asf, n_amc) == tsv_counts(cmu_root)
    assert n_asf >= 13 and n_amc >= 130


def test_frame_counts_match_trials_tsv(cmu_root):
    rows = (cmu_root / "trials.tsv").read_text().splitlines()
    header = rows[0].split("\t")
    col_file, col_frames = header.index("file"), header.index("frames")
    checked = 0
    for row in rows[1:]:
        cells = row.split("\t")
        if not cells[col_file].endswith(".amc"):
            continue
        amc = cmu_root / cells[col_file]
        asf = amc.parent / (amc.parent.name + ".asf")
        assert load_amc(amc, read_asf(asf)).n_frames == int(cells[col_frames]), amc
        checked += 1
        if checked == 12:
            break
    assert checked == 12


def test_values_equal_an_independent_reader(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    m = load_amc(cmu_root / "subjects/07/07_01.amc", asf)
    frames = read_amc_frames(cmu_root / "subjects/07/07_01.amc", 5)
    for t, fr in enumerate(frames):
        for bone, vals in fr.items():
            names = [n for n in m.channel_names if n.startswith(bone + ".")]
            assert [m.channel(n)[t].item() for n in names] == vals


def test_asf_fields(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    assert asf.units == {"mass": "1.0", "length": "0.45", "angle": "deg"}
    assert asf.metres_per_unit == pytest.approx(0.0254 / 0.45)
    assert asf.root.order == ("TX", "TY", "TZ", "RX", "RY", "RZ") and asf.root.axis == "XYZ"
    lfemur = asf.bone("lfemur")
    assert lfemur.id == 2 and lfemur.dof == ("rx", "ry", "rz")
    assert lfemur.axis == (0.0, 0.0, 20.0) and lfemur.axis_order == "XYZ"
    assert lfemur.limits == ((-160.0, 20.0), (-70.0, 70.0), (-60.0, 70.0))
    assert asf.parents()["lfemur"] == "lhipjoint" and asf.parents()["lowerback"] == "root"


def test_crlf_and_lf_parse_identically(cmu_root):
    path = cmu_root / "subjects/03/03.asf"  # a CRLF file
    raw = path.read_bytes()
    assert b"\r\n" in raw
    crlf = parse_asf(raw.decode("latin-1"))
    lf = parse_asf(raw.decode("latin-1").replace("\r\n", "\n"))
    assert crlf == lf


def test_asf_round_trip_is_exact(cmu_root, tmp_path):
    for asf_path, _ in all_trials(cmu_root):
        asf = read_asf(asf_path)
        out = save_asf(asf, tmp_path / asf_path.name)
        again = read_asf(out)
        assert again == asf
        assert format_asf(again) == format_asf(asf)


@pytest.mark.parametrize("trial", ["07_01", "03_02", "127_03", "35_17", "16_11"])
def test_amc_round_trip_is_exact(cmu_root, tmp_path, trial):
    subj = trial.split("_")[0]
    asf = read_asf(cmu_root / f"subjects/{subj}/{subj}.asf")
    m = load_amc(cmu_root / f"subjects/{subj}/{trial}.amc", asf)
    again = load_amc(save_amc(m, tmp_path / "x.amc", asf), asf)
    assert torch.equal(again.poses, m.poses)
    assert again.channel_names == m.channel_names


def test_any_bone_order_comments_blank_lines(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    text = (cmu_root / "subjects/07/07_01.amc").read_text()
    ref = parse_amc(text, asf)
    lines = text.splitlines()
    rng = random.Random(0)
    out, block = [], []
    for ln in lines:
        if ln.strip().isdigit():
            rng.shuffle(block)
            out += block + ["", "# a comment"]
            block = []
            out.append(ln)
        elif ln.startswith(("#", ":")):
            out.append(ln)
        else:
            block.append(ln)
    rng.shuffle(block)
    out += block
    assert torch.equal(parse_amc("\r\n".join(out), asf).poses, ref.poses)


def test_radians_header_is_converted(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    deg = load_amc(cmu_root / "subjects/07/07_01.amc", asf).frames(0, 2)
    text = format_amc(deg, asf).replace(":DEGREES", ":RADIANS")
    rad = parse_amc(text, asf)
    rot = torch.tensor([not n.endswith(("tx", "ty", "tz")) for n in deg.channel_names])
    torch.testing.assert_close(rad.poses[:, rot], torch.rad2deg(deg.poses[:, rot]))
    torch.testing.assert_close(rad.poses[:, ~rot], deg.poses[:, ~rot])


def test_motion_frames_and_resample(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    m = load_amc(cmu_root / "subjects/07/07_01.amc", asf)
    part = m.frames(10, 20)
    assert part.n_frames == 10 and part.first_frame == 11
    assert torch.equal(part.poses, m.poses[10:20])
    sub = m.resample(30.0)
    assert sub.fps == 30.0 and torch.equal(sub.poses, m.poses[::4])
    r25 = m.resample(25.0)
    # frame k of the 25 fps motion sits at 120/25·k = 4.8 k source frames: linear interpolation
    k = 3
    pos = 4.8 * k
    i0 = int(pos)
    w = pos - i0
    col = m.channel_names.index("lfemur.rx")
    want = (1 - w) * m.poses[i0, col] + w * m.poses[i0 + 1, col]
    assert r25.poses[k, col].item() == pytest.approx(want.item(), abs=1e-9)
    with pytest.raises(ValueError, match="empty"):
        m.frames(5, 5)
    with pytest.raises(ValueError, match="fps must be positive"):
        m.resample(0)
    with pytest.raises(KeyError, match="no channel"):
        m.channel("nose.rx")


def test_resample_unwraps_angles():
    from motionbase.mocap import Motion

    names = ("root.rx", "root.tx")
    poses = torch.tensor([[170.0, 0.0], [-170.0, 1.0], [-150.0, 2.0]], dtype=torch.float64)
    m = Motion(poses=poses, channel_names=names, fps=2.0)
    r = m.resample(4.0)
    # halfway between 170 and -170 going the short way is 180, not 0
    assert r.poses[1, 0].item() == pytest.approx(180.0)
    assert r.poses[1, 1].item() == pytest.approx(0.5)


# ------------------------------------------------------------------------------------ error paths

MINI_ASF = """:version 1.10
:name mini
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
    dof rx rz
    limits (-10 10)
           (-inf inf)
  end
  begin
     id 2
     name b
     direction 1 0 0
     length 1
     axis 0 0 90 XYZ
  end
:hierarchy
  begin
    root a
    a b
  end
"""

MINI_AMC = """#!OML:ASF mini
:FULLY-SPECIFIED
:DEGREES
1
root 0 1 2 3 4 5
a 10 20
2
a 11 21
root 0 1 2 3 4 6
"""


def test_mini_files_parse():
    asf = parse_asf(MINI_ASF)
    assert asf.bone("a").limits == ((-10.0, 10.0), (float("-inf"), float("inf")))
    m = parse_amc(MINI_AMC, asf)
    assert m.channel_names == ("root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz", "a.rx", "a.rz")
    assert m.poses[1].tolist() == [0, 1, 2, 3, 4, 6, 11, 21]


@pytest.mark.parametrize(
    "old,new,line,match",
    [
        (":hierarchy", ":hierarchyX", 30, "known section"),
        ("     length 2\n", "     length two\n", 17, "length: expected 1 numbers"),
        ("     direction 0 1 0\n", "     direction 0 1\n", 16, "direction: expected 3 numbers"),
        ("    a b\n", "    a c\n", 33, "hierarchy names 'c'"),
        ("    dof rx rz\n", "    dof rx rq\n", 19, "'dof' followed by distinct names"),
        ("           (-inf inf)\n", "", 20, "2 limits"),
        ("   axis XYZ\n", "   axis XYW\n", 9, "'axis' with an order of X, Y, Z"),
        ("  end\n  begin\n     id 2", "  begin\n     id 2", 22, "'end' closing the bone block opened at line 13"),
    ],
)
def test_asf_errors_name_file_line_and_expectation(old, new, line, match):
    assert old in MINI_ASF
    text = MINI_ASF.replace(old, new, 1)
    with pytest.raises(MocapFormatError, match=match) as info:
        parse_asf(text, "mini.asf")
    assert info.value.path == "mini.asf"
    assert info.value.line == line
    assert str(info.value).startswith(f"mini.asf:{line}: ")


@pytest.mark.parametrize("section", [":units", ":root", ":bonedata", ":hierarchy"])
def test_asf_missing_section(section):
    lines = MINI_ASF.splitlines(keepends=True)
    start = next(i for i, ln in enumerate(lines) if ln.startswith(section))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith(":")), len(lines))
    text = "".join(lines[:start] + lines[end:])
    with pytest.raises(MocapFormatError, match=f"missing section {section}|hierarchy|bone 'a' to appear"):
        parse_asf(text, "mini.asf")


def test_asf_missing_section_message():
    text = MINI_ASF.split(":hierarchy")[0]
    with pytest.raises(MocapFormatError, match=r"mini.asf: missing section :hierarchy"):
        parse_asf(text, "mini.asf")


def test_asf_bone_outside_hierarchy():
    text = MINI_ASF.replace("    a b\n", "")
    with pytest.raises(MocapFormatError, match=r"bone 'b' to appear in :hierarchy"):
        parse_asf(text, "mini.asf")


@pytest.mark.parametrize(
    "old,new,line,match",
    [
        ("a 10 20\n", "a 10\n", 6, "2 values for 'a', got 1"),
        ("a 10 20\n", "a 10 x\n", 6, "2 numbers for 'a', got '10 x'"),
        ("a 10 20\n", "a 10 20\nq 1\n", 7, "got 'q', which is not in the ASF"),
        ("a 10 20\n", "a 10 20\nb 1\n", 7, "got 'b', which has no DOFs in the ASF"),
        ("2\n", "3\n", 7, "frame number 2, got 3"),
        ("a 10 20\n2\n", "2\n", 6, r"frame 1 \(started at line 4\) to list every DOF bone; missing \['a'\]"),
        ("a 10 20\n", "a 10 20\na 1 2\n", 7, "'a' repeats in frame 1"),
        ("1\nroot", "root", 4, "a frame number before bone data"),
        ("a 11 21\n", "a 11 21\n:DEGREES\n", 9, "after the first frame"),
        ("a 10 20\n", "a 10 nan\n", 6, "finite numbers"),
    ],
)
def test_amc_errors_name_file_line_and_expectation(old, new, line, match):
    asf = parse_asf(MINI_ASF)
    assert old in MINI_AMC
    with pytest.raises(MocapFormatError, match=match) as info:
        parse_amc(MINI_AMC.replace(old, new, 1), asf, "mini.amc")
    assert (info.value.path, info.value.line) == ("mini.amc", line)


def test_amc_truncated_last_frame():
    asf = parse_asf(MINI_ASF)
    with pytest.raises(MocapFormatError, match=r"frame 2 .* missing \['root'\]"):
        parse_amc(MINI_AMC.rsplit("root", 1)[0], asf, "mini.amc")


def test_amc_without_frames():
    with pytest.raises(MocapFormatError, match="at least one frame"):
        parse_amc(":FULLY-SPECIFIED\n:DEGREES\n", parse_asf(MINI_ASF))


def test_missing_files_raise_data_not_found(tmp_path):
    with pytest.raises(DataNotFoundError, match="ASF file not found"):
        read_asf(tmp_path / "none.asf")
    with pytest.raises(DataNotFoundError, match="AMC file not found"):
        load_amc(tmp_path / "none.amc", parse_asf(MINI_ASF))


@pytest.mark.parametrize("token", ["\u00b2", "-\u00b3", "1\u00b9", "9" * 5000, "\u0663", "+1"])
def test_asf_id_must_be_an_ascii_integer(token):
    """'²' passes str.isdigit() but not int(); a 5000-digit id passes both checks but int() refuses
    it (Python's limit on digits): each is a MocapFormatError at the id line, not a ValueError."""
    text = MINI_ASF.replace("     id 1\n", f"     id {token}\n", 1)
    with pytest.raises(MocapFormatError, match="'id <integer>'") as info:
        parse_asf(text, "mini.asf")
    assert (info.value.path, info.value.line) == ("mini.asf", 14)


def test_asf_negative_id_still_reads():
    assert parse_asf(MINI_ASF.replace("     id 1\n", "     id -1\n", 1)).bone("a").id == -1


@pytest.mark.parametrize(
    "frame,line,match",
    [
        ("\u00b2", 7, r"a bone with DOFs, got '\u00b2', which is not in the ASF"),
        ("9" * 5000, 7, "a frame number, got a 5000-digit number"),
    ],
)
def test_amc_frame_number_must_be_an_ascii_integer(frame, line, match):
    asf = parse_asf(MINI_ASF)
    with pytest.raises(MocapFormatError, match=match) as info:
        parse_amc(MINI_AMC.replace("2\n", f"{frame}\n", 1), asf, "mini.amc")
    assert (info.value.path, info.value.line) == ("mini.amc", line)


def test_amc_leading_superscript_is_not_a_frame_number():
    with pytest.raises(MocapFormatError, match="a frame number before bone data, got '\u00b2'"):
        parse_amc(MINI_AMC.replace("1\nroot", "\u00b2\nroot", 1), parse_asf(MINI_ASF), "mini.amc")


def test_unreadable_files_raise_input_error(tmp_path):
    (tmp_path / "x.asf").mkdir()
    (tmp_path / "x.amc").mkdir()
    with pytest.raises(InputError, match=r"cannot read ASF file .*x\.asf"):
        read_asf(tmp_path / "x.asf")
    with pytest.raises(InputError, match=r"cannot read AMC file .*x\.amc"):
        load_amc(tmp_path / "x.amc", parse_asf(MINI_ASF))


@pytest.mark.parametrize("fps", [0, -25.0, float("nan"), float("inf"), "25", True])
def test_resample_rejects_bad_rates_with_a_config_error(fps):
    m = parse_amc(MINI_AMC, parse_asf(MINI_ASF))
    with pytest.raises(ConfigError, match="fps must be positive and finite"):
        m.resample(fps)


def test_empty_frame_range_is_an_input_error():
    m = parse_amc(MINI_AMC, parse_asf(MINI_ASF))
    with pytest.raises(InputError, match="frame range 1:1 of a 2-frame motion is empty"):
        m.frames(1, 1)


def test_format_amc_checks_shape():
    with pytest.raises(ShapeError, match=r"shape \(T, 8\) .* got \(3, 7\)"):
        format_amc(torch.zeros(3, 7), parse_asf(MINI_ASF))


# ---------------------------------------------------------------------------------------- fuzzing


def _mutations():
    garbage = st.sampled_from(["", "(", ")", "begin", "end", ":bonedata", "1", "-", "x y z", "limits (1 2)", "root 1 2",
                               "dof rx", "axis 0 0 0 ABC", ":hierarchy", "lfemur 1 2 3", "99", "nan", "1e999",
                               # str.isdigit() is true for these but int() refuses them (issue #7)
                               "\u00b2", "id \u00b2", "id -\u00b3", "9" * 5000, "id " + "9" * 5000])
    return st.lists(
        st.tuples(st.sampled_from(["truncate", "delete", "insert", "replace"]), st.integers(0, 10_000), garbage),
        min_size=1,
        max_size=4,
    )


def _mutate(lines: list[str], ops) -> str:
    lines = list(lines)
    for op, pos, g in ops:
        i = pos % max(len(lines), 1)
        if op == "truncate":
            lines = lines[:i]
            if lines:
                lines[-1] = lines[-1][: pos % (len(lines[-1]) + 1)]
        elif op == "delete" and lines:
            del lines[i]
        elif op == "insert":
            lines.insert(i, g)
        elif op == "replace" and lines:
            lines[i] = g
    return "\n".join(lines)


@pytest.fixture(scope="module")
def real_asf_lines(cmu_root):
    return (cmu_root / "subjects/07/07.asf").read_text().splitlines()


@pytest.fixture(scope="module")
def real_amc(cmu_root):
    asf = read_asf(cmu_root / "subjects/07/07.asf")
    lines = (cmu_root / "subjects/07/07_01.amc").read_text().splitlines()[: 3 + 30 * 6]
    return asf, lines


def _check_refusal(e: MocapFormatError, path: str, text: str) -> None:
    """A refusal names the file and a line of it (or the whole file)."""
    assert e.path == path
    assert e.line is None or 1 <= e.line <= text.count("\n") + 2, e
    assert str(e).startswith(path)


@settings(max_examples=250, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=_mutations())
def test_fuzzed_asf_raises_only_mocap_format_error(real_asf_lines, ops):
    text = _mutate(real_asf_lines, ops)
    try:
        data = parse_asf(text, "fuzz.asf")
    except MocapFormatError as e:
        _check_refusal(e, "fuzz.asf", text)
        return
    # what is accepted is a skeleton that writes and reads back to the same text
    written = format_asf(data)
    assert format_asf(parse_asf(written, "again.asf")) == written


@settings(max_examples=250, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=_mutations())
def test_fuzzed_amc_raises_only_mocap_format_error(real_amc, ops):
    asf, lines = real_amc
    text = _mutate(lines, ops)
    try:
        motion = parse_amc(text, asf, "fuzz.amc")
    except MocapFormatError as e:
        _check_refusal(e, "fuzz.amc", text)
        return
    written = format_amc(motion, asf)
    assert torch.equal(parse_amc(written, asf, "again.amc").poses, motion.poses)


def _refused_share(parse, lines: list[str], n: int = 200) -> float:
    """The share of ``n`` seeded random mutations of ``lines`` that ``parse`` refuses."""
    rng = random.Random(0)
    ops_pool = ["truncate", "delete", "insert", "replace"]
    garbage = ["(", ")", "begin", "end", ":bonedata", "x y z", "dof rx", "nan", "1e999", "lfemur 1 2 3", "id \u00b2"]
    refused = 0
    for _ in range(n):
        ops = [(rng.choice(ops_pool), rng.randrange(10_000), rng.choice(garbage)) for _ in range(rng.randint(1, 4))]
        try:
            parse(_mutate(lines, ops))
        except MocapFormatError:
            refused += 1
    return refused / n


def test_fuzzed_files_are_mostly_refused(real_asf_lines, real_amc):
    """The fuzzers above pass for a parser that accepts everything; this one does not: most
    random corruptions of a real file are malformed, and the readers must say so."""
    asf, amc_lines = real_amc
    assert _refused_share(lambda t: parse_asf(t, "fuzz.asf"), real_asf_lines) >= 0.9
    assert _refused_share(lambda t: parse_amc(t, asf, "fuzz.amc"), amc_lines) >= 0.9
