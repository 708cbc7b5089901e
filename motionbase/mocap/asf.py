"""Acclaim ASF skeleton files: reader and writer.

The reader keeps every value of the file (units, root, bone data, hierarchy) in a frozen
:class:`AsfData`; :func:`save_asf` writes it back so that read → write → read gives identical values.
:func:`load_asf` builds the differentiable :class:`~motionbase.body.skeleton.Skeleton` from it.

Errors are always :class:`~motionbase.mocap.errors.MocapFormatError` with file, line and what was
expected.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from motionbase.errors import DataNotFoundError, InputError
from motionbase.mocap.errors import MocapFormatError

if TYPE_CHECKING:  # pragma: no cover
    from motionbase.body.skeleton import Skeleton

__all__ = [
    "AsfBone", "AsfRoot", "AsfData", "parse_asf", "read_asf", "save_asf", "format_asf", "load_asf",
    "amc_channel_layout", "amc_channel_names",
]

#: Degrees of freedom a bone may list in its ``dof`` line.
BONE_DOFS = ("rx", "ry", "rz", "tx", "ty", "tz", "l")
#: Channels the root may list in its ``order`` line.
ROOT_CHANNELS = ("TX", "TY", "TZ", "RX", "RY", "RZ")
#: Sections that must be present.
REQUIRED_SECTIONS = (":units", ":root", ":bonedata", ":hierarchy")
#: An integer as the formats write it: optional minus sign and ASCII digits only (``str.isdigit``
#: also accepts "²" and other characters that ``int`` rejects).
_ASCII_INT = re.compile(r"-?[0-9]+")


@dataclass(frozen=True)
class AsfBone:
    """One ``begin … end`` block of ``:bonedata``.

    ``direction`` is the unit vector of the bone in the world frame of the rest pose, ``length`` in
    ASF units, ``axis`` the three angles of the bone's local frame C (in the file's angle unit) with
    their rotation order ``axis_order`` (e.g. ``"XYZ"``), ``dof`` the channels in file order and
    ``limits`` one (low, high) pair per dof.
    """

    id: int
    name: str
    direction: tuple[float, float, float]
    length: float
    axis: tuple[float, float, float]
    axis_order: str
    dof: tuple[str, ...] = ()
    limits: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class AsfRoot:
    """The ``:root`` section: channel ``order``, ``axis`` order, rest ``position`` and ``orientation``."""

    order: tuple[str, ...]
    axis: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float]


@dataclass(frozen=True)
class AsfData:
    """Everything an ASF file says.

    Attributes:
        name: the ``:name`` value.
        version: the ``:version`` value.
        units: the ``:units`` entries as strings (e.g. ``{"mass": "1.0", "length": "0.45", "angle": "deg"}``).
        documentation: the free text of ``:documentation`` (lines without the leading indentation).
        root: the root definition.
        bones: the bones in file order.
        hierarchy: ``(parent, children)`` pairs in file order.
        path: the file the data came from (``"<string>"`` when parsed from text).
    """

    name: str
    version: str
    units: dict[str, str]
    documentation: tuple[str, ...]
    root: AsfRoot
    bones: tuple[AsfBone, ...]
    hierarchy: tuple[tuple[str, tuple[str, ...]], ...]
    path: str = field(default="<string>", compare=False)

    @property
    def length_unit(self) -> float:
        """The ``length`` of ``:units`` (CMU: 0.45); 1.0 when absent."""
        return float(self.units.get("length", "1.0"))

    @property
    def metres_per_unit(self) -> float:
        """Metres per ASF length unit: ``0.0254 / length`` (one unit is 1/length inch)."""
        # m = value · 0.0254 / length   (ASF lengths are in 1/length inch)
        return 0.0254 / self.length_unit

    @property
    def angles_in_degrees(self) -> bool:
        """True when ``:units angle`` is ``deg`` (the default of the format)."""
        return self.units.get("angle", "deg").lower().startswith("deg")

    def bone(self, name: str) -> AsfBone:
        """The bone called ``name`` (KeyError with the known names otherwise)."""
        for b in self.bones:
            if b.name == name:
                return b
        raise KeyError(f"no bone {name!r}; bones are {[b.name for b in self.bones]}")

    def parents(self) -> dict[str, str]:
        """Map each bone name to its parent's name (``"root"`` for the root's children)."""
        out: dict[str, str] = {}
        for parent, children in self.hierarchy:
            for c in children:
                out[c] = parent
        return out


# ----------------------------------------------------------------------------------------- parsing


def ascii_int(token: str) -> int | None:
    """``int(token)`` for an integer written with ASCII digits; ``None`` for anything else.

    ``None`` also for integers too long for ``int`` (more than ``sys.get_int_max_str_digits()``
    digits), which no motion-capture file has.
    """
    if _ASCII_INT.fullmatch(token) is None:
        return None
    try:
        return int(token)
    except ValueError:  # beyond Python's limit on digits of int(str)
        return None


class _Lines:
    """Iterator over (line number, stripped text) that skips comments and blank lines."""

    def __init__(self, text: str, path: str):
        self.path = path
        raw = text.splitlines()
        self.items = [(i + 1, ln.strip()) for i, ln in enumerate(raw)]
        self.items = [(n, s) for n, s in self.items if s and not s.startswith("#")]
        self.pos = 0

    def peek(self) -> tuple[int, str] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, expected: str) -> tuple[int, str]:
        if self.pos >= len(self.items):
            last = self.items[-1][0] if self.items else None
            raise MocapFormatError(self.path, last, f"unexpected end of file, expected {expected}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def __iter__(self) -> Iterator[tuple[int, str]]:
        while self.pos < len(self.items):
            yield self.next("a line")


def _floats(tokens: list[str], count: int, path: str, line: int, what: str) -> tuple[float, ...]:
    if len(tokens) != count:
        raise MocapFormatError(path, line, f"{what}: expected {count} numbers, got {len(tokens)} ({' '.join(tokens)!r})")
    try:
        values = tuple(float(t) for t in tokens)
    except ValueError:
        raise MocapFormatError(path, line, f"{what}: expected {count} numbers, got {' '.join(tokens)!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise MocapFormatError(path, line, f"{what}: expected finite numbers, got {' '.join(tokens)!r}")
    return values


def _parse_limit(token_text: str, path: str, line: int) -> tuple[float, float]:
    inner = token_text.replace("(", " ").replace(")", " ").split()
    if len(inner) != 2:
        raise MocapFormatError(path, line, f"a limit '(low high)', got {token_text!r}")
    try:
        lo, hi = (float(t) for t in inner)  # float() accepts 'inf' / '-inf' as ASF files use them
    except ValueError:
        raise MocapFormatError(path, line, f"a limit '(low high)' of numbers, got {token_text!r}") from None
    return lo, hi


def _is_section(text: str) -> bool:
    return text.startswith(":")


def _parse_bone(lines: _Lines, begin_line: int, path: str) -> AsfBone:
    values: dict[str, object] = {}
    limits: list[tuple[float, float]] = []
    limits_line = begin_line
    while True:
        n, s = lines.next("'end' closing the bone block opened at line %d" % begin_line)
        if _is_section(s):
            raise MocapFormatError(path, n, f"'end' closing the bone block opened at line {begin_line}, got section {s!r}")
        tok = s.split()
        key = tok[0].lower()
        if key == "end":
            break
        if key == "begin":
            raise MocapFormatError(path, n, f"'end' closing the bone block opened at line {begin_line}, got 'begin'")
        if key == "id":
            bone_id = ascii_int(tok[1]) if len(tok) == 2 else None
            if bone_id is None:
                raise MocapFormatError(path, n, f"'id <integer>', got {s!r}")
            values["id"] = bone_id
        elif key == "name":
            if len(tok) != 2:
                raise MocapFormatError(path, n, f"'name <bone>', got {s!r}")
            values["name"] = tok[1]
        elif key == "direction":
            values["direction"] = _floats(tok[1:], 3, path, n, "direction")
        elif key == "length":
            (length,) = _floats(tok[1:], 1, path, n, "length")
            if length < 0:
                raise MocapFormatError(path, n, f"a non-negative length, got {length}")
            values["length"] = length
        elif key == "axis":
            if len(tok) != 5:
                raise MocapFormatError(path, n, f"'axis a b c ORDER', got {s!r}")
            values["axis"] = _floats(tok[1:4], 3, path, n, "axis")
            order = tok[4].upper()
            if sorted(order) != ["X", "Y", "Z"]:
                raise MocapFormatError(path, n, f"an axis order made of X, Y, Z, got {tok[4]!r}")
            values["axis_order"] = order
        elif key == "dof":
            dofs = tuple(t.lower() for t in tok[1:])
            bad = [d for d in dofs if d not in BONE_DOFS]
            if not dofs or bad or len(set(dofs)) != len(dofs):
                raise MocapFormatError(path, n, f"'dof' followed by distinct names from {BONE_DOFS}, got {s!r}")
            values["dof"] = dofs
        elif key == "limits":
            limits_line = n
            limits.append(_parse_limit(s[len(tok[0]):].strip(), path, n))
            # further limits follow one per line, each starting with '('
            while (nxt := lines.peek()) is not None and nxt[1].startswith("("):
                ln, ls = lines.next("a limit")
                limits.append(_parse_limit(ls, path, ln))
        elif s.startswith("("):
            raise MocapFormatError(path, n, f"a limit only after 'limits', got {s!r}")
        # other keywords (bodymass, cofmass, …) are legal ASF extensions we do not need: skipped.
    for req in ("id", "name", "direction", "length", "axis"):
        if req not in values:
            raise MocapFormatError(path, begin_line, f"bone block starting here is missing '{req}'")
    dof = values.get("dof", ())
    if limits and len(limits) != len(dof):
        raise MocapFormatError(path, limits_line, f"{len(dof)} limits (one per dof), got {len(limits)}")
    return AsfBone(
        id=values["id"],  # type: ignore[arg-type]
        name=values["name"],  # type: ignore[arg-type]
        direction=values["direction"],  # type: ignore[arg-type]
        length=values["length"],  # type: ignore[arg-type]
        axis=values["axis"],  # type: ignore[arg-type]
        axis_order=values["axis_order"],  # type: ignore[arg-type]
        dof=dof,  # type: ignore[arg-type]
        limits=tuple(limits),
    )


def parse_asf(text: str, path: str | Path = "<string>") -> AsfData:
    """Parse the text of an ASF file.

    Accepts LF and CRLF line endings, ``#`` comments and blank lines.

    Raises:
        MocapFormatError: on any malformed input, with file, line and what was expected.
    """
    path = str(path)
    lines = _Lines(text, path)
    name, version = "", ""
    units: dict[str, str] = {}
    doc: list[str] = []
    root: AsfRoot | None = None
    bones: list[AsfBone] = []
    hierarchy: list[tuple[str, tuple[str, ...]]] = []
    hierarchy_lines: list[int] = []
    seen: dict[str, int] = {}
    bone_lines: dict[str, int] = {}

    while (item := lines.peek()) is not None:
        n, s = lines.next("a section")
        if not _is_section(s):
            raise MocapFormatError(path, n, f"a section keyword such as ':root', got {s!r}")
        tok = s.split()
        sec = tok[0].lower()
        if sec in seen and sec in REQUIRED_SECTIONS + (":name", ":version"):
            raise MocapFormatError(path, n, f"one {sec} section, but it was already given at line {seen[sec]}")
        seen[sec] = n
        if sec == ":version":
            version = " ".join(tok[1:])
        elif sec == ":name":
            name = " ".join(tok[1:])
        elif sec == ":units":
            while (nx := lines.peek()) is not None and not _is_section(nx[1]):
                un, us = lines.next("a unit")
                ut = us.split()
                if len(ut) != 2:
                    raise MocapFormatError(path, un, f"'<unit> <value>' in :units, got {us!r}")
                units[ut[0].lower()] = ut[1]
            if "length" in units:
                try:
                    lv = float(units["length"])
                except ValueError:
                    lv = float("nan")
                if not (lv > 0 and math.isfinite(lv)):
                    raise MocapFormatError(path, n, f"a positive ':units length', got {units['length']!r}")
            if "angle" in units and units["angle"].lower() not in ("deg", "rad"):
                raise MocapFormatError(path, n, f"':units angle' deg or rad, got {units['angle']!r}")
        elif sec == ":documentation":
            while (nx := lines.peek()) is not None and not _is_section(nx[1]):
                doc.append(lines.next("documentation")[1])
        elif sec == ":root":
            fields: dict[str, object] = {}
            while (nx := lines.peek()) is not None and not _is_section(nx[1]):
                rn, rs = lines.next("a root field")
                rt = rs.split()
                key = rt[0].lower()
                if key == "order":
                    order = tuple(t.upper() for t in rt[1:])
                    if not order or any(t not in ROOT_CHANNELS for t in order) or len(set(order)) != len(order):
                        raise MocapFormatError(path, rn, f"'order' of distinct channels from {ROOT_CHANNELS}, got {rs!r}")
                    fields["order"] = order
                elif key == "axis":
                    if len(rt) != 2 or sorted(rt[1].upper()) != ["X", "Y", "Z"]:
                        raise MocapFormatError(path, rn, f"'axis' with an order of X, Y, Z, got {rs!r}")
                    fields["axis"] = rt[1].upper()
                elif key == "position":
                    fields["position"] = _floats(rt[1:], 3, path, rn, "root position")
                elif key == "orientation":
                    fields["orientation"] = _floats(rt[1:], 3, path, rn, "root orientation")
                else:
                    raise MocapFormatError(path, rn, f"one of order/axis/position/orientation in :root, got {rt[0]!r}")
            for req in ("order", "axis", "position", "orientation"):
                if req not in fields:
                    raise MocapFormatError(path, n, f":root is missing '{req}'")
            root = AsfRoot(**fields)  # type: ignore[arg-type]
        elif sec == ":bonedata":
            while (nx := lines.peek()) is not None and not _is_section(nx[1]):
                bn, bs = lines.next("'begin'")
                if bs.split()[0].lower() != "begin":
                    raise MocapFormatError(path, bn, f"'begin' of a bone block, got {bs!r}")
                bone = _parse_bone(lines, bn, path)
                if bone.name == "root" or bone.name in bone_lines:
                    raise MocapFormatError(path, bn, f"a new bone name, but {bone.name!r} is defined twice")
                bone_lines[bone.name] = bn
                bones.append(bone)
        elif sec == ":hierarchy":
            hn, hs = lines.next("'begin' of :hierarchy")
            if hs.lower() != "begin":
                raise MocapFormatError(path, hn, f"'begin' after :hierarchy, got {hs!r}")
            while True:
                hn, hs = lines.next("'end' closing :hierarchy")
                if hs.lower() == "end":
                    break
                if _is_section(hs):
                    raise MocapFormatError(path, hn, f"'end' closing :hierarchy, got section {hs!r}")
                ht = hs.split()
                if len(ht) < 2:
                    raise MocapFormatError(path, hn, f"'<parent> <child> …' in :hierarchy, got {hs!r}")
                hierarchy.append((ht[0], tuple(ht[1:])))
                hierarchy_lines.append(hn)
        else:
            raise MocapFormatError(path, n, f"a known section (:version :name :units :documentation :root :bonedata :hierarchy), got {tok[0]!r}")

    for sec in REQUIRED_SECTIONS:
        if sec not in seen:
            raise MocapFormatError(path, None, f"missing section {sec}")
    if root is None:  # ':root' present but empty is caught above; this keeps type checkers honest
        raise MocapFormatError(path, None, "missing section :root")

    # the hierarchy must be a tree over root + defined bones
    defined = set(bone_lines)
    parent_of: dict[str, str] = {}
    for (parent, children), hn in zip(hierarchy, hierarchy_lines):
        if parent != "root" and parent not in defined:
            raise MocapFormatError(path, hn, f"a bone defined in :bonedata, but the hierarchy names {parent!r}")
        for c in children:
            if c not in defined:
                raise MocapFormatError(path, hn, f"a bone defined in :bonedata, but the hierarchy names {c!r}")
            if c in parent_of:
                raise MocapFormatError(path, hn, f"one parent per bone, but {c!r} already has parent {parent_of[c]!r}")
            parent_of[c] = parent
    for b in bones:
        if b.name not in parent_of:
            raise MocapFormatError(path, bone_lines[b.name], f"bone {b.name!r} to appear in :hierarchy")
        seen_chain = {b.name}
        p = parent_of[b.name]
        while p != "root":
            if p in seen_chain:
                raise MocapFormatError(path, bone_lines[b.name], f"a tree, but the hierarchy has a cycle through {p!r}")
            seen_chain.add(p)
            p = parent_of[p]
    return AsfData(
        name=name,
        version=version,
        units=units,
        documentation=tuple(doc),
        root=root,
        bones=tuple(bones),
        hierarchy=tuple(hierarchy),
        path=path,
    )


def read_asf(path: str | Path) -> AsfData:
    """Read an ASF file into :class:`AsfData` (see :func:`parse_asf`).

    Raises:
        DataNotFoundError: the file does not exist.
        InputError: it cannot be read (a folder, no permission); the message names it.
        MocapFormatError: it is not a valid ASF file.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="latin-1")
    except FileNotFoundError:
        raise DataNotFoundError(f"ASF file not found: {p}") from None
    except OSError as e:  # a folder, no permission, an I/O error
        raise InputError(f"cannot read ASF file {p}: {e.strerror or e}") from None
    return parse_asf(text, p)


