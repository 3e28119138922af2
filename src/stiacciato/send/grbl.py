"""GRBL 1.1 streaming by character counting (the protocol in GRBL's interface docs).

The controller's serial ring (128 bytes) drops what doesn't fit, so the sender keeps the sum of
unacknowledged bytes at or under it. Only `ok` and `error:N` acknowledge a line — `ALARM:N`,
`<…>` status reports, `[MSG:…]` and the welcome banner are pushed messages that must never
move the count (mixing them up is the commonest bug in the big senders' trackers). An `ok`
means "parsed and planned", not "cut": up to a planner's worth of blocks is still to move, so
the journal's *complete* line trails the acknowledged one. At M0 GRBL finishes what is planned,
enters `Hold:0` and waits for a cycle start (`~`) before it acknowledges the M0; the streamer
then asks the operator (`on_pause`) and sends `~` only on a yes. A feed hold from the machine's
button looks the same (`Hold:0`, the M0 next to acknowledge) while moves before the M0 are still
planned, so a hold counts as the pause only when the planner is provably empty: `Bf:` says all
blocks free or, without `Bf:` (GRBL's default `$10=1`), the reported position is where the
program stands at the M0 (that needs the file's moves before it in plain work coordinates).
A line lost on the wire is an `ok` that never comes, and no `ok` says whose it is: the sender
holds back at least every `SYNC_S` until all it sent is acknowledged, so a loss stops the job
there (GRBL runs dry, Idle and empty, still owing an `ok`) and the lines before that point,
which provably reached GRBL, stay complete.
"""

from __future__ import annotations

import re
import time
from collections import deque
from dataclasses import dataclass, field
from typing import NoReturn

from ..errors import StiacciatoError
from ..gcode_words import writes_grbl_eeprom
from .common import (Cancel, Controls, Eta, PauseFn, Progress, ProgressFn, SendResult, SendStopped,
                     Streamer, Throttle, journal_failure, journal_stop)
from .gcode import GcodeFile, Line, ModalState, words
from .grbl_messages import (CYCLE_START, KEEP_ZERO, OVERRIDES, RESET, Status, alarm_text,
                            await_banner, code_of, error_text, is_banner, machine_position,
                            moved_zero, parse_status)
from .journal import Journal
from .link import Link, LinkLost

LINE_BUFFER = 80          # GRBL's line buffer: longer lines are refused with error:11
PLANNER_BLOCKS = 15       # GRBL 1.1 on an ATmega328P; $I's [OPT:…] says otherwise if it differs
ACK_MARGIN = 2            # lines of doubt added to the planner's back-off
SYNC_POLL_S = 0.2         # status polls while waiting on the machine with polling off (5 Hz)
# At most this long between points where every line sent is acknowledged (the sender holds back
# until then). Only there do the counts provably agree: after a line lost on the wire every `ok`
# is credited to the line before its own, and nothing tells which line it was. Holding back
# costs no motion while the machine is slower than the wire: the ring drains into a planner
# that stays full, then refills in milliseconds.
SYNC_S = 1.0
# The stop's reason when the welcome banner comes unasked in mid-job: not our soft reset (that
# comes only after a hold, and a reset in motion says ALARM:3 first) but the board restarting
# (a brown-out, a spindle's noise, a watchdog), which counts the machine position from 0 where
# the tool stands. A resume from the journal (`--resume`) would cut offset by that much.
RESTARTED_MID_JOB = "GRBL restarted in the middle of the job"
# The stop's reason when a status report says Alarm with no `ALARM:N` line seen (lost or garbled
# on the wire): GRBL in alarm runs nothing more, and its code, so whether the position was kept
# (ALARM:1 and 3 lose it), cannot be told. bCNC and UGS act on the report's state too.
ALARM_UNSEEN = "the ALARM line itself was not seen"
_UNSEEN_WHY = (f"{ALARM_UNSEEN}, lost or garbled on the wire, so its code and whether the "
               "machine's position was kept cannot be told")
# The stop's reason when GRBL answers nothing, not even `?`, in mid-job: what a hard or soft
# limit does (ALARM:1/2: protocol.c's critical loop serves no status until a reset), so with the
# ALARM line lost on the wire the position may be lost; a board that hung or restarted alike.
STOPPED_ANSWERING = "GRBL stopped answering"
# A feed hold's deceleration (Hold:1: a heavy machine at a low $120 from a fast feed), a
# safety door's parking retract or the restore from it (GRBL parks at PARKING_RATE) can move
# for seconds: a stop waits this long for them rather than reset in motion (ALARM:3).
STOP_WAIT_S = 60.0
POS_TOL_MM = 0.02         # reported vs programmed position: about a step, far less than a stop


