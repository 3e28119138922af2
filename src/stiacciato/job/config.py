"""job.toml -> frozen `JobConfig`, strictly: every unknown key is an error naming the file."""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from ..errors import StiacciatoError
from ..files import read_text
from .labelme import MAX_COORD
from .model import PLANE_TYPES, JobConfig, Point, RegionSpec, Segment
from .names import canonical

TOP_KEYS = {"title", "artist", "image", "profile", "segmentation", "perspective", "regions"}
STAGE_TABLES = {"relief", "solid", "gcode"}  # owned and validated by their stages
SEGMENTATION_KEYS = {"labelme", "labels"}
PERSPECTIVE_KEYS = {"lines", "vanishing_point", "auto"}
REGION_KEYS = {"main", "type", "on", "contact", "height", "height_at", "label", "color"}
_HEX = re.compile(r"^#([0-9a-fA-F]{6})$")


def read(path: Path) -> JobConfig:
    """Parse a job.toml. Paths in it are relative to its folder."""
    text = read_text(path, missing="job.toml not found (a job is a folder holding a job.toml)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        line = _toml_line(err)
        raise StiacciatoError(f"malformed TOML: {err}{_quoting_hint(text, line)}", file=path,
                              line=line) from None
    return parse(data, path)


def _toml_line(err: tomllib.TOMLDecodeError) -> int | None:
    m = re.search(r"line (\d+)", str(err))
    return int(m.group(1)) if m else None


_BARE_HEADER = re.compile(r"^\s*\[\s*regions\s*\.\s*([^\]\"'#]*?)\s*\]")
_BARE_ON = re.compile(r"^\s*on\s*=\s*([^\s\"'#][^#]*?)\s*(#.*)?$")


def _quoting_hint(text: str, line: int | None) -> str:
    """How to write the label that broke the line, when it is an unquoted one.

    A TOML bare key is only A-Z, a-z, 0-9, _ and -: [regions.città] or [regions.San Pietro], so
    natural for a painting's figures, fail with tomllib's "Expected ']' at the end of a table
    declaration", which does not say that quotes are the cure; `on = città` fails as an
    "Invalid value".
    """
    lines = text.splitlines()
    if line is None or not 1 <= line <= len(lines):
        return ""
    source = lines[line - 1]
    header = _BARE_HEADER.match(source)
    if header and re.search(r"[^A-Za-z0-9_.-]", header.group(1)):
        label = header.group(1)
        return (f"; a label with a space or a letter outside A-Z, 0-9, _ and - must be quoted: "
                f"[regions.{json.dumps(label, ensure_ascii=False)}]")
    on = _BARE_ON.match(source)
    if on and on.group(1) not in ("true", "false") and not re.match(r"^[-+0-9\[{]", on.group(1)):
        return f"; a label is a quoted string: on = {json.dumps(on.group(1), ensure_ascii=False)}"
    return ""


def parse(data: dict[str, Any], path: Path) -> JobConfig:
    root = path.parent

    def fail(msg: str, region: str | None = None) -> StiacciatoError:
        return StiacciatoError(msg, file=path, region=region)

    _strict(data, TOP_KEYS | STAGE_TABLES, "", fail)
    if "image" not in data:
        raise fail("missing key 'image' (the painting's file name)")
    image = root / _string(data["image"], "image", fail)
    for key in ("title", "artist", "profile"):
        if key in data:
            _string(data[key], key, fail)

    seg = data.get("segmentation")
    if not isinstance(seg, dict):
        raise fail("missing [segmentation] table (labelme = \"regions.json\" or labels = \"regions.png\")")
    _strict(seg, SEGMENTATION_KEYS, "segmentation.", fail)
    if ("labelme" in seg) == ("labels" in seg):
        raise fail("[segmentation] needs exactly one of 'labelme' or 'labels'")
    labelme = root / _string(seg["labelme"], "segmentation.labelme", fail) if "labelme" in seg else None
    labels = root / _string(seg["labels"], "segmentation.labels", fail) if "labels" in seg else None

    persp = data.get("perspective", {})
    if not isinstance(persp, dict):
        raise fail("[perspective] must be a table")
    _strict(persp, PERSPECTIVE_KEYS, "perspective.", fail)
    lines: tuple[Segment, ...] = ()
    if "lines" in persp:
        raw = persp["lines"]
        if not isinstance(raw, list):
            raise fail("perspective.lines must be a list of [[x1, y1], [x2, y2]]")
        lines = tuple(_segment(s, f"perspective.lines[{i}]", fail) for i, s in enumerate(raw))
    vp = _point(persp["vanishing_point"], "perspective.vanishing_point", fail) \
        if "vanishing_point" in persp else None
    if vp is not None and lines:
        raise fail("[perspective] gives both 'lines' and 'vanishing_point': give one")
    auto = persp.get("auto", False)
    if not isinstance(auto, bool):
        raise fail("perspective.auto must be true or false")

    regions_raw = data.get("regions", {})
    if not isinstance(regions_raw, dict):
        raise fail("[regions] must hold one table per region label")
    regions: dict[str, RegionSpec] = {}
    for raw_label, table in regions_raw.items():
        label = canonical(raw_label)
        if label in regions:
            raise fail("has two tables: their labels differ only in how an accent is encoded",
                       label)
        regions[label] = _region(label, table, fail)
    mains = [r.label for r in regions.values() if r.main]
    if len(mains) > 1:
        raise fail(f"{len(mains)} main planes ({', '.join(mains)}): exactly one region has main = true")

    tables = {k: data[k] for k in STAGE_TABLES if k in data}
    for k, v in tables.items():
        if not isinstance(v, dict):
            raise fail(f"[{k}] must be a table")
    return JobConfig(
        path=path, image=image,
        title=data.get("title"), artist=data.get("artist"), profile=data.get("profile"),
        labelme=labelme, labels=labels, lines=lines, vanishing_point=vp, auto_vanishing=auto,
        regions=regions, tables=tables,
    )


def _region(label: str, table: Any, fail) -> RegionSpec:
    if not isinstance(table, dict):
        raise fail("must be a table ([regions.LABEL])", label)
    unknown = sorted(set(table) - REGION_KEYS)
    nested = [k for k in unknown if isinstance(table[k], dict)]
    if nested:   # [regions.St. Jerome] is TOML for the table Jerome inside the table St
        quoted = f'{label}.{nested[0]}'
        raise fail(f"is followed by '.{nested[0]}': a label with a dot or a space must be quoted, "
                   f"[regions.\"{quoted}\"] (or [regions.\"{label}. {nested[0]}\"])", label)
    if unknown:
        raise fail(f"unknown key '{unknown[0]}' (allowed: {', '.join(sorted(REGION_KEYS))})", label)
    main = table.get("main", False)
    if not isinstance(main, bool):
        raise fail("'main' must be true or false", label)
    ptype = table.get("type", "auto")
    if ptype not in PLANE_TYPES:
        raise fail(f"type '{ptype}' is not one of {', '.join(PLANE_TYPES)}", label)
    on = table.get("on")
    if on is not None and (not isinstance(on, str) or not on):
        raise fail("'on' must name the master region's label", label)
    on = canonical(on) if on is not None else None
    contact = _point(table["contact"], "contact", lambda m: fail(m, label)) if "contact" in table else None
    height_at = (_point(table["height_at"], "height_at", lambda m: fail(m, label))
                 if "height_at" in table else None)
    height = table.get("height")
    if height is not None:
        if not _num(height) or not 0.0 <= height <= 1.0:
            raise fail(f"height must be a grey between 0 and 1, not {height!r}", label)
        height = float(height)
    given = [k for k in ("main", "on", "height", "height_at") if table.get(k) not in (None, False)]
    if len(given) > 1:
        raise fail(f"'{given[0]}' and '{given[1]}' contradict each other: a region is the main plane, "
                   "touches a master ('on'), or is given a height", label)
    if contact is not None and on is None:
        raise fail("'contact' needs 'on' (the master plane it touches)", label)
    if main and ptype not in ("auto", "horizontal", "horizontal-lower"):
        raise fail(f"the main plane is the ground, a lower horizontal plane, not {ptype}", label)
    if on == label:
        raise fail("a region cannot stand on itself", label)
    index = table.get("label")
    if index is not None and (not isinstance(index, int) or isinstance(index, bool) or index <= 0):
        raise fail("'label' must be a positive whole number (the value in the label map)", label)
    color = None
    if "color" in table:
        m = _HEX.match(str(table["color"]))
        if not m:
            raise fail(f"color must be \"#rrggbb\", not {table['color']!r}", label)
        h = m.group(1)
        color = (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))
        if color == (0, 0, 0):
            raise fail("color #000000 is unlabelled in an RGB label map", label)
    return RegionSpec(label=label, main=main, type=ptype, on=on, contact=contact, height=height,
                      height_at=height_at, index=index, color=color)


