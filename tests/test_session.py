"""`hsastudy session`: the paper's procedure in order, recorded step by step, resumable after a
SIGKILL with nothing done twice and nothing missing."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from hsastudy.logs.mcaplog import read_trial
from hsastudy.procedure import Journal, StepKind, steps
from hsastudy.study.schedule import participant_schedule
from hsastudy.study.surveys import RANK_CRITERIA, SurveyStore, ranking_complete
from hsastudy.study.workspace import Workspace
from hsastudy.vocab import AttemptStatus
from tests.helpers import run_cli


def test_the_steps_are_the_papers_procedure_in_the_schedules_order(protocol):
    schedule = participant_schedule(protocol, "S03", 2, 7)
    all_steps = steps(schedule)
    kinds = [s.kind for s in all_steps]
    assert kinds[:3] == [StepKind.CONSENT, StepKind.INSTRUCTION, StepKind.PRACTICE]
    assert kinds[-1] == StepKind.RANKING
    trials = [s.trial for s in all_steps if s.kind is StepKind.TRIAL]
    assert trials == [t["index"] for t in schedule["trials"]]  # 16, as scheduled
    assert len(trials) == 16
    # after each block's trials: its TLX, then its post-condition survey, for its condition
    for block, condition in enumerate(schedule["block_order"], start=1):
        mine = [i for i, s in enumerate(all_steps) if s.block == block]
        kinds_here = [all_steps[i].kind for i in mine]
        assert kinds_here == [StepKind.TRIAL] * 4 + [StepKind.TLX, StepKind.POST]
        assert mine == list(range(mine[0], mine[0] + 6))  # one block after the other
        assert {all_steps[i].condition for i in mine} == {condition}
        for i in mine:  # never named ("SA" is in "NASA-TLX": as a word)
            assert not re.search(rf"\b{condition}\b", all_steps[i].describe(4))


def test_the_journal_survives_a_line_torn_by_a_kill(tmp_path):
    path = tmp_path / "session.jsonl"
    journal = Journal(path)
    journal.record("consent", "consent", answer="yes")
    with open(path, "a") as f:
        f.write('{"step": "instruction", "wh')  # killed mid-line
    again = Journal(path)
    assert again.consent() is True and not again.done("instruction")
    again.record("instruction", "done")
    third = Journal(path)
    assert third.done("instruction") and len(third.entries) == 2
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[1])["step"] == "instruction"  # torn one gone
    path.write_text('{"step": "a", "what": "done"}\nnot json\n{"step": "b", "what": "done"}\n')
    with pytest.raises(Exception, match="line 2"):
        Journal(path)


def test_a_ranking_is_complete_only_with_every_criterion():
    one = {"answers": {"favourite": ["HSA", "SA", "HSC", "NA"]}}
    assert not ranking_complete(one) and not ranking_complete(None)
    every = {"answers": {c: ["HSA", "SA", "HSC", "NA"] for c in RANK_CRITERIA}}
    assert ranking_complete(every)


def _session(study, participant):
    """`hsastudy session ID --input synthetic` with stdin closed and stdout a pipe."""
    return subprocess.Popen(
        [sys.executable, "-m", "hsastudy", "session", participant, "--input", "synthetic"],
        cwd=study,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize(
    "keys",
    [
        pytest.param(
            {"design__trials_per_condition": 1, "trial__practice_s": 20.0}, id="one-per-block"
        ),
        pytest.param({}, marks=pytest.mark.slow, id="shipped"),  # 16 trials: minutes
    ],
)
def test_session_killed_during_block_2_resumes_with_nothing_twice_and_nothing_missing(
    tmp_path, protocol_with, keys
):
    """In a fresh study, `session S01 --input synthetic` with stdin closed, killed with SIGKILL
    while block 2's first trial flies, and run again: consent to ranking, nothing twice."""
    study = tmp_path / "s"
    if keys:
        assert run_cli("init", study, "--protocol", protocol_with(**keys)).exit_code == 0
    else:
        assert run_cli("init", study).exit_code == 0  # the shipped protocol
    assert (
        run_cli(
            "schedule", "--participants", "1", "--prefix", "S", "--seed", "1", "--study", study
        ).exit_code
        == 0
    )
    ws = Workspace(study / "participants")
    schedule = ws.read_schedule("S01")
    second = [t["index"] for t in schedule["trials"] if t["block"] == 2]
    later = [t["index"] for t in schedule["trials"] if t["block"] >= 2]
    proc = _session(study, "S01")
    seen = []
    for line in proc.stdout:  # until the block's trial has started flying
        seen.append(line)
        if f"trial {second[0]}/{len(schedule['trials'])} [" in line:
            break
    else:
        pytest.fail("the session ended before block 2: " + "".join(seen) + proc.stderr.read())
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    again = _session(study, "S01")
    out, errs = again.communicate(timeout=900)
    assert again.returncode == 0, out + errs
    assert "the session is complete" in out
    assert "informed consent" not in out and "practice flight" not in out  # not done twice

    attempts = run_cli("status", "S01", "--study", study)
    assert attempts.exit_code == 0
    journal = Journal(ws.participant_dir("S01") / "session.jsonl")
    done = [e["step"] for e in journal.entries if e["what"] in ("done", "consent")]
    expected = [s.key for s in steps(schedule)]
    assert sorted(done) == sorted(expected) and len(done) == len(set(done))
    # one practice flight, one complete attempt of each trial (the killed one kept as it was)
    practice = sorted((ws.participant_dir("S01") / "practice").glob("*.mcap"))
    assert [p.name for p in practice] == ["t00_practice_a1.mcap"]
    logs = sorted(ws.trials_dir("S01").glob("*.mcap"))
    complete, killed = {}, []
    for path in logs:
        log = read_trial(path, with_ticks=False)
        if log.complete:
            complete.setdefault(log.trial["trial"], []).append(path.name)
        else:  # the trial flying when the kill came: block 2's first, or (a synthetic trial
            # flies faster than real time, more so on an idle machine) one after it
            assert log.trial["trial"] in later, (log.trial["trial"], later)
            killed.append(path.name)
    assert len(killed) <= 1
    n = len(schedule["trials"])
    assert sorted(complete) == list(range(1, n + 1)) and all(len(v) == 1 for v in complete.values())
    # in the schedule's order
    flown = sorted(logs, key=lambda p: p.stat().st_mtime_ns)
    order = [read_trial(p, with_ticks=False).trial["trial"] for p in flown]
    assert [t for i, t in enumerate(order) if t not in order[:i]] == [
        t["index"] for t in schedule["trials"]
    ]
    # a TLX and a post-condition answer for each block, none replaced; the ranking, complete
    for condition in schedule["block_order"]:
        for kind in ("tlx", "post"):
            record = json.loads(
                (ws.participant_dir("S01") / "surveys" / f"{kind}_{condition}.json").read_text()
            )
            assert (
                record["history"] == []
                and record["block"] == schedule["block_order"].index(condition) + 1
            )
    rank = json.loads((ws.participant_dir("S01") / "surveys" / "rank.json").read_text())
    assert ranking_complete(rank)
    # the practice flight is never analysed
    kinds = ["--synthetic"] if "--synthetic" in run_cli("analyze", "--help").stdout else []
    res = run_cli("analyze", *kinds, "--study", study)
    assert res.exit_code == 0, res.stderr
    table = (study / "results" / "trials.csv").read_text().splitlines()
    assert not any("practice" in row for row in table)
    used = [row for row in table[1:] if ",complete,True," in row]
    assert len(used) == n
    excluded = [row for row in table[1:] if f",{AttemptStatus.INCOMPLETE}," in row]
    assert len(excluded) == len(killed) and all(",False," in row for row in excluded)


