"""The job journal: where a job stood, written durably while it runs.

One JSON object a line, appended and fsync'd in batches (every `flush_s` seconds and at every
event), so a kill or power cut loses at most the last batch — and a lagging journal only errs on
the safe side: it says fewer lines are complete than really are, so a resume re-cuts air rather
than skipping material. A torn last line (killed mid-write) is ignored on reading.

Records: `start` (file, sha256, protocol, lines, resume_from), `ack` (first..last file lines
acknowledged since the previous record, and the last line known *complete*), and `stop`/`done`.
GRBL's records also carry `mpos`, the machine position last reported: a board reset since the
stop (its banner unseen) reports 0 there instead, and a resume from it would cut offset.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import StiacciatoError


def journal_path_for(gcode: str | Path, port: str | None = None) -> Path:
    """`FILE.journal` beside the G-code; for a `sim://` dry run `FILE.sim.journal`.

    A dry run kept the real machine's journal: run to the end it made a real print's `--resume`
    say the job had completed, and a resume tried against the emulator (which resets when its
    port opens) recorded the position as lost, so the real print could never be resumed."""
    p = Path(gcode)
    sim = port is not None and port.startswith("sim://")
    return p.with_name(p.name + (".sim.journal" if sim else ".journal"))


class Journal:
    """Append-only, fsync'd in batches. Library code: never prints."""

    def __init__(self, path: str | Path, flush_s: float = 0.25) -> None:
        self.path = Path(path)
        self.flush_s = flush_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
        except OSError as err:
            raise StiacciatoError(f"cannot write the journal: {err.strerror} (give --journal "
                                  f"PATH, or --no-journal)", file=self.path) from None
        self._first_ack: int | None = None
        self._last_ack: int | None = None
        self._complete: int | None = None
        self._dirty = False
        self._last_flush = time.monotonic()
        self.acked = 0
        self.complete = 0
        self.failed: str | None = None    # why the journal could not be written, once it could not
        self.mpos: tuple[float, ...] | None = None   # the machine position last reported (GRBL)

    def _write(self, rec: dict[str, Any], sync: bool = True) -> None:
        if self.failed is not None:       # said once, by the stop it caused; nothing more lands
            return
        rec.setdefault("t", round(time.time(), 3))
        try:
            self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
            if sync:
                self._fh.flush()
                os.fsync(self._fh.fileno())
                self._last_flush = time.monotonic()
        except OSError as err:            # a full disk, a quota: the streamers stop the machine
            self._broke(err)

    def _broke(self, err: OSError) -> None:
        self.failed = f"cannot write the journal: {err.strerror or err}"
        raise StiacciatoError(f"{self.failed} (free some space, or give --journal PATH on "
                              "another disk)", file=self.path) from None

    def start(self, **info: Any) -> None:
        self._write({"kind": "start", **info})

    def ack(self, file_line: int, complete: int | None = None) -> None:
        """Line `file_line` was acknowledged; lines up to `complete` are known executed."""
        if self._first_ack is None:
            self._first_ack = file_line
        self._last_ack = file_line
        self.acked = file_line
        if complete is not None and complete > self.complete:
            self.complete = complete
            self._complete = complete
        self._dirty = True
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def set_complete(self, complete: int) -> None:
        if complete > self.complete:
            self.complete = complete
            self._complete = complete
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_s:
                self.flush()

    def revise_complete(self, complete: int) -> None:
        """Lower the complete line (a desync made later acknowledgements untrustworthy)."""
        self.complete = complete
        self._dirty = True

    def flush(self) -> None:
        if not self._dirty:
            return
        rec: dict[str, Any] = {"kind": "ack", "complete": self.complete}
        if self._first_ack is not None:
            rec["first"] = self._first_ack
            rec["last"] = self._last_ack
        if self.mpos is not None:
            rec["mpos"] = list(self.mpos)
        self._write(rec)
        self._first_ack = self._last_ack = None
        self._dirty = False

    def event(self, kind: str, **info: Any) -> None:
        self.flush()
        if self.mpos is not None:
            info.setdefault("mpos", list(self.mpos))
        self._write({"kind": kind, "acked": self.acked, "complete": self.complete, **info})

    def close(self) -> None:
        try:
            self.flush()
        finally:
            try:
                self._fh.close()
            except OSError as err:        # what it still held could not be written
                if self.failed is None:
                    self._broke(err)



def note(path: str | Path, kind: str, reason: str) -> None:
    """One record appended outside a run: a resume's refusal kept for good (`position_lost`,
    `position_doubt`), so that a second try is refused before the port opens."""
    jr = Journal(path)
    try:
        jr.event(kind, reason=reason)
    finally:
        jr.close()

@dataclass
class JournalState:
    path: Path
    file: str | None = None
    sha256: str | None = None
    protocol: str | None = None
    lines: int | None = None
    acked: int = 0               # last file line acknowledged
    complete: int = 0            # last file line known executed
    finished: bool = False       # a `done` record closes the last run
    stop_reason: str | None = None
    stop_line: int | None = None
    runs: int = 0
    position_lost: bool = False  # the machine restarted or was killed: no resume is safe
    lost_why: str = ""           # what the position_lost record says happened
    mpos: tuple[float, ...] | None = None  # the machine position last recorded (GRBL)
    doubt: str | None = None     # why a resume needs --rehomed, found as one was tried (GRBL)
    records: list[dict[str, Any]] = field(default_factory=list, repr=False)


def read(path: str | Path) -> JournalState:
    """Where the last run stood. Tolerates a torn last line; refuses a missing journal."""
    p = Path(path)
    if not p.is_file():
        raise StiacciatoError("no journal to resume from (was the job ever sent?)", file=p)
    st = JournalState(p)
    for raw in p.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            rec = json.loads(raw)
        except json.JSONDecodeError:
            continue
        if not isinstance(rec, dict):
            continue
        st.records.append(rec)
        kind = rec.get("kind")
        mpos = rec.get("mpos")
        if isinstance(mpos, list) and all(isinstance(v, (int, float)) for v in mpos):
            st.mpos = tuple(float(v) for v in mpos)
        if kind == "start":
            st.runs += 1
            st.file = rec.get("file", st.file)
            st.sha256 = rec.get("sha256", st.sha256)
            st.protocol = rec.get("protocol", st.protocol)
            st.lines = rec.get("lines", st.lines)
            st.finished = False
            st.stop_reason = st.stop_line = st.doubt = None
            base = int(rec.get("resume_from") or 0)
            if not base:
                st.position_lost = False        # sent again from the start: a new job
            st.complete = st.acked = base
        elif kind == "ack":
            if "last" in rec:
                st.acked = int(rec["last"])
            st.complete = max(st.complete, int(rec.get("complete", 0)))
        elif kind == "position_lost":
            st.position_lost = True
            st.lost_why = str(rec.get("reason") or "")
        elif kind == "position_doubt":
            st.doubt = str(rec.get("reason") or "the machine's position is in doubt")
        elif kind in ("stop", "done", "cancel", "lost"):
            st.acked = int(rec.get("acked", st.acked))
            st.complete = int(rec.get("complete", st.complete))  # the final word, may be lower
            st.finished = kind == "done"
            if kind != "done":
                st.stop_reason = rec.get("reason")
                st.stop_line = rec.get("line")
    return st
