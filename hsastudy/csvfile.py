"""The one reader of the CSV files people hand to hsastudy (stylus recordings, questionnaires).

A CSV is UTF-8 text (a byte-order mark is accepted, as spreadsheets write it); a folder, an
unreadable file, a binary file or another encoding is refused in one line naming the file and
what it should have been. Blank rows are left out; every row keeps its line number for the
caller's errors. The file's sha256 and size come with it, so a caller can record the file by its
bytes rather than its name (a file name can carry a person's name).
"""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass
from pathlib import Path

from hsastudy.errors import HsaStudyError


@dataclass(frozen=True)
class CsvFile:
    header: tuple[str, ...]  # the first line's cells, stripped (empty for an empty file)
    rows: list[tuple[int, list[str]]]  # (line number, cells) of every non-blank later row
    sha256: str  # of the file's bytes
    size_bytes: int


def read_csv_file(path: str | Path, what: str = "a CSV file") -> CsvFile:
    """The rows of the CSV at path; what names the file in errors ("a recording CSV")."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise HsaStudyError(f"{path}: a folder, not {what}") from None
    except OSError as exc:
        raise HsaStudyError(f"{path}: cannot open ({exc.strerror})") from None
    if b"\0" in data:
        raise HsaStudyError(f"{path}: a binary file, not {what}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise HsaStudyError(
            f"{path}: not UTF-8 text (byte {exc.start}), not {what}; save it as UTF-8 CSV"
        ) from None
    reader = csv.reader(text.splitlines())
    header = tuple(h.strip() for h in next(reader, []))
    rows = [(reader.line_num, row) for row in reader if any(c.strip() for c in row)]
    return CsvFile(header, rows, hashlib.sha256(data).hexdigest(), len(data))