def test_status_counts_a_ranking_complete_only_with_every_criterion(tmp_path, protocol):
    study = tmp_path / "s"
    assert run_cli("init", study).exit_code == 0
    assert (
        run_cli("schedule", "--participants", "1", "--prefix", "S", "--study", study).exit_code == 0
    )
    store = SurveyStore(Workspace(study / "participants"))
    order = ["HSA", "SA", "HSC", "NA"]
    store.save("S01", "rank", None, {"favourite": order}, protocol.hash)
    res = run_cli("status", "--study", study)
    assert res.exit_code == 0 and "rank (1 of 5" in res.stdout.replace("\n", " ")


def test_a_live_session_records_consent_refused_and_stops_with_nothing_flown(tmp_path):
    from tests.helpers import free_port

    study = tmp_path / "s"
    assert run_cli("init", study).exit_code == 0
    assert run_cli("schedule", "--participants", "1", "--study", study).exit_code == 0
    device = f"udp://127.0.0.1:{free_port()}"
    res = run_cli("session", "P01", "--device", device, "--study", study, input="maybe\nn\n")
    assert res.exit_code == 1 and "consent not given" in res.stdout
    journal = Journal(study / "participants" / "P01" / "session.jsonl")
    [entry] = journal.entries
    assert entry["step"] == "consent" and entry["answer"] == "no" and entry["at"]
    assert set(entry) == {"step", "what", "answer", "at"}  # no names: nothing else is kept
    # stdin closed: one line, exit 2, nothing recorded beyond what was answered
    closed = run_cli("session", "P01", "--device", device, "--study", study, input="")
    assert closed.exit_code == 2 and "input ended" in closed.stderr
    assert "Traceback" not in closed.stderr + closed.stdout
    assert len(Journal(journal.path).entries) == 1
    # skipping needs a reason, and is recorded
    assert run_cli("session", "P01", "--skip", "practice", "--study", study).exit_code == 2
    res = run_cli("session", "P01", "--skip", "practice", "--reason", "device fault",
                  "--study", study)  # fmt: skip
    assert res.exit_code == 0
    assert Journal(journal.path).skipped("practice") == "device fault"
    assert (
        run_cli("session", "P01", "--skip", "trial-99", "--reason", "x", "--study", study).exit_code
        == 2
    )


