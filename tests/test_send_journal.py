"""The journal (durable, torn-line tolerant) and the restart preamble, without a device."""

from __future__ import annotations

import json

import pytest

from stiacciato.errors import StiacciatoError
from stiacciato.send import gcode, journal as jr, resume

from test_send_support import write


def test_journal_records_acks_and_survives_a_torn_last_line(tmp_path):
    j = jr.Journal(tmp_path / "a.journal", flush_s=0.0)
    j.start(file="a.nc", sha256="x", protocol="grbl", lines=10, resume_from=None)
    for n in range(1, 8):
        j.ack(n, complete=max(0, n - 3))
    j.event("lost", reason="cable", line=7)
    j.close()
    with open(tmp_path / "a.journal", "a") as fh:
        fh.write('{"kind":"ack","comp')                 # killed mid-write
    st = jr.read(tmp_path / "a.journal")
    assert (st.acked, st.complete, st.finished, st.stop_reason) == (7, 4, False, "cable")
    recs = [json.loads(x) for x in (tmp_path / "a.journal").read_text().splitlines()[:-1]]
    acks = [r for r in recs if r["kind"] == "ack"]
    assert acks[0]["first"] == 1 and acks[-1]["last"] == 7   # every acknowledgement covered


def test_journal_resume_run_and_revision(tmp_path):
    j = jr.Journal(tmp_path / "b.journal", flush_s=0.0)
    j.start(protocol="grbl", resume_from=None)
    j.ack(50, complete=30)
    j.event("lost")
    j.start(protocol="grbl", resume_from=30)
    j.ack(60, complete=45)
    j.revise_complete(31)                              # a desync: later acks not trusted
    j.event("stop", reason="desync", line=61)
    j.close()
    st = jr.read(tmp_path / "b.journal")
    assert st.runs == 2 and st.complete == 31 and st.stop_line == 61


def test_missing_journal_is_a_refusal(tmp_path):
    with pytest.raises(StiacciatoError, match="no journal"):
        jr.read(tmp_path / "none.journal")


def test_cnc_preamble_restores_modes_then_retracts_travels_plunges(tmp_path):
    path = write(tmp_path, ["G20", "G55", "G17", "M4 S9000", "M8", "G0 Z0.2", "G0 X1 Y1",
                            "G1 Z-0.05 F20", "G1 X2 Y1.5 F40", "G91", "G1 X0.5", "G1 Y0.25"])
    prog = gcode.load(path, "grbl")
    pre = [ln.text for ln in resume.cnc_preamble(prog, 12, safe_z_mm=5.08)]
    assert pre == ["G20G90G55G17G94", "G0Z0.2", "M4S9000", "G4P3", "M8", "G0X2.5Y1.75",
                   "G1Z-0.05F3.937", "F40", "G91"]        # no profile: plunge at 100 mm/min
    assert all(ln.number == 0 for ln in resume.cnc_preamble(prog, 12, 5.08))


def test_cnc_resume_refuses_what_it_cannot_recompute(tmp_path):
    prog = gcode.load(write(tmp_path, ["G21", "G0 X1 Y1", "G92 X0 Y0", "G1 X5 F100"]), "grbl")
    with pytest.raises(StiacciatoError, match="cannot resume safely"):
        resume.cnc_preamble(prog, 4, 5.0)


def test_loading_refuses_bad_files(tmp_path):
    p = tmp_path / "bin.nc"
    p.write_bytes(b"G1 X1\nG1 X\xe92\n")
    with pytest.raises(StiacciatoError, match="ASCII") as err:
        gcode.load(p, "grbl")
    assert err.value.line == 2
    p.write_text("(only a comment)\n;\n%\n")
    with pytest.raises(StiacciatoError, match="no commands"):
        gcode.load(p, "grbl")
    p.write_text("G1 X1*5\n")
    with pytest.raises(StiacciatoError, match="checksum marker"):
        gcode.load(p, "marlin")


