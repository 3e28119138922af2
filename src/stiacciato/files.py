"""Atomic writes: an output is either the old file or the whole new one, never half of either."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .errors import StiacciatoError


def own_descriptor(path: str | Path) -> int | None:
    """N when `path` leads to this process's descriptor N: /dev/stdout, /dev/fd/1, /proc/self/fd/1.
    With stdout sent to a file such a path is a link to that file, not a device or a pipe."""
    hop = Path(path).absolute()
    mine = Path(f"/proc/{os.getpid()}/fd")
    for _ in range(40):                          # the kernel's own limit on a chain of links
        if hop.name.isdigit() and Path(os.path.realpath(hop.parent)) == mine:
            return int(hop.name)
        if not hop.is_symlink():
            return None
        hop = hop.parent / os.readlink(hop)
    return None


def written_into(path: str | Path) -> bool:
    """Is `path` a device, a pipe or one of the process's descriptors, which a write goes into
    instead of a file renamed over it (so its folder need not take a file)?"""
    path = Path(path)
    return own_descriptor(path) is not None or _device_or_pipe(path)


def _device_or_pipe(path: Path) -> bool:
    """Something there that is no plain file (a device, a FIFO; a folder is refused apart)."""
    return path.exists() and not path.is_file()


def _through_descriptor(path: Path, fd: int) -> Iterator[Path]:
    """The caller writes a temporary file, which then goes out through descriptor `fd` itself.

    `--json /dev/stdout > record.json`: renamed over, /dev/stdout was a plain file since (as
    root; as anyone else /dev takes no temporary file: refused), and opened anew it truncates
    the shell's file, whose later lines (the summary) then overwrote the record."""
    try:
        handle, tmp = tempfile.mkstemp(prefix=".stiacciato-", suffix=".tmp" + path.suffix)
    except OSError as err:
        raise StiacciatoError(f"cannot write: {err.strerror}", file=path) from None
    os.close(handle)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        for stream in (sys.stdout, sys.stderr):   # what Python holds for fd 1 and 2 goes first
            if stream is not None:
                stream.flush()
        data = memoryview(tmp_path.read_bytes())
        while data:
            data = data[os.write(fd, data):]
    except OSError as err:
        raise StiacciatoError(f"cannot write: {err.strerror or err}", file=path) from None
    finally:
        tmp_path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it over `path` only if the block succeeds.
    What `written_into` says is a device, a pipe or our own descriptor is written into instead."""
    path = Path(path)
    if path.is_dir():
        raise StiacciatoError("is a folder: give a file name to write", file=path)
    if (fd := own_descriptor(path)) is not None:
        yield from _through_descriptor(path, fd)
        return
    if _device_or_pipe(path):
        # a device or a pipe (--json /dev/null, a FIFO): written straight into, as
        # the user asks; renamed over, /dev/null became a plain file (as root) for every program
        try:
            yield path
        except OSError as err:
            raise StiacciatoError(f"cannot write: {err.strerror or err}", file=path) from None
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix,
                                   dir=path.parent)
    except OSError as err:
        blocked = next((a for a in path.parents if a.exists() and not a.is_dir()), None)
        reason = f"{blocked} is a file, not a folder" if blocked is not None else err.strerror
        raise StiacciatoError(f"cannot write here: {reason}", file=path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        try:
            yield tmp_path                       # the caller's write: disk full, quota, I/O
            with open(tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600; outputs are plain files
            os.replace(tmp_path, path)
        except OSError as err:
            # numpy's short write ("960000 requested and 465888 written") carries no errno
            why = err.strerror or (f"the device took only part of it ({err}): is the disk full?"
                                   if err.errno is None else str(err))
            raise StiacciatoError(f"cannot write: {why}", file=path) from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once, at import: os.umask can only be read by setting it


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_report(out_dir: str | Path) -> dict[str, Any]:
    """The report.json a build published in `out_dir`, {} if there is none or it is unreadable.

    Here, not in the pipeline that writes it, so that a stage's `load` reads its section
    without importing the pipeline that runs the stages."""
    try:
        data = json.loads((Path(out_dir) / "report.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_npy(path: str | Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array)


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write any image OpenCV encodes (8 or 16 bit PNG); the format follows the suffix."""
    path = Path(path)
    try:
        ok, buf = cv2.imencode(path.suffix or ".png", image)
    except cv2.error:
        raise StiacciatoError(f"cannot write a '{path.suffix}' image (use .png or .jpg)",
                              file=path) from None
    if not ok:
        raise StiacciatoError("could not encode image", file=path)
    write_bytes(path, buf.tobytes())


