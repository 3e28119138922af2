"""Fingerprints of a stage's inputs: what decides whether an incremental build may skip it."""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

_CHUNK = 1 << 20
_file_cache: dict[tuple[str, int, int], str] = {}
PACKAGE = Path(__file__).resolve().parent


@functools.cache
def code_digest(root: Path = PACKAGE) -> str:
    """sha256 over the package's own source (paths and bytes): a stage built by other code is
    not up to date, though the version number did not change (a `git pull`, a local fix).
    Python files only: the shipped profiles (profiles.d) are data that each stage's fingerprint
    already takes the values it uses of, so editing one rebuilds only what depends on them."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes (cached per path, size and mtime within a process)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return "missing"
    if not p.is_file():
        return "not a file"   # the stage that reads it says so, naming it
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _file_cache:
        h = hashlib.sha256()
        try:
            with open(p, "rb") as fh:
                while chunk := fh.read(_CHUNK):
                    h.update(chunk)
        except OSError:
            return "unreadable"
        _file_cache[key] = h.hexdigest()
    return _file_cache[key]


def plain(obj: Any) -> Any:
    """A JSON-able, order-stable form of dataclasses, paths, tuples and dicts."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return plain(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) or isinstance(obj, (int, str, bool)) or obj is None:
        return obj
    return repr(obj)


def digest(obj: Any) -> str:
    text = json.dumps(plain(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
