"""Restarting a job in the middle: the moves that make it safe to pick up at a given line.

A mill restarted cold at line k would plunge wherever the tool happens to be, in whatever units
and offsets the controller woke up with. So first restore the modal state the file had set by
then (units, distance mode, work offset, plane, feed mode, spindle, coolant, feed), retract to
a safe Z, travel in XY to where line k starts, and only then plunge. Re-running a few lines
that had in fact been cut costs air; skipping one would leave material, hence the back-off.
"""

from __future__ import annotations

from ..errors import StiacciatoError
from ..profiles import DEFAULT_SPINUP_S
from .gcode import GcodeFile, Line, ModalState, modal_state_at, words

SOFTEN_C = 180.0             # a print resume lifts the nozzle once it is this warm
SLOW_PLUNGE_MM_MIN = 100.0   # the restart plunge when no profile gives the tool's
RESTART_FAR_MM = 0.5         # a print stopped higher than this is not at Z 0 by chance
POWER_ON_MM = 0.005          # M114 prints 2 decimals: within 5 µm of 0 is Marlin's power-on 0


def _fmt(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") or "0"


def nothing_cut(program: GcodeFile, after_line: int) -> bool:
    """Did the job stop before its first feed move (in the header: modes, spindle, retract)?
    Then it is simply sent again from the start."""
    st = ModalState(protocol=program.protocol)
    for ln in program.lines:
        if ln.number > after_line:
            break
        st.feed_line(ln)
        if st.motion in ("G1", "G2", "G3") and any(k in "XYZ" for k, _ in words(ln.text)):
            return False
    return True


def cnc_preamble(program: GcodeFile, after_line: int, safe_z_mm: float,
                 plunge_mm_min: float | None = None, spinup_s: float = DEFAULT_SPINUP_S) -> list[Line]:
    """GRBL restart moves to continue after file line `after_line` (lines numbered 0)."""
    st = modal_state_at(program, after_line)
    if st.unsafe:
        raise StiacciatoError(f"cannot resume safely: {st.unsafe} (a restart cannot recompute "
                              "that offset)", file=program.path, line=after_line)
    unit = st.mm_per_unit
    x, y, z = st.file_pos()
    if after_line > 0 and (x is None or y is None):
        raise StiacciatoError("cannot resume: the tool's X/Y at this line is not known from the "
                              "file (no absolute X/Y move before it, or a work-offset switch, "
                              "probe or machine-frame move since the last one)",
                              file=program.path, line=after_line)
    safe = safe_z_mm / unit
    out = [f"{st.units}G90{st.wcs}{st.plane}{st.feed_mode}"]
    if st.tool_offset is not None:     # GRBL's soft reset on the stop cleared it
        out.append(f"G43.1Z{_fmt(st.tool_offset / unit)}")
    out.append(f"G0Z{_fmt(safe)}")
    if st.spindle in ("M3", "M4"):
        s = f"S{_fmt(st.spindle_speed)}" if st.spindle_speed is not None else ""
        out += [f"{st.spindle}{s}", f"G4P{_fmt(spinup_s)}"]
    if st.coolant in ("M7", "M8"):
        out.append(st.coolant)
    if x is not None and y is not None:
        out.append(f"G0X{_fmt(x)}Y{_fmt(y)}")
    feed = st.feed
    if z is not None and z < safe:
        if plunge_mm_min is None and feed is None:
            raise StiacciatoError("cannot resume: no feed rate set before this line",
                                  file=program.path, line=after_line)
        # without a profile the file's last feed may be a fast cutting one: no faster than
        # SLOW_PLUNGE into the cut
        plunge = (plunge_mm_min if plunge_mm_min is not None else min(
            feed * unit, SLOW_PLUNGE_MM_MIN)) / unit
        out.append(f"G1Z{_fmt(z)}F{_fmt(plunge)}")
    if feed is not None:
        out.append(f"F{_fmt(feed)}")
    if st.motion != "G1":
        out.append(st.motion)
    if st.distance == "G91":
        out.append("G91")
    return [Line(0, t) for t in out]


def printer_preamble(program: GcodeFile, after_line: int, lift_mm: float = 2.0) -> list[Line]:
    """Marlin restart moves: heat, restore E and modes, lift, travel, lower. No homing (it would
    crash the nozzle into the print), so it assumes the printer kept its position."""
    st: ModalState = modal_state_at(program, after_line)
    x, y, z = st.file_pos()
    if x is None or y is None or z is None:
        raise StiacciatoError("cannot resume the print: the nozzle position at this line is not "
                              "known from the file", file=program.path, line=after_line)
    # heaters on; the nozzle only warm enough to let go of the plastic it sits in (as Marlin's
    # power-loss recovery does: a cold one fused to the top layer would tear it), then off the
    # part, not minutes of full heating with the nozzle in it; then the waits, modes and fan,
    # back and down
    out = []
    if st.bed:
        out.append(f"M140 S{_fmt(st.bed)}")
    if st.hotend:
        out.append(f"M109 S{_fmt(min(st.hotend, SOFTEN_C))}")
    out += ["G91", f"G1 Z{_fmt(lift_mm)} F600", "G90"]
    if st.hotend and st.hotend > SOFTEN_C:
        out.append(f"M104 S{_fmt(st.hotend)}")     # on to full heat while the bed waits
    if st.bed:
        out.append(f"M190 S{_fmt(st.bed)}")
    if st.hotend:
        out.append(f"M109 S{_fmt(st.hotend)}")
    out += ["G90", st.extruder_mode]
    if st.extruder_mode == "M82":
        out.append(f"G92 E{_fmt(st.e or 0.0)}")
    if st.fan is not None:
        out.append(f"M106 S{_fmt(st.fan)}" if st.fan > 0 else "M107")
    out += [f"G1 X{_fmt(x)} Y{_fmt(y)} F3000", f"G1 Z{_fmt(z)} F600"]
    if st.feed is not None:
        out.append(f"G1 F{_fmt(st.feed)}")
    if st.distance == "G91":
        out.append("G91")
    return [Line(0, t) for t in out]


def printer_restarted(now: tuple[float, float, float] | None, program: GcodeFile,
                      after_line: int) -> str | None:
    """Why a printer met again for a resume has lost the position of the stop, or None.

    A restart as the port opens shows as its `start`; one while nobody listened (reset or
    power-cycled after the port vanished, then opened without a reset) says nothing, but
    Marlin wakes with its position at 0,0,0, unhomed. The file says where the nozzle stood at
    the stop: above RESTART_FAR_MM it cannot be at Z 0, so a printer reporting 0,0,0 there
    restarted (a resume, which never homes, would print from a position it no longer has)."""
    if now is None or any(abs(v) > POWER_ON_MM for v in now):
        return None
    st = modal_state_at(program, after_line)
    x, y, z = st.file_pos()
    if z is None or z * st.mm_per_unit <= RESTART_FAR_MM:
        return None
    at = " ".join(f"{a}{_fmt(v)}" for a, v in zip("XYZ", (x, y, z)) if v is not None)
    return (f"the printer reports X0 Y0 Z0 where the file had the nozzle at {at} when the "
            "print stopped: the printer restarted since the stop (reset or power-cycled while "
            "nobody listened, its 'start' unseen), so its position is lost; this print cannot "
            "be resumed")


PRINTER_RESUME_WARNING = (
    "resuming a print assumes the printer kept power and position (no reset, no homing); a "
    "nozzle that cooled on the part leaves a blob and a weak layer — watch the first minutes")
