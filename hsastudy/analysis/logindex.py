"""What `analyze` keeps between runs, in results/.cache/, each piece checked before it is used.

`LogIndex` (metrics.json): what each trial log's bytes say (header, integrity, outcome,
metrics), found again without reading or hashing the log when the file has not changed.

An entry is keyed by the log's path under participants/ and holds the file's size (bytes) and
mtime (ns) when it was read, its sha256, its facts, and `check`: the sha256 of the entry's own
canonical content. Nothing in the index is trusted blindly:
- an entry whose content does not match its check (edited, damaged, torn) is dropped and its
  log read again;
- a file whose size or mtime is not the entry's is hashed again; its facts are kept only if its
  sha256 is still the entry's (a `touch`, a copy that kept the bytes), else it is read again;
- the sha256 a row reports is the entry's, which `attempts.assess` holds to the manifest.
`verify` never uses this index: it hashes every file.

`AnalysisMemo` (analysis.json): the statistics and reports of the last analysis, reused only when
its inputs (the text of trials.csv, which holds every log's sha256 and metrics, and of the
questionnaire tables), the conditions, the analysis code, the paper's findings and the versions
of numpy, scipy, pandas and pingouin are the same, and its own check matches; otherwise
computed again.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from hsastudy.study.workspace import atomic_write_text, file_sha256, json_text, plain

INDEX_VERSION = 4  # 4: keyed by path, with size, mtime and a check of each entry (3: by sha256)


@dataclass(frozen=True)
class Indexed:
    """One log as the index knows it: size (bytes), mtime (ns), sha256 and its facts (plain
    JSON data: NaN stored as None)."""

    size: int
    mtime_ns: int
    sha256: str
    facts: dict

    def content(self) -> dict:
        return {"size": self.size, "mtime_ns": self.mtime_ns, "sha256": self.sha256,
                "facts": self.facts}  # fmt: skip


def entry_check(content: dict) -> str:
    """The sha256 of an entry's canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _entry(raw) -> Indexed | None:
    """An entry as read, or None when it is not well formed or does not match its check."""
    try:
        content = {k: raw[k] for k in ("size", "mtime_ns", "sha256", "facts")}
        if raw["check"] != entry_check(content):
            return None
        size, mtime, digest, facts = (content[k] for k in ("size", "mtime_ns", "sha256", "facts"))
        if not (
            type(size) is int and type(mtime) is int and isinstance(digest, str)
            and isinstance(facts, dict) and "readable" in facts
        ):  # fmt: skip
            return None
        return Indexed(size, mtime, digest, facts)
    except (KeyError, TypeError, ValueError):
        return None


class LogIndex:
    """The index file's entries, checked one by one as read (a damaged file: no entries)."""

    def __init__(self, path: Path | None):
        self.path = path
        self.entries: dict[str, Indexed] = {}
        self.rejected = 0  # entries dropped because they did not match their check
        if path is None or not path.exists():
            return
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            raw = data["entries"] if data.get("version") == INDEX_VERSION else {}
            items = raw.items()
        except (ValueError, KeyError, TypeError, AttributeError, OSError):
            return  # rebuilt from the logs
        for key, value in items:
            entry = _entry(value)
            if entry is None:
                self.rejected += 1
            else:
                self.entries[key] = entry

    def lookup(self, key: str, st: os.stat_result, path: Path) -> Indexed | None:
        """The entry when the file is the one indexed (the same size and mtime, or hashed
        again and the same bytes: then with its new mtime), else None."""
        entry = self.entries.get(key)
        if entry is None:
            return None
        if (entry.size, entry.mtime_ns) == (st.st_size, st.st_mtime_ns):
            return entry
        if file_sha256(path) == entry.sha256:
            return Indexed(st.st_size, st.st_mtime_ns, entry.sha256, entry.facts)
        return None

    def save(self, entries: dict[str, Indexed]) -> None:
        """Write exactly these entries (each with its check), atomically."""
        if self.path is None:
            return
        out = {}
        for key, e in entries.items():
            content = plain(e.content())
            out[key] = {**content, "check": entry_check(content)}
        atomic_write_text(self.path, json_text({"version": INDEX_VERSION, "entries": out}, None))


def read_log(path: Path, facts_of: Callable[[Path], dict]) -> Indexed:
    """Hash and read one log (its stat taken before and after: a file that changed while it was
    read is read again, up to three times)."""
    for _ in range(3):
        before = os.stat(path)
        digest = file_sha256(path)
        facts = plain(facts_of(path))
        after = os.stat(path)
        if (before.st_size, before.st_mtime_ns) == (after.st_size, after.st_mtime_ns):
            break
    return Indexed(after.st_size, after.st_mtime_ns, digest, facts)


def write_if_changed(path: Path, text: str) -> None:
    """atomic_write_text, skipped when the file already holds exactly text (no fsync for
    nothing: an analysis that changed nothing rewrites nothing)."""
    try:
        if path.read_text(encoding="utf-8") == text:
            return
    except (OSError, UnicodeDecodeError):
        pass
    atomic_write_text(path, text)


MEMO_VERSION = 1
ANALYSIS_CODE = ("analyze", "trial_table", "stats", "thresholds", "lmm", "formatting",
                 "replication", "metrics", "logindex")  # fmt: skip


LIBRARIES = ("numpy", "scipy", "pandas", "pingouin")  # whose versions the statistics depend on


@cache
def _code_hash() -> str:
    """sha256 of the analysis modules' source, the paper's findings (replication.csv) and the
    versions of the libraries that compute the statistics: any of them changed is another
    analysis."""
    from importlib import metadata

    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in ANALYSIS_CODE:
        h.update((here / f"{name}.py").read_bytes())
    h.update((here.parent / "paper_findings.toml").read_bytes())
    for lib in LIBRARIES:
        try:
            h.update(f"{lib}=={metadata.version(lib)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{lib} missing".encode())
    return h.hexdigest()


def _memo_json(data) -> str:
    """Canonical JSON that keeps NaN (the summary's untestable values) and numpy scalars."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), default=lambda o: o.item())


class AnalysisMemo:
    """The last analysis's outputs, keyed by the sha256 of its inputs (module doc)."""

    def __init__(self, path: Path, inputs: dict[str, str], conditions: list[str]):
        from hsastudy import __version__

        self.path = path
        key = hashlib.sha256(_memo_json([__version__, _code_hash(), conditions, inputs]).encode())
        self.key = key.hexdigest()
        self.hit = False

    def load(self) -> tuple[dict[str, str], dict] | None:
        """(outputs, summary) when the memo is this analysis's and intact, else None."""
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            content = {k: data[k] for k in ("version", "key", "outputs", "summary")}
            if (
                content["version"] != MEMO_VERSION or content["key"] != self.key
                or data["check"] != hashlib.sha256(_memo_json(content).encode()).hexdigest()
            ):  # fmt: skip
                return None
            outputs, summary = content["outputs"], content["summary"]
            if not (isinstance(summary, dict) and isinstance(outputs, dict)) or not all(
                isinstance(v, str) for v in outputs.values()
            ):
                return None
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return None
        self.hit = True
        return outputs, summary

    def save(self, outputs: dict[str, str], summary: dict) -> None:
        content = {"version": MEMO_VERSION, "key": self.key, "outputs": outputs,
                   "summary": json.loads(_memo_json(summary))}  # fmt: skip
        check = hashlib.sha256(_memo_json(content).encode()).hexdigest()
        atomic_write_text(self.path, json.dumps({**content, "check": check}))
