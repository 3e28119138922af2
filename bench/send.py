"""Character counting vs send-and-wait, GRBL at a simulated 115200 baud, same run, same job.

The emulator models the wire (ten bit-times a byte, both ways, and optionally a USB adapter's
latency) so the figures are what a real 115200-baud link allows, not what a pty does. Motion is
sped up so the link, not the cutter, is the limit: this measures the protocol.

    .venv/bin/python bench/send.py [--lines 3000] [--latency-ms 0 1 4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from stiacciato.send import send_file
from stiacciato.send.emulate import GrblEmulator

BAUD = 115200


def job(n: int) -> list[str]:
    """Short segments, as a relief finishing pass makes: ~0.1 mm moves, ~17 bytes a line."""
    out = ["G21", "G90", "G1 Z-0.5 F1200"]
    for i in range(n - 3):
        out.append(f"G1 X{(i % 500) * 0.1:.3f} Y{(i // 500) * 0.1:.3f}")
    return out


def run(path: Path, mode: str, latency_s: float) -> dict[str, float]:
    emu = GrblEmulator(baud=BAUD, latency_s=latency_s, speed=1e6)
    emu.start()
    try:
        t0 = time.monotonic()
        res = send_file(path, emu.port, "grbl", mode=mode, journal=False, handle_signals=False,
                        options={"poll_hz": 5.0})
        dt = time.monotonic() - t0
    finally:
        emu.stop()
    assert res.completed and emu.overruns == 0
    # time the job itself (from the first program byte): the handshake is the same for both
    lines = res.lines_acked
    return {"lines_s": lines / res.elapsed_s, "util": res.bytes_sent * 10 / (res.elapsed_s * BAUD),
            "elapsed": res.elapsed_s, "total": dt, "max_unacked": emu.max_unacked}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=3000)
    ap.add_argument("--latency-ms", type=float, nargs="*", default=[0.0, 1.0])
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "short.nc"
        path.write_text("\n".join(job(a.lines)) + "\n")
        avg = sum(len(x.replace(" ", "")) + 1 for x in job(a.lines)) / a.lines
        print(f"GRBL emulator at {BAUD} baud, {a.lines} lines of short segments "
              f"({avg:.1f} bytes a line on the wire)")
        for lat in a.latency_ms:
            cc = run(path, "count", lat / 1000)
            sw = run(path, "wait", lat / 1000)
            print(f"  latency {lat:g} ms each way:")
            for name, r in (("character counting", cc), ("send-and-wait", sw)):
                print(f"    {name:19s} {r['lines_s']:7.0f} lines/s  link {r['util'] * 100:5.1f} %"
                      f"  ({r['elapsed']:.2f} s, max {r['max_unacked']} bytes unacked)")
            print(f"    ratio (counting / send-and-wait): {cc['lines_s'] / sw['lines_s']:.2f}x")


if __name__ == "__main__":
    main()
