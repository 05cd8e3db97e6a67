"""Append-only JSON-lines logs that survive a kill: one record per line, written whole.

Used by the evaluation's ``trials.jsonl`` (:mod:`mrrd_jax.evaluation`) and the soak's log
(``eval/soak.py``). :func:`append` writes a record as one line, flushed and fsynced, so a kill
(SIGKILL, out of memory, full disk) can only tear the LAST line. :func:`read` counts a line once
it ends in a newline and its caller's ``decode`` accepts it; a torn last line is reported (not
raised) so the caller can warn, :func:`cut` the file back to its last complete record and redo
that work; a damaged line before the last is no kill's doing and raises :class:`DamagedLine`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, NamedTuple


class DamagedLine(ValueError):
    """A line before the last one does not decode: the file was damaged otherwise than by a kill."""

    def __init__(self, number: int, cause: Exception):
        super().__init__(f"line {number}: {cause}")
        self.number, self.cause = number, cause


class Lines(NamedTuple):
    """What :func:`read` found."""

    records: list  # the decoded complete lines, in file order
    intact: int  # bytes up to the end of the last complete line
    torn: bytes | None  # the torn last line (None: the file ends on a complete line)
    torn_error: Exception | None  # why it is torn: the decode error, None when it only lacks its newline


def append(fh, record: dict) -> None:
    """Write ``record`` (strict JSON: no NaN / Infinity) to the binary file ``fh`` as one whole line, durably."""
    fh.write((json.dumps(record, allow_nan=False) + "\n").encode())
    fh.flush()
    os.fsync(fh.fileno())


def read(path: str | Path, decode: Callable[[bytes], dict]) -> Lines:
    """The records of the log at ``path`` (an absent file holds none); ``decode(line)`` returns a
    line's record or raises ValueError. Blank lines are skipped."""
    path = Path(path)
    data = path.read_bytes() if path.exists() else b""
    *lines, tail = data.split(b"\n")  # tail: what follows the last newline (b"" when the file ends on one)
    records, offset = [], 0
    for number, line in enumerate(lines, 1):
        if line.strip():
            try:
                records.append(decode(line))
            except ValueError as exc:
                if number == len(lines) and not tail:
                    return Lines(records, offset, line, exc)
                raise DamagedLine(number, exc) from exc
        offset += len(line) + 1
    return Lines(records, offset, tail or None, None)


def cut(path: str | Path, size: int) -> None:
    """Truncate ``path`` to ``size`` bytes, durably (so the next append starts a fresh line)."""
    with Path(path).open("r+b") as fh:
        fh.truncate(size)
        fh.flush()
        os.fsync(fh.fileno())


__all__ = ["DamagedLine", "Lines", "append", "cut", "read"]