def position_doubt(reason: str | None) -> str | None:
    """Why a job that stopped for `reason` may have lost the machine's position (so a resume
    must wait for homing, `--rehomed`), or None where the position was kept."""
    reason = reason or ""
    lost = re.search(r"ALARM:([13])\b", reason)
    if lost:          # a hard limit or a reset in motion: steps may be lost
        return (f"the job stopped on GRBL ALARM:{lost.group(1)}, after which the machine's "
                "position is likely lost")
    if ALARM_UNSEEN in reason:                 # its code, maybe 1 or 3, unknown
        return ("the job stopped on a GRBL alarm whose ALARM line was not seen, so whether "
                "the machine's position was kept cannot be told")
    if RESTARTED_MID_JOB in reason:            # counted from 0 again
        return ("the job stopped when GRBL restarted in the middle of it, after which the "
                "machine counts its position from where the tool stood")
    if STOPPED_ANSWERING in reason:            # a limit, a hang: unknown
        return ("the job stopped when GRBL stopped answering in the middle of it, as it does "
                "in a hard or soft limit alarm whose ALARM line was lost, or when it hangs, "
                "so whether the machine's position was kept cannot be told")
    return None


class _Stop(Exception):
    """Internal: leave the stream loop, then clean up and raise SendStopped."""

    def __init__(self, reason: str, line: int | None, reset: bool = True, kind: str = "stop") -> None:
        super().__init__(reason)
        self.reason = reason
        self.line = line or None          # 0: no file line acknowledged yet, nothing to name
        self.reset = reset
        self.kind = kind


@dataclass(slots=True)
class _Run:
    """The stream loop's state for one pass (the job, or a `$C` check): what is out and owed,
    and the clocks and message counts the handlers judge by, in one place they share."""

    items: list[Line]
    check: bool                      # a `$C` pass: nothing credited, no pauses, no keys
    limit: int                       # bytes that may be unacknowledged in GRBL's ring
    pause_pos: dict[int, tuple[float | None, ...]]   # where the program stands at each pause
    jogs: bool                       # the file has `$J=` lines: error:9 is GRBL in a jog too
    next_poll: float                 # when the next `?` is due
    last_ack_t: float                # the last ok
    last_rx_t: float                 # the last message of any kind
    last_sync_t: float               # the last time every line sent was acknowledged
    pending: deque[tuple[int, int]] = field(default_factory=deque)  # (item index, bytes) owed
    inflight: int = 0                # their bytes
    i: int = 0                       # the next item to send
    acked_motion: deque[int] = field(default_factory=lambda: deque(maxlen=64))
    sync_wait: bool = False          # a `$` or EEPROM-writing line is out: nothing else goes
    # polling off, the machine may say nothing for long (a slow move): silence is a `?`
    # unanswered, from the first sent since the last message received
    asked_t: float | None = None
    idle_since_ack: int = 0
    idle_t: float | None = None      # the first empty-Idle report since the last ok
    synced_at: int = 0               # items[:synced_at] all acknowledged
    # Freshness by arrival order, not by clock: GRBL answers in order, so a status report
    # that arrives after an `ok` was made after it. Numbers count the messages received.
    rx_n: int = 0
    ack_n: int = 0                   # the last ok/error
    status_n: int = -1               # the last status report
    asked_n: int | None = None       # when the `?` for a `$` line went out
    held_at: int = -1                # item index of the pause already handled
    # the operator's `~` key, not yet judged: rx_n as it was pressed (judged on a report
    # received since then, and since the last ok)
    resume_asked: int | None = None

    @property
    def n(self) -> int:
        return len(self.items)


