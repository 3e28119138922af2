"""Heightmap -> watertight STL: time, peak memory and triangles at 1, 6 and 24 megapixels, at two
error bounds, beside fogleman/hmm's published figures; and the mesher comparison (pydelatin vs
a full grid decimated by pymeshlab's quadric edge collapse to the same error).

    .venv/bin/python bench/solid.py                 # the size table (about two minutes)
    .venv/bin/python bench/solid.py --compare --sizes 0.25 1   # mesher comparison (~20 min)
    .venv/bin/python bench/solid.py --sizes 1 6     # fewer cases
    .venv/bin/python bench/solid.py --operator gradient   # curved surfaces: the hard case

Input: the piazza example's heightmap (1200 x 800) resized (bilinear, so ramps stay planar and
steps stay one or two samples wide) to each size, compressed with the default stiacciato and
scaled to 180 mm wide, 8 mm deep on a 3 mm base, as `build` would (or with the gradient
operator, whose curved surfaces need far more triangles; its compression is not timed). Each case runs in its own
process so that its peak memory (VmHWM, all native allocations included, reset after the input
is prepared) is its own. The time
covers what the solid stage does: pydelatin, the deviation check at every sample, walls and
back, manifold3d + edge-count checks, and the binary STL.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

# fogleman/hmm README, "Performance" (Mount Everest 40 x 40 km heightmap, 2018 MacBook Pro 13",
# 2.7 GHz i7); e is relative to the full height range. Closest sizes to ours.
HMM = {  # MP: {e: (seconds, triangles)}
    1.4: {0.01: (0.168, 27_275), 0.001: (1.021, 629_352)},
    5.6: {0.01: (0.559, 31_724), 0.001: (2.353, 935_787)},
    22.5: {0.01: (1.867, 33_148), 0.001: (4.903, 1_032_263)},
}
ERRORS_MM = (0.05, 0.01)      # of an 8 mm relief: e = 0.00625 and 0.00125 of the height range
DEPTH_MM, BASE_MM, WIDTH_MM = 8.0, 3.0, 180.0


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _reset_peak() -> None:
    """Reset VmHWM to the current RSS (Linux: 5 > /proc/self/clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _relief(g_path: str, megapixels: float, operator: str = "stiacciato"):
    import cv2
    import numpy as np

    from stiacciato.relief import compress
    from stiacciato.relief.model import Relief

    g = np.load(g_path).astype(np.float32)
    rows, cols = g.shape
    f = (megapixels * 1e6 / (rows * cols)) ** 0.5
    size = (round(cols * f), round(rows * f))
    g = cv2.resize(g, size, interpolation=cv2.INTER_LINEAR) if f != 1 else g
    g = np.asarray(g, np.float64)
    h = compress.gradient(g) if operator == "gradient" else compress.stiacciato(g)
    h /= h.max()
    z = (BASE_MM + DEPTH_MM * h).astype(np.float32)
    mpp = WIDTH_MM / (z.shape[1] - 1)
    return Relief(z=z, mm_per_px=mpp, base_mm=BASE_MM, depth_mm=DEPTH_MM,
                  labels=np.zeros(z.shape, np.int32), names=())


def case(g_path: str, megapixels: float, error_mm: float, operator: str) -> dict:
    """One measurement (run in a child process)."""
    from stiacciato.mesh import export
    from stiacciato.mesh.stage import solidify

    relief = _relief(g_path, megapixels, operator)
    _reset_peak()                       # the input's preparation is not the solid stage's
    before = _rss_kb("VmRSS")
    t0 = time.perf_counter()
    verts, faces, rep = solidify(relief, error_mm)
    with tempfile.TemporaryDirectory() as tmp:
        export.write_stl(Path(tmp) / "relief.stl", verts, faces)
        stl_bytes = (Path(tmp) / "relief.stl").stat().st_size
    seconds = time.perf_counter() - t0
    return {"megapixels": relief.z.size / 1e6, "shape": list(relief.z.shape),
            "error_mm": error_mm, "seconds": seconds, "triangles": int(faces.shape[0]),
            "top_triangles": rep["top_triangles"], "deviation_mm": rep["deviation_mm"],
            "watertight": rep["checks"]["ok"], "peak_rss_mb": _rss_kb("VmHWM") / 1024,
            "input_rss_mb": before / 1024, "stl_mb": stl_bytes / 1e6,
            "stage_s": rep["timings_s"]}


def compare(g_path: str, megapixels: float, error_mm: float, operator: str) -> dict:
    """pydelatin vs full grid + quadric edge collapse at the same error (child process)."""
    from stiacciato.mesh import surface

    relief = _relief(g_path, megapixels, operator)
    z = relief.z
    _reset_peak()
    t0 = time.perf_counter()
    dv, dt = surface.delatin(z, error_mm)
    t_del = time.perf_counter() - t0
    dev_del = surface.max_deviation(z, dv, dt)
    mid = _rss_kb("VmHWM")
    t1 = time.perf_counter()
    qv, qt = surface.qem(z, error_mm, start=int(dt.shape[0]))
    t_qem = time.perf_counter() - t1
    dev_qem = surface.max_deviation(z, qv, qt)
    return {"megapixels": z.size / 1e6, "error_mm": error_mm,
            "delatin": {"triangles": int(dt.shape[0]), "seconds": t_del, "deviation": dev_del,
                        "peak_rss_mb": mid / 1024},
            "grid_triangles": 2 * (z.shape[0] - 1) * (z.shape[1] - 1),
            "qem": {"triangles": int(qt.shape[0]), "seconds": t_qem, "deviation": dev_qem,
                    "peak_rss_mb": _rss_kb("VmHWM") / 1024}}


class Table:
    """A Markdown table, printed row by row as the cases finish (README-ready)."""

    def __init__(self, head: tuple[str, ...]) -> None:
        self.head = head
        print("| " + " | ".join(head) + " |")
        print("|" + "|".join("---:" for _ in head) + "|", flush=True)

    def add_row(self, *cells: str) -> None:
        print("| " + " | ".join(cells) + " |", flush=True)

    def print(self) -> None:
        pass


def _child(kind: str, *args) -> dict:
    cmd = [sys.executable, __file__, "--child", kind, *map(str, args)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _heightmap(tmp: Path) -> str:
    from stiacciato import pipeline

    out = tmp / "piazza-out"
    pipeline.build(REPO / "jobs" / "piazza", out=out, until="heightmap", force=True)
    return str(out / "heightmap.npy")


def _hmm_near(mp: float) -> float:
    return min(HMM, key=lambda k: abs(k - mp))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[1, 6, 24])
    ap.add_argument("--compare", action="store_true", help="the mesher comparison instead")
    ap.add_argument("--operator", choices=("stiacciato", "gradient"), default="stiacciato",
                    help="depth compression of the input (gradient: curved, many triangles)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        kind, g_path, mp, err, op = a.child
        fn = case if kind == "case" else compare
        print(json.dumps(fn(g_path, float(mp), float(err), op)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        g_path = _heightmap(Path(tmp))
        if a.compare:
            print("top surface: pydelatin vs full grid + pymeshlab quadric edge collapse "
                  "(bisection on the face count), same error bound\n")
            table = Table(("MP", "error mm", "grid tris", "delatin tris", "delatin s",
                           "delatin MB", "QEM tris", "QEM s", "QEM MB", "QEM / delatin tris"))
            for mp in a.sizes:
                for err in ERRORS_MM:
                    r = _child("compare", g_path, mp, err, a.operator)
                    d, q = r["delatin"], r["qem"]
                    table.add_row(f"{r['megapixels']:.2f}", f"{err:g}", f"{r['grid_triangles']:,}",
                                  f"{d['triangles']:,}", f"{d['seconds']:.2f}",
                                  f"{d['peak_rss_mb']:.0f}", f"{q['triangles']:,}",
                                  f"{q['seconds']:.1f}", f"{q['peak_rss_mb']:.0f}",
                                  f"{q['triangles'] / d['triangles']:.2f}")
            table.print()
            return
        print(f"heightmap -> watertight STL (the solid stage), {a.operator} relief, beside "
              "fogleman/hmm's README figures\n")
        table = Table(("MP", "samples", "error mm (e)", "seconds", "peak MB", "triangles",
                       "deviation mm", "watertight", "hmm MP", "hmm e", "hmm s",
                       "hmm triangles"))
        for mp in a.sizes:
            for err, hmm_e in zip(ERRORS_MM, (0.01, 0.001)):
                r = _child("case", g_path, mp, err, a.operator)
                near = _hmm_near(r["megapixels"])
                hs, ht = HMM[near][hmm_e]
                table.add_row(f"{r['megapixels']:.1f}", "x".join(map(str, r["shape"][::-1])),
                              f"{err:g} ({err / DEPTH_MM:.5f})", f"{r['seconds']:.2f}",
                              f"{r['peak_rss_mb']:.0f}", f"{r['triangles']:,}",
                              f"{r['deviation_mm']:.4f}", "yes" if r["watertight"] else "NO",
                              f"{near}", f"{hmm_e}", f"{hs}", f"{ht:,}")
        table.print()
        print("\nhmm's figures are its README's (Mount Everest DEM, 2018 MacBook Pro); ours are "
              "this machine, full solid stage (mesh, checks, STL), one process per case.")


if __name__ == "__main__":
    main()
