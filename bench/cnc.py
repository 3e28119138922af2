"""CNC toolpath benchmark: a 460 x 240 mm relief at 0.1 mm per pixel, 3 mm ball finishing.

    .venv/bin/python bench/cnc.py [--rows N] [--no-linuxcnc] [--timeout S] [--compare-no-rest]

Times stiacciato's tool compensation, toolpath planning and G-code writing on a synthetic
bas-relief heightmap (planes in perspective, raised figures, steps; 4601 x 2401 samples), the
simulated cut, and, when LinuxCNC's image-to-gcode is installed (Debian: apt-get install
linuxcnc-uspace python3-pil), runs it headless on the same 8-bit PNG with the same tool, pixel
size, step-over and tolerance, and prints the speed ratio measured in this run. image-to-gcode's
options dialog is Tk; the driver loads the script as a module and hands `ui()` the options
instead, so no display is needed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from stiacciato.fab import gcode, simulate, toolpath  # noqa: E402
from stiacciato.fab.info import DEFAULT_RAPID_MM_MIN  # noqa: E402
from stiacciato.fab.stage import pass_time  # noqa: E402
from stiacciato.fab.tools import compensate  # noqa: E402
from stiacciato.profiles import Cnc, Tool  # noqa: E402
from stiacciato.relief.model import Relief  # noqa: E402

MM = 0.1
WIDTH_MM, HEIGHT_MM = 460.0, 240.0
BASE_MM, DEPTH_MM = 3.0, 8.0
BALL = Tool(name="T2 3 mm ball", shape="ball", diameter_mm=3.0, angle_deg=0.0,
            flute_length_mm=12.0, stepdown_mm=1.0, stepover_mm=0.3, feed_mm_min=1500.0,
            plunge_mm_min=300.0, spindle_rpm=20000.0, role="finish")
FLAT = Tool(name="T1 6 mm flat", shape="flat", diameter_mm=6.0, angle_deg=0.0,
            flute_length_mm=22.0, stepdown_mm=2.0, stepover_mm=2.4, feed_mm_min=1200.0,
            plunge_mm_min=300.0, spindle_rpm=18000.0, role="rough")
TOL = 0.05           # the profile's tolerance; scan lines are simplified within half of it

DRIVER = r'''
import importlib.machinery, importlib.util, json, sys
path, png, opts = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
loader = importlib.machinery.SourceFileLoader("image_to_gcode", path)
mod = importlib.util.module_from_spec(importlib.util.spec_from_loader("image_to_gcode", loader))
sys.argv = [path, png]
loader.exec_module(mod)
mod.ui = lambda im, nim, name: opts          # the Tk dialog, answered
mod.main()
'''


def heightmap(rows: int, cols: int) -> np.ndarray:
    """Grey 0..1: a perspective floor, two side walls, a back wall with a door, five figures."""
    i, j = np.mgrid[0:rows, 0:cols].astype(np.float32)
    v_i, v_j = rows * 0.45, cols * 0.5                      # vanishing point
    g = np.full((rows, cols), 0.08, np.float32)              # back wall
    floor = i > v_i + rows * 0.12
    g = np.where(floor, 0.08 + 0.55 * (i - v_i) / (rows - v_i), g)
    left = j < v_j - cols * 0.28
    g = np.where(left & ~floor, 0.10 + 0.5 * (v_j - cols * 0.28 - j) / cols * 2.5, g)
    right = j > v_j + cols * 0.28
    g = np.where(right & ~floor, 0.10 + 0.5 * (j - v_j - cols * 0.28) / cols * 2.5, g)
    door = (np.abs(j - v_j) < cols * 0.05) & (i > rows * 0.25) & ~floor
    g = np.where(door, g - 0.05, g)                          # a 0.4 mm recess
    rng = np.random.default_rng(7)
    for _ in range(5):
        ci, cj = rng.uniform(0.35, 0.85) * rows, rng.uniform(0.2, 0.8) * cols
        ri, rj = rng.uniform(0.12, 0.2) * rows, rng.uniform(0.04, 0.08) * cols
        top = rng.uniform(0.7, 1.0)
        q = 1 - ((i - ci) / ri) ** 2 - ((j - cj) / rj) ** 2
        dome = np.where(q > 0, top * np.sqrt(np.clip(q, 0, 1)) ** 0.6 + 0.35, -1)
        g = np.maximum(g, dome.astype(np.float32))
    return np.clip(g, 0, 1)


def ours(z: np.ndarray, rough: bool, out: Path) -> dict:
    rel = Relief(z=z, mm_per_px=MM, base_mm=BASE_MM, depth_mm=float(z.max() - BASE_MM),
                 labels=np.zeros(z.shape, np.int32), names=())
    # finishing only, as image-to-gcode mills: one pass to full depth, which the build would
    # take in rest levels for the profile's ball (1 mm step-down), so the bench's ball may cut
    # the whole depth
    ball = BALL if rough else dataclasses.replace(BALL, stepdown_mm=BASE_MM + DEPTH_MM)
    cnc = Cnc(safe_z_mm=5.0, stock_thickness_mm=20.0, tools=(FLAT, ball), tolerance_mm=TOL)
    t0 = time.perf_counter()
    compensate(z - z.max(), ball, MM)
    t_comp = time.perf_counter() - t0
    t0 = time.perf_counter()
    tp = toolpath.plan(rel, cnc, toolpath.Settings(direction="x", rough=rough))
    t_plan = time.perf_counter() - t0
    t0 = time.perf_counter()
    files = gcode.write(tp, out, "bench")
    t_write = time.perf_counter() - t0
    text_lines = sum(sum(1 for _ in open(f)) for f in files)      # one file per tool
    res = {"rough": rough, "compensation_s": round(t_comp, 2), "toolpath_s": round(t_plan, 2),
           "write_s": round(t_write, 2), "total_s": round(t_plan + t_write, 2),
           "gcode_bytes": sum(f.stat().st_size for f in files), "gcode_lines": text_lines,
           "points": int(sum(len(r) for p in tp.passes for r in p.runs))}
    return res | {"_tp": tp, "_rel": rel, "_file": files[0]}


def rest_figures(res: dict) -> str:
    """Rest machining on the rough + finish plan: levels, machine time, the ball's heaviest pass
    in the simulated cut (its step-down is 1 mm)."""
    tp = res["_tp"]
    rest = [p for p in tp.passes if p.role == "rest"]
    secs = sum(pass_time(p, tp.safe_z_mm, DEFAULT_RAPID_MM_MIN)[1] for p in rest)
    cuts = simulate.simulate(res["_rel"], tp, TOL).report["cuts"]
    heavy = max(c["removed_mm"] for c in cuts if c["role"] != "rough")
    return (f"{len(rest)} rest levels, {secs / 60:.1f} min of machine time; the ball's heaviest "
            f"pass takes {heavy} mm (step-down {BALL.stepdown_mm:g} mm)")


def linuxcnc(png: Path, out: Path, timeout: float) -> dict:
    exe = shutil.which("image-to-gcode") or "/usr/bin/image-to-gcode"
    py = "/usr/bin/python3"
    if not Path(exe).is_file():
        return {"skipped": "image-to-gcode not installed (apt-get install linuxcnc-uspace)"}
    probe = subprocess.run([py, "-c", "import PIL, numpy, rs274.author"], capture_output=True)
    if probe.returncode:
        return {"skipped": "image-to-gcode needs python3-pil and python3-numpy: "
                           + probe.stderr.decode().strip().splitlines()[-1]}
    opts = dict(invert=False, normalize=False, expand=0, pixel_size=MM, depth=DEPTH_MM,
                pixelstep=int(round(BALL.stepover_mm / MM)), tool_diameter=BALL.diameter_mm,
                safety_height=5.0, tool_type=0, tolerance=TOL / 2, feed_rate=BALL.feed_mm_min,
                plunge_feed_rate=BALL.plunge_mm_min, units=1, pattern=0, converter=2,
                bounded=0, contact_angle=45, spindle_speed=BALL.spindle_rpm,
                roughing_offset=0.0, roughing_depth=0.0)
    t0 = time.perf_counter()
    with open(out, "w") as fh:
        try:
            done = subprocess.run([py, "-c", DRIVER, exe, str(png), json.dumps(opts)],
                                  stdout=fh, stderr=subprocess.PIPE, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"skipped": f"image-to-gcode did not finish within {timeout:g} s"}
    secs = time.perf_counter() - t0
    if done.returncode:
        return {"skipped": "image-to-gcode failed: "
                           + done.stderr.decode(errors="replace").strip().splitlines()[-1]}
    return {"total_s": round(secs, 2), "gcode_bytes": out.stat().st_size,
            "gcode_lines": sum(1 for _ in open(out)),
            "long_lines": sum(1 for ln in open(out) if len(ln.rstrip("\n")) > 79),
            "has_G64": any(ln.startswith("G64") for ln in open(out))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=None,
                    help="mill only the first N pixel rows (quick look); default all")
    ap.add_argument("--no-linuxcnc", action="store_true")
    ap.add_argument("--timeout", type=float, default=1800.0,
                    help="seconds image-to-gcode may take")
    ap.add_argument("--keep", type=Path, default=None, help="keep the outputs in this folder")
    ap.add_argument("--compare-no-rest", action="store_true",
                    help="also plan rough + finish without rest machining, for comparison")
    args = ap.parse_args()
    rows, cols = int(round(HEIGHT_MM / MM)) + 1, int(round(WIDTH_MM / MM)) + 1
    g = heightmap(rows, cols)
    if args.rows:
        g = g[: args.rows]
    g8 = np.rint(g * 255).astype(np.uint8)
    z = (BASE_MM + DEPTH_MM * g8.astype(np.float32) / 255.0).astype(np.float32)
    tmp = Path(tempfile.mkdtemp(prefix="stiacciato-bench-"))
    out = args.keep or tmp
    out.mkdir(parents=True, exist_ok=True)
    png = out / "cnc-bench.png"
    cv2.imwrite(str(png), g8)
    print(f"heightmap {g8.shape[1]} x {g8.shape[0]} samples = "
          f"{(g8.shape[1] - 1) * MM:.0f} x {(g8.shape[0] - 1) * MM:.0f} mm at {MM} mm/px; "
          f"3 mm ball, step-over {BALL.stepover_mm} mm, tolerance {TOL / 2} mm per scan line")
    fin = ours(z, False, out / "finish")
    print(f"stiacciato finish only: compensation {fin['compensation_s']} s, toolpath "
          f"{fin['toolpath_s']} s (incl. compensation), G-code {fin['write_s']} s -> "
          f"{fin['gcode_lines']} lines, {fin['gcode_bytes'] / 1e6:.1f} MB; "
          f"total {fin['total_s']} s")
    t0 = time.perf_counter()
    sim = simulate.simulate(fin["_rel"], fin["_tp"], TOL)
    t_sim = time.perf_counter() - t0
    print(f"simulated cut {t_sim:.1f} s: gouge {sim.report['max_gouge_mm']} mm, RMS "
          f"{sim.report['rms_deviation_mm']} mm, {100 * sim.report['within_0.1mm_share']:.1f} % "
          f"within 0.1 mm, unreachable {100 * sim.report['unreachable_share']:.1f} %")
    full = ours(z, True, out / "full")
    print(f"stiacciato rough (6 mm flat) + finish: toolpath {full['toolpath_s']} s, G-code "
          f"{full['write_s']} s -> {full['gcode_lines']} lines, "
          f"{full['gcode_bytes'] / 1e6:.1f} MB")
    print("  " + rest_figures(full))
    if args.compare_no_rest:        # the same plan with rest machining switched off, for scale
        real = toolpath._rest
        toolpath._rest = lambda *a, **k: ([], None)
        try:
            bare = ours(z, True, out / "bare")
        finally:
            toolpath._rest = real
        print(f"  without rest machining: toolpath {bare['toolpath_s']} s -> "
              f"{bare['gcode_lines']} lines; " + rest_figures(bare))
    if args.no_linuxcnc:
        return
    lc = linuxcnc(png, out / "image-to-gcode.ngc", args.timeout)
    if "skipped" in lc:
        print(f"LinuxCNC image-to-gcode: {lc['skipped']}")
        return
    print(f"LinuxCNC image-to-gcode (same PNG, tool, step-over, tolerance): {lc['total_s']} s -> "
          f"{lc['gcode_lines']} lines, {lc['gcode_bytes'] / 1e6:.1f} MB "
          f"({lc['long_lines']} lines over 79 chars, G64: {lc['has_G64']})")
    print(f"speed ratio image-to-gcode / stiacciato (finish, same run): "
          f"{lc['total_s'] / fin['total_s']:.1f} x")
    if args.keep is None:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
