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
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.surveys import SurveyStore, import_rows, read_import, validate_ranking
from hsastudy.study.workspace import Workspace
from tests.helpers import PROTOCOL_PATH, run_cli


def _pty_session(args, answers, timeout=240):
    """Run the CLI on a pseudo-terminal, typing each answer after a prompt appears, until it
    has exited (timeout: a guard for a loaded machine's start-up, not a timing claim)."""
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
    proc.wait(timeout=60)
    os.close(master)
    screen = re.sub(r"\x1b\[[0-9;]*m", "", seen.decode(errors="replace"))  # colours off
    return proc.returncode, " ".join(screen.split())


def _scheduled(protocol, root, pid="P07", position=0):
    """A participant with a schedule (answers exist only for scheduled participants)."""
    ws = Workspace(root)
    ws.save_schedules([participant_schedule(protocol, pid, position, 7)], force=False)
    return ws.read_schedule(pid)


def test_interactive_tlx_reasks_bad_values_and_stores_what_was_confirmed(protocol, tmp_path):
    root = tmp_path / "participants"
    schedule = _scheduled(protocol, root)
    block2 = schedule["block_order"][1]
    answers = ["-5", "101", "abc", "", "55", "20", "35", "40", "60", "30", "n"]
    answers += ["50", "25", "35", "40", "60", "30", "y"]
    args = ["survey", "tlx", "P07", "--block", "2", "--root", str(root)]
    code, screen = _pty_session([*args, "--protocol", str(PROTOCOL_PATH)], answers)
    assert code == 0, screen
    for why in (
        "-5 is outside 0-100",
        "101 is outside 0-100",
        "'abc' is not a number",
        "empty: a value 0-100 is needed",
    ):
        assert why in screen
    # The participant may read the screen: it names the block, never the condition.
    assert "block 2 of 4" in screen
    assert not {c for c in protocol.condition_names if re.search(rf"\b{c}\b", screen)}
    stored = json.loads((root / "P07" / "surveys" / f"tlx_{block2}.json").read_text())
    assert stored["answers"] == {
        "mental": 50,
        "physical": 25,
        "temporal": 35,
        "performance": 40,
        "effort": 60,
        "frustration": 30,
    }
    assert stored["variant"] == "raw" and stored["block"] == 2 and stored["condition"] == block2
    # An answer stored already is refused before a single question is asked.
    code, screen = _pty_session([*args, "--protocol", str(PROTOCOL_PATH)], [])
    assert code == 2 and "already has a tlx answer" in screen and "--replace" in screen
    assert "Mental Demand" not in screen


def test_q6_is_asked_after_every_condition(protocol, tmp_path):
    """Blinding: asking Q6 only where there was feedback would tell the conditions apart."""
    root = tmp_path / "participants"
    _scheduled(protocol, root)
    common = ["--root", root, "--protocol", PROTOCOL_PATH]
    res = run_cli("survey", "post", "P07", "-c", "NA", "--values", "60,55,70,50,65,40", *common)
    assert res.exit_code == 0, res.stderr
    res = run_cli("survey", "post", "P07", "-c", "SA", "--values", "60,55,70,50,65,", *common)
    assert res.exit_code == 0, res.stderr
    store = SurveyStore(Workspace(root))
    assert store.load("P07", "post", "NA")["answers"]["q6"] == 40
    assert store.load("P07", "post", "SA")["answers"]["q6"] is None  # did not feel any
    f = _write(
        tmp_path / "post.csv",
        "participant,condition,q1,q2,q3,q4,q5,q6\nP07,HSA,50,50,50,50,50,70\n"
        "P07,HSC,50,50,50,50,50,\n",
    )
    kind, rows = read_import(f, protocol)
    assert [r["values"]["q6"] for r in rows] == [70, None]


