"""Jogging and zeroing a GRBL mill: the touch-off between two tool files, without another sender.

Between the roughing and the finishing file the operator changes the tool and must tell GRBL
where the new tip is: jog it down onto a known surface (a feeler or paper) and set that Z there
(`G10 L20 P0 Z…`: the offset of the coordinate system in use, so that here reads the value).
GRBL 1.1 jogs with `$J=` lines, from Idle or Jog only, and cancels a jog with the realtime
byte 0x85 (the remaining motion is dropped, the position kept). `$J=` moves are incremental
(`G91`) unless asked otherwise; a jog never changes the parser's modal state.

With a touch plate (a metal plate of known thickness on the reference surface, its clip on the
bit), `Jogger.probe_z` touches off without eyes: `G38.2` down until the circuit closes, back off,
once more slowly, and GRBL's `[PRB:]` (the trigger point, in machine coordinates) fixes Z. The
machine stops past the trigger by its deceleration, so the stop position is never used.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from .. import profiles as _profiles
from ..errors import StiacciatoError
from .grbl_messages import Status, alarm_text, await_banner, code_of, error_text, parse_status
from .link import Link, parse_sim, serial_defaults

JOG_CANCEL = b"\x85"
AXES = "XYZ"
STEPS_MM = (0.01, 0.1, 1.0, 10.0)
MAX_Z_DOWN_MM = 1.0          # one key never jogs Z down further: a reflex press at 10 mm breaks a bit
FEED_XY_MM_MIN = 1000.0
FEED_Z_MM_MIN = 300.0
PROBE_FEED_MM_MIN = 100.0    # the seeking pass; the measuring pass is a quarter of it
PROBE_DEPTH_MM = 10.0       # the furthest a probe looks: an unclipped lead drives this far in
PROBE_BACKOFF_MM = 1.0       # up between the two passes
PROBE_RETRACT_MM = 5.0       # up after the measuring pass, clear of the plate to take it away
_PRB = re.compile(r"^\[PRB:([-+\d.]+),([-+\d.]+),([-+\d.]+):([01])\]$")


def feed_for(axis: str) -> float:
    """The jog feed along an axis: Z slower, as it moves toward the stock."""
    return FEED_Z_MM_MIN if axis == "Z" else FEED_XY_MM_MIN


MAX_Z_MM = 1000.0   # beyond any mill's Z travel: a larger touch-off height is a typo


@dataclass(frozen=True)
class Probe:
    """A touch plate `plate_mm` thick lying on the surface whose work Z is `surface_z`."""

    plate_mm: float
    surface_z: float = 0.0
    depth_mm: float = PROBE_DEPTH_MM
    feed: float = PROBE_FEED_MM_MIN

    def check(self) -> "Probe":
        """Refuse a plate, travel or feed no workshop uses (before the port opens)."""
        if not 0.0 <= self.plate_mm <= 100.0:
            raise StiacciatoError(f"--probe {self.plate_mm:g}: give the touch plate's "
                                  "thickness, 0-100 mm")
        if not 0.5 <= self.depth_mm <= 200.0:
            raise StiacciatoError(f"--probe-depth {self.depth_mm:g}: between 0.5 and 200 mm")
        if not 5.0 <= self.feed <= 1000.0:
            raise StiacciatoError(f"--probe-feed {self.feed:g}: between 5 and 1000 mm/min (a "
                                  "probe runs into the plate: slow)")
        if not abs(self.surface_z) <= MAX_Z_MM:         # nan too: it would go out as 'Znan'
            raise StiacciatoError(f"--z {self.surface_z:g}: give the touch-off height in mm, "
                                  f"within ±{MAX_Z_MM:g}")
        return self


@dataclass(frozen=True)
class Where:
    """The machine's state and its tool position in work coordinates (mm)."""

    state: str
    work: tuple[float, float, float]
    machine: tuple[float, float, float]
    pins: str = ""                  # GRBL's active input pins: "P" while the probe is closed


