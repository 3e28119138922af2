"""Marlin / RepRap streaming: numbered, checksummed lines and the resend dance.

Every line goes as `N<n> <cmd>*<xor>`; the firmware checks both and answers a bad one with
`Resend: n` (often followed by an `ok` that acknowledges nothing new). One line is in flight by
default, as OctoPrint and Printrun do, so an `ok` is never ambiguous; a history of past lines
answers any resend. `busy:` keeps a long command alive; homing, probing, heating and M400 get
long timeouts; a `start` in mid-job means the board reset. At M0/M1 Marlin prints `busy: paused
for user` until an M108; the streamer asks the operator (`on_pause`) and sends the M108 only on
a yes. M108 reaches a waiting M0 only with Marlin's EMERGENCY_PARSER enabled (otherwise the
command queue is stuck behind the M0 and only the printer's knob resumes it). M0/M1 take the
long timeout: a printer with keep-alives off says nothing while it waits. Nothing is sent after
an M0/M1 until it is acknowledged, whatever the window: lines queued behind it would run as soon
as any M108 ends the wait, the cancel sequence's included. A Marlin built without a display or
EMERGENCY_PARSER has no M0/M1 (`echo:Unknown command: "M0"`, then `ok`): the streamer then
pauses by itself, an M400 first so that the moves before it have run. The printer's display
is obeyed as OctoPrint obeys it: `//action:cancel` stops the print, `//action:pause` holds the
stream until `//action:resume`, `//action:paused` (the firmware pausing itself) until
`//action:resumed` or, that word lost, the printer's next `ok` (its own pause runs no line), and
`//action:disconnect` or `//action:poweroff` (killed) stop it.
"""

from __future__ import annotations

import re
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NoReturn

from ..errors import StiacciatoError
from .common import (Cancel, Eta, PauseFn, Progress, ProgressFn, SendResult, SendStopped,
                     Streamer, Throttle, journal_failure, journal_stop)
from .gcode import GcodeFile, Line, is_long, marlin_frame
from .journal import Journal
from .link import Link, LinkLost
from .resume import nothing_cut

HISTORY = 200                  # lines kept for resend requests (the brief asks for >= 100)
MAX_SAME_RESEND = 10           # identical resend requests before giving up
ACK_MARGIN = 2
PLANNER_BLOCKS = 16            # Marlin's BLOCK_BUFFER_SIZE: acked moves that may not have run
_NUM = r"\s*(-?\d+(?:\.\d+)?)"
_M114 = re.compile(rf"^X:{_NUM}\s+Y:{_NUM}\s+Z:{_NUM}")    # M114's report, before E and Count
_RESEND = re.compile(r"^(?:Resend|rs)[:\s]\s*N?(\d+)", re.IGNORECASE)
_TEMP = re.compile(r"\b([TB]\d?):\s*(-?\d+(?:\.\d+)?)\s*/\s*(-?\d+(?:\.\d+)?)")
# the keep-alive probe after a silence, and the temperature poll: not lines of the file
_PROBE = Line(0, "M105")
_FATAL = ("halted", "kill", "stopped", "mintemp", "maxtemp", "thermal", "heating failed")
# Of those, the ones Marlin ends in kill() (the temperature errors' _temp_error calls it): the
# steppers go off and the board needs a reset, so the nozzle's position is gone. Only `Printer
# stopped` (M999 to go on) keeps it.
_KILLED = ("halted", "kill", "mintemp", "maxtemp", "thermal", "heating failed")
# `Error:` lines that do not end the print: the line-number and checksum complaints a Resend
# follows, and (as OctoPrint) the SD card's and an unknown command's. Any other (Probing
# Failed, Homing Failed, Failed to enable Bed Leveling, G2/G3 bad parameters, ...) means the
# printer is not doing what the file assumes: printing on would go on over an unprobed bed, or
# without an arc, and report the job as sent.
# Host actions (HOST_ACTION_COMMANDS): the printer's own display asks the host to act. Marlin's
# MarlinUI::abort_print only prints `//action:cancel` for a print streamed from a host (and
# pause_print only `//action:pause`, without PARK_HEAD_ON_PAUSE or an SD card): the firmware
# runs on whatever it is sent, so a host that ignores them prints on after "Stop print".
# `disconnect` and `poweroff` (ACTION_ON_KILL: the printer was killed) stop the print, as
# OctoPrint lets go of a printer that says disconnect; `paused`/`resumed` are the firmware's
# own pause (M600, a filament runout), which OctoPrint mirrors: held back until it resumes.
_LOST_BY = {"reset": "the printer restarted in the middle of the job",
            "killed": "the printer was killed in the middle of the job"}
