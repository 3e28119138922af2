"""What GRBL 1.1 says, and the realtime bytes that talk to it: the error and alarm tables, status
reports, the welcome banner, whether a work zero survived the board restarting, and the
operator's keys for the override bytes.

Its own module because two talk to GRBL: the streamer (grbl.py) and the jogger (jog.py), and the
jogger needs GRBL's words, not the character-counting that sends a file.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import StiacciatoError

# GRBL 1.1's own tables (doc/csv/error_codes_en_US.csv and alarm_codes_en_US.csv).
ERRORS: dict[int, str] = {
    1: "G-code words consist of a letter and a value. Letter was not found.",
    2: "Missing the expected G-code word value or numeric value format is not valid.",
    3: "Grbl '$' system command was not recognized or supported.",
    4: "Negative value received for an expected positive value.",
    5: "Homing cycle failure. Homing is not enabled via settings.",
    6: "Minimum step pulse time must be greater than 3usec.",
    7: "An EEPROM read failed. Auto-restoring affected EEPROM to default values.",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job.",
    9: "G-code commands are locked out during alarm or jog state.",
    10: "Soft limits cannot be enabled without homing also enabled.",
    11: "Max characters per line exceeded. Received command line was not executed.",
    12: "Grbl '$' setting value cause the step rate to exceed the maximum supported.",
    13: "Safety door detected as opened and door state initiated.",
    14: "Build info or startup line exceeded EEPROM line length limit. Line not stored.",
    15: "Jog target exceeds machine travel. Jog command has been ignored.",
    16: "Jog command has no '=' or contains prohibited g-code.",
    17: "Laser mode requires PWM output.",
    20: "Unsupported or invalid g-code command found in block.",
    21: "More than one g-code command from same modal group found in block.",
    22: "Feed rate has not yet been set or is undefined.",
    23: "G-code command in block requires an integer value.",
    24: "More than one g-code command that requires axis words found in block.",
    25: "Repeated g-code word found in block.",
    26: "No axis words found in block for g-code command or current modal state which requires them.",
    27: "Line number value is invalid.",
    28: "G-code command is missing a required value word.",
    29: "G59.x work coordinate systems are not supported.",
    30: "G53 only allowed with G0 and G1 motion modes.",
    31: "Axis words found in block when no command or current modal state uses them.",
    32: "G2 and G3 arcs require at least one in-plane axis word.",
    33: "Motion command target is invalid.",
    34: "Arc radius value is invalid.",
    35: "G2 and G3 arcs require at least one in-plane offset word.",
    36: "Unused value words found in block.",
    37: "G43.1 dynamic tool length offset is not assigned to configured tool length axis.",
    38: "Tool number greater than max supported value.",
}
ALARMS: dict[int, str] = {
    1: "Hard limit has been triggered. Machine position is likely lost due to sudden halt. "
       "Re-homing is highly recommended.",
    2: "Soft limit alarm. G-code motion target exceeds machine travel. Machine position retained. "
       "Alarm may be safely unlocked.",
    3: "Reset while in motion. Machine position is likely lost due to sudden halt. "
       "Re-homing is highly recommended.",
    4: "Probe fail. Probe is not in the expected initial state before starting probe cycle.",
    5: "Probe fail. Probe did not contact the workpiece within the programmed travel.",
    6: "Homing fail. The active homing cycle was reset.",
    7: "Homing fail. Safety door was opened during homing cycle.",
    8: "Homing fail. Pull off travel failed to clear limit switch.",
    9: "Homing fail. Could not find limit switch within search distances.",
}
RESET = b"\x18"
CYCLE_START = b"~"
# GRBL 1.1's override commands (realtime bytes: picked off the stream, never in the buffer's
# count): feed 100 % / +10 / -10 / +1 / -1, rapids 100 / 50 / 25 %, spindle 100 % / +10 / -10 /
# +1 / -1. Feed and spindle run 10-200 %.
OVERRIDES = frozenset(range(0x90, 0x98)) | frozenset(range(0x99, 0x9E))
# The operator's keys for them while a job runs, as `send` reads them (jog.KEYS are the jogging
# console's): feed +10/-10/100 %, spindle +10/-10/100 %; `r` steps the rapids
# 100 -> 50 -> 25 -> 100 %, and `~` is the cycle start (the streamer sends it only in a hold).
OVERRIDE_KEYS = {"+": 0x91, "-": 0x92, "=": 0x90, "]": 0x9A, "[": 0x9B, "\\": 0x99}
RAPIDS = (0x95, 0x96, 0x97)
KEYS_HELP = ("keys (GRBL): + - = feed +10/-10/100 %, ] [ \\ spindle +10/-10/100 %, "
             "r rapids 100/50/25 %, ~ resume a feed hold")


def error_text(code: int) -> str:
    return ERRORS.get(code, "unknown error code")


def alarm_text(code: int) -> str:
    return ALARMS.get(code, "unknown alarm code")


@dataclass
class Status:
    state: str
    mpos: tuple[float, ...] | None = None
    wpos: tuple[float, ...] | None = None
    planner_free: int | None = None
    rx_free: int | None = None
    wco: tuple[float, ...] | None = None
    line: int | None = None
    overrides: tuple[int, ...] | None = None    # feed, rapid, spindle %: sent now and then
    pins: str = ""                     # input pins active (Pn:), e.g. "P" for the probe


_STATUS = re.compile(r"^<(.*)>$")


def parse_status(text: str) -> Status | None:
    """`<Run|MPos:1.000,2.000,0.000|Bf:15,128|FS:500,0>` -> Status."""
    m = _STATUS.match(text)
    if not m:
        return None
    fields = m.group(1).split("|")
    st = Status(fields[0])
    for f in fields[1:]:
        key, _, val = f.partition(":")
        try:
            if key == "MPos":
                st.mpos = tuple(float(v) for v in val.split(","))
            elif key == "WPos":
                st.wpos = tuple(float(v) for v in val.split(","))
            elif key == "WCO":
                st.wco = tuple(float(v) for v in val.split(","))
            elif key == "Bf":
                a, b = val.split(",")[:2]
                st.planner_free, st.rx_free = int(a), int(b)
            elif key == "Ln":
                st.line = int(val)
            elif key == "Ov":
                st.overrides = tuple(int(v) for v in val.split(","))[:3]
            elif key == "Pn":
                st.pins = val
        except ValueError:
            continue
    return st


def is_banner(text: str) -> bool:
    return text.startswith("Grbl ") or text.startswith("GrblHAL ")


def await_banner(wait_for: Callable[[Callable[[str], bool], float], str | None],
                 write: Callable[[bytes], None], boot_wait: float, name: str
                 ) -> tuple[str, bool]:
    """GRBL's welcome banner, and whether the board restarted as the port opened (the banner
    came unasked): opening the port resets most boards; a soft reset wakes the rest (and
    starting from a reset leaves the receive buffer empty). A soft reset keeps the machine
    position; a restart begins it again at 0 where the tool stands, unless the machine homes."""
    banner = wait_for(is_banner, boot_wait)
    if banner is not None:
        return banner, True
    write(RESET)
    banner = wait_for(is_banner, boot_wait)
    if banner is None:
        raise StiacciatoError(f"no GRBL answered on {name} (no welcome banner; is it a GRBL "
                              "controller, at this baud rate?)")
    return banner, False


def moved_zero(restarted: bool, state: str | None, wco: tuple[float, ...] | None) -> str | None:
    """Why a work zero set over an earlier connection no longer holds, or None if it does.

    A board that restarted as its port opened (most Arduino GRBLs, through DTR) and does not
    home (it comes up Idle, not in a homing alarm) counts its machine position from 0 where the
    tool stands, while the work offset, kept in EEPROM, was set against the old count: the zero
    has moved by wherever the tool was. With no offset (zero at power-up, tool on the origin)
    nothing moved.
    """
    if not restarted or state != "Idle" or not wco or all(abs(o) < 1e-6 for o in wco):
        return None
    off = " ".join(f"{a}{o:g}" for a, o in zip("XYZ", wco))
    return (f"GRBL restarted when the port opened and does not home, so its machine position "
            f"now starts where the tool stands, and the work offset set earlier (WCO {off}) "
            "points elsewhere")


def machine_position(st: Status | None, wco: tuple[float, ...] | None) -> tuple[float, ...] | None:
    """The machine position a report gives: MPos, or WPos plus the work offset last reported
    (GRBL sends WCO: in its first report after a reset; none seen means 0)."""
    if st is None:
        return None
    if st.mpos is not None:
        return st.mpos
    if st.wpos is None:
        return None
    off = wco or (0.0,) * len(st.wpos)
    return tuple(w + o for w, o in zip(st.wpos, off))


STOP_FAR_MM = 0.5     # a stop this far from machine zero cannot have ended at it by chance


def reset_since_stop(restarted: bool, now: tuple[float, ...] | None,
                     at_stop: tuple[float, ...] | None) -> str | None:
    """Why a board met again for a resume has lost the position the job stopped at, or None.

    GRBL keeps its machine position over a soft reset, not over a restart: then it counts from
    0 where the tool stands, which is where the job stopped, not the origin, so even a zero
    with no work offset (set at power-up) has moved. A restart as the port opened says so with
    its banner; one while nobody listened (the board power-cycled or its reset button pressed
    after the port vanished, then opened without a reset) shows only as a machine position of
    exactly 0 where the journal last had the tool elsewhere (homing disabled: with it, GRBL
    wakes in alarm and must be homed or unlocked first)."""
    if restarted:
        return ("GRBL restarted when the port opened, so its machine position now counts from "
                "where the tool stands (where the job stopped, not the origin)")
    if now is None or at_stop is None or any(abs(v) > 1e-6 for v in now) \
            or max((abs(v) for v in at_stop), default=0.0) <= STOP_FAR_MM:
        return None
    at = " ".join(f"{a}{v:g}" for a, v in zip("XYZ", at_stop))
    return (f"GRBL reports machine position 0,0,0 where the journal last had it at {at}: the "
            "board restarted since the stop (power-cycled or reset, its banner unseen) and "
            "counts its position from where the tool stood (or it was homed to 0 since)")


# how not to lose the zero between connections, for moved_zero's refusals and warnings
KEEP_OPEN = ("keep the board from resetting on open (`stty -F PORT -hupcl` once it is up; "
             "dtr = false in the profile, or --no-dtr, where the driver allows it)")
KEEP_ZERO = KEEP_OPEN + ", or home it (`stiacciato jog --home`), then zero again"


def code_of(msg: str) -> int:
    """N of an `error:N` or `ALARM:N` line (-1 if it has no number)."""
    try:
        return int(msg.partition(":")[2].strip())
    except ValueError:
        return -1
