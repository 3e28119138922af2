"""overview.png's region labels: a crowd of figures must not print its names on one another."""

from __future__ import annotations

from stiacciato.scene.overview import label_origin


def overlaps(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def test_labels_whose_regions_centre_close_together_do_not_overlap():
    """Masolino at 24 MP printed 'bed_front' over 'blue_figure': their innermost points were
    a few pixels apart. The second label steps to the nearest clear line."""
    taken: list[tuple[int, int, int, int]] = []
    first = label_origin((500.0, 300.0), (120, 14), taken, (1000, 2000))
    second = label_origin((510.0, 304.0), (140, 14), taken, (1000, 2000))
    assert first == (440, 307)                      # centred where it was
    assert not overlaps(taken[0], taken[1])
    assert second == (440, 304 + 7 + 20)           # one line (14 + 6) below its own centre
    third = label_origin((505.0, 302.0), (100, 14), taken, (1000, 2000))
    assert third == (455, 302 + 7 - 2 * 20)        # below is taken twice over, so two lines up
    assert not any(overlaps(taken[2], b) for b in taken[:2])


def test_a_label_stays_inside_the_canvas():
    taken: list[tuple[int, int, int, int]] = []
    x, y = label_origin((5.0, 995.0), (200, 14), taken, (1000, 800))
    assert x == 2 and y == 996
    x, y = label_origin((795.0, 2.0), (200, 14), taken, (1000, 800))
    assert x == 800 - 200 - 2 and y == 16


def test_a_label_centred_on_v_steps_off_its_cross():
    """The School of Athens: V lies between Plato and Aristotle, and their label was printed
    through V's cross (at 1910 px: thick 2, font 0.8). It goes to the nearest clear line."""
    from stiacciato.scene.overview import _v_box

    taken = _v_box((983.95, 776.71), 1.0, 0.8, 2)
    assert taken == [(970, 733, 1021, 791)]          # the cross (24 px) and the letter up right
    size = (300, 18)
    x, y = label_origin((984.0, 778.0), size, taken, (1482, 1910))
    assert (x, y) == (834, 778 + 9 + 2 * 24)         # a line down is still the cross: two
    assert not overlaps(taken[-1], taken[0])
