"""The wire: pyserial's `serial_for_url` for real ports, and `sim://grbl|marlin` for emulators.

A reader thread turns bytes into lines so the streamers never block on a read while they should
be writing (character counting needs to answer an `ok` at once) and so that a vanished port is
noticed even while the streamer is waiting.
"""

from __future__ import annotations

import queue
import threading
import time
import urllib.parse
from dataclasses import dataclass
from typing import Any, Callable

import serial

from ..errors import StiacciatoError


class LinkLost(StiacciatoError):
    """The port went away mid-job (cable pulled, board reset into a new device, pty closed)."""


_CLOSED = object()


@dataclass
class TraceEntry:
    t: float
    direction: str  # "tx" | "rx"
    data: bytes


class Link:
    """A line-oriented, thread-safe view of a serial port.

    `write` sends raw bytes; `get` returns the next received line (without its line ending) or
    None on timeout, and raises LinkLost once the port is gone.
    """

    def __init__(self, port: Any, name: str, device: Any = None, trace: bool = False) -> None:
        self._port = port
        self.name = name
        self.device = device  # the emulator behind a sim:// port, if any
        self._lines: queue.Queue[Any] = queue.Queue()
        self._lost: str | None = None
        self._closing = False
        self.bytes_out = 0
        self.bytes_in = 0
        self.trace: list[TraceEntry] | None = [] if trace else None
        self._reader = threading.Thread(target=self._read_loop, name=f"link-{name}", daemon=True)
        self._reader.start()

    # -- reading ---------------------------------------------------------------------------
    def _read_loop(self) -> None:
        buf = bytearray()
        while not self._closing:
            try:
                chunk = self._port.read(max(1, self._port.in_waiting))
            except Exception as err:  # pyserial raises SerialException, OSError, TypeError
                if not self._closing:
                    self._lost = str(err) or type(err).__name__
                self._lines.put(_CLOSED)
                return
            if not chunk:
                continue
            self.bytes_in += len(chunk)
            if self.trace is not None:
                self.trace.append(TraceEntry(time.monotonic(), "rx", bytes(chunk)))
            buf.extend(chunk)
            while True:
                cut = _line_end(buf)
                if cut < 0:
                    break
                # NUL bytes are line noise (a Pi's GPIO UART, some USB adapters: OctoPrint
                # strips them too); one before an `ok` hid it, and GRBL's count went one behind
                raw = bytes(buf[:cut]).replace(b"\x00", b"")
                del buf[: cut + 1]
                text = raw.decode("ascii", errors="replace").strip("\r\n")
                if text.strip():
                    self._lines.put(text.strip())

    def get(self, timeout: float) -> str | None:
        """Next line from the device, or None after `timeout` seconds."""
        try:
            item = self._lines.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None
        if item is _CLOSED:
            self._lines.put(_CLOSED)  # keep reporting it
            raise LinkLost(f"the link to {self.name} was lost ({self._lost or 'closed'})")
        return item

    def drain(self) -> list[str]:
        """Everything already received, without waiting."""
        out = []
        while True:
            try:
                item = self._lines.get_nowait()
            except queue.Empty:
                return out
            if item is _CLOSED:
                self._lines.put(_CLOSED)
                return out
            out.append(item)

    # -- writing ---------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        if self._lost is not None:
            raise LinkLost(f"the link to {self.name} was lost ({self._lost})")
        try:
            self._port.write(data)
        except Exception as err:
            self._lost = str(err) or type(err).__name__
            raise LinkLost(f"the link to {self.name} was lost ({self._lost})") from None
        self.bytes_out += len(data)
        if self.trace is not None:
            self.trace.append(TraceEntry(time.monotonic(), "tx", bytes(data)))

    @property
    def lost(self) -> bool:
        return self._lost is not None

    def close(self) -> None:
        self._closing = True
        try:
            self._port.close()
        except Exception:
            pass
        self._reader.join(timeout=1.0)
        if self.device is not None:
            self.device.stop()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _line_end(buf: bytearray) -> int:
    n = buf.find(b"\n")
    r = buf.find(b"\r")
    cands = [i for i in (n, r) if i >= 0]
    return min(cands) if cands else -1


MAX_BAUD = 10_000_000  # beyond any UART or USB adapter; pyserial overflows a C int past 2**31


def baud_rate(baud: int | None, default: int) -> int:
    """--baud checked (send and jog alike), or the profile's or 115200 when it is not given."""
    if baud is None:
        return default
    if isinstance(baud, bool) or not isinstance(baud, int) or not 0 < baud <= MAX_BAUD:
        raise StiacciatoError(f"--baud must be a positive whole number up to {MAX_BAUD:,}, "
                              f"not {baud!r}")
    return baud


def open_serial(url: str, baud: int, dtr: bool = True, read_timeout: float = 0.05) -> Any:
    """Open `url` with pyserial; `dtr=False` asks not to assert DTR (many boards reset on it)."""
    try:
        port = serial.serial_for_url(url, baudrate=baud, timeout=read_timeout,
                                     write_timeout=5.0, do_not_open=True)
        if not dtr:
            port.dtr = False
        port.open()
    except (serial.SerialException, OSError, ValueError, OverflowError) as err:
        raise StiacciatoError(f"cannot open port {url}: {_why(err)}") from None
    return port


def _why(err: BaseException) -> str:
    text = str(err)
    return text.rsplit("] ", 1)[-1] if text else type(err).__name__


SIM_KINDS = ("grbl", "marlin")


def parse_sim(url: str) -> tuple[str, dict[str, float]]:
    """`sim://grbl?speed=50` -> ("grbl", {"speed": 50.0}); every option checked here, up front."""
    parts = urllib.parse.urlsplit(url)
    kind = (parts.netloc or parts.path).strip("/").lower()
    if kind not in SIM_KINDS:
        raise StiacciatoError(f"unknown emulator '{url}' (sim://grbl or sim://marlin)")
    raw: dict[str, str] = {}
    for key, vals in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if len(vals) > 1:
            raise StiacciatoError(f"emulator option '{key}' is given {len(vals)} times in {url}")
        raw[key] = vals[0]
    from .emulate import check_options
    return kind, check_options(kind, raw)


def serial_defaults(serial: Any, baud: int | None = None, dtr: bool | None = None
                    ) -> tuple[int, bool]:
    """(baud, dtr): as given (the baud checked), else the profile's [serial] table (`serial`,
    None without one), else 115200 baud with DTR asserted."""
    baud = baud_rate(baud, serial.baud if serial is not None else 115200)
    dtr = dtr if dtr is not None else (serial.dtr if serial is not None else True)
    return baud, dtr


def open_link(port: str, baud: int, *, dtr: bool = True, trace: bool = False,
              device_factory: Callable[[str, dict[str, float]], Any] | None = None) -> Link:
    """Open PORT: a pyserial URL, or sim://grbl|marlin which starts an emulator on a pty."""
    if port.startswith("sim://"):
        kind, opts = parse_sim(port)
        if device_factory is None:
            from .emulate import make_device
            device_factory = make_device
        device = device_factory(kind, opts)
        path = device.start()
        try:
            ser = open_serial(path, baud, dtr)
        except StiacciatoError:
            device.stop()
            raise
        return Link(ser, port, device=device, trace=trace)
    return Link(open_serial(port, baud, dtr), port, trace=trace)