@pytest.mark.parametrize("between", [
    ["G55"],                      # a new work frame: X5 Y5 in G55 is another place
    ["G38.2 Z-10 F50"],           # a probe stops wherever it touches
    ["G53 G0 X0 Y0"],             # machine coordinates are not the work frame's numbers
    ["G28"],                      # homed
    ["G10 L2 P1 X3"],             # the offset of the frame in use changed
])
def test_cnc_resume_refuses_where_the_tool_is_not_known(tmp_path, between):
    """With no move since, travelling to the old numbers would plunge in the wrong place."""
    lines = ["G21", "G54", "G0 Z5", "G0 X5 Y5", *between, "G1 Z-1 F100", "G1 X9"]
    prog = gcode.load(write(tmp_path, lines), "grbl")
    with pytest.raises(StiacciatoError, match="X/Y at this line is not known"):
        resume.cnc_preamble(prog, 5 + len(between), 5.0)


def test_cnc_resume_after_a_machine_frame_retract_and_a_new_frame_once_a_move_sets_x_y(tmp_path):
    """G53 and G28 with axes only make those axes unknown, and an absolute move mends them;
    neither is a reason to refuse a restart outright, as an offset change (G92) is."""
    lines = ["G21", "G0 X1 Y1", "G53 G0 Z-2", "G28 Z0", "G55", "G0 X7 Y8", "G0 Z1",
             "G1 Z-0.5 F90", "G1 X8"]
    prog = gcode.load(write(tmp_path, lines), "grbl")
    pre = [ln.text for ln in resume.cnc_preamble(prog, 8, safe_z_mm=5.0)]
    assert pre == ["G21G90G55G17G94", "G0Z5", "G0X7Y8", "G1Z-0.5F90", "F90"]


def test_modal_state_tracks_mm_through_unit_switches_and_ignores_settings_words(tmp_path):
    """Position in mm whatever the units were when it was set; `M201 X4000` (a printer's
    acceleration) and moves after G80 are not moves of the program; `X1 M8` is."""
    lines = ["G20", "G0 X1 Y2 Z0.5", "G21", "M201 X4000 Y4000", "G91 X5", "X1 M8", "G80",
             "X100", "G90"]
    st = gcode.modal_state_at(gcode.load(write(tmp_path, lines), "grbl"), len(lines))
    assert st.pos == [pytest.approx(31.4), pytest.approx(50.8), pytest.approx(12.7)]
    assert (st.units, st.distance, st.motion, st.coolant) == ("G21", "G90", "G80", "M8")


@pytest.mark.parametrize("after, unknown", [
    (["$J=G91X10F100"], [0]),               # a jog moves the tool
    (["$H"], [0, 1, 2]),                     # homing
    (["G43.1 Z-0.2"], [2]),                  # a tool-length offset, not a move to Z-0.2
    (["G29 P1 X5 Y5"], [0, 1, 2]),           # Marlin probing: not a move to X5 Y5, Z moves too
    (["G38.2 Z-10 F50", "Z-12"], [0, 1, 2]),  # the probe mode stays: Z-12 probes again
])
def test_modal_state_forgets_what_the_lines_do_not_tell(tmp_path, after, unknown):
    lines = ["G21", "G0 X1 Y2 Z3", *after]
    st = gcode.modal_state_at(gcode.load(write(tmp_path, lines), "grbl" if "G29" not in after[0]
                                         else "marlin"), len(lines))
    assert [i for i, v in enumerate(st.pos) if v is None] == unknown
    assert [v for i, v in enumerate(st.pos) if i not in unknown] == [[1.0, 2.0, 3.0][i]
                                                                      for i in range(3)
                                                                      if i not in unknown]


def test_modal_state_g92_declares_position_but_makes_restart_unsafe(tmp_path):
    st = gcode.modal_state_at(gcode.load(write(tmp_path, ["G0 X5 Y5", "G92 X0 Y0"]), "grbl"), 2)
    assert st.pos[:2] == [0.0, 0.0] and "G92X0Y0 changes coordinates" in st.unsafe
    st = gcode.modal_state_at(gcode.load(write(tmp_path, ["G1 X5 E3", "G92 E0", "G10"]),
                                         "marlin"), 3)
    assert st.pos[0] == 5.0 and st.e == 0.0 and st.unsafe is None   # Marlin's G10 retracts


