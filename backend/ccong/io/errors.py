"""The one error every importer raises."""

from __future__ import annotations

from pathlib import Path


class DataFormatError(ValueError):
    """A file that cannot be imported: names the file, the row and/or column, the problem and the fix.

    ``row`` counts data rows from 1 (the header of a CSV is row 0); for JSON, ``column`` holds the
    location of the field (``segments[3].tau_s``).
    """

    def __init__(
        self,
        file: str | Path,
        problem: str,
        fix: str,
        row: int | None = None,
        column: str | None = None,
    ) -> None:
        self.file = str(file)
        self.problem = problem
        self.fix = fix
        self.row = row
        self.column = column
        where = [self.file]
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        super().__init__(f"{', '.join(where)}: {problem}. Fix: {fix}")