def test_a_persons_consent_is_always_asked_and_never_skipped(tmp_path):
    """A declined consent was overridden by `--skip consent`, and a person's session flown from
    a recording recorded "consent: yes" without asking."""
    study = tmp_path / "s"
    assert run_cli("init", study).exit_code == 0
    assert run_cli("schedule", "--participants", "1", "--study", study).exit_code == 0
    journal = study / "participants" / "P01" / "session.jsonl"
    res = run_cli("session", "P01", "--skip", "consent", "--reason", "x", "--study", study)
    assert res.exit_code == 2 and "informed consent cannot be skipped" in res.stderr
    assert not journal.exists()
    recording = tmp_path / "rec.csv"
    recording.write_text("t_s,x_m,y_m,z_m,buttons\n0,0,0,0,0\n0.01,0,0,0,0\n")
    common = ["--input", "recorded", "--recording", recording, "--study", study]
    closed = run_cli("session", "P01", *common, input="")
    assert closed.exit_code == 2 and "input ended" in closed.stderr
    assert not journal.exists()  # nothing recorded: not asked, not answered
    refused = run_cli("session", "P01", *common, input="n\n")
    assert refused.exit_code == 1 and "consent not given" in refused.stdout
    assert [e["answer"] for e in Journal(journal).entries] == ["no"]
    assert not (study / "participants" / "P01" / "trials").exists()


def test_a_partial_ranking_is_completed_by_the_session_and_kept_in_the_history(tmp_path, protocol):
    """A ranking with 1 of 5 criteria (imported) blocked the session's last step: "already has a
    different rank answer"."""
    study = tmp_path / "s"
    assert run_cli("init", study).exit_code == 0
    assert (
        run_cli("schedule", "--participants", "1", "--prefix", "S", "--study", study).exit_code == 0
    )
    ws = Workspace(study / "participants")
    journal = Journal(ws.participant_dir("S01") / "session.jsonl")
    psteps = steps(ws.read_schedule("S01"))
    for step in psteps[:-1]:  # every step but the ranking, as if stuck and skipped
        journal.record(step.key, "skipped", reason="test")
    store = SurveyStore(ws)
    store.save("S01", "rank", None, {"favourite": ["HSA", "SA", "HSC", "NA"]}, protocol.hash)
    res = run_cli("session", "S01", "--study", study, input="")
    assert res.exit_code == 0, res.stdout + res.stderr
    record = store.load("S01", "rank")
    assert ranking_complete(record) and record["answers"]["favourite"] == ["HSA", "SA", "HSC", "NA"]
    assert [h["answers"] for h in record["history"]] == [{"favourite": ["HSA", "SA", "HSC", "NA"]}]
