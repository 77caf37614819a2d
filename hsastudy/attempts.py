"""Trial attempts: file names and status, one answer for runner, analysis, status and inspect.

A trial attempt is one file, participants/P07/trials/t05_HSA_a1.mcap (trial index, condition,
attempt number). Its status follows from two facts about the file:

| file                                   | trial_end outcome            | status       |
|----------------------------------------|------------------------------|--------------|
| complete (summary and footer present)  | success, crash or timeout    | complete     |
| complete                               | aborted, or no trial_end     | aborted      |
| truncated (no summary: killed, disk)   | anything                     | incomplete   |
| not a readable hsastudy log            | –                            | unreadable   |

Only a complete attempt counts: a trial is *done* when it has one. Every other attempt is kept,
reported and excluded, and the trial runs again as a new attempt.
"""

from __future__ import annotations

import re

FINAL_OUTCOMES = ("success", "crash", "timeout")
COMPLETE, ABORTED, INCOMPLETE, UNREADABLE = "complete", "aborted", "incomplete", "unreadable"
STATUSES = (COMPLETE, ABORTED, INCOMPLETE, UNREADABLE)
TRIAL_FILE = re.compile(r"^t(\d{2,3})_([A-Za-z][A-Za-z0-9_]*)_a(\d+)\.mcap$")


def trial_file_name(trial: int, condition: str, attempt: int) -> str:
    """The file name of an attempt, e.g. t05_HSA_a1.mcap."""
    return f"t{trial:02d}_{condition}_a{attempt}.mcap"


def parse_trial_file_name(name: str) -> tuple[int, str, int] | None:
    """(trial, condition, attempt) of a trial file name, or None for any other file."""
    m = TRIAL_FILE.match(name)
    return (int(m[1]), m[2], int(m[3])) if m else None


def attempt_status(complete: bool, outcome: str | None, problem: str | None = None):
    """(status, reason) of an attempt from its file's completeness and its trial_end outcome."""
    if not complete:
        return INCOMPLETE, f"truncated: {problem or 'no footer'}"
    if outcome in FINAL_OUTCOMES:
        return COMPLETE, ""
    return ABORTED, "aborted" if outcome else "no trial_end event"
