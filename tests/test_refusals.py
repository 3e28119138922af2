"""Every user mistake: one line on stderr naming the file/region, exit 2, no traceback,
and nothing written."""

from __future__ import annotations


import numpy as np
import pytest
from click.testing import CliRunner

from stiacciato.cli import main
from conftest import poly, write_job

FLOOR = poly("floor", [[0, 101], [599, 101], [599, 399], [0, 399]])
BASE = """image = "painting.png"
[segmentation]
labelme = "regions.json"
[perspective]
lines = [[[0, 250], [200, 150]], [[599, 249.5], [400, 150]]]
[regions.floor]
main = true
"""


def refuse(root, *needles: str, command: str = "build") -> str:
    result = CliRunner().invoke(main, [command, str(root)])
    assert result.exit_code == 2, result.output
    err = result.stderr.strip()
    assert "\n" not in err and "Traceback" not in result.output
    assert err.startswith("stiacciato: error: ")
    for n in needles:
        assert n in err, err
    assert not (root / "out" / "heightmap.png").exists() if root.is_dir() else True
    return err


def job(tmp_path, toml: str, shapes=None, **kw):
    return write_job(tmp_path / "job", toml, [FLOOR] + (shapes or []), **kw)


def test_parallel_lines(tmp_path):
    toml = BASE.replace("[[599, 249.5], [400, 150]]", "[[0, 300], [200, 200]]")
    refuse(job(tmp_path, toml), "job.toml", "parallel")


def test_unclassifiable_region(tmp_path):
    toml = BASE + '[regions.box]\non = "floor"\n'
    refuse(job(tmp_path, toml, [poly("box", [[20, 300], [60, 350]], "rectangle")]),
           "region 'box'", "cannot be classified", "type")


@pytest.mark.parametrize("x0,x1", [(100, 500), (200, 300), (300, 400)])
def test_region_crossing_the_horizon_on_both_sides(tmp_path, x0, x1):
    """V = (300, 100). The spec: vertical-left only if all pixels have x < x_V, vertical-right
    only if all have x > x_V; a band ending or starting on column 300 itself is neither."""
    toml = BASE.replace("lines = [[[0, 250], [200, 150]], [[599, 249.5], [400, 150]]]",
                        "vanishing_point = [300, 100]") + '[regions.band]\nheight = 0.2\n'
    refuse(job(tmp_path, toml, [poly("band", [[x0, 90], [x1, 110]], "rectangle")]),
           "region 'band'", "both sides")


def test_missing_contact(tmp_path):
    toml = BASE + ('[regions.front]\ntype = "frontal"\non = "floor"\n'
                   '[regions.top]\ntype = "horizontal-lower"\non = "front"\n')
    shapes = [poly("front", [[400, 260], [500, 320]], "rectangle"),
              poly("top", [[400, 240], [500, 259]], "rectangle")]
    refuse(job(tmp_path, toml, shapes), "region 'top'", "contact")


def test_cycle(tmp_path):
    toml = BASE + ('[regions.a]\ntype = "frontal"\non = "b"\n'
                   '[regions.b]\ntype = "frontal"\non = "a"\n')
    shapes = [poly("a", [[100, 200], [150, 250]], "rectangle"),
              poly("b", [[300, 200], [350, 250]], "rectangle")]
    err = refuse(job(tmp_path, toml, shapes), "cycle")
    assert "a on b on a" in err


def test_master_that_does_not_exist(tmp_path):
    toml = BASE + '[regions.a]\ntype = "frontal"\non = "ghost"\n'
    refuse(job(tmp_path, toml, [poly("a", [[100, 200], [150, 250]], "rectangle")]),
           "region 'a'", "ghost")


def test_two_main_planes(tmp_path):
    toml = BASE + '[regions.other]\nmain = true\n'
    refuse(job(tmp_path, toml, [poly("other", [[100, 200], [150, 250]], "rectangle")]),
           "job.toml", "main")


def test_unknown_key(tmp_path):
    toml = BASE + '[regions.a]\ntype = "frontal"\nonn = "floor"\n'
    refuse(job(tmp_path, toml, [poly("a", [[100, 200], [150, 250]], "rectangle")]),
           "job.toml", "region 'a'", "unknown key 'onn'")


