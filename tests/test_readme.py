"""The README's command table against the commands themselves: a user reads the row, not --help."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from click.testing import CliRunner

from stiacciato.cli import main
from conftest import shared_or_skip

README = Path(__file__).resolve().parents[1] / "README.md"


def _rows() -> dict[str, str]:
    """command name -> its row's synopsis, from the `| command | what it does |` table."""
    rows = {}
    for line in README.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^\| `stiacciato ([a-z-]+)(.*?)` \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


@pytest.mark.parametrize("name", sorted(main.commands))
def test_every_option_of_a_command_is_in_its_readme_row(name: str):
    rows = _rows()
    assert name in rows, f"`stiacciato {name}` has no row in the README's command table"
    row = rows[name]
    # a row ending in a bare … says it is not the whole list; `[--move AXIS=MM …]` is an
    # option given again and again, and exempted the jog row, five options short, by accident
    if re.search(r"(^|\s)…$", row.rstrip()):
        return
    words = set(re.findall(r"-{1,2}[a-z][a-z-]*", row))
    # an option is there in any of its forms (-j N for --jobs; --lift/--no-lift as one)
    missing = [p.opts[-1] for p in main.commands[name].params
               if p.opts and p.opts[0].startswith("-") and "--help" not in p.opts
               and not words & set(p.opts + p.secondary_opts)]
    assert not missing, f"`stiacciato {name}`: {missing} missing from its README row"


def test_the_layout_tells_every_gcode_py_apart():
    """The Layout's note on the modules called gcode.py names each of them: it said two (fab's
    writer, send's reader) where the `gcode` command's own cli/gcode.py is a third."""
    text = " ".join(README.read_text(encoding="utf-8").split())
    m = re.search(r"(\w+) modules are called `gcode\.py`:(.*?\.)(?: [A-Z]|$)", text)
    assert m, "the Layout's note on the modules called gcode.py is gone"
    src = README.parent / "src" / "stiacciato"
    found = sorted(str(p.relative_to(src)) for p in src.rglob("gcode.py"))
    words = {2: "Two", 3: "Three", 4: "Four"}
    assert m.group(1) == words.get(len(found)), (m.group(1), found)
    assert [f for f in found if f"`{f}`" not in m.group(2)] == []


def test_both_readmes_give_the_detectors_answer_on_masolino():
    """jobs/README.md said `stiacciato vp` finds (1161.4, 434.5) on the bare Masolino, the README's
    table (1161.9, 433.0); the command prints the table's."""
    image = shared_or_skip("paintings", "masolino-healing-of-the-cripple.jpg")
    r = CliRunner().invoke(main, ["vp", str(image)])
    assert r.exit_code == 0, r.output
    found = re.match(r"V = \((\S+), (\S+)\)", r.output).groups()
    jobs = " ".join((README.parent / "jobs" / "README.md").read_text(encoding="utf-8").split())
    said = re.search(r"`stiacciato vp` on the bare image finds \((\S+), (\S+)\)\.", jobs)
    assert said and said.groups() == found
    table = re.search(r"^\| Masolino \| \((\S+), (\S+)\),", README.read_text(encoding="utf-8"),
                      re.M)
    assert table and table.groups() == found


def _section(title: str) -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index(title)
    return " ".join(text[start:text.index("\n#", start + len(title))].split())


def test_the_init_section_says_an_existing_regions_json_is_kept(tmp_path):
    """A first-time user who had begun annotating feared `init` would wipe regions.json: the
    section said only that it never overwrites a job.toml. It keeps one, as it says now."""
    import json

    import cv2
    import numpy as np

    from stiacciato.scaffold import scaffold

    assert "an existing `regions.json` in DIR (an annotation begun before) is kept" in \
        _section("### `stiacciato init IMAGE DIR`")
    cv2.imwrite(str(tmp_path / "p.png"), np.zeros((40, 60, 3), np.uint8))
    (tmp_path / "job").mkdir()
    mine = '{"shapes": [], "mine": 1}'
    (tmp_path / "job" / "regions.json").write_text(mine)
    scaffold(tmp_path / "p.png", tmp_path / "job", detect=False)
    assert json.loads((tmp_path / "job" / "regions.json").read_text()) == json.loads(mine)


def test_the_printer_resume_warns_that_idle_steppers_let_go():
    """A printer resume never homes; Marlin's idle stepper timeout (120 s by default) may have
    left X/Y unpowered during the stop, which the resume section did not say."""
    resume = _section("## Sending G-code")
    at = resume.index("Printers resume only with")
    passage = resume[at:at + 1200]
    for needle in ("DEFAULT_STEPPER_DEACTIVE_TIME", "120 s by default", "`M18`/`M84 S<seconds>`",
                   "after a longer stop", "prints offset"):
        assert needle in passage, needle


def test_the_readmes_date_their_history_rather_than_name_work_sessions():
    """"Until this stop" or "the last stop's figures" refer to work sessions no reader saw; a
    figure carries the date it was measured, a behaviour is stated as it is."""
    for path in (README, README.parent / "jobs" / "README.md"):
        text = re.sub(r"\s+", " ", path.read_text(encoding="utf-8"))
        found = re.findall(r"[^.]{0,40}\b(?:this|last|previous|earlier) stops?\b[^.]{0,20}",
                           text, flags=re.IGNORECASE)
        assert found == [], (path.name, found)
