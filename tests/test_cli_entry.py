"""The command line is reachable as `python -m stiacciato`, as well as by its console script."""

import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def test_python_dash_m_stiacciato_runs_the_command_line():
    # it said "No module named stiacciato.__main__; 'stiacciato' is a package and cannot be
    # directly executed" (only `python -m stiacciato.cli` worked)
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run([sys.executable, "-m", "stiacciato", "profiles", "--plain"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[1].split("\t")[0] == "ender-3"
    assert "grbl-router\tcnc" in done.stdout
