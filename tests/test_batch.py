"""Batch runs: failures isolated, up-to-date jobs skipped, kills leave nothing half-written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from stiacciato import batch, pipeline
from stiacciato.cli import main
from stiacciato.errors import StiacciatoError
from conftest import REPO, poly, write_job
from test_heightmap import SHAPES, TOML


@pytest.fixture
def three(tmp_path):
    root = tmp_path / "jobs"
    for name in ("a", "b", "c"):
        write_job(root / name, TOML, SHAPES)
    # c is broken: its figure stands on a master that does not exist
    (root / "c" / "job.toml").write_text(TOML.replace('[regions.figure]\ntype = "frontal"\non = "floor"',
                                                      '[regions.figure]\ntype = "frontal"\non = "ghost"'))
    return root


def run_cli(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args)])


def test_broken_job_does_not_stop_the_others(three, tmp_path):
    record = tmp_path / "batch.json"
    r = run_cli(three, "-j", "2", "--until", "heightmap", "--keep-going", "--json", record, "--quiet")
    assert r.exit_code == 1, r.output
    assert "2 built" in r.output and "1 failed" in r.output
    assert "jobs/c" in r.output and "ghost" in r.output
    data = json.loads(record.read_text())
    status = {os.path.basename(j["job"]): j["status"] for j in data["jobs"]}
    assert status == {"a": "built", "b": "built", "c": "failed"}
    assert (three / "a" / "out" / "heightmap.npy").is_file()
    assert not (three / "c" / "out" / "report.json").exists()


def test_second_run_skips_everything_and_an_edit_rebuilds_one_job(tmp_path):
    root = tmp_path / "jobs"
    for name in ("a", "b"):
        write_job(root / name, TOML, SHAPES)
    first = batch.run([root], workers=2, until="heightmap")
    assert [o.status for o in first.outcomes] == ["built", "built"]
    second = batch.run([root], workers=2, until="heightmap")
    assert [o.status for o in second.outcomes] == ["up to date", "up to date"]
    # touch b's annotations: b alone rebuilds, from the heightmap
    doc = json.loads((root / "b" / "regions.json").read_text())
    doc["shapes"][5]["points"][1][1] = 310.0      # the figure's foot moves down
    (root / "b" / "regions.json").write_text(json.dumps(doc))
    third = batch.run([root], workers=2, until="heightmap")
    by = {os.path.basename(o.job): o for o in third.outcomes}
    assert by["a"].status == "up to date" and by["b"].status == "built"
    assert by["b"].ran == ("heightmap",)
    forced = batch.run([root / "a"], until="heightmap", force=True)
    assert forced.outcomes[0].status == "built"


def test_the_summary_and_the_record_name_each_jobs_warnings(tmp_path):
    """`build` prints a job's warnings (a slot down to the base, a region flattened to the
    background); a batch printed none and batch.json kept none, so twenty jobs built
    overnight hid them all until each report.json was opened."""
    root = tmp_path / "jobs"
    write_job(root / "a", TOML, SHAPES)
    write_job(root / "b", TOML.replace("height_at = [300, 250]", "height_at = [5, 2]"), SHAPES)
    warning = ("region 'bird' has reference grey 0 at (115.0, 320.0): all its 651 pixels lie "
               "at the background's level, so it has no relief: its height_at [5, 2] reads "
               "grey 0 there")
    for status in ("built", "up to date"):
        record = tmp_path / "batch.json"
        r = run_cli(root, "-j", "1", "--until", "heightmap", "--json", record, "--quiet")
        assert r.exit_code == 0, r.output
        lines = r.output.splitlines()
        at = next(i for i, ln in enumerate(lines) if ln.startswith(f"  {status:<11} {root / 'b'}"))
        assert lines[at + 1].strip().startswith(f"warning: {warning}")
        assert sum("warning:" in ln for ln in lines) == 1        # a's none, b's one
        jobs = {os.path.basename(j["job"]): j for j in json.loads(record.read_text())["jobs"]}
        assert jobs["a"]["warnings"] == [] and jobs["a"]["status"] == status
        assert [w[:len(warning)] for w in jobs["b"]["warnings"]] == [warning]


def test_without_keep_going_no_new_job_starts_after_a_failure(three):
    jobs = batch.find_jobs([three])
    result = batch.run([jobs[2], jobs[0], jobs[1]], workers=1, until="heightmap")
    assert [o.status for o in result.outcomes] == ["failed", "not run", "not run"]


def test_summary_counts_failed_and_not_run_apart(three, tmp_path):
    r = run_cli(three / "c", three / "a", three / "b", "-j", "1", "--until", "heightmap",
                "--json", tmp_path / "batch.json", "--quiet")
    assert r.exit_code == 1, r.output
    assert "0 built, 0 up to date, 1 failed, 2 not run" in r.output


def test_missing_path_is_refused(tmp_path):
    r = run_cli(tmp_path / "nowhere")
    assert r.exit_code == 2 and "no such job" in r.stderr


def test_options_every_job_would_refuse_are_refused_once(three):
    """Not 'failed' against each job (and 'not run' against the rest): one line, exit 2."""
    for args, needle in ((("--until", "mesh"), "unknown stage 'mesh' (stages: heightmap"),
                         (("--profile", "nope"), "nope")):
        r = run_cli(three, *args, "--quiet")
        assert r.exit_code == 2, r.output
        assert needle in r.stderr and "failed" not in r.output


def _wait_for_group_to_die(pgid: int, timeout: float = 20.0) -> bool:
    """SIGKILL is asynchronous: wait until no process of the group has a live thread left.

    A process's leader thread turns zombie while its other threads (OpenCV's, the watcher's)
    may still be exiting, and its files, hence its build lock, go only with the last of them;
    so every thread counts, not the process's own state (which read Z too early, and the
    rebuild below then found a lock still held, under load)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        alive = False
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
                if int(fields[2]) != pgid:
                    continue
                states = [t.read_text().rsplit(")", 1)[1].split()[0]
                          for t in stat.parent.glob("task/*/stat")]
            except (OSError, IndexError):
                continue
            if any(st not in ("Z", "X") for st in states):
                alive = True
                break
        if not alive:
            return True
        time.sleep(0.05)
    return False