def test_cnc_resume_plunges_slowly_not_at_the_last_cutting_feed(tmp_path):
    """The last feed is a fast cutting one; the plunge back into the cut takes the profile's
    plunge feed when there is one, else no more than 100 mm/min."""
    prog = gcode.load(write(tmp_path, ["G21", "G0 Z1", "G0 X1 Y1", "G1 Z-2 F300",
                                       "G1 X9 Z-3 F1500", "G1 X12"]), "grbl")
    assert "G1Z-3F100" in [ln.text for ln in resume.cnc_preamble(prog, 5, 5.0)]
    assert "G1Z-3F250" in [ln.text for ln in resume.cnc_preamble(prog, 5, 5.0, 250.0)]


def test_cnc_resume_waits_the_profile_s_spin_up(tmp_path):
    prog = gcode.load(write(tmp_path, ["G21", "M3 S12000", "G0 Z1", "G0 X1 Y1", "G1 Z-1 F100",
                                       "G1 X5"]), "grbl")
    assert "G4P8" in [ln.text for ln in resume.cnc_preamble(prog, 5, 5.0, spinup_s=8.0)]


def test_cnc_resume_restores_grbl_s_tool_length_offset(tmp_path):
    """GRBL's soft reset on the stop clears G43.1: without it again the cut is 0.2 mm off."""
    lines = ["G21", "G0 X1 Y2 Z3", "G43.1 Z-0.2", "G1 Z-1 F100", "X5"]
    pre = [ln.text for ln in resume.cnc_preamble(gcode.load(write(tmp_path, lines), "grbl"),
                                                   5, 5.0)]
    assert pre[:3] == ["G21G90G54G17G94", "G43.1Z-0.2", "G0Z5"]
    cancelled = lines + ["G49", "G0 Z3", "G1 X6"]
    pre = [ln.text for ln in resume.cnc_preamble(gcode.load(write(tmp_path, cancelled), "grbl"),
                                                   8, 5.0)]
    assert not any(t.startswith("G43.1") for t in pre)
    after_g80 = ["G21", "G0 X1 Y2 Z3", "G80", "G43.1 Z-0.5", "G0 Z3", "G1 Z-1 F100", "X5"]
    pre = [ln.text for ln in resume.cnc_preamble(gcode.load(write(tmp_path, after_g80), "grbl"),
                                                   7, 5.0)]
    assert "G43.1Z-0.5" in pre


def test_marlin_s_own_moves_leave_the_position_unknown(tmp_path):
    """Marlin's G61 restores a saved position (GRBL's G61 is a path mode); bare G29, G12, G27
    move the nozzle wherever they need."""
    for move in ("G61 X0 Y0 Z0 S0", "G29", "G12", "G27", "G29 P9 X10 Y-4 W32 H4", "G12 X"):
        st = gcode.modal_state_at(gcode.load(write(tmp_path, ["G0 X1 Y2 Z3", move], "p.gcode"),
                                             "marlin"), 2)
        assert st.pos == [None, None, None], move
    for still in ("G10", "G11", "G60"):             # firmware retraction, saving a position
        st = gcode.modal_state_at(gcode.load(write(tmp_path, ["G0 X1 Y2 Z3", still], "p.gcode"),
                                             "marlin"), 2)
        assert st.pos == [1.0, 2.0, 3.0], still
    st = gcode.modal_state_at(gcode.load(write(tmp_path, ["G0 X1 Y2 Z3", "G61 X4"]), "grbl"), 2)
    assert st.pos == [4.0, 2.0, 3.0]                 # GRBL: exact path mode, then a move


def test_a_job_stopped_before_its_first_cut_is_sent_again_from_the_start(tmp_path):
    lines = ["G21 G90", "M5", "G0 Z5", "M3 S12000", "G4 P1", "G0 X1 Y1", "G1 Z-1 F100", "X5"]
    prog = gcode.load(write(tmp_path, lines), "grbl")
    assert resume.nothing_cut(prog, 6) and not resume.nothing_cut(prog, 7)


