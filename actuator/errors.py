"""User-facing errors.

Every error a user can cause with bad input (a file, a command-line value, a message) is raised as
a :class:`PtcaError`.  The ``ptca`` entry point prints it as one line and exits with status 2; it
never shows a traceback for these.  Library callers can catch it like any exception.
"""

from __future__ import annotations

__all__ = ["PtcaError", "InputError"]


class PtcaError(Exception):
    """An error caused by input the user controls; printed as one line, exit status 2."""

    exit_status = 2


class InputError(PtcaError):
    """Bad content in a file: names the file and, where known, the line and the column.

    >>> str(InputError("bad number 'x'", path="rec.csv", line=12, column="force_N"))
    "rec.csv:12: column 'force_N': bad number 'x'"
    """

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None,
                 column: str | None = None) -> None:
        self.message = message
        self.path = path
        self.line = line
        self.column = column
        super().__init__(self._render())

    def _render(self) -> str:
        where = ""
        if self.path is not None:
            where = str(self.path)
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        if self.column is not None:
            where += f"column '{self.column}': "
        return where + self.message
