"""A study folder: one study's protocol, participants and results, made by `hsastudy init`.

    my-study/
      study.json          marks the folder (format, when and by which hsastudy it was made) and
                          holds the study id, drawn at random by init
      protocol.toml       the study's own copy of its protocol (its first line names the study
                          id): every command here uses it
      participants/       raw data (personal data: never committed)
      results/            tables, statistics, figures (regenerated)
      templates/          the questionnaires' CSV templates for `survey import`
      foxglove_layout.json  the Foxglove layout for a log or a live trial (Import layout)
      .gitignore          keeps participants/ and results/ out of git, whatever they hold
      README.md           what is where

The packaged default protocol and the templates ship inside the wheel
(`importlib.resources`), so a folder can be made anywhere a wheel is installed.

The study id is in study.json, the protocol copy, every schedule and every trial log's header:
`verify` and `analyze` refuse a schedule or a log of another study (a participant folder copied
from a study made with the same seed and protocol is told apart by it).
"""

from __future__ import annotations

import datetime as _dt
import secrets
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hsastudy import __version__
from hsastudy.errors import HsaStudyError
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.surveys import write_templates
from hsastudy.study.workspace import (
    MARKER,
    atomic_write_text,
    read_json,
    read_study_id,
    write_json,
)

PROTOCOL_FILE = "protocol.toml"
DEFAULT_PROTOCOL = "hsa2021.toml"
FOXGLOVE_LAYOUT = "foxglove_layout.json"  # shipped in the package; init copies it
STAMP = "# hsastudy study {study_id}: this study's own protocol (a comment: not in its hash)\n"

GITIGNORE = """\
# Participant data is personal data, and results are regenerated from it: neither is ever
# committed, whatever file lands in these folders.
participants/*
!participants/README.md
results/*
!results/README.md
"""
README = """\
# {name}

An hsastudy study folder (hsastudy {version}). Every `hsastudy` command run in this folder (or
given `--study` with its path) uses `protocol.toml`; once a schedule exists, no other protocol
is accepted.

- `protocol.toml`: the protocol (every value marked paper or ours)
- `participants/`: schedules, trial logs, questionnaires, manifests (personal data, git-ignored)
- `results/`: tables, statistics and figures (`hsastudy analyze`, `hsastudy figures`)
- `templates/`: CSV templates for `hsastudy survey import`
- `foxglove_layout.json`: Foxglove's layout for a log or a live trial (*Import layout*)

Start with `hsastudy schedule --participants 12 --seed 1`, then `hsastudy run P01`;
`hsastudy verify` checks every log against its manifest and schedule.
"""
PARTICIPANTS_README = """\
# participants/

One folder per pseudonymous participant (`P01`, ...): `schedule.json`, `manifest.json`,
`trials/*.mcap`, `surveys/`. Personal research data: never committed (see `../.gitignore`); back
it up the way your ethics approval requires.
"""
RESULTS_README = "# results/\n\nRegenerated from participants/: `hsastudy analyze`.\n"


def new_study_id() -> str:
    """A random study id: 16 hex digits (64 bits), drawn once by init."""
    return secrets.token_hex(8)


def stamped(protocol_text: str, study_id: str | None) -> str:
    """The protocol text with the study's id on its first line (a TOML comment, so the
    protocol and its hash are unchanged); an earlier stamp is replaced."""
    lines = protocol_text.splitlines(keepends=True)
    if lines and lines[0].startswith("# hsastudy study "):
        lines = lines[1:]
    stamp = STAMP.format(study_id=study_id) if study_id else ""
    return stamp + "".join(lines)


def packaged_protocol_text(name: str = DEFAULT_PROTOCOL) -> str:
    """The text of a protocol that ships inside the package (the same file as protocols/)."""
    return resources.files("hsastudy").joinpath("protocols", name).read_text(encoding="utf-8")


@dataclass(frozen=True)
class StudyFolder:
    root: Path

    @property
    def protocol_path(self) -> Path:
        return self.root / PROTOCOL_FILE

    @property
    def participants(self) -> Path:
        return self.root / "participants"

    @property
    def results(self) -> Path:
        return self.root / "results"

    def protocol(self) -> protocol_mod.Protocol:
        return protocol_mod.load(self.protocol_path)

    @property
    def study_id(self) -> str | None:
        """The study's id (None for a folder made before hsastudy drew one)."""
        return read_study_id(self.root)

    @classmethod
    def at(cls, path: Path) -> StudyFolder:
        """The study folder at path (refused if it is not one)."""
        if not (path / MARKER).is_file():
            raise HsaStudyError(f"{path} is not a study folder (no {MARKER}; make one with init)")
        read_json(path / MARKER)
        return cls(path)

    @classmethod
    def find(cls, start: Path) -> StudyFolder | None:
        """The study folder holding `start` (it, or the nearest parent with a study.json)."""
        start = start.resolve()
        for d in (start, *start.parents):
            if (d / MARKER).is_file():
                return cls(d)
        return None


def init_study(root: Path, protocol_file: Path | None = None) -> StudyFolder:
    """Make a study folder at root (new or empty) with its own copy of the protocol.

    protocol_file: the protocol to copy (validated first); default: the packaged hsa2021.toml.
    """
    if root.exists() and not root.is_dir():
        raise HsaStudyError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()):
        raise HsaStudyError(f"{root} is not empty; a study folder starts empty (nothing changed)")
    if protocol_file is not None:
        p = protocol_mod.load(protocol_file)
        text = protocol_file.read_text(encoding="utf-8")
    else:
        text = packaged_protocol_text()
        p = protocol_mod.loads(text, source=f"hsastudy/protocols/{DEFAULT_PROTOCOL}")
    study_id = new_study_id()
    try:
        root.mkdir(parents=True, exist_ok=True)
        folder = StudyFolder(root)
        atomic_write_text(folder.protocol_path, stamped(text, study_id))
        for d, readme in ((folder.participants, PARTICIPANTS_README), (folder.results, None)):
            d.mkdir()
            atomic_write_text(d / "README.md", readme or RESULTS_README)
        (root / "templates").mkdir()
        write_templates(root / "templates", p.condition_names)
        layout = resources.files("hsastudy").joinpath(FOXGLOVE_LAYOUT).read_text("utf-8")
        atomic_write_text(root / FOXGLOVE_LAYOUT, layout)
        atomic_write_text(root / ".gitignore", GITIGNORE)
        atomic_write_text(root / "README.md", README.format(name=root.name, version=__version__))
        write_json(
            root / MARKER,
            {
                "format": 1,
                "study_id": study_id,
                "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                "hsastudy": __version__,
                "protocol": PROTOCOL_FILE,
            },
        )
    except OSError as exc:
        raise HsaStudyError(f"cannot make the study folder {root}: {exc.strerror}") from None
    return folder
