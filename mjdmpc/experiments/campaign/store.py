"""``results.jsonl``: one JSON line per finished run, appended and flushed as runs finish.

The file is what makes a campaign resumable: a rerun reads the keys already there and runs only
the others, and a crash loses at most the line being written (a torn last line is ignored).
Interrupted runs are never written, so a resumed campaign flies them again.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from types import TracebackType
from typing import Any

log = logging.getLogger(__name__)

FILE_NAME = "results.jsonl"


def read(path: Path) -> dict[str, dict[str, Any]]:
    """The rows in ``path`` by key (the last row of a key wins); {} when there is none."""
    rows: dict[str, dict[str, Any]] = {}
    try:
        text = path.read_text()
    except FileNotFoundError:
        return rows
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            log.warning("%s:%d: not a JSON line (a torn write?): skipped", path, number)
            continue
        if isinstance(row, dict) and isinstance(row.get("key"), str):
            rows[row["key"]] = row
    return rows


class ResultsFile:
    """Appends rows to ``results.jsonl``, each flushed to disk before :meth:`append` returns."""

    def __init__(self, path: Path):
        self.path = path
        self._file = None

    def __enter__(self) -> ResultsFile:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")
        if self._file.tell() and not self.path.read_bytes().endswith(b"\n"):
            self._file.write("\n")  # after a torn last line
        return self

    def append(self, row: dict[str, Any]) -> None:
        if self._file is None:
            raise RuntimeError(f"{self.path}: not open (use ResultsFile as a context manager)")
        self._file.write(json.dumps(row, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