def load_asf(path: str | Path) -> "Skeleton":
    """Read an ASF file and build its differentiable :class:`~motionbase.body.skeleton.Skeleton`."""
    from motionbase.body.skeleton import Skeleton

    return Skeleton(read_asf(path))


# ----------------------------------------------------------------------------------------- writing


def _num(v: float) -> str:
    """Shortest text that reads back as exactly ``v``."""
    return repr(float(v))


def format_asf(data: AsfData) -> str:
    """The text of an ASF file for ``data`` (read back by :func:`parse_asf` to identical values)."""
    out = [f":version {data.version}" if data.version else ":version 1.10"]
    out.append(f":name {data.name}" if data.name else ":name motionbase")
    out.append(":units")
    out += [f"  {k} {v}" for k, v in data.units.items()]
    if data.documentation:
        out.append(":documentation")
        out += [f"  {d}" for d in data.documentation]
    r = data.root
    out += [
        ":root",
        "   order " + " ".join(r.order),
        f"   axis {r.axis}",
        "   position " + " ".join(_num(v) for v in r.position),
        "   orientation " + " ".join(_num(v) for v in r.orientation),
        ":bonedata",
    ]
    for b in data.bones:
        out += [
            "  begin",
            f"     id {b.id}",
            f"     name {b.name}",
            "     direction " + " ".join(_num(v) for v in b.direction),
            f"     length {_num(b.length)}",
            "     axis " + " ".join(_num(v) for v in b.axis) + f" {b.axis_order}",
        ]
        if b.dof:
            out.append("    dof " + " ".join(b.dof))
        for i, (lo, hi) in enumerate(b.limits):
            out.append(("    limits " if i == 0 else "           ") + f"({_num(lo)} {_num(hi)})")
        out.append("  end")
    out += [":hierarchy", "  begin"]
    out += [f"    {p} " + " ".join(c) for p, c in data.hierarchy]
    out.append("  end")
    return "\n".join(out) + "\n"