def _strict(table: dict, allowed: set[str], prefix: str, fail) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise fail(f"unknown key '{prefix}{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")


def _string(v: Any, key: str, fail) -> str:
    if not isinstance(v, str) or not v:
        raise fail(f"'{key}' must be a non-empty string")
    return v


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _point(v: Any, key: str, fail) -> Point:
    if not (isinstance(v, list) and len(v) == 2 and all(_num(c) for c in v)):
        raise fail(f"'{key}' must be a point [x, y], not {v!r}")
    return (float(v[0]), float(v[1]))


def _segment(v: Any, key: str, fail) -> Segment:
    if not (isinstance(v, list) and len(v) == 2):
        raise fail(f"'{key}' must be a line [[x1, y1], [x2, y2]], not {v!r}")
    # the end point's own index: "lines[1] must be a point" sent the reader to a whole line
    p1, p2 = _point(v[0], f"{key}[0]", fail), _point(v[1], f"{key}[1]", fail)
    for j, p in enumerate((p1, p2)):
        far = max(abs(c) for c in p)
        if far > MAX_COORD:   # [[1e300, 1e300], ...] overflowed the line's cross product to NaN
            raise fail(f"'{key}[{j}]' is a point {far:.3g} px away, beyond ±{MAX_COORD:.0e} px: "
                       "not a position in the picture")
    if p1 == p2:
        raise fail(f"'{key}' has two equal end points: not a line")
    return (p1, p2)