_ACTION = re.compile(r"^//\s*action:\s*(\w+)", re.IGNORECASE)
_PAUSED_BY = {"pause": "asked to pause from its display", "paused": "paused itself"}
_UNKNOWN = re.compile(r'^echo:\s*unknown command:\s*"?\s*M0*[01](?![0-9.])', re.IGNORECASE)
_NOT_FATAL = ("last line", "checksum", "line number", "expected line", "format error",
              "unknown command", "volume.init", "openroot", "workdir", "open failed",
              "cannot open", "cannot enter", "error writing to file")


def parse_temperatures(text: str) -> dict[str, tuple[float, float]]:
    """`T:200.1 /210.0 B:60.0 /60.0 @:0` -> {"T": (200.1, 210.0), "B": (60.0, 60.0)}."""
    return {m.group(1): (float(m.group(2)), float(m.group(3))) for m in _TEMP.finditer(text)}


@dataclass
class _Sent:
    n: int
    line: Line
    frame: bytes
    written: bool = False        # sent at least once (a resend is not another file line)


def _is_m105(s: _Sent) -> bool:
    """Does this line ask for the temperatures (whose ok carries them)?"""
    return s.line.text.split(None, 1)[0].upper() in ("M105", "M0105") if s.line.text else False


@dataclass(slots=True)
class _Flow:
    """The stream loop's state: the lines out and to (re)send, the resend dance's bookkeeping,
    the pauses under way and the clocks, in one place the handlers share."""

    items: list[Line]
    deadline: float                           # when the head line's ok is overdue
    next_temp: float                          # when the next temperature poll goes
    queue_ix: int = 0                         # next item not yet numbered
    inflight: deque[_Sent] = field(default_factory=deque)   # sent, awaiting ok, in order
    to_send: deque[_Sent] = field(default_factory=deque)    # numbered, (re)sending
    acked_motion: deque[int] = field(default_factory=lambda: deque(maxlen=PLANNER_BLOCKS + 1))
    resend_at: float | None = None            # waiting for the ok that follows a Resend
    stale: int = 0                            # duplicate resend requests still expected
    last_req: int | None = None
    same_req: int = 0
    timeouts: int = 0
    held_n: int = -1                          # line number of the pause already handled
    ignored_n: int = -1                       # a pause the firmware called unknown
    host_pause: tuple[Line, int] | None = None   # its pause line and our M400's number
    lcd_paused: str | None = None             # the printer's pause word (pause, paused)
    waited: tuple[int, int] = (-1, 0)         # `wait`s seen with that line at the head


class _Stop(Exception):
    def __init__(self, reason: str, line: int | None, kind: str = "stop") -> None:
        super().__init__(reason)
        self.reason, self.line, self.kind = reason, line, kind