class Jogger:
    """A GRBL controller held for jogging and zeroing (not for streaming a file)."""

    def __init__(self, link: Link, *, boot_wait_s: float = 2.5, timeout_s: float = 5.0) -> None:
        self.link = link
        self.boot_wait = boot_wait_s
        self.timeout = timeout_s
        self._wco: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.last: Where | None = None
        self.alarm: int | None = None          # the last ALARM:N heard
        self.restarted = False                 # the board restarted as the port opened
        # polled while waiting on GRBL: True stops what runs (the console's keys during a probe)
        self.stop_requested: Callable[[], bool] | None = None

    # -- talking ---------------------------------------------------------------------------
    def _read(self, pred: Callable[[str], bool], timeout: float) -> str | None:
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            if self.stop_requested is not None and self.stop_requested():
                raise StiacciatoError("stopped by a key: feed hold sent, the machine is held "
                                      "and Z was not set (the next `jog` or `send` resets GRBL "
                                      "out of the hold)")
            msg = self.link.get(min(left, 0.05))
            if msg is None:
                continue
            if msg.startswith("ALARM:"):
                code = self.alarm = code_of(msg)
                raise StiacciatoError(f"GRBL alarm {code}: {alarm_text(code)}")
            st = parse_status(msg)
            if st is not None:
                self._take(st)
            if pred(msg):
                return msg
        return None

    def _take(self, st: Status) -> None:
        if st.wco is not None:
            self._wco = tuple(st.wco[:3])           # type: ignore[assignment]
        if st.mpos is not None:
            m = tuple(st.mpos[:3])
            w = tuple(a - o for a, o in zip(m, self._wco))
        elif st.wpos is not None:
            w = tuple(st.wpos[:3])
            m = tuple(a + o for a, o in zip(w, self._wco))
        else:
            return
        self.last = Where(st.state, w, m, st.pins)   # type: ignore[arg-type]

    @property
    def wco(self) -> tuple[float, float, float]:
        """The work offset in use, as GRBL last reported it (WCO:)."""
        return self._wco

    def command(self, line: str, timeout: float | None = None,
                heard: list[str] | None = None) -> None:
        """Send one line and wait for its `ok`; an `error:N` is a StiacciatoError naming it.
        `heard` collects the `[...]` messages that arrive meanwhile (a probe's `[PRB:]`)."""
        timeout = self.timeout if timeout is None else timeout
        self.link.write(line.encode("ascii") + b"\n")

        def acked(m: str) -> bool:
            if heard is not None and m.startswith("["):
                heard.append(m)
            return m == "ok" or m.startswith("error:")
        ack = self._read(acked, timeout)
        if ack is None:
            raise StiacciatoError(f"GRBL did not answer '{line}' within {timeout:g} s")
        if ack != "ok":
            code = code_of(ack)
            raise StiacciatoError(f"GRBL refused '{line}': error:{code} ({error_text(code)})")

    def connect(self, *, alarm_ok: bool = False) -> Where:
        """Wait for the banner (opening the port resets most boards), then read where it is;
        a machine in alarm is refused unless `alarm_ok` (to home or unlock it next)."""
        _, self.restarted = await_banner(self._read, self.link.write, self.boot_wait,
                                        self.link.name)
        self.link.drain()
        where = self.where()
        if where.state.startswith("Alarm") and not alarm_ok:
            raise StiacciatoError("GRBL is in alarm (locked): home it (--home) or unlock it "
                                  "(--unlock) before jogging")
        return where

    def unlock(self) -> Where:
        """`$X`: out of an alarm without homing (the position may be wrong: home if you can)."""
        self.command("$X")
        return self.where()

    def home(self, timeout: float = 120.0) -> Where:
        """`$H`: the homing cycle, which GRBL acknowledges once the switches are found."""
        self.link.write(b"$H\n")
        ack = self._read(lambda m: m == "ok" or m.startswith("error:"), timeout)
        if ack is None:
            raise StiacciatoError(f"GRBL did not finish homing within {timeout:g} s")
        if ack != "ok":
            code = code_of(ack)
            raise StiacciatoError(f"GRBL refused to home ($H): error:{code} ({error_text(code)})")
        return self.wait_idle()

    def where(self) -> Where:
        """A fresh status report."""
        self.link.write(b"?")
        if self._read(lambda m: m.startswith("<"), self.timeout) is None or self.last is None:
            raise StiacciatoError(f"GRBL sent no status report within {self.timeout:g} s")
        return self.last

    def wait_idle(self, timeout: float = 120.0) -> Where:
        end = time.monotonic() + timeout
        while True:
            w = self.where()
            if w.state == "Idle":
                return w
            if time.monotonic() > end:
                raise StiacciatoError(f"GRBL is still {w.state} after {timeout:g} s")
            time.sleep(0.2)

    # -- moving and zeroing ----------------------------------------------------------------
    def jog(self, *, feed: float, absolute: bool = False, **axes: float) -> None:
        """One `$J=` move: by the given mm (or to them in work coordinates with `absolute`)."""
        words = "".join(f"{a}{axes[a]:.3f}" for a in AXES if a in axes)
        if not words:
            return
        self.command(f"$J=G21{'G90' if absolute else 'G91'}{words}F{feed:g}")

    def cancel(self) -> None:
        """Stop a running jog where it is."""
        self.link.write(JOG_CANCEL)

    def hold(self) -> None:
        """Feed hold: GRBL decelerates any motion, a probe's included, and keeps position."""
        self.link.write(b"!")

    def probe_z(self, probe: Probe) -> tuple[float, Where]:
        """Touch off on the plate: returns the trigger's machine Z (the measuring pass) and
        where the tool is after the retract, its position set to read its height above the
        plate's surface. Interrupted (Ctrl-C, SIGTERM, an error), the motion is held."""
        probe.check()
        self.wait_idle()
        try:
            self._probe_pass(probe.depth_mm, probe.feed)
            self.jog(feed=FEED_Z_MM_MIN, Z=PROBE_BACKOFF_MM)
            self.wait_idle()
            touch = self._probe_pass(2.0 * PROBE_BACKOFF_MM, probe.feed / 4.0)
            self.jog(feed=FEED_Z_MM_MIN, Z=PROBE_RETRACT_MM)
            here = self.wait_idle()
        except BaseException:
            self.hold()
            raise
        # the tip touched the plate's top, surface_z + plate_mm; it is now that much higher
        return touch, self.set_work(Z=probe.surface_z + probe.plate_mm + (here.machine[2] - touch))

    def _probe_pass(self, travel: float, feed: float) -> float:
        """One `G38.2` down by at most `travel` mm: the trigger's machine Z from `[PRB:]`. The
        parser is left in G90 G80, so no later line probes or moves incrementally by mode."""
        heard: list[str] = []
        line = f"G21G91G38.2Z-{travel:.3f}F{feed:g}"
        self.alarm = None
        try:
            self.command(line, timeout=travel / feed * 60.0 * 1.5 + self.timeout, heard=heard)
        except StiacciatoError:
            why = {4: "the probe touches before it moves (GRBL alarm 4): is the clip on the "
                      "plate, or the tool on it? Raise the tool (--move Z=5)",
                   5: f"no contact within {travel:g} mm (GRBL alarm 5): is the plate under the "
                      "tool and its clip on the bit? (--probe-depth goes further)"}
            if self.alarm in why:
                raise StiacciatoError(f"probing: {why[self.alarm]}; then --unlock and probe "
                                      "again") from None
            raise
        self.command("G90G80")
        found = [m for m in map(_PRB.match, heard) if m]
        if not found or found[-1].group(4) != "1":
            raise StiacciatoError(f"GRBL answered '{line}' without a contact ([PRB:] "
                                  f"{'missing' if not found else 'says none'})")
        return float(found[-1].group(3))

    def set_work(self, **axes: float) -> Where:
        """Make the tool's present position read these work coordinates (G10 L20 P0)."""
        words = "".join(f"{a}{axes[a]:.3f}" for a in AXES if a in axes)
        self.wait_idle()
        self.command(f"G21G10L20P0{words}")      # G21: the values are millimetres
        where = self.where()
        for i, a in enumerate(AXES):
            if a in axes and abs(where.work[i] - axes[a]) > 0.002:
                raise StiacciatoError(f"GRBL took the offset but reports {a}{where.work[i]:.3f}, "
                                      f"not {a}{axes[a]:.3f}")
        return where


