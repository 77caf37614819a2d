"""Recorded device input: the CSV of SPEC §6 (`t_s,x_m,y_m,z_m,buttons`) or a trial log.

The recording's clock drives the simulation: tick k uses the newest sample with t ≤ k·dt (a
zero-order hold). Times must start at 0 (± half a tick), increase strictly, and have no gap longer
than the live loop's device-lost threshold (`live.device_timeout_s`: a gap the live loop would
have paused on); a violation, or a bad row, is an error naming the line. A CSV is UTF-8 (a
byte-order mark is accepted). The log records a recording by its size and sha256, never by its
file name (a file name can carry a person's name).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from hsastudy.csvfile import MAX_BYTES, read_csv_file
from hsastudy.engine.sim import Engine
from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.inputs import SourceBase
from hsastudy.records import Sample
from hsastudy.study.workspace import file_sha256

CSV_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "buttons")


def check_recording_file(path: Path) -> None:
    """A recording (CSV or MCAP) is a regular file of a bounded size (`infile`), checked before
    reading."""
    check_input_file(path, "a recording", MAX_BYTES)


def read_csv(
    path: str | Path, workspace_m: float = 0.2, max_gap_s: float | None = None
) -> tuple[np.ndarray, list[Sample], dict]:
    """(times (n,) in s, samples, origin) from a recording CSV; HsaStudyError naming the line
    on bad data. Positions beyond workspace_m (m, any axis) are not stylus positions; a gap
    longer than max_gap_s (s; the protocol's live.device_timeout_s) is refused."""
    path = Path(path)
    csv_file = read_csv_file(path, "a recording CSV")  # (in bounds: `csvfile`)
    origin = {"sha256": csv_file.sha256, "bytes": csv_file.size_bytes}
    times: list[float] = []
    samples: list[Sample] = []
    if csv_file.header != CSV_COLUMNS:
        raise HsaStudyError(f"{path}:1: header must be {','.join(CSV_COLUMNS)}")
    for line, row in csv_file.rows:
        if len(row) != 5:
            raise HsaStudyError(f"{path}:{line}: expected 5 columns, got {len(row)}")
        try:
            t, x, y, z = (float(c) for c in row[:4])
            buttons = int(row[4])
        except ValueError:
            raise HsaStudyError(f"{path}:{line}: not a number in {','.join(row)[:80]!r}") from None
        if not all(math.isfinite(v) for v in (t, x, y, z)):
            raise HsaStudyError(f"{path}:{line}: non-finite value")
        if max(abs(x), abs(y), abs(z)) > workspace_m:
            raise HsaStudyError(
                f"{path}:{line}: stylus position beyond the device workspace, "
                f"{workspace_m} m (positions are in metres)"
            )
        if not 0 <= buttons <= 7:
            raise HsaStudyError(f"{path}:{line}: buttons must be a bit mask 0..7")
        if times:
            if t <= times[-1]:
                raise HsaStudyError(
                    f"{path}:{line}: time {t} s does not increase (previous {times[-1]} s)"
                )
            if max_gap_s is not None and t - times[-1] > max_gap_s:
                raise HsaStudyError(
                    f"{path}:{line}: gap of {t - times[-1]:.4g} s "
                    f"(more than live.device_timeout_s = {max_gap_s} s without a sample)"
                )
        times.append(t)
        samples.append(Sample(x, y, z, buttons))
    if not samples:
        raise HsaStudyError(f"{path}: no samples")
    return np.array(times), samples, origin


def write_csv(path: str | Path, times, samples) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for t, s in zip(times, samples, strict=True):
            w.writerow([repr(float(t)), repr(s.x_m), repr(s.y_m), repr(s.z_m), s.buttons])


class RecordedInput(SourceBase):
    """Replays samples against the engine's clock (zero-order hold). Force-blind."""

    kind = "recorded"

    def __init__(self, times: np.ndarray, samples: list[Sample], dt_s: float, origin: dict):
        """times (n,) s, samples, the control period, and what the log records of the origin."""
        if abs(times[0]) > dt_s / 2:
            raise HsaStudyError(
                f"the recording must start at t = 0 s (its first sample is at {times[0]} s)"
            )
        self.times, self.samples, self.dt_s = times, samples, dt_s
        self.origin = origin
        self._i = 0
        self.forces: list[tuple[float, float, float]] = []

    @classmethod
    def from_csv(
        cls, path, dt_s: float, workspace_m: float = 0.2, max_gap_s: float | None = None
    ) -> RecordedInput:
        times, samples, origin = read_csv(path, workspace_m, max_gap_s)
        return cls(times, samples, dt_s, {"format": "csv", **origin})

    @classmethod
    def from_log(cls, log, dt_s: float) -> RecordedInput:
        """The device samples of a trial log, one per logged tick. The log is checked like any
        log: a CRC that fails (a changed byte) or a log cut short is refused, not flown in part."""
        if log.corrupt or not log.complete:
            why = "damaged: a CRC fails" if log.corrupt else "incomplete"
            raise HsaStudyError(
                f"{log.path}: the log is {why} ({log.problem}); it is not flown as a recording"
            )
        st, b = log.ticks["stylus_m"], log.ticks["buttons"]
        if len(st) == 0:
            raise HsaStudyError(f"{log.path}: the log has no ticks to replay")
        log_dt = float(log.trial.get("dt_s", dt_s))
        samples = [
            Sample(float(x), float(y), float(z), int(k)) for (x, y, z), k in zip(st, b, strict=True)
        ]
        origin = {"format": "mcap", "sha256": file_sha256(Path(log.path))}
        return cls(np.arange(len(samples)) * log_dt, samples, dt_s, origin)

    def describe(self) -> dict:
        return {"kind": "recorded", **self.origin, "samples": len(self.samples)}

    def next_sample(self, engine: Engine) -> Sample | None:
        t = engine.tick_index * self.dt_s
        n = len(self.times)
        if self._i >= n or t > self.times[-1] + self.dt_s / 2:
            return None
        while self._i + 1 < n and self.times[self._i + 1] <= t + 1e-9:
            self._i += 1
        return self.samples[self._i]

    def feel(self, force_n) -> None:
        pass