class MarlinStreamer(Streamer):
    """Stream a G-code file to Marlin. `window` lines in flight (1 = send-and-wait, the safe
    default)."""

    protocol = "marlin"

    def __init__(self, link: Link, program: GcodeFile, *, journal: Journal | None = None,
                 window: int = 1, timeout_s: float = 10.0, long_timeout_s: float = 1200.0,
                 boot_wait_s: float = 3.0, resend_grace_s: float = 0.1, max_timeouts: int = 3,
                 cancel: Cancel | None = None, on_progress: ProgressFn | None = None,
                 temp_poll_s: float = 5.0, on_pause: PauseFn | None = None) -> None:
        super().__init__(link, program, journal, cancel, on_pause)
        self.window = max(1, window)
        self.timeout = timeout_s
        self.long_timeout = long_timeout_s
        self.boot_wait = boot_wait_s
        self.resend_grace = resend_grace_s
        self.max_timeouts = max_timeouts
        self.on_progress = on_progress
        self.temp_poll = temp_poll_s
        self.temperatures: dict[str, tuple[float, float]] = {}
        self.progress = Progress("marlin")
        self._eta = Eta()
        self._throttle = Throttle()
        self.history: OrderedDict[int, _Sent] = OrderedDict()
        self.next_n = 1
        self.resends = 0
        self.rebooted = False                   # the handshake saw the board start

    def _write(self, data: bytes) -> None:
        self.link.write(data)
        self.bytes_sent += len(data)

    def _emit(self, force: bool = False) -> None:
        if self.on_progress is None or not self._throttle.ready(force):
            return
        p = self.progress
        p.sent, p.acked, p.line, p.complete = self.sent, self.acked, self._acked_line, self._complete
        p.temperatures = dict(self.temperatures)
        p.eta_s = self._eta.update(self.acked, p.total)
        self.on_progress(p)

    # -- connecting ------------------------------------------------------------------------
    def handshake(self) -> None:
        """Wait for `start` (opening the port resets most boards), then `M110 N0`."""
        end = time.monotonic() + self.boot_wait
        greeted = False
        quiet_until = None
        while time.monotonic() < end:
            msg = self.link.get(0.05)
            if msg is None:
                if greeted and quiet_until is not None and time.monotonic() > quiet_until:
                    break
                continue
            self.messages.append(msg)
            if msg.strip() == "start":
                greeted = True
                self.rebooted = True            # the board (re)started: its position is gone
            if greeted and msg.strip() != "wait":     # NO_TIMEOUTS' idle line: not chatter
                quiet_until = time.monotonic() + 0.2   # let the boot chatter finish
        frame = marlin_frame(0, "M110 N0")
        for attempt in range(3):
            self._write(frame)
            ack = self._read_until_ok(self.timeout if greeted else min(self.timeout, 2.0))
            if ack:
                break
        else:
            raise StiacciatoError(f"no Marlin printer answered on {self.link.name} "
                                  "(no 'start' greeting and no 'ok' to M110)")
        self.next_n = 1

    def position(self) -> tuple[float, float, float] | None:
        """Where the printer says the nozzle is (M114's X/Y/Z), asked before a resume moves
        anything: a printer restarted while nobody listened wakes at 0,0,0. Unnumbered, as the
        stop's lines are, so the line numbers the stream goes on with are untouched; None if no
        position came with its `ok` (a garbled M114 is an unknown command)."""
        found: list[tuple[float, float, float]] = []

        def report(msg: str) -> bool:
            m = _M114.match(msg.strip())
            if m:
                found.append((float(m.group(1)), float(m.group(2)), float(m.group(3))))
            return m is not None

        self._write(b"M114\n")
        return found[-1] if self._read_until_ok(self.timeout, report) and found else None

    def _read_until_ok(self, timeout: float, take: Callable[[str], bool] | None = None) -> bool:
        """Read until an `ok` (True) or `timeout` (False); each other line goes to `take`, and
        what it does not take is noted as any message is."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.link.get(0.05)
            if msg is None:
                continue
            if take is not None and take(msg):
                continue
            if msg.startswith("ok"):
                return True
            self._note(msg)
        return False

    def _note(self, msg: str) -> None:
        temps = parse_temperatures(msg)
        if temps:
            self.temperatures.update(temps)
        elif not msg.startswith("echo:busy"):
            self.messages.append(msg)

    # -- streaming -------------------------------------------------------------------------
    def run(self, items: list[Line], floor: int = 0) -> SendResult:
        self._floor = self._complete = self._acked_line = floor
        self._t0 = time.monotonic()
        self.progress.total = sum(1 for ln in items if ln.number)
        try:
            self._stream(items)
        except _Stop as stop:
            self._abort(stop)
        except LinkLost as err:
            self._abort(_Stop(str(err), self._acked_line, kind="lost"))
        except StiacciatoError as err:          # the journal could not be written
            self._abort(_Stop(journal_failure(self.journal, err), self._acked_line))
        last = max((ln.number for ln in items), default=floor)
        self._complete = max(self._complete, last)
        if self.journal:
            self.journal.set_complete(self._complete)
            self.journal.event("done")
        self._emit(force=True)
        return self.result(True, None)

    def _send(self, s: _Sent) -> None:
        self._write(s.frame)
        if s.line.number and not s.written:
            self.sent += 1
        s.written = True

    def _number(self, ln: Line) -> _Sent:
        """The next line number for `ln`, kept in the history for resend requests."""
        s = _Sent(self.next_n, ln, marlin_frame(self.next_n, ln.text))
        self.next_n += 1
        self.history[s.n] = s
        while len(self.history) > HISTORY:
            self.history.popitem(last=False)
        return s

    def _deadline_for(self, s: _Sent | None) -> float:
        t = self.long_timeout if (s is not None and is_long(s.line.text)) else self.timeout
        return time.monotonic() + t

    def _stream(self, items: list[Line]) -> None:
        """Send `items` and read what the printer says until every line is acknowledged; any
        stop raises `_Stop`. Each turn: what the window allows is sent, then one message read
        and handed to the handler for its kind."""
        start = time.monotonic()
        flow = _Flow(items, deadline=start + self.timeout,
                     next_temp=start + self.temp_poll if self.temp_poll else float("inf"))
        while True:
            if self.cancel.requested:
                raise _Stop(self.cancel.reason, self._acked_line, kind="cancel")
            if flow.resend_at is not None and time.monotonic() >= flow.resend_at:
                flow.resend_at = None             # no ok came with the Resend: go on
            self._fill(flow)
            if not flow.inflight and not flow.to_send and flow.queue_ix >= len(items) \
                    and flow.resend_at is None:
                return
            msg = self.link.get(0.05)
            now = time.monotonic()
            if msg is None:
                self._on_silence(flow, now)
            else:
                self._on_message(flow, msg, now)

    # -- outgoing --------------------------------------------------------------------------
    def _fill(self, flow: _Flow) -> None:
        """Send what the window allows — never past a user-wait pause: what follows it would
        run on an M108, and the cancel sequence's M108 is one too (declining would run those
        lines); nor while a Resend's ok may come, or the printer or the sender pauses."""
        while flow.resend_at is None and len(flow.inflight) < self.window \
                and flow.host_pause is None and not flow.lcd_paused \
                and not any(s.line.number in self.program.pauses for s in flow.inflight):
            if not flow.to_send:
                if flow.queue_ix >= len(flow.items):
                    break
                flow.to_send.append(self._number(self._next_line(flow)))
            s = flow.to_send.popleft()
            self._send(s)
            flow.inflight.append(s)
            flow.deadline = self._deadline_for(s)

    def _next_line(self, flow: _Flow) -> Line:
        """The next file line, or a temperature poll in its place when one is due (for the
        display)."""
        if self.temp_poll and time.monotonic() >= flow.next_temp:
            flow.next_temp = time.monotonic() + self.temp_poll
            return _PROBE
        ln = flow.items[flow.queue_ix]
        flow.queue_ix += 1
        return ln

    # -- incoming: one handler for each kind of line ---------------------------------------
    def _on_silence(self, flow: _Flow, now: float) -> None:
        """Nothing read: an ok overdue is probed for (a line lost on the wire draws a Resend),
        up to `max_timeouts` times, then the printer has stopped answering."""
        inflight = flow.inflight
        if not (inflight and now > flow.deadline):
            return
        flow.timeouts += 1
        if flow.timeouts > self.max_timeouts:
            raise _Stop(f"the printer stopped answering (no ok for line "
                        f"{inflight[0].line.number or 'N' + str(inflight[0].n)})",
                        self._acked_line, kind="lost")
        if len(inflight) == 1 and inflight[0].line == _PROBE:
            # only a probe or poll is owed (a firmware that answers M105 without
            # the temperatures on its ok)
            self._drop_probe(inflight, f"no answer to N{inflight[0].n} M105 for "
                             f"{self.timeout:g} s")
            flow.deadline = now + self.timeout
            return
        # A line may have been lost on the wire: a numbered M105 makes the firmware
        # either answer (it was just slow) or ask for the line it missed.
        self._probe(inflight, f"no answer for {self.timeout:g} s")
        flow.deadline = now + self.timeout

    def _on_message(self, flow: _Flow, msg: str, now: float) -> None:
        """Hand a line from the printer to its kind's handler, in this order (a `busy: paused
        for user` is the pause when it is ours, else a keep-alive)."""
        low = msg.lower()
        action = _ACTION.match(msg)
        if action:
            self._on_action(flow, msg, action.group(1).lower())
            return
        resend = _RESEND.match(msg)
        if resend:
            self._on_resend(flow, int(resend.group(1)), now)
            return
        if low.startswith("ok"):
            self._on_ok(flow, msg, now)
            return
        if "paused for user" in low and flow.inflight and flow.inflight[0].n != flow.held_n \
                and flow.inflight[0].line.number in self.program.pauses:
            self._on_paused_for_user(flow)
            return
        if low == "wait":
            self._on_wait(flow, now)
            return
        if "busy" in low:
            self._on_busy(flow, now)
            return
        if low == "start":
            self._on_start()
        temps = parse_temperatures(msg)
        if temps:
            self._on_temperatures(flow, temps, now)
            return
        if low.startswith("error"):
            self._on_error(msg, low)
            return
        if low.startswith("!!"):
            self._on_halt(msg)
        self._on_echo(flow, msg)

    def _on_action(self, flow: _Flow, msg: str, what: str) -> None:
        """`//action:…`: the printer's display asks the host to cancel, disconnect or says it
        was killed (poweroff: all three stop the job), pause or resume (the stream held back
        meanwhile); `paused`/`resumed` are the firmware's own pause."""
        self.messages.append(msg)
        if what == "cancel":
            raise _Stop("the printer cancelled the print from its display "
                        "(//action:cancel)", self._acked_line, kind="printer")
        if what == "disconnect":
            raise _Stop("the printer asked the host to disconnect "
                        "(//action:disconnect)", self._acked_line)
        if what == "poweroff":
            raise _Stop("the printer was killed (//action:poweroff, Marlin's "
                        "ACTION_ON_KILL: it halted)", self._acked_line, kind="killed")
        if what in ("pause", "paused") and not flow.lcd_paused:
            flow.lcd_paused = what
            if what == "paused":
                # its own pause runs no line: the one out waits for the operator, and a printer
                # without keep-alives says nothing meanwhile, as at M0 (the long timeout)
                flow.deadline = time.monotonic() + self.long_timeout
            self.warn(f"the printer {_PAUSED_BY[what]} ({msg.strip()}): nothing more "
                      "is sent until it resumes")
            self.progress.message = f"paused: the printer {_PAUSED_BY[what]}"
            self._emit(force=True)
        elif what in ("resume", "resumed") and flow.lcd_paused:
            if flow.lcd_paused == "paused":
                flow.deadline = self._deadline_for(flow.inflight[0] if flow.inflight else None)
            flow.lcd_paused = None
            self.progress.message = None

    def _on_resend(self, flow: _Flow, n: int, now: float) -> None:
        """`Resend: n`: the firmware discarded line n and all after it; they go again, in
        order, from the history (an echo of a request already answered is let pass)."""
        if flow.stale > 0 and n == flow.last_req:
            flow.stale -= 1                        # an echo of a request already answered
            flow.resend_at = now + self.resend_grace   # its ok, if any, is swallowed too
            return
        if n not in self.history:
            if n >= self.next_n:
                self.warn(f"printer asked for line N{n} not yet sent (ignored)")
                return
            raise _Stop(f"the printer asked to resend N{n}, older than the "
                        f"{HISTORY}-line history", self._acked_line)
        flow.same_req = flow.same_req + 1 if n == flow.last_req else 1
        flow.last_req = n
        if flow.same_req > MAX_SAME_RESEND:
            ln = self.history[n].line
            raise _Stop(f"the printer asked {MAX_SAME_RESEND} times for the same line "
                        f"(N{n}): the link is too noisy", ln.number or None)
        self.resends += 1
        # Everything from n on is discarded by the firmware: send it again, in order.
        flow.stale = sum(1 for s in flow.inflight if s.n > n)
        flow.inflight = deque(s for s in flow.inflight if s.n < n)
        flow.to_send = deque(self.history[k] for k in self.history if k >= n
                             and k < self.next_n)
        flow.resend_at = now + self.resend_grace   # an ok may follow; swallow it first
        flow.deadline = now + self.timeout

    def _on_ok(self, flow: _Flow, msg: str, now: float) -> None:
        """`ok` (temperatures maybe on it): the oldest line out is acknowledged, unless the ok
        is the one that follows a Resend; one during a pause the firmware ran itself ends it."""
        flow.timeouts = 0
        temps = parse_temperatures(msg)
        if temps:
            self.temperatures.update(temps)
        if flow.resend_at is not None:
            # Marlin prints `Resend:` and `ok` back to back: this ok acknowledges the
            # rejected line, not a new one.
            flow.resend_at = None
            return
        if flow.lcd_paused == "paused":
            # Marlin answers a line once it has run it, and its own pause runs none
            # until it resumes (the ok of the line before came ahead of `paused`)
            flow.lcd_paused = None
            self.progress.message = None
            self.warn("the printer answered a line while it had paused itself, so it "
                      "has resumed (its //action:resumed was not seen): printing on")
        if not flow.inflight:
            self.warn("an 'ok' with no line outstanding (ignored)")
            return
        for _ in range(self._oks_covered(flow, temps)):
            s = flow.inflight.popleft()
            self._credit(flow, s)
            if s.n == flow.ignored_n:
                self._start_host_pause(flow, s)
            elif flow.host_pause is not None and s.n == flow.host_pause[1]:
                self._end_host_pause(flow)
                now = time.monotonic()                  # the wait was not a stall
        flow.deadline = (self._deadline_for(flow.inflight[0]) if flow.inflight
                         else now + self.timeout)
        self._emit()

    def _oks_covered(self, flow: _Flow, temps: dict[str, tuple[float, float]]) -> int:
        """How many lines out this ok answers: one, or up to the M105 its temperatures answer."""
        covered = 1
        if temps and not _is_m105(flow.inflight[0]):
            # an ok with temperatures answers an M105 (Marlin prints them on its ok):
            # the lines before that M105 had their oks lost on the wire. They did
            # arrive: the firmware takes a numbered line only after the one before.
            # Credited, or the streamer would stay one ok behind for good, each silence
            # drawing another probe and no file line going out again.
            covered = next((i + 1 for i, s in enumerate(flow.inflight) if _is_m105(s)), 1)
            if covered > 1:
                self.warn(f"{covered - 1} 'ok'(s) lost on the wire before "
                          f"N{flow.inflight[covered - 1].n} M105; going on")
        return covered

    def _credit(self, flow: _Flow, s: _Sent) -> None:
        """The line `s` acknowledged: counted, complete as far as the planner allows,
        journalled."""
        flow.same_req = 0 if (flow.last_req is not None and s.n >= flow.last_req) \
            else flow.same_req
        if s.line.number:
            self.acked += 1
            self._acked_line = s.line.number
            if s.line.is_motion:
                flow.acked_motion.append(s.line.number)
            self._complete = max(self._complete, self._safe_complete(flow.acked_motion, s))
            if s.n == flow.held_n:
                self._complete = max(self._complete, s.line.number)  # the pause's ok
            if self.journal:
                self.journal.ack(s.line.number, self._complete)

    def _start_host_pause(self, flow: _Flow, s: _Sent) -> None:
        """The printer has no M0 and went on: wait for its moves (an M400), then ask."""
        m400 = self._number(Line(0, "M400"))
        self._send(m400)
        flow.inflight.append(m400)
        flow.host_pause = (s.line, m400.n)

    def _end_host_pause(self, flow: _Flow) -> None:
        """Our M400 is acknowledged, the moves before the pause have run: ask the operator."""
        pause_line = flow.host_pause[0]
        why = self._hold_for_operator(pause_line, lambda: None, pause_line.number - 1)
        if why is not None:
            raise _Stop(why, pause_line.number - 1, kind="cancel")
        flow.host_pause = None
        self._complete = max(self._complete, pause_line.number)

    def _on_paused_for_user(self, flow: _Flow) -> None:
        """`busy: paused for user` with our M0/M1 at the head: it waits for the operator; M108
        (sent even past the window: the emergency parser takes it on arrival) lets it go on."""
        inflight = flow.inflight
        flow.held_n = inflight[0].n

        def release() -> None:
            m108 = self._number(Line(0, "M108"))
            self._send(m108)
            inflight.append(m108)

        # M0 synchronises the planner before it waits: all acknowledged has run
        why = self._hold_for_operator(inflight[0].line, release, self._acked_line)
        if why is not None:
            raise _Stop(why, self._acked_line, kind="cancel")
        flow.deadline = time.monotonic() + self.timeout        # the wait was not a stall

    def _on_wait(self, flow: _Flow, now: float) -> None:
        """`wait`, Marlin's NO_TIMEOUTS: its queue stands empty, nothing to do, so a line still
        in flight was lost on the wire or its ok was (OctoPrint's supportWait reads it so).

        But Marlin also says `wait` right behind the ok of any command that took longer than
        NO_TIMEOUTS (G28, M109, a dwell: no line came meanwhile), and that one crosses the next
        line on the wire. So the probe goes at the second `wait` with the same line at the head
        (Marlin repeats it every NO_TIMEOUTS): a Resend if the line was lost, its ok credited if
        the ok was. Never a second probe, nor the line again. With the probe alone left owed,
        two `wait`s are its answer gone to the line before it: a firmware that answers M105 with
        a bare `ok` (the temperatures on a line before it) gives no other sign, and the job sat
        out the silence's 10 s."""
        inflight = flow.inflight
        if inflight and flow.resend_at is None:
            head = inflight[0].n
            flow.waited = (head, flow.waited[1] + 1 if flow.waited[0] == head else 1)
            probe_only = len(inflight) == 1 and inflight[0].line is _PROBE
            if flow.waited[1] >= 2 and probe_only:
                self._drop_probe(inflight, f"N{head} M105 unanswered and the printer's "
                                 "queue empty: 'wait'")
                flow.deadline = now + self.timeout
            elif flow.waited[1] >= 2 and not any(s.line is _PROBE for s in inflight):
                self._probe(inflight, f"'wait' from the printer (its queue empty) with "
                            f"N{head} unanswered")
                flow.deadline = now + self.timeout

    def _on_busy(self, flow: _Flow, now: float) -> None:
        """`busy:` (Marlin's host keep-alive): a long command is still at work, not lost."""
        flow.deadline = max(flow.deadline, now + self.timeout)

    def _on_start(self) -> NoReturn:
        """`start` in mid-job: the board reset, the print is over."""
        raise _Stop("the printer reset in the middle of the job ('start' received); "
                    "it is not printing any more", self._acked_line, kind="reset")

    def _on_temperatures(self, flow: _Flow, temps: dict[str, tuple[float, float]],
                         now: float) -> None:
        """A temperature report (auto-reported, or during M109/M190's heating): shown, and a
        heating wait at the head is alive."""
        self.temperatures.update(temps)
        if flow.inflight and is_long(flow.inflight[0].line.text):
            flow.deadline = max(flow.deadline, now + self.timeout)   # heating: alive
        self._emit()

    def _on_error(self, msg: str, low: str) -> None:
        """`Error:…`: a fatal one stops the job (killed or not), and so does any not known
        harmless (`_NOT_FATAL`); checksum and line-number complaints are kept, a Resend
        follows them."""
        if any(word in low for word in _FATAL):
            raise _Stop(f"the printer stopped: {msg}", self._acked_line,
                        kind="killed" if any(w in low for w in _KILLED) else "error")
        if not any(word in low for word in _NOT_FATAL):
            raise _Stop(f"the printer reported an error ({msg}) after line "
                        f"{self._acked_line}: the print stops here", self._acked_line,
                        kind="error")
        self.messages.append(msg)         # checksum / line-number errors: a Resend follows

    def _on_halt(self, msg: str) -> NoReturn:
        """`!!…`: a firmware's fatal-error line (as OctoPrint reads it): the printer has
        stopped."""
        raise _Stop(f"the printer stopped: {msg}", self._acked_line, kind="error")

    def _on_echo(self, flow: _Flow, msg: str) -> None:
        """Anything else (echo:, the firmware's chatter) is kept for the log; an `Unknown
        command` for the M0/M1 at the head means this Marlin has none: the sender pauses
        there itself."""
        if _UNKNOWN.match(msg) and flow.inflight \
                and flow.inflight[0].line.number in self.program.pauses:
            flow.ignored_n = flow.inflight[0].n
            self.warn(f"the printer answered line {flow.inflight[0].line.number} "
                      f"with '{msg}' (a Marlin without a display or "
                      "EMERGENCY_PARSER has no M0/M1): the sender pauses there "
                      "itself, once an M400 has let the moves before it run; "
                      "resume from here, not from the printer")
        self.messages.append(msg)

    def _drop_probe(self, inflight: deque[_Sent], why: str) -> None:
        """Only the probe (or a temperature poll) is owed, its `ok` credited to the line before
        it, whose own ok was lost: given up on. Had the probe itself been lost, the next line
        draws a Resend for it."""
        inflight.popleft()
        self.warn(f"an 'ok' was lost on the wire ({why}); going on")

    def _probe(self, inflight: deque[_Sent], why: str) -> None:
        """A numbered M105 behind what is in flight: the firmware answers it (an ok lost before
        it is then credited) or asks for the line it missed."""
        ka = self._number(_PROBE)
        self.warn(f"{why}; sent N{ka.n} M105")
        self._send(ka)
        inflight.append(ka)

    def _safe_complete(self, acked_motion: deque[int], s: _Sent) -> int:
        """An ok means "planned": the last PLANNER_BLOCKS moves may not have run yet."""
        if len(acked_motion) > PLANNER_BLOCKS:
            first_unsure = acked_motion[-PLANNER_BLOCKS]
        elif acked_motion:
            first_unsure = min(acked_motion)
        else:
            first_unsure = s.line.number + 1
        # two lines of doubt for an `ok` the link faked or ate (it shifts the later ones)
        return max(self._floor, first_unsure - 1 - ACK_MARGIN)

    # -- stopping --------------------------------------------------------------------------
    def _abort(self, stop: _Stop) -> None:
        """Stop the printer as safely as the link allows, journal why, raise SendStopped.

        Whatever stopped the job, the heaters go off: a sender that gives up (a noisy link, a
        silent or erring printer) and leaves, leaves a hot nozzle standing on the print, oozing
        and charring it, for as long as nobody comes (Marlin has no idle-heater timeout by
        default). Only Ctrl-C and the printer's own cancel (`//action:cancel`) also break a
        heating wait and quick-stop the moves."""
        notes = []
        try:
            if stop.kind in ("cancel", "printer"):
                notes.append(self._cancel_sequence())
            else:
                self._off(("M104 S0", "M140 S0", "M107"))
                notes.append("heaters off (M104 S0, M140 S0) sent")
        except LinkLost:
            notes.append("the printer could not be reached to turn its heaters off: they may "
                         "still be on")
        if stop.kind in ("reset", "killed") and self.journal is not None:
            # A board that restarted has forgotten where the nozzle is (unhomed, at 0) and let
            # its heaters go cold on the part: a resume, which never homes, would travel from a
            # position it no longer has. Journalled so, as a reset on opening the port is. A
            # killed one comes back only through a reset, its steppers let go meanwhile.
            try:
                self.journal.event("position_lost", reason=_LOST_BY[stop.kind])
            except StiacciatoError:
                pass                    # journal_stop says the journal failed
        journal_stop(self.journal, stop.kind if stop.kind in ("cancel", "lost") else "stop",
                     stop.reason, stop.line, notes)
        where = f"lines up to {self._complete} are complete"
        if self.journal and self.journal.failed is None:
            where += f"; journal {self.journal.path.name}, {self._resume_hint(stop.kind)}"
        text = "; ".join([stop.reason] + notes + [where])
        raise SendStopped(text, self.result(False, stop.reason), file=self.program.path,
                          line=stop.line, cancelled=stop.kind == "cancel") from None

    def _resume_hint(self, kind: str) -> str:
        """How this stop resumes, as `send_file` will judge the journal: a stop in the header
        is sent again as it is; a restart or kill past it has lost the position for good;
        anything else takes the explicit printer flag. (The stop line said none of it, where
        GRBL's says "resume with --resume".)"""
        done = self._complete
        if done > 0 and nothing_cut(self.program, done):
            return (f"resume with --resume (nothing had been printed by line {done}: it starts "
                    "from the beginning)")
        if done > 0 and kind in _LOST_BY:
            return "this print cannot be resumed (the printer lost its position)"
        return ("resume with --resume --i-know-printer-resume (risky: the nozzle stood on the "
                "print; " + (f"it goes on after line {done})" if done
                             else "it starts from the beginning)"))

    def _cancel_sequence(self) -> str:
        """Ctrl-C on a printer: break any heating wait, quick-stop, heaters and fan off."""
        self._off(("M108", "M410", "M104 S0", "M140 S0", "M107"))
        return "quick stop (M410), heaters off (M104 S0, M140 S0), fan off sent"

    def _off(self, texts: tuple[str, ...]) -> None:
        """Send `texts` without line numbers, then let the answers pass for a second.

        Unnumbered, as Printrun sends its out-of-band commands: at a stop the sender cannot
        know which line number the printer expects (a resend under way, a line or an ok lost),
        and a numbered line it does not expect is refused, heaters left on. Marlin takes an
        unnumbered line at any time; M108 and M410 act on arrival (EMERGENCY_PARSER)."""
        for text in texts:
            self._write(text.encode("ascii") + b"\n")
        end = time.monotonic() + 1.0
        try:
            while time.monotonic() < end:
                self.link.get(0.05)
        except LinkLost:        # written: whatever reached the printer has been sent
            pass