def link_settings(port: str, profile: str | None = None, baud: int | None = None,
                  dtr: bool | None = None) -> tuple[int, bool]:
    """(baud, dtr) to open `port` with for jogging: as given, else `profile`'s [serial], else
    GRBL's defaults. Refuses a profile or an emulator that is not GRBL's before the port opens:
    jog speaks GRBL's `$J=`, which a printer would take for an unknown command."""
    prof = _profiles.load(profile) if profile is not None else None
    ser = prof.serial if prof is not None else None
    if prof is not None:
        # a profile without [serial] speaks its kind's protocol (prusa-mk4: a printer's Marlin)
        speaks = ser.protocol if ser is not None else _profiles.KIND_PROTOCOL.get(prof.kind)
        if speaks is None:
            raise StiacciatoError(f"profile {prof.name} is export only: jog drives GRBL mills")
        if speaks != "grbl":
            raise StiacciatoError(f"profile {prof.name} speaks {speaks}: jog drives GRBL mills")
    if port.startswith("sim://") and parse_sim(port)[0] != "grbl":
        raise StiacciatoError(f"{port.split('?')[0]} is not a GRBL emulator: jog drives GRBL mills")
    return serial_defaults(ser, baud, dtr)


def run_script(jogger: Jogger, moves: Sequence[tuple[str, float]],
               sets: Sequence[tuple[str, float]], probe: Probe | None = None
               ) -> tuple[Where, float | None]:
    """Without a keyboard: each jog in order (waited for), then the offsets, then the probe.
    Returns where the tool ends and the probe's trigger (machine Z) if it probed."""
    where = jogger.where()
    for axis, mm in moves:
        jogger.jog(feed=feed_for(axis), **{axis: mm})
        try:
            where = jogger.wait_idle()
        except BaseException:     # Ctrl-C, SIGTERM, a lost report: GRBL would finish the
            jogger.cancel()       # planned jog by itself, so stop it here
            raise
    if sets:
        where = jogger.set_work(**dict(sets))
    touch = None
    if probe is not None:
        touch, where = jogger.probe_z(probe)
    return where, touch