def test_printer_preamble_heats_lifts_travels_then_lowers_exactly(tmp_path):
    """Warm enough to let go of the part, lifted relative (2 mm up from wherever the nozzle
    sits, not to Z2), full heat, E and fan restored; then over the resume point and only then
    down onto the print (lowering first would drag the nozzle across it)."""
    path = write(tmp_path, ["M140 S60", "M104 S215", "G90", "M82", "G28", "M106 S128",
                            "G1 Z0.4 F600", "G1 X10 Y20 E1.5 F1800", "G1 X12 Y20 E2.25"],
                 "p.gcode")
    pre = [ln.text for ln in resume.printer_preamble(gcode.load(path, "marlin"), 9)]
    assert pre == ["M140 S60", "M109 S180", "G91", "G1 Z2 F600", "G90", "M104 S215",
                   "M190 S60", "M109 S215", "G90", "M82", "G92 E2.25", "M106 S128",
                   "G1 X12 Y20 F3000", "G1 Z0.4 F600", "G1 F1800"]


def test_a_resumed_run_killed_before_any_progress_still_resumes_after_the_same_line(tmp_path):
    # A resume from line 10 killed (power cut, SIGKILL) before anything past it ran, with no
    # stop record: the next resume must again go on after line 10, not skip line 11.
    j = jr.Journal(tmp_path / "a.journal", flush_s=0.0)
    j.start(file="a.nc", sha256="x", protocol="grbl", lines=30, resume_from=10)
    j.ack(11, complete=10)
    j.close()
    st = jr.read(tmp_path / "a.journal")
    assert (st.acked, st.complete, st.finished) == (11, 10, False)
    j = jr.Journal(tmp_path / "b.journal", flush_s=0.0)
    j.start(file="a.nc", sha256="x", protocol="grbl", lines=30, resume_from=10)
    j.close()
    assert jr.read(tmp_path / "b.journal").complete == 10


def test_every_record_carries_the_machine_position_so_a_killed_sender_s_journal_has_it(tmp_path):
    """GRBL's `mpos` goes in the ack records too, not only the final stop: a sender killed
    mid-job (SIGKILL, the PC losing power) writes no stop, and its journal must still have
    where the tool was for the restart-since-stop check."""
    j = jr.Journal(tmp_path / "a.journal", flush_s=0.0)
    j.start(protocol="grbl", resume_from=None)
    j.mpos = (12.5, 3.0, -0.5)
    j.ack(5, complete=2)
    j._fh.close()                                      # killed: no stop record
    recs = [json.loads(x) for x in (tmp_path / "a.journal").read_text().splitlines()]
    assert [r["kind"] for r in recs] == ["start", "ack"] and recs[1]["mpos"] == [12.5, 3.0, -0.5]
    assert jr.read(tmp_path / "a.journal").mpos == (12.5, 3.0, -0.5)


def test_a_position_doubt_lasts_until_the_next_run_starts_and_a_bad_mpos_is_ignored(tmp_path):
    """A refused resume's `position_doubt` holds for every later try, until a run starts (the
    operator re-homed and resumed with --rehomed): that run's stop is judged on its own. An
    mpos that is not numbers (a hand-edited journal) leaves the last good one."""
    p = tmp_path / "d.journal"
    j = jr.Journal(p, flush_s=0.0)
    j.start(protocol="grbl", resume_from=None)
    j.mpos = (10.0, 0.0, -1.0)
    j.ack(40, complete=30)
    j.event("lost", reason="cable")
    j.event("position_doubt", reason="restarted")
    j.close()
    assert jr.read(p).doubt == "restarted"
    with open(p, "a") as fh:
        fh.write(json.dumps({"kind": "ack", "complete": 30, "mpos": [1, "x", 2]}) + "\n")
    assert jr.read(p).mpos == (10.0, 0.0, -1.0)
    j = jr.Journal(p, flush_s=0.0)
    j.start(protocol="grbl", resume_from=30)
    j.ack(45, complete=35)
    j.event("stop", reason="error:20")
    j.close()
    st = jr.read(p)
    assert st.doubt is None and st.complete == 35 and st.stop_reason == "error:20"
