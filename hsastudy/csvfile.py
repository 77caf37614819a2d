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
from hsastudy.infile import check_input_file, check_line_lengths


@dataclass(frozen=True)
class CsvFile:
    header: tuple[str, ...]  # the first line's cells, stripped (empty for an empty file)
    rows: list[tuple[int, list[str]]]  # (line number, cells) of every non-blank later row
    sha256: str  # of the file's bytes
    size_bytes: int


MAX_BYTES = 256 * 2**20  # ours: a 1 kHz recording of a 120 s trial is about 6 MB
MAX_LINE_CHARS = 10_000  # ours: a recording row is under 120 characters, a questionnaire's 200


def read_csv_file(path: str | Path, what: str = "a CSV file") -> CsvFile:
    """The rows of the CSV at path; what names the file in errors ("a recording CSV").

    Read in bounds: a FIFO, a device or a file over MAX_BYTES is refused before reading
    (`infile`), a line over MAX_LINE_CHARS before csv parses it (csv's own field limit is
    process-wide, and may have been raised by anything else in the process)."""
    path = Path(path)
    check_input_file(path, what, MAX_BYTES)
    try:
        data = path.read_bytes()  # (a folder is refused by check_input_file)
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
    lines = text.splitlines()
    check_line_lengths(path, lines, MAX_LINE_CHARS)
    reader = csv.reader(lines)
    try:
        header = tuple(h.strip() for h in next(reader, []))
        rows = [(reader.line_num, row) for row in reader if any(c.strip() for c in row)]
    except csv.Error as exc:  # a stray quote, a field over csv's limit
        raise HsaStudyError(f"{path}:{reader.line_num}: not a CSV row ({exc})") from None
    return CsvFile(header, rows, hashlib.sha256(data).hexdigest(), len(data))
