"""A participant's manifest: the journal of every trial file the study has admitted.

participants/P07/manifest.json holds one entry per trial file: its sha256 and size as it
closed, its mtime (ns), its status then, what its bytes say (`facts`: the header, whether it
is complete, its outcome, ...), when and how it was recorded (`how`: closed by the runner,
re-admitted by a repair, found interrupted), and a checksum of the entry itself (`check`).
The manifest is a book, never a single point of failure:

- an update only adds: an entry is never removed or changed (a legacy entry may be upgraded
  with its stat and facts, its sha256 kept), so a new attempt never shrinks the manifest;
- it is written durably: a temporary file, fsync, rename over the old one, fsync of the folder;
- reading it never fails: a damaged file or entry is named in `Manifest.problems` and left out,
  and the next write keeps it (the damaged file moved aside, damaged entries under "damaged");
  the logs themselves are enough to re-admit a file that nothing contradicts (`hsastudy.ledger`).

Format 1 (hsastudy 0.2: sha256, bytes, status, recorded_at; no format key) is read as legacy
entries: checked by sha256, without a stat or facts until they are upgraded.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.infile import check_input_file
from hsastudy.study.workspace import atomic_write_text, fsync_dir, json_text

FORMAT = 2
MAX_MANIFEST_BYTES = 64 * 2**20  # ours: an entry is about 1 KiB; this is tens of thousands
CLOSED, READMITTED, FOUND = "closed", "re-admitted", "found"  # how an entry was recorded


def entry_check(body: dict) -> str:
    """The checksum of an entry: sha256 of its canonical JSON without "check" (16 hex)."""
    data = {k: v for k, v in body.items() if k != "check"}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Entry:
    """One admitted trial file. mtime_ns and facts are None for a legacy entry."""

    name: str
    sha256: str
    bytes: int
    status: str
    recorded_at: str
    how: str = CLOSED
    mtime_ns: int | None = None
    facts: dict | None = None

    def to_dict(self) -> dict:
        body = {
            "sha256": self.sha256,
            "bytes": self.bytes,
            "mtime_ns": self.mtime_ns,
            "status": self.status,
            "how": self.how,
            "recorded_at": self.recorded_at,
            "facts": self.facts,
        }
        return {**body, "check": entry_check(body)}

    def matches_stat(self, size: int, mtime_ns: int) -> bool:
        """The file still has the size and mtime it had when recorded (not re-hashed then)."""
        return self.mtime_ns is not None and (self.bytes, self.mtime_ns) == (size, mtime_ns)


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


@dataclass(frozen=True)
class Manifest:
    """A participant's manifest as read: the good entries, and what was wrong with the rest.

    exists: the file was there. problems: one line per damaged thing (empty when all is well).
    damaged: the raw damaged entries, kept by the next write.
    """

    participant: str
    entries: dict[str, Entry] = field(default_factory=dict)
    exists: bool = False
    problems: tuple[str, ...] = ()
    damaged: tuple = ()
    legacy: bool = False

    def get(self, name: str) -> Entry | None:
        return self.entries.get(name)


def _entry(name: str, raw, legacy: bool) -> Entry | str:
    """An entry from its JSON, or the reason it is damaged."""
    if not isinstance(raw, dict):
        return f"the entry of {name} is not a record"
    sha, size, status = raw.get("sha256"), raw.get("bytes"), raw.get("status")
    if not (isinstance(sha, str) and len(sha) == 64 and isinstance(size, int)):
        return f"the entry of {name} has no sha256 and size"
    if not isinstance(status, str):
        return f"the entry of {name} has no status"
    if legacy:
        return Entry(name, sha, size, status, str(raw.get("recorded_at", "")))
    try:
        intact = raw.get("check") == entry_check(raw)
    except ValueError:  # NaN or infinity: not what was written
        intact = False
    if not intact:
        return f"the entry of {name} fails its checksum (edited or damaged)"
    mtime, facts = raw.get("mtime_ns"), raw.get("facts")
    if not isinstance(mtime, int | None) or not isinstance(facts, dict | None):
        return f"the entry of {name} is malformed"
    return Entry(name, sha, size, status, str(raw.get("recorded_at", "")),
                 str(raw.get("how", CLOSED)), mtime, facts)  # fmt: skip


def read_manifest(path: Path, participant: str) -> Manifest:
    """The manifest at path; never raises for a damaged one (see `Manifest.problems`)."""
    try:
        if path.is_symlink() or path.exists():  # (a FIFO or /dev/zero would block or fill memory)
            check_input_file(path, "a manifest", MAX_MANIFEST_BYTES)
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return Manifest(participant)
    except HsaStudyError as exc:
        return Manifest(participant, exists=True, problems=(f"manifest unreadable ({exc})",))
    except (OSError, UnicodeDecodeError) as exc:
        why = getattr(exc, "strerror", None) or type(exc).__name__
        return Manifest(participant, exists=True, problems=(f"manifest unreadable ({why})",))
    try:
        data = json.loads(text)
    except ValueError:
        return Manifest(participant, exists=True, problems=("manifest is not JSON (damaged)",))
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict):
        return Manifest(participant, exists=True, problems=("manifest has no files table",))
    legacy = "format" not in data
    problems: list[str] = []
    if data.get("participant") != participant:
        problems.append(f"manifest names participant {data.get('participant')!r}")
    kept = data.get("damaged")  # evidence kept by an earlier write (not a problem any more)
    damaged = list(kept) if isinstance(kept, list) else []
    entries = {}
    for name, raw in files.items():
        e = _entry(name, raw, legacy)
        if isinstance(e, str):
            problems.append(e)
            damaged.append({"name": name, "entry": raw})
        else:
            entries[name] = e
    return Manifest(participant, entries, True, tuple(problems), tuple(damaged), legacy)


def write_manifest(path: Path, participant: str, new: list[Entry]) -> Manifest:
    """Add entries (call under the participant's lock): the manifest on disk plus `new`, durable.

    Nothing is ever dropped: an entry already there is kept as it is (a legacy one may be
    replaced by its upgrade with the same sha256), damaged entries are kept under "damaged", and
    a file that cannot be read as a manifest is moved aside first (manifest.damaged-TIME.json).
    OSError (a full disk, an immutable or read-only file) propagates: nothing was changed.
    """
    old = read_manifest(path, participant)
    if old.exists and not old.entries and not old.damaged and old.problems:
        keep = path.with_name(f"manifest.damaged-{now_iso().replace(':', '')}.json")
        os.replace(path, keep)  # the unreadable file, kept as evidence
        fsync_dir(path.parent)
    entries = dict(old.entries)
    for e in new:
        before = entries.get(e.name)
        if before is None or (before.mtime_ns is None and before.sha256 == e.sha256):
            entries[e.name] = e
    body = {
        "format": FORMAT,
        "participant": participant,
        "files": {name: entries[name].to_dict() for name in sorted(entries)},
    }
    if old.damaged:
        body["damaged"] = list(old.damaged)
    atomic_write_text(path, json_text(body) + "\n")
    return Manifest(participant, entries, True, (), old.damaged)