def test_an_unscheduled_id_is_refused_and_nothing_is_written(protocol, tmp_path):
    root = tmp_path / "participants"
    _scheduled(protocol, root, "P01")
    res = run_cli(
        "survey", "tlx", "P77", "-c", "HSA", "--values", "50,20,30,40,50,60", "--root", root
    )
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "P77 has no schedule" in res.stderr and "scheduled: P01" in res.stderr
    assert not (root / "P77").exists()
    f = _write(
        tmp_path / "tlx.csv",
        "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
        "P01,NA,50,20,30,40,50,60\nP77,NA,50,20,30,40,50,60\n",
    )
    kind, rows = read_import(f, protocol)
    with pytest.raises(HsaStudyError, match="row 3: P77 has no schedule"):
        import_rows(SurveyStore(Workspace(root)), kind, rows, protocol.hash, False)
    assert not (root / "P01" / "surveys").exists()  # all or nothing
    res = run_cli("run", "P77", "--root", root)
    assert res.exit_code == 2 and "P77 has no schedule" in res.stderr


def _write(path, text, encoding="utf-8"):
    path.write_text(text, encoding=encoding)
    return path


def test_import_is_all_or_nothing_and_names_the_cell(protocol, tmp_path):
    store = SurveyStore(Workspace(tmp_path))
    for i, pid in enumerate(("P01", "P02")):
        _scheduled(protocol, tmp_path, pid, i)
    bad = _write(
        tmp_path / "tlx.csv",
        "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
        "P01,NA,50,20,30,40,50,60\n"
        "P02,HSA,50,20,30,abc,50,60\n",
    )
    with pytest.raises(HsaStudyError, match="row 3, column performance"):
        read_import(bad, protocol)
    assert not list(tmp_path.rglob("surveys/*.json"))  # nothing written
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
    with pytest.raises(HsaStudyError, match="already has a different") as info:
        import_rows(store, kind, changed, protocol.hash, False)
    assert info.value.remedy == "replace"
    assert store.load("P01", "tlx", "NA")["answers"]["mental"] == 50
    import_rows(store, kind, changed, protocol.hash, True)
    rec = store.load("P01", "tlx", "NA")
    assert rec["answers"]["mental"] == 99 and rec["history"][0]["answers"]["mental"] == 50


@pytest.mark.parametrize(
    ("row", "needle"),
    [
        (
            "P01,NA,50,20,30,40,50,60,99",
            "row 2, column frustration: 9 cells where the header has 8",
        ),
        ("P01,NA,50,20,30,40,50", "row 2, column frustration: 7 cells where the header has 8"),
    ],
)
def test_import_rejects_rows_with_too_many_or_too_few_cells(protocol, tmp_path, row, needle):
    head = "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
    f = _write(tmp_path / "tlx.csv", head + row + "\n")
    with pytest.raises(HsaStudyError, match=needle):
        read_import(f, protocol)


def test_import_reads_a_bom_and_refuses_latin_1_in_one_line(protocol, tmp_path):
    head = "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
    bom = _write(tmp_path / "bom.csv", "\ufeff" + head + "P01,NA,50,20,30,40,50,60\n")
    assert read_import(bom, protocol)[0] == "tlx"
    latin = _write(tmp_path / "l1.csv", head + "P01,NA,50,20,30,40,50,60\n# été\n", "latin-1")
    res = run_cli("survey", "import", latin, "--root", tmp_path)
    assert res.exit_code == 2 and "not UTF-8" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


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
    schedule = _scheduled(protocol, tmp_path, "P01")
    common = ["--root", tmp_path, "--protocol", PROTOCOL_PATH]
    res = run_cli(
        "survey",
        "rank",
        "P01",
        "--values",
        "HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,SA,HSC,NA;HSA,HSA,SA,NA",
        *common,
    )
    assert res.exit_code == 2 and "not an order" in res.stderr and "Traceback" not in res.stderr
    # By block numbers, as the participant knows them: block 3 best, then 1, 4, 2.
    res = run_cli("survey", "rank", "P01", "--values", ";".join(["3,1,4,2"] * 5), *common)
    assert res.exit_code == 0, res.stderr
    order = schedule["block_order"]
    stored = SurveyStore(Workspace(tmp_path)).load("P01", "rank")["answers"]
    assert stored["favourite"] == [order[2], order[0], order[3], order[1]]


