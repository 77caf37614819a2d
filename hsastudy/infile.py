"""Which files a command may read: a regular file of a bounded size, checked before reading.

A FIFO would block the command, a link to /dev/zero would be read until memory runs out, and a
folder or a device is not an input file: each is refused with one line naming the file.
"""

from __future__ import annotations

import stat
from pathlib import Path

from hsastudy.errors import HsaStudyError


def check_input_file(path: Path, what: str, max_bytes: int) -> None:
    """Refuse path unless it is a regular file (links followed) of at most max_bytes bytes.

    what: what the file should be, for the message ("a recording", "a CSV file")."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise HsaStudyError(f"{path}: no such file") from None
    except OSError as exc:
        raise HsaStudyError(f"{path}: cannot open ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise HsaStudyError(f"{path}: a folder, not {what}")
    if not stat.S_ISREG(st.st_mode):
        raise HsaStudyError(f"{path}: not a regular file (a pipe or a device): not {what}")
    if st.st_size > max_bytes:
        raise HsaStudyError(
            f"{path}: {st.st_size / 2**20:.0f} MiB, more than {what} can be "
            f"({max_bytes // 2**20} MiB)"
        )


def check_line_lengths(path: Path, lines: list[str], most: int) -> None:
    """Refuse a text whose line is longer than `most` characters (naming the line), whatever
    limit the csv module has been given elsewhere in the process."""
    for number, line in enumerate(lines, start=1):
        if len(line) > most:
            raise HsaStudyError(
                f"{path}:{number}: a line of {len(line):,} characters (at most {most:,})"
            )