def _holders(root: Path) -> list[str]:
    """Processes with a file open below root, and their state and group (for a failure)."""
    out = []
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            links = [os.readlink(f) for f in fd_dir.iterdir()]
            stat = (fd_dir.parent / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if any(str(root) in link for link in links):
            out.append(f"pid {fd_dir.parent.name} state {stat[0]} ppid {stat[1]} pgrp {stat[2]}")
    return out


def _big_jobs(root: Path, n: int, scale: float = 1.0, extra: str = "") -> None:
    """n jobs on a 6 MP painting (times scale squared): a heightmap that takes long enough to be
    interrupted. `extra`: more of job.toml."""
    big = (round(3000 * scale), round(2000 * scale))
    x, y = (big[0] - 1) / 2999, (big[1] - 1) / 1999
    shapes = [poly("floor", [[0, 701 * y], [2999 * x, 701 * y], [2999 * x, 1999 * y],
                             [0, 1999 * y]]),
              poly("man", [[1400 * x, 1000 * y], [1600 * x, 1500 * y]], "rectangle")]
    toml = f"""image = "painting.png"
[segmentation]
labelme = "regions.json"
[perspective]
vanishing_point = [{1500 * x:g}, {700 * y:g}]
[regions.floor]
main = true
[regions.man]
type = "frontal"
on = "floor"
""" + extra
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (big[1], big[0], 3), dtype=np.uint8)
    for k in range(n):
        write_job(root / f"j{k}", toml, shapes, size=big, image=img)