def save_asf(data: "AsfData | Skeleton", path: str | Path) -> Path:
    """Write ``data`` (an :class:`AsfData` or a Skeleton built from one) as an ASF file."""
    asf = data if isinstance(data, AsfData) else data.asf
    p = Path(path)
    p.write_text(format_asf(asf), encoding="latin-1")
    return p


# ----------------------------------------------------------------------------------- channel layout


def amc_channel_layout(data: AsfData) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """The AMC channels of a skeleton: ``(bone, dofs)`` for the root and each bone with DOFs.

    The root comes first with its ``order`` channels (lower-cased, e.g. ``tx ty tz rx ry rz``), then
    the bones in ASF ``:bonedata`` order with their ``dof`` channels in file order. This is the
    column order of every ``(T, C)`` pose tensor in motionbase (C = 62 for CMU skeletons).
    """
    layout = [("root", tuple(c.lower() for c in data.root.order))]
    layout += [(b.name, b.dof) for b in data.bones if b.dof]
    return tuple(layout)


def amc_channel_names(data: AsfData) -> tuple[str, ...]:
    """Names ``"bone.dof"`` of the AMC channels in :func:`amc_channel_layout` order."""
    return tuple(f"{bone}.{d}" for bone, dofs in amc_channel_layout(data) for d in dofs)
