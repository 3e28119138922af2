"""Near misses among region labels, so a refusal can say "did you mean 'floor'?".

A label typed in job.toml and one typed in LabelMe are compared by eye, and LabelMe shows
neither a trailing space nor the case it was typed in: those count as the closest match.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable
from difflib import get_close_matches


def canonical(label: str) -> str:
    """A label as one sequence of characters whatever keyboard typed it (Unicode NFC).

    'è' is one character from most keyboards and 'e' + a combining accent from others (macOS
    file names, some input methods, text pasted from a PDF): the two look the same in LabelMe
    and in an editor, so a table and a shape labelled with them must be one region, not a
    refusal suggesting the identical-looking label.
    """
    return unicodedata.normalize("NFC", label)


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """'; did you mean 'floor'?' for the candidate closest to `word`, '' if none is close.

    Candidates are shown with repr, so a space that makes two labels differ is visible.
    """
    by_key: dict[str, str] = {}
    for c in candidates:
        if c != word:
            by_key.setdefault(_key(c), c)
    key = _key(word)
    if key in by_key:
        best = by_key[key]
        return f"; did you mean {best!r}? (the two differ only in spaces or capitals)"
    close = get_close_matches(key, list(by_key), n=1)
    if not close:   # a name cut short ('grbl' for 'grbl-router'), when only one begins so
        close = [k for k in by_key if len(key) >= 3 and k.startswith(key)]
        close = close if len(close) == 1 else []
    return f"; did you mean {by_key[close[0]]!r}?" if close else ""


def listed(labels: Iterable[str], most: int = 8) -> str:
    """Labels as repr, comma-separated, at most `most` of them: one line whatever the job."""
    labels = list(labels)
    shown = ", ".join(repr(s) for s in labels[:most])
    return shown + (f" and {len(labels) - most} more" if len(labels) > most else "")


def _key(label: str) -> str:
    return " ".join(label.split()).casefold()