# ---------------------------------------------------------------------------------------------
# the keyboard console (keys arrive already decoded, so the loop runs under tests too)

KEYS = {"left": ("X", -1), "right": ("X", 1), "up": ("Y", 1), "down": ("Y", -1),
        "pgup": ("Z", 1), "pgdn": ("Z", -1), "+": ("Z", 1), "-": ("Z", -1)}
ESCAPES = {"\x1b[A": "up", "\x1b[B": "down", "\x1b[C": "right", "\x1b[D": "left",
           "\x1b[5~": "pgup", "\x1b[6~": "pgdn"}


def help_line(step: float, z_value: float, at: tuple[float, float] | None,
              probe: bool = False) -> str:
    go = f", g: go to X{at[0]:g} Y{at[1]:g} at this height" if at else ""
    p = ", p: probe the plate (any key stops it)" if probe else ""
    return (f"arrows: X/Y, PgUp/PgDn or +/-: Z, [ ]: step ({step:g} mm), z: set Z{z_value:g} "
            f"here{p}, x/y: set X0/Y0 here{go}, space: stop, q: quit")


def console(jogger: Jogger, keys: Iterator[str | None], show: Callable[[str], None], *,
            live: Callable[[str], None] | None = None, z_value: float = 0.0,
            at: tuple[float, float] | None = None, step: float = 1.0,
            probe: Callable[[], tuple[float, Where]] | None = None,
            circuit_check: bool = True) -> Where | None:
    """Jog from keys until `q`; returns where Z was last set (None if it never was), in the
    work frame in force at the end.

    `show` says a line; `live` (default `show`) redraws the status line in place. `keys` yields a decoded key (`ESCAPES`' names or the character) or None when none came
    within a tick; the loop polls the status between keys. A jog key while a jog runs is
    taken once that one ends (GRBL queues jogs; a held key would run on after its release).
    `probe` (the `p` key) touches off on a plate and sets Z, as `z` does by eye; with
    `circuit_check` it first asks for the plate to be touched to the bit and waits to see the
    probe input close (`Pn:P`): a lead left unclipped never closes it, and the probe would drive
    the bit into the plate for its whole travel.
    """
    steps = list(STEPS_MM)
    i = steps.index(step) if step in steps else 2
    zeroed: Where | None = None
    live = live or show
    show(help_line(steps[i], z_value, at, probe is not None))
    circuit = not circuit_check      # the probe input seen to close (or no check asked)
    for key in keys:
        where = jogger.where()
        if probe is not None and not circuit and "P" in where.pins:
            circuit = True
            show("the probe input closed: the lead works. Lay the plate under the bit, a few mm "
                 "below it, then press p to probe")
        if key is None:
            live(_status_line(where, steps[i]))
            continue
        if key in ("q", "\x03"):
            jogger.cancel()
            break
        if key == " ":
            jogger.cancel()
        elif key in ("[", "]"):
            i = max(0, i - 1) if key == "[" else min(len(steps) - 1, i + 1)
            show(help_line(steps[i], z_value, at, probe is not None))
        elif key in KEYS:
            if where.state == "Jog":
                continue
            axis, sign = KEYS[key]
            d = steps[i] if axis != "Z" or sign > 0 else min(steps[i], MAX_Z_DOWN_MM)
            jogger.jog(feed=feed_for(axis), **{axis: sign * d})
        elif key == "g" and at is not None:
            jogger.jog(feed=FEED_XY_MM_MIN, absolute=True, X=at[0], Y=at[1])
        elif key == "p" and probe is not None and not circuit:
            show("circuit check first: touch the plate to the bit (its lead clipped on), and "
                 "this says when the probe input closes")
        elif key == "p" and probe is not None:
            touch, zeroed = probe()
            show(f"the plate touched at machine Z{touch:.3f}: Z set, the tool now at "
                 f"Z{zeroed.work[2]:.3f}")
        elif key in ("z", "x", "y"):
            axis = key.upper()
            where = jogger.set_work(**{axis: z_value if axis == "Z" else 0.0})
            show(f"set {axis}{z_value if axis == 'Z' else 0.0:g} here")
            if axis == "Z":
                zeroed = where
        live(_status_line(jogger.where(), steps[i]))
    return None if zeroed is None else _in_frame(zeroed, jogger.where())


def _in_frame(point: Where, now: Where) -> Where:
    """`point` in the work frame in force at `now`: an X or Y zeroed after Z was set moves the
    frame, and the set point's work X, Y with it (its machine position stays)."""
    wco = [m - w for m, w in zip(now.machine, now.work)]
    work = tuple(m - o for m, o in zip(point.machine, wco))
    return Where(point.state, work, point.machine, point.pins)  # type: ignore[arg-type]


def _status_line(w: Where, step: float) -> str:
    x, y, z = w.work
    closed = "  probe closed" if "P" in w.pins else ""
    return f"{w.state:5s} X{x:9.3f} Y{y:9.3f} Z{z:9.3f}  (work mm; step {step:g}){closed}"
