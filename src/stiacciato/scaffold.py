"""`stiacciato init IMAGE DIR`: a job folder ready to annotate (issue 7).

It writes `job.toml`, with every key the format knows (the optional ones commented, each with
what it does), and an empty LabelMe file pointing at the image, so that LabelMe opens it ready
to draw. The automatic vanishing point is written as a *commented* `vanishing_point` line: a
suggestion to confirm, not a silent choice (left as is, the build detects V again and says so in
its report; uncommented, V is fixed; replaced by lines, the build also checks them against it).
"""

from __future__ import annotations

import json
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path

from .errors import StiacciatoError
from .files import read_image, write_json, write_text

LABELME_VERSION = "5.4.1"       # the LabelMe file format this writes (LabelMe 5)
LABELME_NAME = "regions.json"


@dataclass(frozen=True)
class Scaffold:
    """What `init` wrote: paths, and the detector's suggestion (or why there is none)."""

    job_toml: Path
    labelme: Path
    labelme_kept: bool                          # an existing LabelMe file was left as it was
    size: tuple[int, int]                       # image (width, height)
    vanishing_point: tuple[float, float] | None
    refusal: str | None                         # why it found none


def _toml_string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)    # a JSON string is a valid TOML basic string


def _profile_names() -> list[str]:
    try:
        from . import profiles

        return sorted(p.stem for p in profiles.available())
    except Exception:  # noqa: BLE001 - a listing for a comment must never stop init
        return []


def job_toml(*, image: str, labelme: str, title: str | None, size: tuple[int, int],
             suggestion: str) -> str:
    """The job.toml text: every key of the job format, the optional ones commented."""
    w, h = size
    names = _profile_names()
    profiles = f"one of {', '.join(names)}, or a path to a profile .toml" if names else \
        "a profile name (stiacciato profiles lists them), or a path to one"
    title_line = f"title  = {_toml_string(title)}" if title else '# title  = "..."'
    return f"""\
# A stiacciato job: the painting, its segmentation and the scene semantics.
# Scaffolded by `stiacciato init`. Paths are relative to this folder. Commented keys are optional
# (or alternatives); uncomment what you need. Unknown keys are errors, not ignored.
# Next: draw the regions in LabelMe ({labelme}), give each label a [regions.LABEL] table below,
# then `stiacciato check .` and `stiacciato build .`.

{title_line}                # used in reports and labels
# artist = "..."
image  = {_toml_string(image)}     # {w} x {h} px
# profile = "prusa-mk4"         # the machine: {profiles}
                                # (the heightmap needs none; later stages take --profile or the default)

[segmentation]
labelme = {_toml_string(labelme)}          # EITHER LabelMe polygons (created empty: open it in LabelMe) ...
# labels = "regions.png"        # ... OR a label map PNG (8/16-bit indices, or RGB colours)
# A LabelMe polygon with the flag "livewire": true is a list of seeds: the build snaps the
# boundary between them to the painting's edges (out/regions.snapped.json, out/overview.png).

[perspective]
# EITHER two or more image lines converging to the vanishing point V, each [[x1, y1], [x2, y2]]
# (LabelMe "line" shapes labelled "vanishing" count as lines too):
# lines = [[[100, 900], [600, 500]], [[1800, 920], [1300, 510]]]
# OR V itself:
{suggestion}
# OR let the build find V in the picture (it does so too when nothing above is given, with a
# warning in the report; with lines or a point it warns where the two disagree):
# auto = true

# One table per region, keyed by its label. A label with no table is an error at build time.
# [regions.floor]
# main = true                   # the main plane (the ground): exactly one, a lower horizontal plane
# type = "auto"                 # auto (classified from V) | frontal | vertical | horizontal |
#                               # vertical-left | vertical-right | horizontal-lower | horizontal-upper
# on = "floor"                  # touching plane: the label of its master
# contact = [x, y]              # the contact point, where no default rule gives one
# height = 0.35                 # non-touching plane: its starting grey G0 in [0, 1] ...
# height_at = [x, y]            # ... or the grey found at that pixel of the heightmap
# label = 1                     # label map only: this region's index (single-channel PNG)
# color = "#ff8800"             # label map only: this region's colour (RGB PNG)

[relief]                        # grey -> millimetres (every key optional)
# width_mm = 300                # size: width OR height (the other follows the painting);
# height_mm = 200               # default: the largest that fits the machine
# depth_mm = 10.0               # relief above the base
# base_mm = 3.0                 # the flat back
# operator = "stiacciato"       # linear | stiacciato | gradient
# lift = true                   # lift regions to the tactile minimum step (false: fail instead)
# stiacciato = {{ foreground = 0.5, compression = 4.0 }}   # G below foreground divided by compression
# gradient = {{ alpha = 0.1 }}    # gradient-domain compression strength

[solid]                         # the watertight solid (every key optional)
# max_error_mm = 0.05           # how far the mesh may stray from the relief (at most 0.2)

[gcode]                         # CNC and FDM output (every key optional)
# direction = "x"               # raster direction: x | y | both
# stepover_mm = 0.3             # finishing stepover (default: the finish tool's, from the profile)
# allowance_mm = 0.3            # left by roughing for the finish pass
# finish_tool = "T2 3 mm ball nose"      # tool names as in the profile's [[cnc.tools]]
# rough_tool = "T1 6 mm flat end mill"
# rough = true                  # a roughing pass first
# split_tools = true            # one file per tool (false: one file, M0 at tool changes)
# simulate = true               # prove the program with a simulated cut
# rapid_mm_min = 3000           # for time estimates
"""


