"""The one error type for user-facing failures, caught once at the CLI."""

from __future__ import annotations

from pathlib import Path


class StiacciatoError(Exception):
    """A user's mistake or an unmet requirement: one line, naming where it is.

    `file`, `region` and `line` give the context; the CLI prints `str(err)` and exits 2.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        region: str | None = None,
        line: int | None = None,
    ) -> None:
        self.message = message
        self.file = str(file) if file is not None else None
        self.region = region
        self.line = line
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file + (f":{self.line}" if self.line is not None else "")
        if self.region is not None:
            where = f"{where} region '{self.region}'" if where else f"region '{self.region}'"
        text = " ".join(self.message.split())  # always one line
        return f"{where}: {text}" if where else text