def write_png16(path: str | Path, g: np.ndarray) -> None:
    """Grey G in [0, 1] as a 16-bit PNG, 65535·G rounded (the spec's heightmap.png)."""
    u16 = np.rint(np.clip(g.astype(np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)
    write_image(path, u16)


def dangling_link(path: Path) -> str | None:
    """What is wrong with a symbolic link that leads nowhere, or None: without it such a path
    reads as "file not found" (it is there, in `ls`) or, for a folder, as "File exists"."""
    if not path.is_symlink() or path.exists():
        return None
    target = os.readlink(path)
    try:
        path.resolve(strict=True)
    except RuntimeError:                         # Python 3.11 reports a loop so
        return f"is a symbolic link to {target} that loops back on itself"
    except OSError as err:
        if err.errno == errno.ELOOP:
            return f"is a symbolic link to {target} that loops back on itself"
    return f"is a symbolic link to {target}, which does not exist"


def read_bytes(path: str | Path, *, what: str = "a file", missing: str = "file not found") -> bytes:
    """A user's input file, or the one-line error every reader gives: a folder, missing, unreadable."""
    path = Path(path)
    if path.is_dir():
        raise StiacciatoError(f"is a folder, not {what}", file=path)
    if (why := dangling_link(path)) is not None:
        raise StiacciatoError(why, file=path)
    if not path.is_file():
        raise StiacciatoError(missing, file=path)
    try:
        return path.read_bytes()
    except OSError as err:
        raise StiacciatoError(f"cannot read: {err.strerror}", file=path) from None


def read_text(path: str | Path, *, missing: str = "file not found", kind: str = "") -> str:
    """A user's text file (job.toml, LabelMe JSON, a profile), BOM or not, or a one-line error."""
    data = read_bytes(path, missing=missing)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        what = f"not UTF-8 text{f' ({kind})' if kind else ''}"
        if data.startswith((b"\xff\xfe", b"\xfe\xff")):   # Notepad's "Unicode"
            raise StiacciatoError(f"{what}: it is UTF-16; save it as UTF-8", file=path) from None
        if b"\x00" in data[:4096]:
            raise StiacciatoError(f"{what}: a binary file?", file=path) from None
        # Notepad's "ANSI", an old editor's Latin-1: say where, or a long job.toml is a hunt
        line = data.count(b"\n", 0, err.start) + 1
        raise StiacciatoError(f"{what}: byte 0x{data[err.start]:02x} (an accented letter in "
                              "Windows-1252 or Latin-1?); save it as UTF-8", file=path,
                              line=line) from None


# The file's own depth and channels, turned upright by its EXIF Orientation. IMREAD_UNCHANGED
# would also keep the stored pixel order of a phone photo or a scanner's TIFF: LabelMe, every
# viewer and cv2.imread's default show it rotated, so the regions drawn on it would land on a
# picture turned by 90 or 180 degrees (a refusal for a size that looks right, or, turned by 180,
# a silently wrong overview, livewire and detected V). The alpha channel it drops is used nowhere.
UPRIGHT = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR


def read_image(path: str | Path, *, flags: int = UPRIGHT, missing: str = "file not found"
               ) -> np.ndarray:
    """Read an image at its own bit depth, as viewers show it; a missing or unreadable file is a
    user error (`missing` says which file it was meant to be, and where it is named)."""
    path = Path(path)
    data = np.frombuffer(read_bytes(path, what="an image", missing=missing), dtype=np.uint8)
    try:
        with _c_stderr() as said:
            image = cv2.imdecode(data, flags) if data.size else None
    except cv2.error as err:
        _pass_on(_others(said))
        if "CV_IO_MAX_IMAGE_PIXELS" in str(err):   # a gigapixel scan: 2**30 pixels and more
            raise StiacciatoError(f"has more than {2 ** 30:,} pixels, more than OpenCV reads: "
                                  "reduce it (a relief two arms span needs a few tens of "
                                  "megapixels)", file=path) from None
        raise StiacciatoError(f"not an image OpenCV can read ({err.err})", file=path) from None
    if image is None:
        m = _LIBPNG_ERROR.search(said.decode("utf-8", "replace"))
        why = m.group(1).strip() if m else ""
        _pass_on(_others(said))                         # another thread's words meanwhile
        raise StiacciatoError("not an image OpenCV can read (corrupt or unknown format"
                              + (f": {why})" if why else ")"), file=path)
    _pass_on(bytes(said))   # a decoder's warning, or a progress line, beside a picture it read
    return image


def _others(said: bytes | bytearray) -> bytes:
    """What was caught on fd 2 but libpng's error, which the refusal carries."""
    return _LIBPNG_ERROR.sub("", said.decode("utf-8", "replace")).encode()


def _pass_on(said: bytes) -> None:
    """What others wrote on fd 2 while libpng's words were caught goes where it was going."""
    if said.strip(b"\r\n"):
        with contextlib.suppress(OSError):      # fd 2 closed: nobody to tell
            os.write(2, said)


_STDERR_LOCK = threading.Lock()
_LIBPNG_ERROR = re.compile(r"libpng error: ([^\r\n]+)\r?\n?")


@contextlib.contextmanager
def _c_stderr() -> Iterator[bytearray]:
    """What is written on fd 2 meanwhile: libpng writes "libpng error: PNG input buffer is
    incomplete" there itself before OpenCV returns None, a second line beside the one refusal.
    One thread at a time, or two would swap each other's descriptors."""
    said = bytearray()
    with _STDERR_LOCK, contextlib.ExitStack() as stack:
        if sys.stderr is not None:         # None in a process started with stderr closed
            sys.stderr.flush()
        try:
            sink = stack.enter_context(tempfile.TemporaryFile())
            saved = os.dup(2)
        except OSError:                    # no fd 2, no temporary folder: the picture still
            yield said                     # reads, only libpng's words are not caught
            return
        try:                               # a Ctrl-C right after the dup2 restores fd 2 too
            os.dup2(sink.fileno(), 2)
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            said.extend(sink.read())
