"""The rest levels' chaining of runs nearest first: the k-d tree search picks exactly the runs,
and the directions, that the scan over every run picked, ties and near-ties included."""

from __future__ import annotations

import numpy as np
import pytest

from stiacciato.fab import toolpath


def scan_nearest_first(runs: list[np.ndarray]) -> list[np.ndarray]:
    """The reference: the quadratic scan `_nearest_first` was before the k-d tree, verbatim."""
    if len(runs) < 3:
        return runs
    starts = np.array([r[0, :2] for r in runs])
    ends = np.array([r[-1, :2] for r in runs])
    todo = np.ones(len(runs), dtype=bool)
    todo[0] = False
    out = [runs[0]]
    for _ in range(len(runs) - 1):
        at = out[-1][-1, :2]
        ds = np.where(todo, np.hypot(*(starts - at).T), np.inf)
        de = np.where(todo, np.hypot(*(ends - at).T), np.inf)
        i = int(np.argmin(np.minimum(ds, de)))
        todo[i] = False
        out.append(runs[i] if ds[i] <= de[i] else runs[i][::-1].copy())
    return out


def make_runs(a: np.ndarray, b: np.ndarray, dtype=np.float64) -> list[np.ndarray]:
    """Runs from start points a to end points b, a middle point each; z names the run, so the
    order and the direction are both visible in the output."""
    runs = []
    for i, (p, q) in enumerate(zip(a, b)):
        mid = (p + q) / 2.0 + 0.01
        r = np.array([[*p, -i], [*mid, -i - 0.5], [*q, -i - 0.25]], dtype=dtype)
        runs.append(r)
    return runs


def assert_same(runs: list[np.ndarray]) -> None:
    want = scan_nearest_first(runs)
    got = toolpath._nearest_first(runs)
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.tobytes() == w.tobytes()


def case(kind: str, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    if kind == "uniform":                       # no ties
        a, b = rng.uniform(0, 100, (n, 2)), rng.uniform(0, 100, (n, 2))
    elif kind == "grid":                        # exact ties everywhere, duplicate ends
        a = rng.integers(0, 6, (n, 2)) * 0.3
        b = rng.integers(0, 6, (n, 2)) * 0.3
    elif kind == "points":                      # runs of one point, start = end
        a = rng.integers(0, 9, (n, 2)) * 0.1
        b = a.copy()
    elif kind == "near":                        # distances a few ulps apart
        a = rng.integers(0, 5, (n, 2)) * 0.7 + rng.integers(-3, 4, (n, 2)) * 1e-15
        b = rng.integers(0, 5, (n, 2)) * 0.7 + rng.integers(-3, 4, (n, 2)) * 1e-15
    elif kind == "scan":                        # scan-line segments as a level cuts them
        line = rng.integers(0, max(n // 4, 1), n) * 0.2
        c0 = rng.integers(0, 200, n) * 0.1
        c1 = c0 + rng.integers(0, 30, n) * 0.1
        flip = line * 5 % 2 > 0.5
        a = np.stack([np.where(flip, c1, c0), line], axis=1)
        b = np.stack([np.where(flip, c0, c1), line], axis=1)
    else:                                       # clusters far apart: long hops, dead ends
        centre = rng.integers(0, 4, (n, 1)) * 500.0
        a = centre + rng.normal(0, 1, (n, 2))
        b = centre + rng.normal(0, 1, (n, 2))
    return make_runs(a, b)


KINDS = ("uniform", "grid", "points", "near", "scan", "clusters")


@pytest.mark.parametrize("kind", KINDS)
def test_nearest_first_picks_what_the_scan_picked(kind):
    rng = np.random.default_rng(sum(map(ord, kind)))
    for n in list(range(0, 12)) + [17, 40, 101, 257]:
        for _ in range(6 if n < 50 else 2):
            assert_same(case(kind, n, rng))


@pytest.mark.parametrize("kind", KINDS)
def test_nearest_first_agrees_on_thousands_of_runs(kind):
    assert_same(case(kind, 3000, np.random.default_rng(len(kind))))


def test_nearest_first_keeps_float32_runs_and_their_arithmetic():
    rng = np.random.default_rng(5)
    a = rng.integers(0, 7, (300, 2)) * 0.3 + rng.uniform(0, 1e-6, (300, 2))
    b = rng.integers(0, 7, (300, 2)) * 0.3
    assert_same(make_runs(a, b, np.float32))


def test_nearest_first_runs_a_nearer_end_backwards():
    """Three runs along a line: the third's end is nearer the second's end, so it runs back."""
    runs = make_runs(np.array([[0.0, 0], [2, 0], [9, 0]]), np.array([[1.0, 0], [3, 0], [4, 0]]))
    got = toolpath._nearest_first(runs)
    assert [float(r[0, 2]) for r in got] == [0.0, -1.0, -2.25]
    assert got[2][0, :2].tolist() == [4.0, 0.0]