class GrblStreamer(Streamer):
    """Stream a G-code file to GRBL 1.1. `mode="count"` is character counting, `"wait"` send-and-wait."""

    protocol = "grbl"

    def __init__(self, link: Link, program: GcodeFile, *, journal: Journal | None = None,
                 rx_buffer: int = 128, mode: str = "count", poll_hz: float = 5.0,
                 cancel: Cancel | None = None, on_progress: ProgressFn | None = None,
                 boot_wait_s: float = 2.5, status_timeout_s: float = 5.0, stall_s: float = 2.0,
                 hold_wait_s: float = 3.0, planner_blocks: int | None = None,
                 reserve: int | None = None, on_pause: PauseFn | None = None,
                 sync_s: float | None = SYNC_S, controls: Controls | None = None) -> None:
        if mode not in ("count", "wait"):
            raise ValueError(mode)
        super().__init__(link, program, journal, cancel, on_pause)
        self.rx_buffer = rx_buffer
        self.mode = mode
        self.poll_dt = 1.0 / min(poll_hz, 5.0) if poll_hz > 0 else None  # GRBL: at most 5 Hz
        self.on_progress = on_progress
        self.boot_wait = boot_wait_s
        self.status_timeout = status_timeout_s
        self.stall = stall_s
        self.hold_wait = hold_wait_s
        self.sync_s = sync_s                # None: never hold back (a loss then shows at the end)
        self.controls = controls            # the operator's overrides, polled as the job runs
        self.overrides: tuple[int, ...] = (100, 100, 100)
        self.planner_blocks = planner_blocks or PLANNER_BLOCKS
        # Bytes of the buffer kept free: None = the job's longest line, so that one spurious
        # `ok` (it frees a line's credit too early) still cannot overrun GRBL's ring.
        self.reserve = reserve
        self.status: Status | None = None
        self.progress = Progress("grbl", total=0)
        self._eta = Eta()
        self._throttle = Throttle()
        self._started = False
        self._sync_line = 0          # file line when the counts last provably agreed
        self._rx_empty = 0           # the most `Bf:` receive-ring bytes free seen: an empty ring
        self._wco: tuple[float, ...] | None = None   # last work offset reported (WCO:)
        self.restarted = False                # the board restarted as the port opened
        self._key_refused: set[int] = set()   # pauses a `~` key was refused at (warned once)

    # -- small helpers ---------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self.link.write(data)
        self.bytes_sent += len(data)

    def _wait_for(self, pred, timeout: float) -> str | None:
        """Read lines until `pred(line)` holds (returns it) or `timeout` passes (None)."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            msg = self.link.get(min(left, 0.05))
            if msg is None:
                continue
            st = self._take_status(msg)
            if st is None and msg.startswith("["):
                self.messages.append(msg)
            if pred(msg):
                return msg

    def _command(self, text: str, timeout: float = 5.0) -> tuple[str, list[str]]:
        """Send-and-wait one line (for `$` commands); returns the ack and lines before it."""
        self._write(text.encode("ascii") + b"\n")
        got: list[str] = []

        def pred(m: str) -> bool:
            got.append(m)
            return m == "ok" or m.startswith("error:") or m.startswith("ALARM:")

        ack = self._wait_for(pred, timeout)
        if ack is None:
            raise StiacciatoError(f"GRBL did not answer '{text}' within {timeout:g} s")
        return ack, got[:-1]

    def _emit(self, force: bool = False) -> None:
        if self.on_progress is None or not self._throttle.ready(force):
            return
        p = self.progress
        if self.status is not None:
            p.state = self.status.state
            p.position = self.status.wpos or self.status.mpos
        p.overrides = self.overrides
        p.sent, p.acked = self.sent, self.acked
        p.eta_s = self._eta.update(self.acked, p.total)
        self.on_progress(p)

    # -- connecting ------------------------------------------------------------------------
    def handshake(self) -> None:
        """Wait for the welcome banner (opening the port resets most boards); soft-reset if none.

        Starting from a reset also guarantees an empty receive buffer, which character counting
        assumes.
        """
        banner, self.restarted = await_banner(self._wait_for, self._write, self.boot_wait,
                                             self.link.name)
        if not banner.startswith("Grbl 1.1") and not banner.startswith("GrblHAL"):
            self.warn(f"controller says '{banner}'; this sender speaks GRBL 1.1")
        self.link.drain()
        self._write(b"?")
        self._wait_for(lambda m: m.startswith("<"), 1.0)
        if self.status is not None and self.status.state.startswith("Alarm"):
            raise StiacciatoError("GRBL is in alarm (locked): home it ($H) or unlock it ($X) "
                                  "before sending a job")
        moved = moved_zero(self.restarted, getattr(self.status, "state", None), self._wco)
        if moved:
            raise StiacciatoError(f"{moved}: cutting would be offset; {KEEP_ZERO}",
                                  file=self.program.path)
        ack, lines = self._command("$I")
        for m in lines:
            opt = re.match(r"\[OPT:[^,]*,(\d+),(\d+)", m)
            if opt:
                blocks, rx = int(opt.group(1)), int(opt.group(2))
                self.planner_blocks = blocks
                if rx < self.rx_buffer:
                    self.warn(f"the controller's receive buffer is {rx} bytes, "
                              f"not {self.rx_buffer}: using {rx}")
                    self.rx_buffer = rx
        self._started = True

    # -- streaming -------------------------------------------------------------------------
    def check(self) -> None:
        """A `$C` check-mode pass: GRBL parses every line without moving. Stops at the first error."""
        ack, _ = self._command("$C")
        if ack != "ok":
            raise StiacciatoError(f"GRBL refused check mode ($C): {ack}")
        try:
            self._stream(list(self.program.lines), check=True)
        except _Stop as stop:
            try:
                self._write(RESET)   # leaves check mode and purges the buffer
                self._wait_for(is_banner, self.boot_wait)
            except LinkLost:
                pass
            raise SendStopped(f"check pass ($C): {stop.reason}", self.result(False, stop.reason),
                              file=self.program.path, line=stop.line) from None
        self._command("$C")          # leaving check mode soft-resets GRBL
        self._wait_for(is_banner, self.boot_wait)
        self.link.drain()
        self.sent = self.acked = 0

    def run(self, items: list[Line], floor: int = 0) -> SendResult:
        """Stream `items` (number 0 = a synthetic resume line). Raises SendStopped on any stop."""
        self._floor = floor
        self._complete = floor
        self._sync_line = floor
        self._t0 = time.monotonic()
        self.progress.total = sum(1 for ln in items if ln.number)
        try:
            self._stream(items, check=False)
        except _Stop as stop:
            self._abort(stop)
        except LinkLost as err:
            self._abort(_Stop(f"{err}", self._acked_line, reset=False, kind="lost"))
        except StiacciatoError as err:          # the journal could not be written
            self._abort(_Stop(journal_failure(self.journal, err), self._acked_line))
        if self.journal:
            self.journal.set_complete(self._last_line)
            self.journal.event("done")
        self.progress.complete = self._last_line
        self._emit(force=True)
        return self.result(True, None)

    def _stream(self, items: list[Line], check: bool) -> None:
        """Send `items` and read what GRBL says until every line is acknowledged (and, for the
        job, the machine idle with its planner empty); any stop raises `_Stop`. Each turn: the
        operator's keys, then the buffer filled, a status poll if one is due, one message read
        and handed to the handler for its kind."""
        run = self._begin(items, check)
        while True:
            if self.cancel.requested:
                raise _Stop(self.cancel.reason, self._acked_line, kind="cancel")
            if self.controls is not None and not check:
                self._send_keys(run)
            self._fill(run)
            now, poll_dt = self._poll(run)
            if self._finished(run):
                return
            timeout = 0.05 if poll_dt is None else max(0.0, min(run.next_poll - now, 0.05))
            msg = self.link.get(timeout)
            now = time.monotonic()
            if msg is None:
                self._on_silence(run, now)
            else:
                self._on_message(run, msg, now)

    def _begin(self, items: list[Line], check: bool) -> _Run:
        """The loop's state for `items`, once every line is known to fit GRBL's buffers."""
        self._items = items
        self._last_line = max((ln.number for ln in items), default=0)
        self._acked_line = self._floor
        start = time.monotonic()
        pause_pos = _positions_at(items, self.program.pauses)
        jogs = any(ln.text.startswith("$J=") for ln in items)   # error:9 is GRBL in a jog too
        self.acked = self.sent = 0
        for ln in items:
            if len(ln.text) + 1 > min(LINE_BUFFER, self.rx_buffer):
                why = "GRBL takes" if self.rx_buffer >= LINE_BUFFER else \
                    f"a {self.rx_buffer}-byte receive buffer takes"
                raise _Stop(f"line is {len(ln.text)} characters; {why} at most "
                            f"{min(LINE_BUFFER, self.rx_buffer) - 1}", ln.number, reset=False)
        longest = max((len(ln.text) + 1 for ln in items), default=1)
        reserve = longest if self.reserve is None else self.reserve
        limit = max(self.rx_buffer - reserve, min(longest, self.rx_buffer))
        return _Run(items, check, limit, pause_pos, jogs, next_poll=start, last_ack_t=start,
                    last_rx_t=start, last_sync_t=start)

    def _ask(self, run: _Run, now: float) -> None:
        """A `?`: the silence that counts towards `status_timeout` starts at the first one
        unanswered (with polling off the machine may say nothing for long)."""
        self._write(b"?")
        run.asked_t = run.asked_t or now

    # -- outgoing: keys and lines ----------------------------------------------------------
    def _send_keys(self, run: _Run) -> None:
        """The operator's override keys go at once (realtime: outside the buffer's count); a `~`
        waits to be judged on a status report received since it was pressed and since the last
        ok, so that it never resumes a program pause (`_resume_key`)."""
        keys = self.controls()
        wanted = bytes(b for b in keys if b in OVERRIDES)
        if CYCLE_START[0] in keys and run.resume_asked is None:
            run.resume_asked = run.rx_n
            if self.poll_dt is None:        # polling off: ask now, or a report made
                self._ask(run, time.monotonic())   # in a later hold would judge it
        if run.resume_asked is not None and run.status_n > max(run.ack_n, run.resume_asked):
            run.resume_asked = None             # a report since the key and the last ok
            wanted += self._resume_key(run.items, run.pending, run.held_at, run.pause_pos)
        if wanted:
            self._write(wanted)

    def _fill(self, run: _Run) -> None:
        """Fill the controller's buffer, unless it is time to let every line be acknowledged
        (`sync_s`), a `$` or EEPROM-writing line is out, or send-and-wait has one out."""
        hold_back = self.sync_s is not None and bool(run.pending) and \
            time.monotonic() - run.last_sync_t >= self.sync_s
        while run.i < run.n and not run.sync_wait and not hold_back:
            text = run.items[run.i].text
            if text.startswith("$"):
                if not self._dollar_ready(run):
                    break
                run.sync_wait = True
                run.asked_n = None
            elif self.mode == "wait" and run.pending:
                break
            if not self._send_line(run, text):
                break
            if writes_grbl_eeprom(text):
                run.sync_wait = True             # bytes arriving during its write are lost
                break
            if self.mode == "wait":
                break

    def _dollar_ready(self, run: _Run) -> bool:
        """May the `$` line next go? It goes send-and-wait, on an idle machine (else error:8):
        every line before it acknowledged, then Idle in a report asked for after that (the `?`
        is sent here, the first time)."""
        if run.pending:
            return False
        if run.check:
            return True
        if run.asked_n is None:
            self._ask(run, time.monotonic())
            run.asked_n = run.rx_n
            run.next_poll = time.monotonic() + (self.poll_dt or SYNC_POLL_S)
            return False
        return (run.status_n > run.asked_n and self.status is not None
                and self.status.state == "Idle")

    def _send_line(self, run: _Run, text: str) -> bool:
        """Write the next line if the buffer's count has room for it; False if it has not."""
        data = text.encode("ascii") + b"\n"
        if run.inflight + len(data) > run.limit:
            return False
        self._write(data)
        run.pending.append((run.i, len(data)))
        run.inflight += len(data)
        if run.items[run.i].number:
            self.sent += 1
        run.i += 1
        return True

    def _poll(self, run: _Run) -> tuple[float, float | None]:
        """A `?` if one is due; returns (now, the poll interval or None for no polling). Even
        with polling off, what the machine does next is only known from a report: at the end,
        before a `$` line, at a program pause, and when an ok is overdue."""
        now = time.monotonic()
        waiting = (run.i >= run.n and not run.pending) or run.asked_n is not None or (
            bool(run.pending) and run.items[run.pending[0][0]].number in self.program.pauses)
        overdue = bool(run.pending) and now - run.last_ack_t > self.stall
        poll_dt = self.poll_dt or (SYNC_POLL_S if waiting and not run.check or overdue else None)
        if poll_dt is not None and now >= run.next_poll:
            self._ask(run, now)
            run.next_poll = now + poll_dt
        return now, poll_dt

    def _finished(self, run: _Run) -> bool:
        """All sent and acknowledged, and (for the job) a report since the last ok says Idle with
        the planner empty: every line has run."""
        if run.i < run.n or run.pending:
            return False
        if run.check:
            return True
        if (self.status is not None and self.status.state == "Idle" and run.status_n > run.ack_n
                and (self.status.planner_free in (None, self.planner_blocks))):
            self._complete = max(self._complete, self._last_line)
            return True
        return False

    # -- incoming: one handler for each kind of line ---------------------------------------
    def _on_silence(self, run: _Run, now: float) -> None:
        """Nothing read: GRBL silent too long (polling on: since anything; off: since a `?`)
        is halted in a limit alarm whose ALARM line was lost, or hung."""
        since = run.last_rx_t if self.poll_dt is not None else run.asked_t
        if since is not None and now - since > self.status_timeout:
            raise _Stop(f"{STOPPED_ANSWERING} for {self.status_timeout:g} s (a hard "
                        "or soft limit alarm halts it so, its ALARM line lost on the "
                        "wire; or it hung)", self._acked_line, reset=True,
                        kind="lost")

    def _on_message(self, run: _Run, msg: str, now: float) -> None:
        """Hand a line from GRBL to its kind's handler; the rest ([MSG:…], …) is kept for the
        log."""
        run.rx_n += 1
        run.last_rx_t, run.asked_t = now, None
        if msg == "ok" or msg.startswith("error:"):
            self._on_ack(run, msg, now)
            return
        st = self._take_status(msg)
        if st is not None:
            self._on_status(run, st, now)
            return
        if msg.startswith("ALARM:"):
            self._on_alarm(msg)
        if is_banner(msg):
            self._on_banner()
        self.messages.append(msg)

    def _on_ack(self, run: _Run, msg: str, now: float) -> None:
        """`ok` or `error:N`: the oldest line out is answered, its bytes free in the ring (only
        these two move the count)."""
        if not run.pending:
            self.warn(f"'{msg}' with no line outstanding (ignored)")
            return
        idx, nbytes = run.pending.popleft()
        run.inflight -= nbytes
        ln = run.items[idx]
        if ln.text.startswith("$") or writes_grbl_eeprom(ln.text):
            run.sync_wait = False
        if msg.startswith("error:"):
            self._on_error(run, msg, ln)
        self._on_ok(run, idx, ln, now)

    def _on_error(self, run: _Run, msg: str, ln: Line) -> NoReturn:
        """`error:N` stops the job on the line GRBL refused."""
        code = code_of(msg)
        where = ln.number or None
        why = f"GRBL error:{code} ({error_text(code)}) on '{ln.text}'"
        if code == 9 and not run.jogs:
            # locked out in alarm (or a jog, and the file has none): an alarm whose
            # line was lost; the lines GRBL still held say so before any report
            raise _Stop(f"{why}: GRBL is in alarm and {_UNSEEN_WHY}", where,
                        kind="alarm")
        raise _Stop(why, where, kind="error")

    def _on_ok(self, run: _Run, idx: int, ln: Line, now: float) -> None:
        """`ok` for items[idx]: counted, the stall and sync clocks restarted, and (in the job)
        credited (`_credit_ok`)."""
        if ln.number:
            self.acked += 1
        run.last_ack_t = now
        run.ack_n = run.rx_n
        run.asked_n = None                    # a later report is needed now
        run.idle_since_ack = 0
        run.idle_t = None
        if not run.pending:
            run.last_sync_t, run.synced_at = now, run.i
        if run.check:
            return
        self._credit_ok(run, idx, ln)

    def _credit_ok(self, run: _Run, idx: int, ln: Line) -> None:
        """Where the job stands after the `ok` for items[idx]: acknowledged, where the counts
        last agreed, complete, journalled and shown."""
        if ln.number:
            self._acked_line = ln.number
        if not run.pending:
            # every line sent is acknowledged: the counts provably agree here, and every
            # line up to this one reached the controller
            self._sync_line = self._acked_line
        if idx == run.held_at:
            # the pause's ok: all before it reached GRBL (it held at this very M0) and ran
            self._sync_line = max(self._sync_line, ln.number)
            run.synced_at = max(run.synced_at, idx + 1)
        if ln.is_motion:
            run.acked_motion.append(idx)
        self._update_complete(idx, run.acked_motion, None)
        if idx == run.held_at and ln.number > self._complete:
            self._complete = ln.number    # the pause's ok: all before it has run
        if self.journal and ln.number:
            self.journal.ack(ln.number, self._complete)
        self.progress.line = self._acked_line
        self.progress.complete = self._complete
        self._emit()

    def _on_status(self, run: _Run, st: Status, now: float) -> None:
        """A `<…>` report: an alarm stops the job; else it moves what is complete, and may show
        a line lost on the wire or the machine held at a program pause."""
        if st.state.startswith("Alarm"):
            raise _Stop(f"GRBL is in alarm (its status report says {st.state}; "
                        f"{_UNSEEN_WHY})", self._acked_line, kind="alarm")
        run.status_n = run.rx_n
        if not run.check:
            self._update_complete(self._last_acked_idx(run.pending, run.i), run.acked_motion, st)
            if self.journal:
                self.journal.set_complete(self._complete)
        self._watch_lost_line(run, st, now)
        self._watch_pause(run, st)
        self._emit()

    def _watch_lost_line(self, run: _Run, st: Status, now: float) -> None:
        """A line lost on the wire: the controller sits idle, its planner and ring empty,
        yet owes us an ok. GRBL 1.1 says Idle during a G4 too, its ok still owed, so
        the stall is timed from the first such report, not from the last ok (the
        moves planned before the G4 may have run for minutes since), plus the dwell."""
        empty = bool(run.pending) and st.state == ("Check" if run.check else "Idle") \
            and (st.rx_free is None or st.rx_free >= self._rx_empty) \
            and st.planner_free in (None, self.planner_blocks)
        if not empty:
            run.idle_t = None
        elif run.idle_t is None:
            run.idle_t = now
        elif now - run.idle_t > self.stall + _dwell_s(run.items[run.pending[0][0]].text):
            run.idle_since_ack += 1
            if run.idle_since_ack >= 2:
                raise self._lost_line(run.items, run.synced_at, run.i, len(run.pending))

    def _watch_pause(self, run: _Run, st: Status) -> None:
        """At M0 GRBL holds (Hold:0) with the M0 its next line to acknowledge; it goes
        on at a cycle start, which only the operator may give. A feed hold before the
        M0 is reached looks alike: it is shown as a hold and waited out, not resumed."""
        pending = run.pending
        if (run.held_at >= 0 and pending and pending[0][0] == run.held_at
                and st.state.split(":")[0] in ("Run", "Cycle")):
            run.held_at = -1                  # moving again: the hold was not the pause
        if (not run.check and st.state == "Hold:0" and pending and pending[0][0] != run.held_at
                and run.items[pending[0][0]].number in self.program.pauses
                and self._at_pause(st, run.pause_pos.get(pending[0][0])) is True):
            run.held_at = pending[0][0]
            # the planner is empty: every line before the M0 has run (without Bf the
            # 15-block doubt would otherwise stand)
            why = self._hold_for_operator(run.items[run.held_at],
                                          lambda: self._write(CYCLE_START),
                                          self._number_before(run.held_at))
            if why is not None:
                raise _Stop(why, self._acked_line, kind="cancel")
            run.last_rx_t = run.last_ack_t = time.monotonic()   # the wait was not a stall

    def _on_alarm(self, msg: str) -> NoReturn:
        """`ALARM:N`: GRBL has stopped and locked itself; so does the job."""
        code = code_of(msg)
        raise _Stop(f"GRBL ALARM:{code} ({alarm_text(code)})", self._acked_line, kind="alarm")

    def _on_banner(self) -> NoReturn:
        """The welcome banner unasked: the board restarted under the job."""
        raise _Stop(f"{RESTARTED_MID_JOB} (welcome banner received: the board "
                    "reset): what was buffered is lost, and its machine position now "
                    "counts from where the tool stood", self._acked_line, reset=False,
                    kind="reset")

    def _take_status(self, msg: str) -> Status | None:
        """A `<…>` report becomes the machine's status; its WCO (sent only now and then) is
        kept until the next one, for positions reported as MPos."""
        st = parse_status(msg)
        if st is not None:
            self.status = st
            if st.rx_free is not None:
                self._rx_empty = max(self._rx_empty, st.rx_free)
            if st.wco is not None:
                self._wco = st.wco
            if st.overrides is not None:
                self.overrides = st.overrides
            if self.journal is not None:     # where a resume must find the machine again
                self.journal.mpos = self.machine_pos or self.journal.mpos
        return st

    @property
    def machine_pos(self) -> tuple[float, ...] | None:
        """The machine position in the last report (None before one)."""
        return machine_position(self.status, self._wco)

    def _at_pause(self, st: Status, where: tuple[float | None, ...] | None) -> bool | None:
        """Is this hold the M0 pause itself (the planner provably empty)? True, False (provably
        not: blocks still planned, or the tool elsewhere), or None when nothing tells."""
        if st.planner_free is not None:
            return st.planner_free >= self.planner_blocks
        if where is None:
            return None                   # no Bf and no known position: nothing proves it
        if st.wpos is not None:
            rep = st.wpos
        elif st.mpos is not None:
            # a real GRBL sends WCO: in its first report (the handshake's); none seen means 0
            off = self._wco or (0.0,) * len(st.mpos)
            rep = tuple(m - o for m, o in zip(st.mpos, off))
        else:
            return None
        known = [(r, w) for r, w in zip(rep, where) if w is not None]
        if not known:
            return None
        # reports are in mm, or in inches with $13=1
        return any(all(abs(r * k - w) <= POS_TOL_MM for r, w in known) for k in (1.0, 25.4))

    def _resume_key(self, items: list[Line], pending: deque, held_at: int,
                    pause_pos: dict[int, tuple[float | None, ...]]) -> bytes:
        """The operator's `~` key: GRBL's cycle start, resuming a feed hold or a closed safety
        door as bCNC's and UGS's resume buttons do; sent only in such a hold, and never when it
        may be a program pause (M0) the file sent, which only its prompt resumes: a key pressed
        as the machine stopped there must not skip a tool change."""
        st = self.status
        if st is None or st.state.split(":")[0] not in ("Hold", "Door"):
            return b""
        for idx, _ in pending:
            if idx == held_at:
                return b""                        # that pause's own `~` went a moment ago
            if items[idx].number not in self.program.pauses:
                continue
            if self._at_pause(st, pause_pos.get(idx)) is not False:
                if idx not in self._key_refused:         # said once a pause, not a poll
                    self._key_refused.add(idx)
                    self.warn(f"~ not sent: GRBL may be held at the program pause on line "
                              f"{items[idx].number}, which the prompt resumes (or the "
                              "machine's cycle start)")
                return b""
        return CYCLE_START

    def _lost_line(self, items: list[Line], synced_at: int, i: int, missing: int) -> _Stop:
        """The stop for a line lost on the wire, found with the machine idle and empty.

        An `ok` carries no line number, so the lost line is any of those sent since the counts
        last agreed; everything before them reached GRBL and, the planner being empty, ran.
        """
        since = [ln.number for ln in items[synced_at:i] if ln.number]
        among = f"line {since[0]}" if len(since) == 1 else \
            f"one of lines {since[0]}-{since[-1]}" if since else "a line"
        return _Stop(f"the controller never acknowledged {missing} line(s): a line was lost on "
                     f"the wire (GRBL is idle with nothing left to run; the lost one is {among}, "
                     "and which one cannot be told)", None, kind="desync")

    def _last_acked_idx(self, pending: deque, i: int) -> int:
        return (pending[0][0] - 1) if pending else (i - 1)

    def _update_complete(self, last_idx: int, acked_motion: deque[int], st: Status | None) -> None:
        """Last file line surely executed: before the oldest block the planner may still hold,
        and no later than the counts last agreed (a line lost since would shift every ok)."""
        if last_idx < 0:
            return
        if st is not None and st.planner_free is not None:
            held = max(0, self.planner_blocks - st.planner_free)
        elif st is not None and st.state == "Idle":
            held = 0
        else:
            held = self.planner_blocks
        recent = [j for j in acked_motion if j <= last_idx]
        if held == 0:
            first_unsure = last_idx + 1
        elif len(recent) >= held:
            first_unsure = recent[-held]
        else:
            first_unsure = recent[0] if recent else last_idx + 1
        # A margin for acknowledgements the link may have faked or eaten (a stray `ok` shifts
        # every later one by a line): re-cutting two lines of air on resume costs nothing.
        done = min(self._number_before(max(0, first_unsure - ACK_MARGIN)), self._sync_line)
        if done > self._complete:
            self._complete = done

    def _number_before(self, idx: int) -> int:
        for j in range(idx - 1, -1, -1):
            if self._items[j].number:
                return self._items[j].number
        return self._floor

    # -- stopping --------------------------------------------------------------------------
    def _abort(self, stop: _Stop) -> None:
        """Stop the machine safely, journal where it stood, raise SendStopped."""
        notes = []
        if stop.kind == "desync":
            # After a lost line every later `ok` was credited to the line before it, so nothing
            # acknowledged since the counts last provably agreed can be called complete; all up
            # to there has run, since a desync is only called with the planner empty.
            self._complete = self._sync_line
            self.progress.complete = self._complete
            if self.journal:
                self.journal.revise_complete(self._complete)
        try:
            if stop.kind == "cancel":
                notes.append(self._cancel_sequence(stop))
            elif stop.reset:
                # purge GRBL's buffer so nothing more runs, but hold first: a reset while the
                # machine moves loses its position (ALARM:3), and a resume would cut offset
                self._hold()
                self._reset(stop)
        except (LinkLost, StiacciatoError):
            notes.append("the controller could not be reached to stop it")
        journal_stop(self.journal, stop.kind if stop.kind in ("cancel", "lost") else "stop",
                     stop.reason, stop.line, notes)
        res = self.result(False, stop.reason)
        where = f"lines up to {self._complete} are complete"
        if self.journal and self.journal.failed is None:
            how = ("home it or zero it again, then resume with --resume --rehomed"
                   if position_doubt(stop.reason) else "resume with --resume")
            where += f"; journal {self.journal.path.name}, {how} (" + (
                f"it goes on after line {self._complete})" if self._complete
                else "it starts from the beginning)")
        text = "; ".join([stop.reason] + [n for n in notes if n] + [where])
        raise SendStopped(text, res, file=self.program.path, line=stop.line,
                          cancelled=stop.kind == "cancel") from None

    def _hold(self) -> None:
        """Feed hold, and wait (up to `hold_wait`) until the machine has come to rest.

        A hold still decelerating (Hold:1) moves, and a reset then throws ALARM:3: it is
        waited out (up to STOP_WAIT_S). At a safety door GRBL ignores the hold: parked
        (Door:0, Door:1) it is at rest, but parking or restoring from it (Door:2, Door:3)
        moves, and is waited out alike; a cycle the door let go on again (closed and resumed
        meanwhile) reports Run, and is held again."""
        self._write(b"!")
        start = time.monotonic()
        end = start + self.hold_wait
        while time.monotonic() < end:
            self._write(b"?")
            msg = self._wait_for(lambda m: m.startswith("<"), 0.25)
            if msg and msg.startswith(("<Hold:0", "<Idle", "<Alarm", "<Check", "<Door:0",
                                       "<Door:1")):
                break
            if msg and msg.startswith(("<Hold:1", "<Door:2", "<Door:3")):
                end = max(end, start + STOP_WAIT_S)
            elif msg and msg.startswith("<Run"):
                self._write(b"!")

    def _reset(self, stop: _Stop) -> None:
        """Soft reset, waited for (its banner). An alarm it raised (ALARM:3: the machine still
        moved, the position is lost) joins the stop's reason, journalled, so a resume asks
        --rehomed."""
        alarms: list[str] = []

        def banner(m: str) -> bool:            # GRBL says ALARM:3 before its banner
            if m.startswith("ALARM:"):
                alarms.append(m)
            return is_banner(m)

        self._write(RESET)
        self._wait_for(banner, self.boot_wait)
        if alarms:
            stop.reason += f"; the reset raised GRBL {alarms[0]}"

    def _cancel_sequence(self, stop: _Stop) -> str:
        """Ctrl-C: feed hold, wait for the stop, soft reset, spindle off. A reset that still
        came in motion says so in the reason, as an error stop's does (it was journalled as a
        plain cancel, and the resume went without --rehomed)."""
        self._hold()
        self._reset(stop)
        self.link.drain()
        self._write(b"M5\n")
        self._wait_for(lambda m: m == "ok" or m.startswith("error:"), 1.0)
        return "feed hold, soft reset and spindle off (M5) sent"


def _positions_at(items: list[Line], pauses: dict[int, str]) -> dict[int, tuple[float | None, ...]]:
    """Work position (mm, X Y Z; None = not known from the lines) the program reaches right
    before each pause, by item index: what a machine held at that M0 must report. The same
    tracker as a restart's (`ModalState`), so the two never disagree about where the tool is."""
    out: dict[int, tuple[float | None, ...]] = {}
    st = ModalState()
    for idx, ln in enumerate(items):
        if ln.number in pauses:
            out[idx] = tuple(st.pos)
        st.feed_line(ln)
    return out


def _dwell_s(text: str) -> float:
    """Seconds a G4 line dwells (GRBL's P is in seconds); 0 for any other line."""
    ws = words(text)
    if not any(k == "G" and v == 4.0 for k, v in ws):
        return 0.0
    return max((v for k, v in ws if k == "P"), default=0.0)
