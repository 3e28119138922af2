"""A GRBL 1.1 emulator: the parts of the firmware a sender can get wrong.

Modelled after GRBL 1.1's protocol loop: a 128-byte serial receive ring that *drops* bytes when
full (as the AVR's ISR does), an 80-character line buffer, a 15-block planner that blocks the
parser (and so the `ok`) while full, motion timed from feed rates, real-time commands picked off
the stream (`?` `!` `~` 0x18), `$` system commands, check mode, alarms, and the error codes a
real controller answers for unsupported words. A critical alarm (ALARM:1 hard limit, ALARM:2
soft limit) answers nothing, not even `?`, until a soft reset, as protocol.c's alarm loop does.
M0 is a program pause as in GRBL's gcode.c: the planner runs empty, the machine holds
(`Hold:0`) and the M0 is acknowledged only after a cycle start (`~`); what arrives meanwhile
waits in the receive ring. M1 is ignored, as GRBL does.
G4 puts nothing in the planner: the parser waits for it to empty, then dwells reporting `Idle`
with the G4's `ok` still owed, as GRBL 1.1 does. `$I` reports the planner and ring sizes.
Work coordinates: G54-G59 offsets set with G10 L2/L20 (P0 = the system in use), moves in work
coordinates (G53 in machine ones), `WCO:` in the status report when it changes and every tenth
report, as GRBL sends it. Jogging: `$J=` (only from Idle or Jog, error:8 otherwise; error:16 for
a jog without a feed or with words a jog may not hold), and the jog cancel 0x85, which drops
the jog's remaining motion and leaves the machine Idle where it stopped.
Probing (G38.2-G38.5) against a touch plate whose top is at machine Z `probe_z`: the parser runs
the planner empty, refuses a probe already in contact with ALARM:4, moves at F and stops past the
contact by the deceleration distance (as GRBL's motion cancel does), reports the trigger point in
machine coordinates as `[PRB:x,y,z:1]` and only then acknowledges the line; no contact within
the travel is ALARM:5 (G38.2/G38.4) and `[PRB:…:0]`. `Pn:P` is in the status while touching.
Overrides (0x90-0x9D): feed and spindle 10-200 %, rapids 100/50/25 %, applied to each block as
it starts (jogs excepted), `Ov:` in the status when they change and now and then.
G10 L2/L20, G28.1 and G30.1 write EEPROM, as settings.c does: the parser first runs the planner
empty (FORCE_BUFFER_SYNC_DURING_EEPROM_WRITE), then the AVR writes with interrupts off, and
every byte that reaches the UART meanwhile is lost (config.h: GUIs must wait for the `ok` of
such a block before sending more); the `ok` comes once the write is done.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from dataclasses import dataclass, replace

from ...gcode_words import GRBL_G, GRBL_LETTERS, GRBL_M, writes_grbl_eeprom
from .base import Emulator, Faults

VERSION = "1.1h"
BANNER = f"Grbl {VERSION} ['$' for help]"

_G_OK = {float(g) for g in GRBL_G}
_M_OK = {int(m) for m in GRBL_M}
_LETTERS = GRBL_LETTERS
_GROUP = {**{g: "motion" for g in (0, 1, 2, 3, 38.2, 38.3, 38.4, 38.5, 80)},
          **{g: "plane" for g in (17, 18, 19)}, **{g: "distance" for g in (90, 91)},
          **{g: "units" for g in (20, 21)}, **{g: "wcs" for g in (54, 55, 56, 57, 58, 59)},
          **{g: "feedmode" for g in (93, 94)},
          **{g: "nonmodal" for g in (4, 10, 28, 28.1, 30, 30.1, 53, 92, 92.1)}}
_NUM = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)")
# How long the AVR keeps interrupts off for an EEPROM-writing block (writes_grbl_eeprom): the
# coordinate data, N_AXIS floats and a checksum byte, at ~3.4 ms a byte.
EEPROM_WRITE_S = (3 * 4 + 1) * 0.0034


@dataclass
class Block:
    line: str
    duration: float
    target: tuple[float, float, float]
    motion: bool
    spindle: str | None = None
    pause: bool = False          # M0 in the block: hold once it and all before it have run
    dwell: bool = False          # G4: no planner block; the parser waits it out (see _dwell)
    probe: float | None = None   # G38.x: the parser runs the cycle itself (see _probe)
    override: str = "feed"       # which override scales it: "feed", "rapid" or "" (jogs)


class GrblEmulator(Emulator):
    """GRBL 1.1 on a pty. `speed` divides every motion time (1 = real time)."""

    eol = b"\r\n"
    name = "grbl-emulator"

    def __init__(self, *, rx_buffer: int = 128, planner_blocks: int = 15, speed: float = 1.0,
                 rapid_mm_min: float = 3000.0, parse_time_s: float = 0.0, baud: int | None = None,
                 latency_s: float = 0.0, faults: Faults | None = None,
                 reset_on_open: bool = True, report_buffer: bool = True,
                 probe_z: float | None = None, z_accel_mm_s2: float = 10.0,
                 park_s: float = 0.3, decel_s: float = 0.0) -> None:
        super().__init__(baud=baud, latency_s=latency_s, faults=faults, reset_on_open=reset_on_open)
        self.rx_size = rx_buffer
        self.planner_size = planner_blocks
        self.speed = speed
        self.rapid = rapid_mm_min
        self.parse_time = parse_time_s
        self.report_buffer = report_buffer
        self.probe_z = probe_z            # machine Z of the touch plate's top (None: no plate)
        self.z_accel = z_accel_mm_s2      # GRBL's $122: how far a probe overshoots its contact
        self.probe_position = [0.0, 0.0, 0.0]   # the last trigger point, as [PRB:] reports it
        # what the tests read
        self.log: list[str] = []          # lines acknowledged with ok, as parsed
        self.executed: list[str] = []     # lines whose block finished executing, in order
        self.checked: list[str] = []      # lines parsed in $C check mode
        self.errors: list[tuple[str, int]] = []
        self.events: list[str] = []       # realtime commands and state changes, in order
        self.max_unacked = 0              # most bytes received and not yet acknowledged
        self.max_ring = 0
        self.overruns = 0                 # bytes lost because the ring was full
        self.eeprom_lost = 0              # of those, line bytes that came during an EEPROM write
        self.acks = 0
        self.status_unanswered = 0        # `?` received in a critical alarm, never answered
        self.spindle = "M5"
        self.settings: dict[int, float] = {10: 2.0 if report_buffer else 1.0, 110: rapid_mm_min}
        self.offsets = {w: [0.0, 0.0, 0.0] for w in range(54, 60)}   # G54-G59, kept in EEPROM
        self.jogs: list[str] = []         # $J= lines accepted, as parsed
        self.motion_s = 0.0               # time the executed blocks took, overrides applied
        self._booted = False
        # the safety door (GRBL 1.1 with parking): its switch is an input, kept over resets
        self.park_s = park_s              # the parking retract's time, and the restore's
        self.decel_s = decel_s            # a feed hold's deceleration (Hold:1), wall clock
        self.door_open = False
        self._door_close_at: float | None = None
        self._reset_state(initial=True)

    # -- state -----------------------------------------------------------------------------
    def _reset_state(self, initial: bool = False) -> None:
        self.ring = bytearray()
        self.linebuf = bytearray()
        self.line_raw = 0            # bytes pulled from the ring for the line being parsed
        self.line_done = False
        self.comment = False
        self.overflow = False
        self.planner: deque[Block] = deque()
        self.current_end: float | None = None
        self.hold_remaining: float | None = None
        self.state = "Idle"
        self.check = False
        self.pending_status = 0
        self.parse_ready_at = 0.0
        self._block_from = [0.0, 0.0, 0.0] if initial else list(self.pos)
        self.flow: str | None = None     # M0 under way: "sync", then "hold", then "resumed"
        self.dwell_until: float | None = None   # a G4 being waited out, with its ok still owed
        self.eeprom_until: float | None = None  # an EEPROM write under way (interrupts off)
        self._eeprom_block: Block | None = None  # the block that writes it, queued once done
        self.probing: tuple[float, list[float], list[float] | None] | None = None  # end, stop, hit
        self._stale: str | None = None   # the stale report to send before the next ok
        # A critical alarm (hard or soft limit, protocol.c): GRBL spins waiting for a reset and
        # runs nothing else, so `?` goes unanswered and no line is parsed
        self.critical = False
        if initial:
            self.pos = [0.0, 0.0, 0.0]
        self.units = 21
        self.distance = 90
        self.motion = 0
        self.feed = 0.0
        self.wcs = 54
        self.spindle = "M5"
        self.spindle_speed = 0.0
        self.ov = (100, 100, 100)        # feed, rapid, spindle %: a reset restores them
        self._reports = 0                # and the report counters: WCO and Ov come in the first
        self._wco_sent: tuple[float, ...] | None = None
        self._ov_sent: tuple[int, ...] | None = None
        # "parking" (Door:2), "parked" (Door:1 ajar, Door:0 closed) or "restoring" (Door:3)
        self.door_phase: str | None = None
        self._door_until = 0.0
        self._decel_until = 0.0          # a feed hold decelerates (Hold:1) until then
        if self.door_open:               # GRBL's startup check: a door ajar is a door state
            self.state, self.door_phase = "Door", "parked"

    def power_on(self) -> None:
        """The board restarts (DTR on open): the MCU counts its position from 0 where the tool
        stands, keeps the G54-G59 offsets (EEPROM), and with homing on ($22=1) wakes in alarm."""
        self._booted = True
        self._reset_state()
        self.pos = [0.0, 0.0, 0.0]
        self._block_from = [0.0, 0.0, 0.0]
        self.events.append("boot")
        self.emit_raw(b"\r\n")
        self.emit(BANNER)
        if self.settings.get(22):
            self.state = "Alarm"
            self.emit("[MSG:'$H'|'$X' to unlock]")

    def open_door(self) -> None:
        """The safety door's switch opens: a cycle or feed hold decelerates and parks (Door:2,
        motion: a reset then throws ALARM:3), then waits parked, Door:1 while the door is ajar;
        from Idle it is Door:1 at once. Feed holds are ignored in the door state."""
        self.door_open = True
        self.events.append("door-open")
        if self.faults.door_close_s is not None:
            self._door_close_at = time.monotonic() + self.faults.door_close_s
        if self.state in ("Alarm", "Door") or self.critical or self.flow == "hold":
            return
        if self.state == "Jog":
            self._stop_jog()
        now = time.monotonic()
        moving = self.current_end is not None or self.hold_remaining is not None \
            or bool(self.planner)
        if self.current_end is not None:
            self.hold_remaining = max(0.0, self.current_end - now)
            self.current_end = None
        self.state = "Door"
        self.door_phase = "parking" if moving else "parked"
        self._door_until = now + self.park_s

    def close_door(self) -> None:
        """The switch closes: a parked machine reports Door:0 and `~` resumes it."""
        self.door_open = False
        self._door_close_at = None
        self.events.append("door-close")

    def _door(self, now: float, wake: list[float]) -> None:
        """Parking and restoring run their time; restored, the cycle goes on where it held."""
        if self._door_close_at is not None:
            if now >= self._door_close_at:
                self.close_door()
            else:
                wake.append(self._door_close_at)
        if self.state != "Door" or self.door_phase not in ("parking", "restoring"):
            return
        if now < self._door_until:
            wake.append(self._door_until)
            return
        if self.door_phase == "parking":
            self.door_phase = "parked"
            return
        self.door_phase = None
        self.events.append("door-resumed")
        if self.planner or self.hold_remaining is not None:
            self.state = "Run"
            if self.hold_remaining is not None:
                self.current_end = now + self.hold_remaining
                self.hold_remaining = None
        else:
            self.state = "Idle"

    def emit(self, text: str) -> None:
        if self.faults.alarm_lost and text.startswith("ALARM:"):
            self.events.append(f"lost {text}")     # raised, and lost on the wire
            return
        super().emit(text)

    @property
    def wco(self) -> list[float]:
        """The work coordinate offset in use: work = machine - wco."""
        return self.offsets[self.wcs]

    def is_realtime(self, b: int) -> bool:
        return b in (0x3F, 0x21, 0x7E, 0x18) or b >= 0x80

    @property
    def unacked(self) -> int:
        return len(self.ring) + self.line_raw

    # -- bytes in --------------------------------------------------------------------------
    def on_byte(self, b: int) -> None:
        if self.eeprom_until is not None and time.monotonic() < self.eeprom_until:
            # interrupts are off for the EEPROM write: the byte is lost (a `?` with it: harmless)
            if not self.is_realtime(b):
                self.overruns += 1
                self.eeprom_lost += 1
            return
        if b == 0x3F:      # ?
            self.pending_status += 1
            return
        if b == 0x21 and self.faults.hold_lost:
            self.events.append("lost hold")
            return
        if b == 0x21:      # ! feed hold
            self.events.append("hold")
            if self.state == "Jog":      # a hold during a jog cancels it (GRBL 1.1)
                self._stop_jog()
                return
            if self.probing is not None and self.state == "Run":   # the probe's move holds
                self.hold_remaining = max(0.0, self.probing[0] - time.monotonic())
                self.state = "Hold"
                return
            if self.state in ("Run", "Idle") and (self.planner or self.current_end is not None):
                now = time.monotonic()
                self.hold_remaining = max(0.0, (self.current_end or now) - now)
                self.current_end = None
                self.state = "Hold"
                self._decel_until = now + self.decel_s
            return
        if b == 0x7E:      # ~ cycle start
            self.events.append("resume")
            if self.flow == "hold":      # the program pause ends: the M0 is acknowledged
                self.flow = "resumed"
                self.state = "Idle"
            elif self.state == "Door":
                # protocol.c: a cycle start resumes only a parked machine whose door is closed
                if self.door_phase == "parked" and not self.door_open:
                    self.door_phase = "restoring"
                    self._door_until = time.monotonic() + self.park_s
            elif self.state == "Hold" and self.probing is not None:
                self.probing = (time.monotonic() + (self.hold_remaining or 0.0),
                                *self.probing[1:])
                self.hold_remaining = None
                self.state = "Run"
            elif self.state == "Hold":
                self.state = "Run"
                self.current_end = time.monotonic() + (self.hold_remaining or 0.0)
                self.hold_remaining = None
            return
        if b == 0x18:      # ctrl-X soft reset
            self.events.append("reset")
            self._soft_reset()
            return
        if b == 0x85:      # jog cancel: the jog's remaining motion goes, the machine stops there
            self.events.append("jog-cancel")
            if self.state == "Jog":
                self._stop_jog()
            return
        if 0x90 <= b <= 0x9D:            # overrides: they scale the blocks that start from now
            self._override(b)
            return
        if b >= 0x80:      # other extended realtime commands: accepted, ignored
            return
        if len(self.ring) >= self.rx_size:
            self.overruns += 1       # the ISR has nowhere to put it: lost
            return
        self.ring.append(b)
        self.max_ring = max(self.max_ring, len(self.ring))
        self.max_unacked = max(self.max_unacked, self.unacked)

    def _override(self, b: int) -> None:
        """GRBL 1.1's override bytes: feed and spindle 10-200 % by 10 or 1, rapids 100/50/25."""
        feed, rapid, spindle = self.ov
        if b <= 0x94:
            feed = 100 if b == 0x90 else feed + {0x91: 10, 0x92: -10, 0x93: 1, 0x94: -1}[b]
        elif b <= 0x97:
            rapid = {0x95: 100, 0x96: 50, 0x97: 25}[b]
        elif b >= 0x99:
            spindle = 100 if b == 0x99 else \
                spindle + {0x9A: 10, 0x9B: -10, 0x9C: 1, 0x9D: -1}[b]
        self.ov = (min(200, max(10, feed)), rapid, min(200, max(10, spindle)))
        self.events.append(f"override {self.ov[0]},{self.ov[1]},{self.ov[2]}")

    def _duration(self, block: Block) -> float:
        """A block's time at the overrides in force when it starts."""
        pct = {"feed": self.ov[0], "rapid": self.ov[1]}.get(block.override, 100)
        return block.duration * 100.0 / pct

    def _stop_jog(self) -> None:
        """Where the running jog has got to, by the share of its time gone (straight lines)."""
        if self.planner and self.current_end is not None:
            head = self.planner[0]
            left = max(0.0, self.current_end - time.monotonic())
            share = 1.0 - (left / head.duration if head.duration > 0 else 0.0)
            start = self._block_from
            self.pos = [a + (b - a) * share for a, b in zip(start, head.target)]
        self.planner.clear()
        self.current_end = None
        self.state = "Idle"

    def _soft_reset(self) -> None:
        # Reset while blocks execute loses position (ALARM:3); after a completed hold it doesn't.
        # A jog is motion too (motion_control.c mc_reset: STATE_CYCLE | STATE_HOMING | STATE_JOG).
        moving = self.state in ("Run", "Jog") or (
            self.state == "Door" and self.door_phase in ("parking", "restoring")) or (
            self.state == "Hold" and time.monotonic() < self._decel_until)
        if self.state == "Jog":          # the steppers stop where the jog has got to
            self._stop_jog()
        alarm = self.state == "Alarm"
        self._reset_state()
        self.events.append("spindle-off")
        if moving:
            self.emit("ALARM:3")
        self.emit_raw(b"\r\n")
        self.emit(BANNER)
        if moving or alarm:
            self.state = "Alarm"
            self.emit("[MSG:'$H'|'$X' to unlock]")

    # -- the protocol loop -----------------------------------------------------------------
    def tick(self, now: float) -> float | None:
        wake: list[float] = []
        if self.critical:
            # protocol_exec_rt_system's `do {} while (!EXEC_RESET)`: the status flag is set by
            # each `?` but never served (the loop's comment says otherwise; its body is empty),
            # and the reset clears it with the ring
            self.status_unanswered += self.pending_status
            self.pending_status = 0
            return None
        self._door(now, wake)
        self._execute(now, wake)
        while self.pending_status:
            self.pending_status -= 1
            self.emit(self._status())
        # pull characters from the ring into the line buffer while the parser is free
        guard = 0
        while guard < 64:
            guard += 1
            if not self.line_done:
                self._pull()
            if not self.line_done:
                break
            if now < self.parse_ready_at:
                wake.append(self.parse_ready_at)
                break
            if not self._process_line(now):
                break   # blocked: planner full
            if self.critical:
                return None   # the alarm's loop: nothing more is parsed until a reset
            self.parse_ready_at = now + self.parse_time
        self._execute(now, wake)
        return min(wake) if wake else None

    def _pull(self) -> None:
        while self.ring and not self.line_done:
            c = self.ring.pop(0)
            self.line_raw += 1
            ch = chr(c)
            if ch in "\r\n":
                self.line_done = True
                return
            if self.comment:
                if ch == ")":
                    self.comment = False
                continue
            if ch == "(":
                self.comment = True
                continue
            if ch == ";":
                self.comment = True   # to end of line; GRBL 1.1 ignores the rest
                continue
            if ch in " \t":
                continue
            if len(self.linebuf) >= 80 - 1:
                self.overflow = True
                continue
            self.linebuf.append(ord(ch.upper()) if ch.isalpha() else c)

    def _ack(self, text: str, status: int) -> None:
        """Answer the line just parsed and free its bytes (they leave the host's count)."""
        self.line_raw = 0
        self.line_done = False
        self.comment = False
        self.overflow = False
        self.linebuf = bytearray()
        self.acks += 1
        if self._stale is not None:
            self.emit(self._stale)
            self._stale = None
        if status == 0:
            self.emit("ok")
        else:
            self.errors.append((text, status))
            self.emit(f"error:{status}")
        f = self.faults
        if f.stray_ok_after is not None and self.acks == f.stray_ok_after:
            self.emit("ok")
        if f.alarm_after is not None and self.acks == f.alarm_after:
            self.planner.clear()
            self.current_end = None
            self.state = "Alarm"
            self.spindle = "M5"
            self.emit(f"ALARM:{f.alarm_code}")
            if f.alarm_code in (1, 2):     # EXEC_ALARM_HARD_LIMIT, EXEC_ALARM_SOFT_LIMIT
                self.emit("[MSG:Reset to continue]")
                self.critical = True
                self.events.append("critical")
        if f.door_after is not None and self.acks == f.door_after:
            self.open_door()
        if f.reset_after is not None and self.acks == f.reset_after:
            f.reset_after = None
            self.power_on()        # a brown-out, the spindle's noise, a watchdog: a restart
        if f.vanish_after is not None and self.acks == f.vanish_after:
            self._flush_tx(time.monotonic() + 1e9)
            self.vanish()

    def _process_line(self, now: float) -> bool:
        text = self.linebuf.decode("ascii", errors="replace")
        if self.flow is not None:
            return self._program_pause(text)
        if self.eeprom_until is not None:
            return self._eeprom_done(text, now)
        if self.faults.stale_status_ack == self.acks + 1 and self._stale is None:
            self._stale = self._status()
        if self.overflow:
            self._ack(text, 11)
            return True
        if not text:
            self._ack(text, 0)     # empty or comment line: ok, for syncing
            return True
        if text.startswith("$"):
            return self._system(text)
        if self.state in ("Alarm", "Jog"):
            self._ack(text, 9)       # G-code is locked out during an alarm or a jog
            return True
        writes = not self.check and writes_grbl_eeprom(text)
        if writes and not self._synced():
            return False             # FORCE_BUFFER_SYNC_DURING_EEPROM_WRITE: planner empty first
        err, block = self._parse(text)
        if err:
            self._ack(text, err)
            return True
        if self.check:
            self.checked.append(text)
            self.log.append(text)
            self._ack(text, 0)
            return True
        if writes:
            self.eeprom_until = now + EEPROM_WRITE_S
            self._eeprom_block = block
            self.events.append("eeprom")
            return False
        if block is not None and block.dwell:
            return self._dwell(text, block, now)
        if block is not None and block.probe is not None:
            return self._probe(text, block, now)
        if block is not None and block.motion and self._motion_blocks() >= self.planner_size:
            return False           # planner full: the parser waits, and so does the `ok`
        if block is not None:
            self.planner.append(block)
            if self.state == "Idle":
                self.state = "Run"
            if block.pause:
                self.flow = "sync"
                return self._program_pause(text)
        self.log.append(text)
        self._ack(text, 0)
        return True

    def _eeprom_done(self, text: str, now: float) -> bool:
        """The EEPROM write of a G10/G28.1/G30.1 ends: interrupts back on, the block acknowledged."""
        if now < self.eeprom_until:
            return False
        self.eeprom_until = None
        if self._eeprom_block is not None:
            self.planner.append(self._eeprom_block)
            self.state = "Run"
        self._eeprom_block = None
        self.log.append(text)
        self._ack(text, 0)
        return True

    def _program_pause(self, text: str) -> bool:
        """M0: the parser waits (no `ok`) for the planner to empty, then in Hold:0 for `~`."""
        if self.flow == "sync":
            if self.planner or self.current_end is not None or self.state == "Run":
                return False
            self.flow = "hold"
            self.state = "Hold"
            self.events.append("pause")
            return False
        if self.flow == "hold":
            return False
        self.flow = None                 # resumed
        self.log.append(text)
        self._ack(text, 0)
        return True

    def _dwell(self, text: str, block: Block, now: float) -> bool:
        """G4 as GRBL 1.1 runs it: the planner runs empty, then the parser waits P seconds while
        the machine reports *Idle* (gnea/grbl#54), and only then acknowledges the G4."""
        if self.dwell_until is None:
            if not self._synced():
                return False
            self.dwell_until = now + block.duration
            if block.spindle:
                self.spindle = block.spindle
                self.events.append(f"spindle-{block.spindle}")
        if now < self.dwell_until:
            return False
        self.dwell_until = None
        self.executed.append(text)
        self.log.append(text)
        self._ack(text, 0)
        return True

    def _synced(self) -> bool:
        """The planner run empty and the machine at rest: where G4 and G38.x begin."""
        return not self.planner and self.current_end is None and self.state == "Idle"

    def touching(self, z: float | None = None) -> bool:
        """The probe pin: the tool's tip (machine Z) at or below the plate's top."""
        return self.probe_z is not None and (self.pos[2] if z is None else z) <= self.probe_z + 1e-9

    def _probe(self, text: str, block: Block, now: float) -> bool:
        """G38.x as GRBL's mc_probe_cycle runs it: sync, check the pin, move until it changes."""
        if self.probing is None:
            if not self._synced():
                return False
            toward = block.probe in (38.2, 38.3)
            if self.touching() == toward:       # already touching (toward) / not (away)
                self.state = "Alarm"
                self.emit("ALARM:4")
                self._ack(text, 0)
                return True
            start, end = list(self.pos), list(block.target)
            dz = end[2] - start[2]
            hit = None
            if self.probe_z is not None and dz != 0 and self.touching(end[2]) == toward:
                t = (self.probe_z - start[2]) / dz    # where the pin changes along the move
                hit = [a + (b - a) * t for a, b in zip(start, end)]
            length = math.dist(start, end)
            v = self.feed / 60.0
            stop_t = 1.0 if hit is None else \
                min(1.0, t + (v * v / (2.0 * self.z_accel)) / max(length, 1e-12))
            stop = [a + (b - a) * stop_t for a, b in zip(start, end)]
            self.probing = (now + length * stop_t / v / self.speed, stop, hit)
            self.state = "Run"
        done_at, stop, hit = self.probing
        if self.state == "Hold" or now < done_at:
            return False
        self.probing = None
        self.pos = stop
        self.state = "Idle"
        if hit is not None:
            self.probe_position = hit
        elif block.probe in (38.2, 38.4):
            self.state = "Alarm"
            self.emit("ALARM:5")
        else:
            self.probe_position = list(stop)
        x, y, z = self.probe_position
        self.emit(f"[PRB:{x:.3f},{y:.3f},{z:.3f}:{int(hit is not None)}]")
        self.executed.append(text)
        self.log.append(text)
        self._ack(text, 0)
        return True

    def _motion_blocks(self) -> int:
        return sum(1 for b in self.planner if b.motion)

    def _system(self, text: str) -> bool:
        cmd = text[1:]
        if cmd.startswith("J="):
            return self._jog(text)
        if cmd == "C":
            if self.state not in ("Idle", "Check", "Alarm") or self.planner:
                self._ack(text, 8)
                return True
            if self.check:
                self.emit("[MSG:Disabled]")
                self._ack(text, 0)
                self._soft_reset_quiet()
            else:
                self.check = True
                self.state = "Check"
                self.emit("[MSG:Enabled]")
                self._ack(text, 0)
            return True
        if cmd == "X":
            if self.state == "Alarm":
                self.state = "Idle"
            self.emit("[MSG:Caution: Unlocked]")
            self._ack(text, 0)
            return True
        if cmd == "$":
            for k, v in sorted(self.settings.items()):
                self.emit(f"${k}={v:g}")
            self._ack(text, 0)
            return True
        if cmd == "G":
            self.emit(f"[GC:G{self.motion} G{self.wcs} G17 G{self.units} G{self.distance} G94 "
                      f"{self.spindle} M9 T0 F{self.feed:g} S{self.spindle_speed:g}]")
            self._ack(text, 0)
            return True
        if cmd == "I":
            self.emit(f"[VER:{VERSION}.20190830:]")
            self.emit(f"[OPT:V,{self.planner_size},{self.rx_size}]")
            self._ack(text, 0)
            return True
        if cmd == "H":
            if not self.settings.get(22):
                self._ack(text, 5)     # homing not enabled ($22=0)
                return True
            self.pos = [0.0, 0.0, 0.0]    # the switches: machine zero, an alarm cleared
            self.state = "Idle"
            self.events.append("homed")
            self._ack(text, 0)
            return True
        m = re.fullmatch(r"(\d+)=(.*)", cmd)
        if m:
            if self.state not in ("Idle", "Alarm"):
                self._ack(text, 8)
                return True
            try:
                val = float(m.group(2))
            except ValueError:
                self._ack(text, 2)
                return True
            self.settings[int(m.group(1))] = val
            # An EEPROM write stops interrupts: anything that arrives meanwhile is lost.
            self.overruns += len(self.ring)
            self.ring.clear()
            self._ack(text, 0)
            return True
        if cmd in ("#", "N", "SLP", "RST=$", "RST=#", "RST=*"):
            self._ack(text, 0)
            return True
        self._ack(text, 3)
        return True

    def _jog(self, text: str) -> bool:
        """`$J=G91 X1 F500`: one motion at F, from Idle or Jog; acknowledged once planned."""
        if self.state not in ("Idle", "Jog") or self.check:
            self._ack(text, 8)
            return True
        body = text[3:]
        if "F" not in body or re.search("[MST]", body) or not re.search("[XYZ]", body):
            self._ack(text, 16)
            return True
        if any(g not in (20, 21, 53, 90, 91) for g in map(float, re.findall(r"G([0-9.]+)", body))):
            self._ack(text, 16)
            return True
        saved = (self.motion, self.distance, self.units, self.feed)
        self.motion = 1                   # a G1 at the jog's F, timed by the parser as any move
        err, block = self._parse(body)
        self.motion, self.distance, self.units, self.feed = saved   # a jog leaves no mode behind
        if err or block is None:
            self._ack(text, 16 if err in (20, 21) else err or 16)
            return True
        self.planner.append(replace(block, override=""))   # overrides leave jogs alone
        self.state = "Jog"
        self.jogs.append(text)
        self._ack(text, 0)
        return True

    def _soft_reset_quiet(self) -> None:
        self._reset_state()
        self.emit_raw(b"\r\n")
        self.emit(BANNER)

    # -- the g-code parser (the subset a sender's tests reach) ------------------------------
    def _parse(self, text: str) -> tuple[int, Block | None]:
        i, n = 0, len(text)
        ws: list[tuple[str, float]] = []
        while i < n:
            letter = text[i]
            if not ("A" <= letter <= "Z"):
                return 1, None
            m = _NUM.match(text, i + 1)
            if not m:
                return 2, None
            ws.append((letter, float(m.group(0))))
            i = m.end()
        groups: set[str] = set()
        seen: set[str] = set()
        gs, ms = [], []
        vals: dict[str, float] = {}
        for k, v in ws:
            if k not in _LETTERS:
                return 20, None
            if k == "G":
                g = round(v, 1)
                g = int(g) if g == int(g) else g
                if g not in _G_OK:
                    return 20, None
                grp = _GROUP.get(g, f"g{g}")
                if grp in groups:
                    return 21, None
                groups.add(grp)
                gs.append(g)
            elif k == "M":
                if v not in _M_OK:
                    return 20, None
                grp = "spindle" if v in (3, 4, 5) else "coolant" if v in (7, 8, 9) else "stop"
                if grp in groups:
                    return 21, None
                groups.add(grp)
                ms.append(int(v))
            else:
                if k in seen:
                    return 25, None
                seen.add(k)
                vals[k] = v
        for g in gs:
            if g in (20, 21):
                self.units = g
            elif g in (90, 91):
                self.distance = g
            elif g in (54, 55, 56, 57, 58, 59):
                self.wcs = g
            elif g in (0, 1, 2, 3, 38.2, 38.3, 38.4, 38.5, 80):
                self.motion = g
        if "F" in vals:
            if vals["F"] < 0:
                return 4, None
            self.feed = vals["F"] * (25.4 if self.units == 20 else 1.0)
        if "S" in vals:
            self.spindle_speed = vals["S"]
        spindle = None
        for m_ in ms:
            if m_ in (3, 4, 5):
                spindle = f"M{m_}"
        axes = any(k in vals for k in "XYZ")
        pause = 0 in ms                  # M0; M1 is parsed and ignored
        if 10 in gs:
            return self._g10(vals)
        if 4 in gs:
            dwell = vals.get("P", 0.0)
            return 0, Block(text, dwell / self.speed, tuple(self.pos_target()), False, spindle,
                            pause, dwell=True)
        if not axes and any(g in (38.2, 38.3, 38.4, 38.5) for g in gs):
            return 26, None                  # a probe needs a target
        if axes and not any(g in (10, 28, 30, 92) for g in gs):
            mode = self.motion
            if mode == 80:
                return 31, None              # axis words, and no motion mode to use them
            if mode in (1, 2, 3) and self.feed <= 0:
                return 22, None
            scale = 25.4 if self.units == 20 else 1.0
            start = self.pos_target()                     # machine coordinates
            off = [0.0, 0.0, 0.0] if 53 in gs else self.wco
            tgt = list(start)
            for ax, k in enumerate("XYZ"):
                if k in vals:
                    v = vals[k] * scale
                    tgt[ax] = (tgt[ax] + v) if (self.distance == 91 and 53 not in gs) \
                        else v + off[ax]
            dist = math.dist(start, tgt)
            if mode in (2, 3):
                r = math.hypot(vals.get("I", 0.0), vals.get("J", 0.0)) * scale or vals.get("R", 0) * scale
                dist = max(dist, 2 * math.pi * r if dist == 0 else dist * 1.2)
                if not any(k in vals for k in "IJKR"):
                    return 35, None
            if mode in (38.2, 38.3, 38.4, 38.5):
                if self.feed <= 0:
                    return 22, None
                if tgt == start:
                    return 33, None            # the probe's target is where it is
                return 0, Block(text, 0.0, tuple(tgt), False, spindle, pause, probe=mode)
            rate = self.rapid if mode == 0 else self.feed
            return 0, Block(text, dist / rate * 60.0 / self.speed, tuple(tgt), True, spindle,
                            pause, override="rapid" if mode == 0 else "feed")
        return 0, Block(text, 0.0, tuple(self.pos_target()), False, spindle, pause)

    def _g10(self, vals: dict[str, float]) -> tuple[int, Block | None]:
        """G10 L2 Pn (offset = the values) and L20 Pn (offset such that here reads the values);
        P0 is the system in use. Takes effect once the planner is empty, as GRBL syncs it."""
        l_, p = vals.get("L"), vals.get("P")
        if l_ not in (2, 20) or p is None:
            return 28, None
        if p != int(p) or not 0 <= p <= 6:
            return 29 if p > 6 else 23, None
        wcs = self.wcs if p == 0 else 53 + int(p)
        scale = 25.4 if self.units == 20 else 1.0
        here = self.pos_target()
        for ax, k in enumerate("XYZ"):
            if k in vals:
                v = vals[k] * scale
                self.offsets[wcs][ax] = v if l_ == 2 else here[ax] - v
        return 0, Block(f"G10L{l_:g}P{p:g}", 0.0, tuple(here), False)

    def pos_target(self) -> list[float]:
        """Where the parser thinks the tool is: the end of the last queued block."""
        for b in reversed(self.planner):
            if b.motion:
                return list(b.target)
        return list(self.pos)

    # -- motion ----------------------------------------------------------------------------
    def _execute(self, now: float, wake: list[float]) -> None:
        if self.state not in ("Run", "Jog"):
            return
        if self.probing is not None:      # the parser runs the probe's move (see _probe)
            wake.append(self.probing[0])
            return
        while self.planner:
            head = self.planner[0]
            if self.current_end is None:
                self.current_end = now + self._duration(head)
                self._block_from = list(self.pos)
            if self.current_end > now:
                wake.append(self.current_end)
                return
            start_next = self.current_end
            self.planner.popleft()
            if head.motion:
                self.pos = list(head.target)
            if head.spindle:
                self.spindle = head.spindle
                self.events.append(f"spindle-{head.spindle}")
            self.executed.append(head.line)
            self.motion_s += self._duration(head)
            self.current_end = (start_next + self._duration(self.planner[0])) \
                if self.planner else None
            self._block_from = list(self.pos)
        self.current_end = None
        self.state = "Idle"

    def _status(self) -> str:
        state = self.state
        if state == "Hold":
            state = "Hold:1" if time.monotonic() < self._decel_until else "Hold:0"
        elif state == "Door":
            state = "Door:" + {"parking": "2", "restoring": "3"}.get(
                self.door_phase or "", "1" if self.door_open else "0")
        x, y, z = self.pos
        parts = [state, f"MPos:{x:.3f},{y:.3f},{z:.3f}"]
        self._reports += 1
        wco = tuple(round(o, 3) for o in self.wco)
        if wco != self._wco_sent or self._reports % 10 == 1:
            self._wco_sent = wco
            wco_field = f"WCO:{wco[0]:.3f},{wco[1]:.3f},{wco[2]:.3f}"
        else:
            wco_field = None
        if self.report_buffer:
            parts.append(f"Bf:{self.planner_size - self._motion_blocks()},{self.rx_size - len(self.ring)}")
        parts.append(f"FS:{self.feed:g},{self.spindle_speed:g}")
        if self.touching():
            parts.append("Pn:P")
        if wco_field:
            parts.append(wco_field)
        elif self.ov != self._ov_sent or self._reports % 10 == 6:    # as GRBL: now and then
            self._ov_sent = self.ov
            parts.append(f"Ov:{self.ov[0]},{self.ov[1]},{self.ov[2]}")
        return "<" + "|".join(parts) + ">"
