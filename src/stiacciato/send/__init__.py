"""Sending G-code to machines: GRBL character counting, Marlin line numbers, a durable journal.

Independent of the relief stages: any G-code file goes. `send_file` streams a file (the `send`
command, `build --send`); `jog.Jogger` jogs and zeroes a GRBL mill between two tool files (`jog`).
"""

from __future__ import annotations

from .common import Cancel, Controls, Pause, PauseFn, Progress, SendResult, SendStopped
from .session import send_file

__all__ = ["Cancel", "Controls", "Pause", "PauseFn", "Progress", "SendResult", "SendStopped",
           "send_file"]