@pytest.mark.parametrize("bad", ["inf", "1e400", "nan", "-inf"])
def test_infinite_and_overflowing_values_are_refused_on_their_line(protocol, tmp_path, bad):
    """#25 failure 5: these ended in an OverflowError traceback and lost what was typed."""
    common = ["--root", tmp_path, "--protocol", PROTOCOL_PATH]
    _scheduled(protocol, tmp_path, "P01")
    for kind, values in (("tlx", f"50,{bad},30,40,50,60"), ("post", f"60,55,{bad},50,65,40")):
        res = run_cli("survey", kind, "P01", "-c", "NA", "--values", values, *common)
        assert res.exit_code == 2 and "not a finite number" in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and res.exception.code == 2
    head = "participant,condition,mental,physical,temporal,performance,effort,frustration\n"
    f = _write(
        tmp_path / "tlx.csv", head + "P01,NA,50,20,30,40,50,60\n" + f"P01,SA,1,2,3,{bad},5,6\n"
    )
    res = run_cli("survey", "import", f, *common)
    assert res.exit_code == 2 and "row 3, column performance" in res.stderr, res.stderr
    assert not (tmp_path / "P01" / "surveys" / "tlx_NA.json").exists()  # all or nothing


def test_inf_at_the_prompt_is_asked_again(protocol, tmp_path):
    _scheduled(protocol, tmp_path, "P07")
    args = ["survey", "tlx", "P07", "--block", "1", "--root", str(tmp_path)]
    answers = ["inf", "1e400", "50", "20", "30", "40", "50", "nan", "60", "y"]
    code, screen = _pty_session([*args, "--protocol", str(PROTOCOL_PATH)], answers)
    assert code == 0, screen
    assert "inf is not a finite number" in screen and "1e400 is not a finite number" in screen
    assert "Traceback" not in screen
    stored = SurveyStore(Workspace(tmp_path)).load("P07", "tlx", _block_condition(tmp_path, 1))
    assert list(stored["answers"].values()) == [50, 20, 30, 40, 50, 60]


def _block_condition(root, block):
    return Workspace(root).read_schedule("P07")["block_order"][block - 1]


def test_parallel_replacements_all_land_in_the_history(protocol, tmp_path):
    """#25 failure 5: twelve parallel --replace runs all said "replaced", 4 answers were lost."""
    _scheduled(protocol, tmp_path, "P01")
    common = ["--root", str(tmp_path), "--protocol", str(PROTOCOL_PATH)]
    base = [sys.executable, "-m", "hsastudy", "survey", "tlx", "P01", "-c", "NA", *common]
    first = subprocess.run([*base, "--values", "0,0,0,0,0,0"], capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    procs = [
        subprocess.Popen(
            [*base, "--replace", "--values", f"{v},1,2,3,4,5"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for v in range(10, 22)
    ]
    for p in procs:
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0 and "replaced" in stdout, stderr
    stored = SurveyStore(Workspace(tmp_path)).load("P01", "tlx", "NA")
    seen = [h["answers"]["mental"] for h in stored["history"]] + [stored["answers"]["mental"]]
    assert len(stored["history"]) == 12
    assert sorted(seen) == [0, *range(10, 22)]  # every answer, none twice


def test_a_bad_ranking_at_the_prompt_names_no_condition(protocol, tmp_path):
    """Blinding: "not an order of NA, HSC, SA, HSA" told the participant the conditions."""
    _scheduled(protocol, tmp_path, "P07")
    args = ["survey", "rank", "P07", "--root", str(tmp_path), "--protocol", str(PROTOCOL_PATH)]
    answers = ["4,3,2", "1,1,2,3", "x", *["3,1,4,2"] * 5, "y"]
    code, screen = _pty_session(args, answers)
    assert code == 0, screen
    assert screen.count("give the blocks 1-4 from best to worst") == 3
    assert not {c for c in protocol.condition_names if re.search(rf"\b{c}\b", screen)}


def test_a_score_is_a_whole_number_written_in_digits():
    """float() also reads "1_0" (10), full-width digits and "1e-400" (0): an answer file with
    them was imported as those numbers; every whole 0-100 in digits reads as itself."""
    from hsastudy.study.surveys import parse_score

    for n in range(101):
        assert parse_score(str(n)) == parse_score(f" {n}.0 ") == n
    for junk in ("1_0", "\uff15", "1e-400", "1e2", "0x10", "5.5", "+5", "٣"):
        with pytest.raises(ValueError):
            parse_score(junk)