def test_unknown_top_level_key(tmp_path):
    refuse(job(tmp_path, BASE + 'colour = "red"\n'), "job.toml", "unknown key 'colour'")


def test_missing_image(tmp_path):
    root = job(tmp_path, BASE)
    (root / "painting.png").unlink()
    refuse(root, "image not found: the painting that job.toml's `image` key names")


def test_corrupt_image(tmp_path):
    root = job(tmp_path, BASE)
    (root / "painting.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    refuse(root, "painting.png", "corrupt")


@pytest.mark.parametrize("command", ["build", "check"])
def test_a_truncated_png_is_one_line_on_the_terminal_too(tmp_path, capfd, command):
    """libpng wrote its own 'libpng error: PNG input buffer is incomplete' on the process's
    stderr, a second line above the refusal; its reason now is part of the one line."""
    root = job(tmp_path, BASE)
    data = (root / "painting.png").read_bytes()
    (root / "painting.png").write_bytes(data[: len(data) // 2])
    refuse(root, "painting.png", "(corrupt or unknown format: PNG input buffer is incomplete)",
           command=command)
    assert "libpng" not in capfd.readouterr().err


def test_a_picture_over_opencvs_pixel_limit_is_one_line(tmp_path):
    """A gigapixel scan (here only its header: 60000 x 60000) ended in a cv2.error traceback,
    'pixels <= CV_IO_MAX_IMAGE_PIXELS in function validateInputImageSize'."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    root = job(tmp_path, BASE)
    (root / "painting.png").write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b""))
    for command in ("check", "build"):
        refuse(root, "painting.png: has more than 1,073,741,824 pixels, more than OpenCV reads",
               command=command)


def test_malformed_json(tmp_path):
    root = job(tmp_path, BASE)
    (root / "regions.json").write_text('{"shapes": [\n  {"label": "floor",,}]}')
    refuse(root, "regions.json:2", "malformed JSON")


def test_malformed_toml(tmp_path):
    refuse(job(tmp_path, BASE + "[regions.a\n"), "job.toml", "malformed TOML")


def test_label_map_of_the_wrong_size(tmp_path):
    import cv2
    toml = BASE.replace('labelme = "regions.json"', 'labels = "regions.png"').replace(
        "main = true", "main = true\nlabel = 1")
    root = job(tmp_path, toml)
    cv2.imwrite(str(root / "regions.png"), np.ones((10, 10), np.uint8))
    refuse(root, "regions.png", "10x10", "600x400")


def test_labelme_size_mismatch(tmp_path):
    root = job(tmp_path, BASE, labelme_extra={"imageWidth": 640})
    refuse(root, "regions.json", "640x400")


def test_table_without_label(tmp_path):
    toml = BASE + '[regions.ghost]\ntype = "frontal"\nheight = 0.2\n'
    refuse(job(tmp_path, toml), "job.toml", "region 'ghost'", "no shape")


def test_label_without_table_when_built(tmp_path):
    refuse(job(tmp_path, BASE, [poly("stranger", [[100, 200], [150, 250]], "rectangle")]),
           "region 'stranger'", "no table")


def test_missing_job_toml(tmp_path):
    (tmp_path / "empty").mkdir()
    refuse(tmp_path / "empty", "job.toml", "not found")


def test_height_and_on_contradict(tmp_path):
    toml = BASE + '[regions.a]\ntype = "frontal"\non = "floor"\nheight = 0.3\n'
    refuse(job(tmp_path, toml, [poly("a", [[100, 200], [150, 250]], "rectangle")]),
           "region 'a'", "contradict")


def test_check_refuses_too(tmp_path):
    toml = BASE + '[regions.a]\ntype = "frontal"\non = "b"\n[regions.b]\ntype = "frontal"\non = "a"\n'
    shapes = [poly("a", [[100, 200], [150, 250]], "rectangle"),
              poly("b", [[300, 200], [350, 250]], "rectangle")]
    refuse(job(tmp_path, toml, shapes), "cycle", command="check")


def test_failed_build_leaves_earlier_outputs(tmp_path):
    root = job(tmp_path, BASE)
    ok = CliRunner().invoke(main, ["build", str(root), "--until", "heightmap"])
    assert ok.exit_code == 0, ok.output
    before = {p.name: p.read_bytes() for p in (root / "out").iterdir()}
    cfg = root / "job.toml"
    cfg.write_text(BASE.replace("[[599, 249.5], [400, 150]]", "[[0, 300], [200, 200]]"))
    refuse_result = CliRunner().invoke(main, ["build", str(root), "--until", "heightmap"])
    assert refuse_result.exit_code == 2
    after = {p.name: p.read_bytes() for p in (root / "out").iterdir()}
    assert before == after


def test_check_prints_table_and_writes_nothing(tmp_path):
    toml = BASE + '[regions.man]\ntype = "frontal"\non = "floor"\n'
    root = job(tmp_path, toml, [poly("man", [[280, 200], [320, 300]], "rectangle")])
    result = CliRunner().invoke(main, ["check", str(root)])
    assert result.exit_code == 0, result.output
    assert "man" in result.output and "frontal" in result.output and "on floor" in result.output
    assert not (root / "out").exists()


def test_labelme_vanishing_lines_beside_a_given_point(tmp_path):
    toml = BASE.replace("lines = [[[0, 250], [200, 150]], [[599, 249.5], [400, 150]]]",
                        "vanishing_point = [300, 100]")
    root = job(tmp_path, toml, [poly("vanishing", [[0, 250], [200, 150]], "line"),
                                poly("vanishing", [[599, 80], [400, 90]], "line")])
    for command in ("build", "check"):
        refuse(root, "regions.json", "holds 2 'vanishing' line(s) and job.toml gives "
               "vanishing_point: give one", command=command)


@pytest.mark.parametrize("suffix", [".jpg", ".webp"])
def test_a_lossy_label_map_is_refused(tmp_path, suffix):
    """JPEG noise invents labels along every boundary (a stray label 7 of 208 px, and a wall
    'meeting the horizon on both sides of V' that was only noise)."""
    import cv2
    toml = BASE.replace('labelme = "regions.json"', f'labels = "regions{suffix}"').replace(
        "main = true", "main = true\nlabel = 1")
    root = job(tmp_path, toml)
    lab = np.zeros((400, 600), np.uint8)
    lab[101:] = 1
    cv2.imwrite(str(root / f"regions{suffix}"), lab)
    for command in ("build", "check"):
        refuse(root, f"regions{suffix}", "a label map must be lossless (PNG)", command=command)


def test_a_label_with_a_dot_unquoted_gets_the_quoting_hint(tmp_path):
    root = job(tmp_path, BASE + '[regions.St. Jerome]\ntype = "frontal"\non = "floor"\n')
    refuse(root, "job.toml", "region 'St'", "a label with a dot or a space must be quoted",
           '[regions."St. Jerome"]')


@pytest.mark.parametrize("rim", [[300.2, 200.1], [300.5, 200]])
def test_a_circle_of_radius_zero_is_refused(tmp_path, rim):
    """A rim 0.5 px from the centre rounds (ties to even) to radius 0 as well: it was built as a
    one-pixel dot while 0.49 px was refused."""
    root = job(tmp_path, BASE + '[regions.dot]\ntype = "frontal"\non = "floor"\n',
               [poly("dot", [[300, 200], rim], "circle")])
    refuse(root, "regions.json", "('dot'): a circle whose rim point is its centre (radius 0)")


def test_missing_label_map(tmp_path):
    """It said only "regions.png: file not found", not which key of job.toml named it."""
    toml = BASE.replace('labelme = "regions.json"', 'labels = "regions.png"')
    refuse(job(tmp_path, toml), "regions.png: label map not found: the one job.toml's "
           "`segmentation.labels` key names")


def test_a_line_end_point_far_out_is_named_by_its_own_index(tmp_path):
    """The refusal named the whole line (lines[1]); the second end point is the one wrong."""
    toml = BASE.replace("[400, 150]]]", "[4e9, 150]]]")
    refuse(job(tmp_path, toml), "job.toml", "'perspective.lines[1][1]' is a point 4e+09 px away,"
           " beyond ±1e+06 px")
