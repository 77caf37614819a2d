"""Questionnaires: interactive entry through a pty, all-or-nothing import, validation."""

import json
import os
import pty
import re
import select
import subprocess
import sys
import time

import pytest

from hsastudy.errors import HsaStudyError
from hsastudy.surveys import SurveyStore, import_rows, read_import, validate_ranking
from hsastudy.workspace import Workspace

from .conftest import PROTOCOL_PATH, run_cli


def _pty_session(args, answers, timeout=30):
    """Run the CLI on a pseudo-terminal, typing each answer after a prompt appears."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hsastudy", *args],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        close_fds=True,
    )
    os.close(slave)
    seen, pending = b"", list(answers)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r, _, _ = select.select([master], [], [], 0.2)
        if r:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            seen += chunk
            if pending and seen.rstrip().endswith((b":", b"]")):
                os.write(master, (pending.pop(0) + "\n").encode())
        elif proc.poll() is not None:
            break
    proc.wait(timeout=5)
    os.close(master)
    screen = re.sub(r"\x1b\[[0-9;]*m", "", seen.decode(errors="replace"))  # colours off
    return proc.returncode, " ".join(screen.split())


def test_interactive_tlx_reasks_bad_values_and_stores_what_was_confirmed(tmp_path):
    root = tmp_path / "participants"
    answers = [
        "-5",
        "101",
        "abc",
        "",
        "55",
        "20",
        "35",
        "40",
        "60",
        "30",
        "n",
        "50",
        "25",
        "35",
        "40",
        "60",
        "30",
        "y",
    ]
    code, screen = _pty_session(
        [
            "survey",
            "tlx",
            "P07",
            "--condition",
            "HSA",
            "--root",
            str(root),
            "--protocol",
            str(PROTOCOL_PATH),
        ],
        answers,
    )
    assert code == 0, screen
    for why in (
        "-5 is outside 0-100",
        "101 is outside 0-100",
        "'abc' is not a number",
        "empty: a value 0-100 is needed",
    ):
        assert why in screen
    stored = json.loads((root / "P07" / "surveys" / "tlx_HSA.json").read_text())
    assert stored["answers"] == {
        "mental": 50,
        "physical": 25,
        "temporal": 35,
        "performance": 40,
        "effort": 60,
        "frustration": 30,
    }
    assert stored["variant"] == "raw"


def _write(path, text):
    path.write_text(text)
    return path


def test_import_is_all_or_nothing_and_names_the_cell(protocol, tmp_path):
    store = SurveyStore(Workspace(tmp_path))
    bad = _write(
        tmp_path / "tlx.csv",
        "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
        "P01,NA,50,20,30,40,50,60\n"
        "P02,HSA,50,20,30,abc,50,60\n",
    )
    with pytest.raises(HsaStudyError, match="row 3, column performance"):
        read_import(bad, protocol)
    assert not list(tmp_path.rglob("*.json"))  # nothing written
    good = _write(
        tmp_path / "tlx2.csv",
        "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
        "P01,NA,50,20,30,40,50,60\n"
        "P02,HSA,50,20,30,45,50,60\n",
    )
    kind, rows = read_import(good, protocol)
    assert kind == "tlx" and rows[0]["condition"] == "NA"  # NA is the condition, not missing
    assert import_rows(store, kind, rows, protocol.hash, False)["written"] == 2
    assert import_rows(store, kind, rows, protocol.hash, False) == {
        "written": 0,
        "unchanged": 2,
        "replaced": 0,
    }  # idempotent
    changed = [{**rows[0], "values": {**rows[0]["values"], "mental": 99}}, rows[1]]
    with pytest.raises(HsaStudyError, match="--replace"):
        import_rows(store, kind, changed, protocol.hash, False)
    assert store.load("P01", "tlx", "NA")["answers"]["mental"] == 50
    import_rows(store, kind, changed, protocol.hash, True)
    rec = store.load("P01", "tlx", "NA")
    assert rec["answers"]["mental"] == 99 and rec["history"][0]["answers"]["mental"] == 50


def test_ranking_must_be_a_permutation(protocol, tmp_path):
    conds = protocol.condition_names
    assert validate_ranking(["HSA", "SA", "HSC", "NA"], conds) == ["HSA", "SA", "HSC", "NA"]
    for bad in (["HSA", "SA", "NA", "NA"], ["HSA", "SA", "HSC"], ["HSA", "SA", "HSC", "XX"]):
        with pytest.raises(ValueError, match="not an order"):
            validate_ranking(bad, conds)
    f = _write(
        tmp_path / "rank.csv",
        "participant,criterion,first,second,third,fourth\nP01,favourite,HSA,SA,SA,NA\n",
    )
    with pytest.raises(HsaStudyError, match="row 2, column first..fourth"):
        read_import(f, protocol)
    res = run_cli(
        "survey",
        "rank",
        "P01",
        "--values",
        "HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,HSA,SA,NA",
        "--root",
        tmp_path,
        "--protocol",
        PROTOCOL_PATH,
    )
    assert res.exit_code == 2 and "not an order" in res.stderr and "Traceback" not in res.stderr


def test_q6_only_with_haptic_feedback(protocol, tmp_path):
    f = _write(
        tmp_path / "post.csv",
        "participant,condition,q1,q2,q3,q4,q5,q6\n"
        "P01,HSA,50,50,50,50,50,70\nP01,NA,50,50,50,50,50,70\n",
    )
    with pytest.raises(HsaStudyError, match="row 3, column q6"):
        read_import(f, protocol)
