"""A Marlin 2.x emulator: line numbers, checksums, resend requests, busy, temperatures.

It answers as Marlin's GCodeQueue does: a bad checksum or an unexpected line number gets
`Error:…`, `Resend: <last+1>` and `ok` (the `ok` can be switched off, as some firmwares omit
it); long commands print `echo:busy: processing` every keep-alive interval; M109/M190 print
temperature lines while they wait (S while heating up to it, R cooling down too). M0/M1 (M0_M1.cpp) echo their text and print `echo:busy:
paused for user` until an M108 arrives, or until their P/S time runs out. A build without a
display or EMERGENCY_PARSER (`resume_continue=False`) has no M0/M1 at all: gcode.cpp compiles
them only `#if HAS_RESUME_CONTINUE`, so they are `echo:Unknown command: "M0"` and an `ok`.
With HOST_ACTION_COMMANDS the display's Stop print and Pause print of a host's print are only
`//action:cancel` and `//action:pause` (later `//action:resume`): stopping is the host's job.
With NO_TIMEOUTS (`wait_s`) it prints `wait` whenever its queue has stood empty that long since
the last line or `wait` (queue.cpp), in wall-clock time: it is the host's idle signal, not motion.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from dataclasses import dataclass

from ..gcode import marlin_checksum
from .base import Emulator, Faults

GREETING = ("start", "echo:Marlin 2.1.2.1 (emulated)", "echo:Last Updated: 2023-07-16",
            "echo:Free Memory: 5632  PlannerBufferBytes: 1568")
ROOM_C = 25.0            # where a heater left off cools to
LCD_PAUSE_S = 0.5        # how long the operator's Pause print on the display lasts (wall clock)
MAX_CMD_SIZE = 96        # Marlin's command buffer: a line keeps its first MAX_CMD_SIZE - 1 chars
_M0_M1 = ("M0", "M1", "M00", "M01")
_LINE = re.compile(r"^N(\d+)\s*(.*?)\s*(?:\*(\d+))?$")


@dataclass
class _Cmd:
    n: int | None
    text: str


class MarlinEmulator(Emulator):
    """Marlin on a pty. `speed` divides motion, heating and keep-alive times."""

    eol = b"\n"
    name = "marlin-emulator"

    def __init__(self, *, speed: float = 1.0, bufsize: int = 4, keepalive_s: float = 2.0,
                 heat_rate_c_s: float = 2.0, baud: int | None = None, latency_s: float = 0.0,
                 faults: Faults | None = None, reset_on_open: bool = True,
                 home_s: float = 3.0, resume_continue: bool = True,
                 wait_s: float | None = None, temps_on_ok: bool = True) -> None:
        super().__init__(baud=baud, latency_s=latency_s, faults=faults, reset_on_open=reset_on_open)
        self.speed = speed
        self.bufsize = bufsize
        self.keepalive = keepalive_s / speed
        self.heat_rate = heat_rate_c_s * speed
        self.home_time = home_s / speed
        self.resume_continue = resume_continue   # HAS_RESUME_CONTINUE: M0/M1 exist
        self.wait_s = wait_s or None             # NO_TIMEOUTS (off by default, as in Marlin)
        # False: M105 answered as some firmwares do, the temperatures on a line before a bare ok
        self.temps_on_ok = temps_on_ok
        self.log: list[str] = []                 # accepted commands, in order
        self.executed: list[str] = []            # commands finished, in order
        self.executed_n: list[int | None] = []
        self.resends: list[int] = []             # the line numbers we asked for again
        self.errors: list[str] = []
        self.acks = 0
        self.max_queue = 0
        self.killed = False
        self.lcd_resume_at: float | None = None  # the display's paused print resumes then
        self.lcd_resume_word = "resume"          # ... saying so: `resume`, or `resumed` after
                                                 # a pause the firmware ran itself
        self.lcd_pause_rx: bytes | None = None   # what the host sent while it was paused
        self.events: list[str] = []              # what happened off the wire (a lost word)
        self._lcd_pause_from = 0
        self.temp = {"T": ROOM_C, "B": ROOM_C}
        self._buf = bytearray()
        self._reset_state()

    def _reset_state(self) -> None:
        self.last_n = 0
        self.queue: deque[_Cmd] = deque()
        self.busy_until: float | None = None
        self.wait_heater: str | None = None
        self.wait_user = False                  # M0/M1 under way
        self.user_until: float | None = None    # its P/S time, if it has one
        self.next_keepalive = 0.0
        self.next_temp_report = 0.0
        self.pos = [0.0, 0.0, 0.0]            # unhomed: Marlin counts from where it woke
        self.target = {"T": 0.0, "B": 0.0}    # heaters off (the heat itself takes time to go)
        self.feed = 1500.0
        self.relative = False
        self._buf = bytearray()
        self._heat_clock = time.monotonic()
        self._idle_from = time.monotonic()      # the last line received, or the last `wait`

    def power_on(self) -> None:
        self._reset_state()
        for line in GREETING:
            self.emit(line)

    def power_cycle(self) -> None:
        """Reset or power-cycled while no host listened (after the port vanished): the board
        starts again at 0,0,0, heaters off, and its `start` reaches nobody, so the next
        connection, opened without a reset, hears nothing of it."""
        with self._lock:
            self._reset_state()
            self.events.append("power cycle")

    # -- receiving ---------------------------------------------------------------------------
    def on_byte(self, b: int) -> None:
        if self.killed:
            return
        if b in (0x0A, 0x0D):
            raw = self._buf.decode("ascii", errors="replace").strip()
            self._buf = bytearray()
            self._idle_from = time.monotonic()
            if raw:
                self._receive(raw)
            return
        if len(self._buf) < MAX_CMD_SIZE - 1:   # queue.cpp: the rest of a long line is dropped
            self._buf.append(b)

    def _receive(self, raw: str) -> None:
        m = _LINE.match(raw)
        if raw.startswith("N") and m:
            n = int(m.group(1))
            body = m.group(2)
            if m.group(3) is None:
                return self._reject(f"No Checksum with line number, Last Line: {self.last_n}")
            star = raw.rindex("*")
            if marlin_checksum(raw[:star].encode("ascii", errors="replace")) != int(m.group(3)):
                return self._reject(f"checksum mismatch, Last Line: {self.last_n}")
            if re.match(r"M110\b", body):
                nm = re.search(r"N(\d+)", body[4:])
                self.last_n = int(nm.group(1)) if nm else n
                self._enqueue(_Cmd(n, body))
                return
            if n != self.last_n + 1:
                return self._reject(f"Line Number is not Last Line Number+1, Last Line: {self.last_n}")
            self.last_n = n
            self._enqueue(_Cmd(n, body))
            return
        if raw.startswith("N"):
            return self._reject(f"No Checksum with line number, Last Line: {self.last_n}")
        if re.match(r"M110\b", raw):
            nm = re.search(r"N(\d+)", raw)
            self.last_n = int(nm.group(1)) if nm else 0
        self._enqueue(_Cmd(None, raw))

    def _reject(self, why: str) -> None:
        self.errors.append(why)
        self.emit(f"Error:{why}")
        self.resends.append(self.last_n + 1)
        self.emit(f"Resend: {self.last_n + 1}")
        if not self.faults.no_ok_after_resend:
            self.emit("ok")

    def _enqueue(self, cmd: _Cmd) -> None:
        if cmd.text.startswith("M112"):
            self.killed = True
            self.emit("Error:Printer halted. kill() called!")
            return
        # The emergency parser acts on these as they arrive, ahead of the queue.
        if cmd.text.startswith("M108") and self.wait_heater is not None and self.queue:
            self.wait_heater = None   # break out of M109/M190: that command ends now
            self._finish(time.monotonic())
        if cmd.text.startswith("M108") and self.wait_user and self.queue:
            self.wait_user = False    # the user said continue: the M0/M1 ends now
            self._finish(time.monotonic())
        if cmd.text.startswith("M410") and self.busy_until is not None and self.queue:
            self.busy_until = None    # quick stop: the move under way is abandoned
            self._finish(time.monotonic())
        self.queue.append(cmd)
        self.max_queue = max(self.max_queue, len(self.queue))
        self.log.append(cmd.text)

    # -- running -----------------------------------------------------------------------------
    def tick(self, now: float) -> float | None:
        self._heat(now)
        if self.killed:
            return None
        if self.lcd_resume_at is not None and now >= self.lcd_resume_at:
            self.lcd_resume_at = None
            self.lcd_pause_rx = bytes(self.received[self._lcd_pause_from:])
            if self.lcd_resume_word == "resumed" and self.faults.resumed_lost:
                self.events.append("lost //action:resumed")
            else:
                self.emit(f"//action:{self.lcd_resume_word}")
        if self.lcd_resume_at is not None and self.lcd_resume_word == "resumed":
            # the firmware's own pause (M600's wait_for_confirmation): the queue stands, and
            # HOST_KEEPALIVE says so
            if now >= self.next_keepalive:
                self.next_keepalive = now + self.keepalive
                self.emit("echo:busy: paused for user")
            return min(self.lcd_resume_at, self.next_keepalive)
        if self.wait_heater is not None:
            h = self.wait_heater
            if now >= self.next_temp_report:
                self.next_temp_report = now + 1.0 / self.speed
                self.emit(" " + self._temps() + " W:?")
            # cooling stops at the room's temperature, and Marlin's wait with it (M109 R0)
            if abs(self.temp[h] - max(self.target[h], ROOM_C)) <= 1.0:
                self.wait_heater = None
                self._finish(now)
            return min(self.next_temp_report, now + 0.01)
        if self.wait_user:
            if self.user_until is None or now < self.user_until:
                if now >= self.next_keepalive:
                    self.next_keepalive = now + self.keepalive
                    self.emit("echo:busy: paused for user")
                return min(self.next_keepalive, self.user_until or self.next_keepalive)
            self.wait_user = False
            self._finish(now)
        if self.busy_until is not None:
            if now >= self.busy_until:
                self.busy_until = None
                self._finish(now)
            else:
                if self.home_running and now >= self.next_keepalive:
                    self.next_keepalive = now + self.keepalive
                    self.emit("echo:busy: processing")
                return min(self.busy_until, self.next_keepalive if self.home_running else self.busy_until)
        while self.queue and not self._waiting():
            self._start(self.queue[0], now)
            if not self._waiting():
                self._finish(now)
        if self.busy_until is not None:
            return self.busy_until
        if self.wait_user:
            return self.next_keepalive
        if self.wait_s is not None and not self.queue and not self._buf:
            if now >= self._idle_from + self.wait_s:
                self._idle_from = now
                self.emit("wait")
            return self._idle_from + self.wait_s
        return None

    def _waiting(self) -> bool:
        """The head command is still under way (a move, a heater, a user)."""
        return self.busy_until is not None or self.wait_heater is not None or self.wait_user

    home_running = False

    def _start(self, cmd: _Cmd, now: float) -> None:
        t = cmd.text.upper()
        head = t.split()[0] if t.split() else ""
        vals = {m.group(1): float(m.group(2)) for m in re.finditer(r"([A-Z])([-+]?\d*\.?\d+)", t[len(head):])}
        self.home_running = False
        if head in ("G28", "G29"):
            self.home_running = True
            self.next_keepalive = now + self.keepalive
            self.busy_until = now + self.home_time
            self.pos = [0.0, 0.0, 0.0]
        elif head in ("G0", "G1", "G00", "G01"):
            if "F" in vals:
                self.feed = vals["F"]
            tgt = list(self.pos)
            for ax, k in enumerate("XYZ"):
                if k in vals:
                    tgt[ax] = tgt[ax] + vals[k] if self.relative else vals[k]
            d = math.dist(self.pos, tgt)
            self.pos = tgt
            dur = d / max(self.feed, 1.0) * 60.0 / self.speed
            if dur > 0.0005:
                self.busy_until = now + dur
        elif head == "G90":
            self.relative = False
        elif head == "G91":
            self.relative = True
        elif head in ("M104", "M140") and "S" in vals:
            self.target["T" if head == "M104" else "B"] = vals["S"]
        elif head in ("M109", "M190") and ("S" in vals or "R" in vals):
            # Marlin: S waits only while heating up to it, R both ways (cooling down too)
            h = "T" if head == "M109" else "B"
            self.target[h] = vals["R"] if "R" in vals else vals["S"]
            if "R" in vals or self.temp[h] < self.target[h] - 1.0:
                self.wait_heater = h
                self.next_temp_report = now
        elif head == "G4":
            self.busy_until = now + (vals.get("P", 0.0) / 1000.0 + vals.get("S", 0.0)) / self.speed
        elif head in _M0_M1 and self.resume_continue:
            self.wait_user = True
            self.next_keepalive = now + self.keepalive
            rest = cmd.text[len(head):].strip()
            secs = vals.get("P", 0.0) / 1000.0 + vals.get("S", 0.0)
            if re.match(r"[PS]\s*\d", rest, re.I) and secs > 0:   # M0 S0 waits for the user
                self.user_until = now + secs / self.speed
            else:
                self.user_until = None
                if rest:
                    self.emit(f"echo:{rest}")

    def _finish(self, now: float) -> None:
        cmd = self.queue.popleft()
        self.executed.append(cmd.text)
        self.executed_n.append(cmd.n)
        head = cmd.text.split()[0].upper() if cmd.text.split() else ""
        self.acks += 1
        f = self.faults
        # the display's Stop/Pause print (MarlinUI::abort_print, pause_print): a host action,
        # printed here just ahead of the ok so that the host has it before it could send more
        if f.lcd_cancel_after is not None and self.acks == f.lcd_cancel_after:
            self.emit("//action:cancel")
        paused_after_ok = False
        for after, pause, resume in ((f.lcd_pause_after, "pause", "resume"),
                                     (f.firmware_pause_after, "paused", "resumed")):
            if after is not None and self.acks == after:
                if pause == "pause":
                    self.emit("//action:pause")
                else:       # a runout's M600 runs after this command, whose ok comes first
                    paused_after_ok = True
                self.lcd_resume_at = now + LCD_PAUSE_S
                self.lcd_resume_word = resume
                self._lcd_pause_from = len(self.received)
        for after, action in ((f.disconnect_after, "disconnect"), (f.poweroff_after, "poweroff")):
            if after is not None and self.acks == after:
                self.emit(f"//action:{action}")
        if head == "M105" and not self.temps_on_ok:
            self.emit(self._temps())
            self.emit("ok")
        elif head == "M105":
            self.emit("ok " + self._temps())
        elif head == "M114":
            x, y, z = self.pos
            self.emit(f"X:{x:.2f} Y:{y:.2f} Z:{z:.2f} E:0.00 Count X:0 Y:0 Z:0")
            self.emit("ok")
        elif (re.match(r"[GMT]\d", head) or head == "") and \
                (self.resume_continue or head not in _M0_M1):
            self.emit("ok")
        else:
            self.emit(f'echo:Unknown command: "{cmd.text}"')
            self.emit("ok")
        if paused_after_ok:
            self.emit("//action:paused")
            self.next_keepalive = now + self.keepalive
        if f.stray_ok_after is not None and self.acks == f.stray_ok_after:
            self.emit("ok")
        if f.reset_after is not None and self.acks == f.reset_after:
            f.reset_after = None
            self.power_on()
        if f.vanish_after is not None and self.acks == f.vanish_after:
            self._flush_tx(now + 1e9)
            self.vanish()

    def _heat(self, now: float) -> None:
        dt = now - self._heat_clock
        self._heat_clock = now
        for h in ("T", "B"):
            goal = max(self.target[h], ROOM_C)
            step = self.heat_rate * dt
            cur = self.temp[h]
            self.temp[h] = min(goal, cur + step) if goal > cur else max(goal, cur - step)

    def _temps(self) -> str:
        return (f"T:{self.temp['T']:.2f} /{self.target['T']:.2f} "
                f"B:{self.temp['B']:.2f} /{self.target['B']:.2f} @:0 B@:0")