def _suggestion(detected, refusal: str | None) -> str:
    if detected is None:
        if not refusal:
            return "# vanishing_point = [x, y]"
        why = textwrap.wrap(f"the detector found none: {' '.join(refusal.split())}", 92)
        return "# vanishing_point = [x, y]\n" + "\n".join(f"#   {line}" for line in why)
    x, y = detected.point
    return (f"# vanishing_point = [{x:.1f}, {y:.1f}]   # suggested by the detector: "
            f"{detected.inliers} converging segments, confidence {detected.confidence:.2f}")


def image_path(image: Path, root: Path) -> str:
    """The image relative to the job folder, as the user wrote the paths where that leads to the
    same file (a job beside a linked ../shared keeps pointing through the link, so the two can
    move together), else through the real folders (a job folder reached by a link, whose `..`
    the system takes after the link). An image given by an absolute path stays absolute: from a
    job in /tmp, ../../../work/shared/... would say less and break as soon as the job moves."""
    if image.is_absolute():
        return image.as_posix()
    typed = os.path.relpath(os.path.abspath(image), os.path.abspath(root))
    if (root / typed).resolve() == image.resolve():
        return Path(typed).as_posix()
    return Path(os.path.relpath(image.resolve(), root.resolve())).as_posix()


def scaffold(image: str | Path, job_dir: str | Path, *, title: str | None = None,
             detect: bool = True) -> Scaffold:
    """Create the job folder `job_dir` for `image`; refuse if it already has a job.toml."""
    image = Path(image)
    root = Path(job_dir)
    toml_path = root / "job.toml"
    if toml_path.exists():
        raise StiacciatoError("already has a job.toml: init never overwrites one (edit it, or "
                              "choose a new folder)", file=toml_path)
    if root.exists() and not root.is_dir():
        raise StiacciatoError("is a file, not a folder", file=root)
    picture = read_image(image)
    h, w = picture.shape[:2]
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise StiacciatoError(f"cannot make the job folder: {err.strerror}", file=root) from None
    rel_image = image_path(Path(image), root)

    detected, refusal = None, None
    if detect:
        from .scene import autovp

        try:
            detected = autovp.detect(picture)
        except StiacciatoError as err:
            refusal = err.message

    labelme_path = root / LABELME_NAME
    kept = labelme_path.exists()
    if kept:   # someone's annotation: kept, but it must be one, or the build fails on it later
        from .job import labelme
        labelme.read(labelme_path)
    if not kept:
        write_json(labelme_path, {
            "version": LABELME_VERSION, "flags": {}, "shapes": [], "imagePath": rel_image,
            "imageData": None, "imageHeight": h, "imageWidth": w,
        })
    if title is None:
        title = image.stem.replace("-", " ").replace("_", " ").strip() or None
    text = job_toml(image=rel_image, labelme=LABELME_NAME, title=title, size=(w, h),
                    suggestion=_suggestion(detected, refusal))
    write_text(toml_path, text)
    return Scaffold(job_toml=toml_path, labelme=labelme_path, labelme_kept=kept, size=(w, h),
                    vanishing_point=detected.point if detected else None, refusal=refusal)
