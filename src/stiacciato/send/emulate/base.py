"""What both emulated controllers share: a pty, a wire that takes time, and fault injection.

The emulator runs on the master side of a pseudo-terminal; the sender opens the slave path with
pyserial, so its real code path (termios, select, read timeouts) is what the tests exercise.
Packet mode (TIOCPKT) tells the emulator when the port is opened (pyserial flushes the input
queue on open), which stands in for the DTR line that resets a real board.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, replace


@dataclass
class Faults:
    """Faults to inject; line counts are 1-based counts of lines the emulator received."""

    garble_line: int | None = None        # corrupt one byte of that received line
    drop_line: int | None = None          # lose that received line entirely
    stray_ok_after: int | None = None     # an extra `ok` after acknowledging that many lines
    no_ok_after_resend: bool = False      # Marlin: `Resend:` without the `ok` that usually follows
    reset_after: int | None = None        # the controller resets after acknowledging that many lines
    vanish_after: int | None = None       # the port disappears after acknowledging that many lines
    alarm_after: int | None = None        # GRBL: ALARM:<alarm_code> after that many lines
    # GRBL: which alarm `alarm_after` raises: 1 (a hard limit) or 2 (a soft limit) is critical,
    # and GRBL then answers nothing, not even `?`, until a reset; 4 or 5 (a probe failed) is not
    alarm_code: int = 1
    # GRBL: its `ALARM:N` lines never reach the host (lost or garbled on the wire); the state in
    # its status reports still says Alarm
    alarm_lost: bool = False
    always_garble_n: int | None = None    # Marlin: every copy of line N<n> arrives corrupted
    # GRBL: the k-th `ok` comes right after a status report taken before that line was parsed
    # (a `?` answered just ahead of the line): a report that is stale on arrival
    stale_status_ack: int | None = None
    # Marlin with HOST_ACTION_COMMANDS: the operator picks Stop print (`//action:cancel`) or Pause
    # print (`//action:pause`, then `//action:resume` LCD_PAUSE_S later) on the display as that
    # many lines are acknowledged; the firmware itself runs on whatever it is sent
    lcd_cancel_after: int | None = None
    lcd_pause_after: int | None = None
    # Marlin pausing itself (M600, a filament runout: ADVANCED_PAUSE_FEATURE) at that many lines
    # acknowledged: `//action:paused`, then `//action:resumed` LCD_PAUSE_S later; its queue
    # stands meanwhile (pause_print's wait reads no serial: what the host sends waits, then runs)
    firmware_pause_after: int | None = None
    resumed_lost: bool = False            # Marlin: that pause's `//action:resumed` never arrives
    # Marlin: `//action:disconnect` (the printer lets go of the host) or `//action:poweroff`
    # (ACTION_ON_KILL, sent when the printer is killed) as that many lines are acknowledged
    disconnect_after: int | None = None
    poweroff_after: int | None = None
    # the n-th `ok` sent arrives with a NUL byte ahead of it, as boards on a Pi's GPIO UART and
    # some USB adapters send them (OctoPrint #1770, Prusa-Firmware #2686)
    nul_before_ok: int | None = None
    drop_ok: int | None = None            # the n-th `ok` sent is lost on the wire (the line ran)
    # GRBL: the safety door opens as that many lines are acknowledged (Door:2 while it parks,
    # Door:1 parked and ajar), and closes door_close_s later (Door:0: `~` resumes); without
    # door_close_s it stays open until the test closes it (`close_door`)
    door_after: int | None = None
    hold_lost: bool = False               # GRBL: every feed hold byte (`!`) is lost on the wire
    door_close_s: float | None = None


class Emulator:
    """Base: pty plumbing, byte-time model of the wire, a thread that runs the device."""

    eol = b"\n"
    name = "emulator"

    def __init__(self, *, baud: int | None = None, latency_s: float = 0.0,
                 faults: Faults | None = None, reset_on_open: bool = True) -> None:
        self.byte_time = 10.0 / baud if baud else 0.0  # 8N1: ten bits a byte
        self.latency_s = latency_s
        # a copy: a fault is used up when it fires, and one Faults shared by several runs (a
        # parametrised test) must arm each of them
        self.faults = replace(faults) if faults else Faults()
        self.reset_on_open = reset_on_open
        self.received = bytearray()           # every byte that reached the device, in order
        self.opens = 0
        self.port: str | None = None
        self.vanished = False
        self._master = -1
        self._slave = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._transit: deque[tuple[float, int]] = deque()   # bytes on the wire to the device
        self._rx_clock = 0.0
        self._tx: deque[tuple[float, bytes]] = deque()      # bytes on the wire to the host
        self._tx_clock = 0.0
        self._tx_pending = b""
        self._line_count = 0       # lines (by newline) received, for fault triggers
        self._oks = 0              # `ok`s sent, for nul_before_ok and drop_ok
        self._in_line: list[int] = []

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> str:
        """Open the pty, start the device thread, return the slave path to give pyserial."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        fcntl.ioctl(self._master, termios.TIOCPKT, struct.pack("i", 1))
        flags = fcntl.fcntl(self._master, fcntl.F_GETFL)
        fcntl.fcntl(self._master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def vanish(self) -> None:
        """The port disappears: the host's next read fails, as with a pulled USB cable."""
        self.vanished = True
        self._stop.set()
        self._close_fds()

    def _close_fds(self) -> None:
        for attr in ("_master", "_slave"):
            fd = getattr(self, attr)
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, attr, -1)

    def __enter__(self) -> "Emulator":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- output ----------------------------------------------------------------------------
    def emit(self, text: str) -> None:
        """Queue one line to the host; it leaves after the bytes before it, at the line rate."""
        data = text.encode("ascii") + self.eol
        if text.startswith("ok"):
            self._oks += 1
            if self._oks == self.faults.drop_ok:
                return
            if self._oks == self.faults.nul_before_ok:
                data = b"\x00" + data
        now = time.monotonic()
        depart = max(self._tx_clock, now) + len(data) * self.byte_time
        self._tx_clock = depart
        self._tx.append((depart + self.latency_s, data))

    def emit_raw(self, data: bytes) -> None:
        now = time.monotonic()
        depart = max(self._tx_clock, now) + len(data) * self.byte_time
        self._tx_clock = depart
        self._tx.append((depart + self.latency_s, data))

    def _flush_tx(self, now: float) -> None:
        while self._tx and self._tx[0][0] <= now:
            self._tx_pending += self._tx.popleft()[1]
        if self._tx_pending and self._master >= 0:
            try:
                n = os.write(self._master, self._tx_pending)
                self._tx_pending = self._tx_pending[n:]
            except BlockingIOError:
                pass
            except OSError:
                self._tx_pending = b""

    # -- the device thread -----------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                while self._transit and self._transit[0][0] <= now:
                    self._on_wire_byte(self._transit.popleft()[1])
                wake = self.tick(now)
                self._flush_tx(now)
            if self.vanished or self._master < 0:
                return
            deadlines = [now + 0.02]
            if wake is not None:
                deadlines.append(wake)
            if self._transit:
                deadlines.append(self._transit[0][0])
            if self._tx:
                deadlines.append(self._tx[0][0])
            timeout = max(0.0, min(deadlines) - time.monotonic())
            wlist = [self._master] if self._tx_pending else []
            try:
                r, _, _ = select.select([self._master], wlist, [], timeout)
            except (OSError, ValueError):
                return
            if not r:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError as err:
                if err.errno == errno.EIO:   # no process has the slave open just now
                    time.sleep(0.005)
                    continue
                return
            if not chunk:
                continue
            ctrl, data = chunk[0], chunk[1:]
            if ctrl != 0:   # packet-mode control byte: the host flushed its input (opened the port)
                if ctrl & 0x01:
                    with self._lock:
                        self.opens += 1
                        if self.reset_on_open:
                            self._transit.clear()
                            self.power_on()
                continue
            t = time.monotonic()
            with self._lock:
                for b in data:
                    arrive = max(self._rx_clock, t) + self.byte_time
                    self._rx_clock = arrive
                    self._transit.append((arrive + self.latency_s, b))

    def _on_wire_byte(self, b: int) -> None:
        """Count lines for the fault triggers, apply byte faults, then hand over to the device."""
        self.received.append(b)
        if self.is_realtime(b):
            self.on_byte(b)
            return
        self._in_line.append(b)
        if b not in (0x0A, 0x0D):
            return
        line = self._in_line
        self._in_line = []
        self._line_count += 1
        k = self._line_count
        f = self.faults
        if f.drop_line == k:
            return
        if f.garble_line == k or (f.always_garble_n is not None and self._is_line_n(line, f.always_garble_n)):
            line = list(line)
            for i, c in enumerate(line):
                if chr(c).isalpha() and chr(c) != "N":
                    line[i] = ord("#")
                    break
        for c in line:
            self.on_byte(c)

    @staticmethod
    def _is_line_n(line: list[int], n: int) -> bool:
        return bytes(line).startswith(f"N{n} ".encode())

    # -- to override -----------------------------------------------------------------------
    def is_realtime(self, b: int) -> bool:
        return False

    def power_on(self) -> None:
        """The board (re)starts: clear state, greet the host."""

    def on_byte(self, b: int) -> None:
        """A byte reached the device's UART."""

    def tick(self, now: float) -> float | None:
        """Advance the device to `now`; return when it next needs to run (or None)."""
        return None
