"""The one base class of every known nvsaug failure.

A known failure is bad input or an impossible request: its message says what is wrong, where (file,
row, column, topic, value) and the fix, on one line. The command-line boundary (``nvsaug.cli``) prints
it and exits with code 2; anything else is a bug and is reported as one line plus a ``--debug`` hint.
"""

from __future__ import annotations

from pathlib import Path


class NvsaugError(ValueError):
    """A known failure whose message is fit for the user (what, where, the fix)."""


class ConfigError(NvsaugError):
    """An option or configuration value that cannot be used; the message names it and what is allowed."""


class DatasetError(NvsaugError):
    """Bad dataset input: says which file, row and column, what was found and what was expected."""

    def __init__(self, path: Path | str, message: str, row: int | None = None, column: str | None = None):
        self.path, self.row, self.column = str(path), row, column
        where = str(path)
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column '{column}'"
        super().__init__(f"{where}: {message}")