def _staging_appears(outs: list[Path], proc: subprocess.Popen) -> None:
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if any(o.is_dir() and any(o.glob(".build-*")) for o in outs):
            return
        time.sleep(0.02)
    raise AssertionError("no build started")


@pytest.mark.parametrize("batch_run, whom, sig", [
    (False, "group", signal.SIGTERM), (False, "group", signal.SIGINT),
    (True, "group", signal.SIGTERM),
    (True, "pid", signal.SIGTERM), (True, "group", signal.SIGINT),
    (True, "twice", signal.SIGINT), (True, "twice", signal.SIGTERM)])
def test_sigterm_cleans_the_staging_folders_like_ctrl_c(tmp_path, batch_run, whom, sig):
    """`timeout` and systemd signal the process group, `kill PID` the batch alone, Ctrl-C on a
    terminal sends SIGINT to the group: each way the builds stop (not waited out), their staging
    folders go, no process is left behind, and the batch's record says it was interrupted.
    `timeout -s INT` signals the process and then its group, so the batch gets two: the second,
    like a second Ctrl-C, must not cut the stop short before the record is written."""
    root = tmp_path / "jobs"
    _big_jobs(root, 2)
    cmd = ["batch", str(root), "-j", "2", "--json", str(tmp_path / "b.json"), "--quiet"] \
        if batch_run else ["build", str(root / "j0")]
    proc = subprocess.Popen([sys.executable, "-m", "stiacciato.cli", *cmd, "--until", "heightmap"],
                            cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    outs = [root / f"j{k}" / "out" for k in range(2)]
    _staging_appears(outs, proc)
    if whom == "group":
        os.killpg(proc.pid, sig)
    elif whom == "twice":
        os.kill(proc.pid, sig)
        time.sleep(0.05)          # within the stop (signals at one instant merge into one)
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    rc = proc.wait(timeout=120)
    # workers, fork server and resource tracker leave too, none waits for work from a dead batch
    assert _wait_for_group_to_die(proc.pid, timeout=10.0)
    # (the second may land as the interpreter exits, its handlers gone: killed by the same
    # signal, which a shell reports as the same 128 + N)
    assert rc == 128 + sig or (whom == "twice" and rc == -sig)
    assert not [p for o in outs if o.is_dir() for p in o.glob(".build-*")]
    if batch_run:      # stopped, not waited out: the two 6 MP builds had only just begun
        assert not all((o / "report.json").exists() for o in outs)
        record = json.loads((tmp_path / "b.json").read_text())   # not a previous run's record
        assert record["counts"].get("interrupted", 0) >= 1


STOPPED_WITHIN_S = 5.0


@pytest.fixture(scope="module")
def slow_solid(tmp_path_factory):
    """A 12 MP job built to its relief, its solid asked for within 1e-7 mm: pydelatin refines
    to nearly every sample, about 14 s in one C call on a 2-core machine (6.2 M triangles), the
    GIL held throughout, where a build that stops takes a fraction of a second."""
    root = tmp_path_factory.mktemp("slow") / "jobs"
    _big_jobs(root, 1, scale=1.4, extra="[solid]\nmax_error_mm = 1e-7\n")
    pipeline.build(root / "j0", until="relief")
    return root


@pytest.mark.parametrize("batch_run", [False, True])
def test_ctrl_c_in_the_solid_stage_stops_the_build_at_once(slow_solid, tmp_path, batch_run):
    """Ctrl-C (the group's SIGINT; a batch passes it on to its worker as SIGTERM) while pydelatin
    refines the top surface stops the build then, not when the C call returns: exit 130, the
    staging folder gone, out/ as the relief left it, no process left computing."""
    out = slow_solid / "j0" / "out"

    def published() -> dict[str, tuple[int, int]]:
        return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in out.iterdir()
                if not p.name.startswith(".")}

    before = published()
    report = (out / "report.json").read_bytes()
    cmd = ["batch", str(slow_solid), "-j", "1", "--json", str(tmp_path / "b.json")] \
        if batch_run else ["build", str(slow_solid / "j0")]
    proc = subprocess.Popen([sys.executable, "-m", "stiacciato.cli", *cmd], cwd=REPO,
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        _staging_appears([out], proc)
        # the heightmap and relief are up to date: the solid stage starts at once, and two seconds
        # later pydelatin is deep in its refinement (the relief's load and hand-over before it
        # take a fraction of that; a progress line is no sign: before the fix, with the GIL
        # held, a build's could not be printed until pydelatin returned)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=STOPPED_WITHIN_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert _wait_for_group_to_die(proc.pid, timeout=5.0)    # pydelatin's child too
    assert published() == before and not list(out.glob(".build-*"))
    assert (out / "report.json").read_bytes() == report


HEIGHTMAP_OUTPUTS = {"heightmap.png", "heightmap.npy", "labels.png", "overview.png", "vp.png",
                     "regions.snapped.json"}


def test_killing_a_batch_leaves_no_half_written_outputs(tmp_path):
    root = tmp_path / "jobs"
    _big_jobs(root, 6)
    proc = subprocess.Popen([sys.executable, "-m", "stiacciato.cli", "batch", str(root), "-j", "2",
                             "--until", "heightmap", "--quiet", "--json", str(tmp_path / "b.json")],
                            cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # wait until some job has published and others are mid-build, then kill everything
    deadline = time.time() + 120
    while time.time() < deadline and not any((root / f"j{k}" / "out" / "report.json").exists()
                                             for k in range(6)):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _wait_for_group_to_die(proc.pid, timeout=60.0), _holders(root)
    published = 0
    for k in range(6):
        out = root / f"j{k}" / "out"
        visible = {p.name for p in out.iterdir() if not p.name.startswith(".")} if out.exists() else set()
        if "report.json" in visible:
            published += 1
            rep = json.loads((out / "report.json").read_text())
            listed = {f for fs in rep["outputs"].values() for f in fs} | {"report.json"}
            assert visible == listed
            g = np.load(out / "heightmap.npy")
            assert g.shape == (2000, 3000)
        else:
            # nothing half-written: a job killed while building shows nothing; one killed
            # between two renames of its publishing (milliseconds, but two equal jobs finish
            # together) shows whole files and no report, which the next build redoes
            assert visible <= HEIGHTMAP_OUTPUTS, visible
            if "heightmap.npy" in visible:
                assert np.load(out / "heightmap.npy").shape == (2000, 3000)
    assert published >= 1
    # the next build cleans what the killed workers left in their hidden staging folders
    for k in range(6):
        try:
            pipeline.build(root / f"j{k}", until="heightmap")
        except StiacciatoError as err:
            raise AssertionError(f"{err}; open by: {_holders(root)}") from None
        assert not list((root / f"j{k}" / "out").glob(".build-*"))


def test_each_edit_rebuilds_from_the_right_stage(tmp_path):
    """A region's table -> from the heightmap; [relief] -> from the relief; the profile's
    G-code settings -> the G-code alone."""
    from stiacciato.profiles import PROFILES_DIR

    root = write_job(tmp_path / "job", TOML + '\n[relief]\nwidth_mm = 60\n', SHAPES)
    profile = tmp_path / "router.toml"
    profile.write_text((PROFILES_DIR / "grbl-router.toml").read_text())

    def build():
        return pipeline.build(root, until="gcode", profile=str(profile))

    assert build().ran == ("heightmap", "relief", "solid", "gcode")
    assert build().ran == ()
    text = profile.read_text()
    assert "feed_mm_min" in text
    import re
    profile.write_text(re.sub(r"feed_mm_min = ([0-9.]+)",
                              lambda m: f"feed_mm_min = {float(m.group(1)) + 1}", text, count=1))
    assert build().ran == ("gcode",)
    cfg = root / "job.toml"
    cfg.write_text(cfg.read_text().replace("width_mm = 60", "width_mm = 62"))
    assert build().ran == ("relief", "solid", "gcode")
    cfg.write_text(cfg.read_text().replace("[regions.angel]\ntype = \"frontal\"\nheight = 0.35",
                                           "[regions.angel]\ntype = \"frontal\"\nheight = 0.36"))
    r = build()
    assert r.ran == ("heightmap", "relief", "solid", "gcode")
    assert r.report["regions"]["angel"]["g_ref"] == 0.36


def test_other_code_rebuilds_everything_though_the_version_is_the_same(tmp_path, monkeypatch):
    """A `git pull` or a local fix keeps version 0.1.0: a build must not take the outputs that
    the old code made as up to date (a reviewer's livewire fix needed --force to show)."""
    from stiacciato import fingerprint

    root = write_job(tmp_path / "job", TOML, SHAPES)
    assert pipeline.build(root, until="relief").ran == ("heightmap", "relief")
    assert pipeline.build(root, until="relief").ran == ()
    monkeypatch.setattr(pipeline, "code_digest", lambda: "other code")
    assert pipeline.build(root, until="relief").ran == ("heightmap", "relief")
    monkeypatch.undo()
    # the digest is of the package's source files: one byte more in one of them changes it
    pkg = tmp_path / "pkg"
    (pkg / "scene").mkdir(parents=True)
    (pkg / "scene" / "planes.py").write_text("x = 1\n")
    (pkg / "notes.txt").write_text("not code\n")
    before = fingerprint.code_digest(pkg)
    fingerprint.code_digest.cache_clear()
    (pkg / "notes.txt").write_text("still not code\n")
    assert fingerprint.code_digest(pkg) == before
    fingerprint.code_digest.cache_clear()
    # nor a shipped profile: its values are in the stages' own fingerprints (a slicer setting
    # edited in profiles.d rebuilds the G-code alone, not the heightmap on)
    (pkg / "profiles.d").mkdir()
    (pkg / "profiles.d" / "mk4.ini").write_text("fill_density = 16%\n")
    (pkg / "profiles.d" / "mk4.toml").write_text("name = 'mk4'\n")
    assert fingerprint.code_digest(pkg) == before
    fingerprint.code_digest.cache_clear()
    (pkg / "scene" / "planes.py").write_text("x = 2\n")
    assert fingerprint.code_digest(pkg) != before
    fingerprint.code_digest.cache_clear()


def test_a_second_ctrl_c_while_the_batch_stops_still_gives_its_record(three, monkeypatch):
    """The second Ctrl-C lands while the workers are being stopped (deterministically here):
    it must not replace the batch's Interrupted, whose record the CLI writes, by a bare
    KeyboardInterrupt that leaves the previous run's batch.json in place."""
    real = batch._stop_workers

    def stopping_with_a_second_ctrl_c(pool):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)                    # Python runs the handler here, unless it is ignored
        real(pool)

    def first_ctrl_c(job, stage, message):
        if stage == "queued":
            raise KeyboardInterrupt

    monkeypatch.setattr(batch, "_stop_workers", stopping_with_a_second_ctrl_c)
    with pytest.raises((batch.Interrupted, KeyboardInterrupt)) as info:
        batch.run([three], workers=2, until="heightmap", on_event=first_ctrl_c)
    assert isinstance(info.value, batch.Interrupted)
    assert info.value.code == 130
    assert {o.status for o in info.value.result.outcomes} == {"interrupted"}
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # given back


def test_a_misspelt_stage_gets_the_closest_name():
    from stiacciato.errors import StiacciatoError
    with pytest.raises(StiacciatoError, match=r"unknown stage 'gcod'; did you mean 'gcode'\?"):
        pipeline.last_stage("gcod")
