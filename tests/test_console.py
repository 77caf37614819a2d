"""The operator's status console: the board holds what the log holds, the plain lines say what
happened, and a terminal shows the trial while it flies."""

import dataclasses
import os
import pty
import re
import select
import subprocess
import sys

from hsastudy.board import Snapshot, StatusBoard, StatusSink, TrialInfo
from hsastudy.cli.console import TrialLines
from hsastudy.demo import synthetic_source
from hsastudy.engine import engines, sim
from hsastudy.records import Event
from hsastudy.study.layout import generate_layout
from hsastudy.vocab import EventKind
from tests.helpers import short_trial_study

INFO = TrialInfo("S03", 5, 16, 2, "HSA", 1, 4, 300.0, "live")


def snap(**kw) -> Snapshot:
    base = dict(trial=1, t_s=0.0, inspected=0, contacts=0, wall_contacts=0, paused=False,
                pauses=0, ended=False, outcome="", wall_s=0.0, sample_age_s=0.001, accepted=0,
                rejected=0, lost=0, link_wall_s=0.0, overruns=0, ticks=0, x_m=1.0, y_m=2.0,
                yaw_rad=0.0, inspected_mask=0, shown=0, closing=False, key_presses=0,
                key_down=False, view_fps=0.0, view_state=0, foreign=0)  # fmt: skip
    return Snapshot(**{**base, **kw})


def test_plain_lines_say_each_event_once_with_its_own_clock():
    """Two inspections and a contact inside one poll of a board were one line with the later
    clock; a line per event cannot merge them."""
    said = []
    lines = TrialLines(INFO, said.append)
    for event in (
        Event(0.0, EventKind.TRIAL_START),
        Event(2.98, EventKind.INSPECT, {"target": 2}),
        Event(3.0, EventKind.CONTACT_BEGIN),
        Event(3.01, EventKind.FILTER_INFEASIBLE, {"h_min": -1e-4}),
        Event(3.02, EventKind.INSPECT, {"target": 0, "source": "keyboard"}),
        Event(3.5, EventKind.CONTACT_END),
        Event(4.0, EventKind.DEVICE_LOST, {"wall_s": 9.0}),
        Event(4.0, EventKind.DEVICE_REGAINED, {"wall_s": 9.5}),
        Event(30.0, EventKind.TRIAL_END, {"outcome": "timeout"}),
    ):
        lines.event(event)
    assert said == [
        "S03 trial 5/16 [   0.00 s] started: the first velocity command",
        "S03 trial 5/16 [   2.98 s] target inspected: targets 1/4",
        "S03 trial 5/16 [   3.00 s] trunk contact 1 begins",
        "S03 trial 5/16 [   3.02 s] target inspected (space bar): targets 2/4",
        "S03 trial 5/16 [   3.50 s] trunk contact 1 ends",
        "S03 trial 5/16 [   4.00 s] device lost: trial paused, force zero, UAV holding position",
        "S03 trial 5/16 [   4.00 s] device regained: trial resumed",
        "S03 trial 5/16 [  30.00 s] ended: timeout, targets 2/4, 1 trunk contacts, 0 wall "
        "contacts, 1 braking ticks",
    ]


def test_the_board_ends_a_trial_holding_what_its_events_say(protocol):
    """Fly a synthetic trial with the status sink beside a recorder: the board's counts are the
    events' counts and its clock the last tick's."""
    layout = generate_layout(11, protocol)
    row = {"index": 1, "layout_seed": 11, "condition": "NA"}
    source = synthetic_source(protocol, "S02", 3)(layout, row)
    engine = engines.make_engine(protocol, layout, protocol.condition("NA"))

    class Recorder:
        def __init__(self):
            self.events, self.last = [], None

        def tick(self, tick, extra=None):
            self.last = tick

        def event(self, event):
            self.events.append(event)

    board, rec = StatusBoard(), Recorder()
    try:
        gen = board.begin_trial()
        outcome = sim.fly(engine, source, (StatusSink(board), rec))
        s = board.read()
    finally:
        board.close()
    kinds = [e.kind for e in rec.events]
    assert s.trial == gen == 1 and s.ended and s.outcome == outcome
    assert s.t_s == rec.last.t_s and s.inspected == len(rec.last.inspected)
    assert s.contacts == kinds.count("contact_begin")
    assert s.wall_contacts == kinds.count("wall_contact_begin")
    assert s.ticks == engine.tick_index
    assert (s.x_m, s.y_m, s.yaw_rad) == (*rec.last.pos_m, rec.last.yaw_rad)
    assert s.inspected_targets == sorted(rec.last.inspected)


def test_a_terminal_shows_participant_clock_and_targets_while_the_trial_flies(
    protocol_with, tmp_path, monkeypatch
):
    """`hsastudy run --realtime` on a pseudo-terminal: the panel (participant, clock, targets)
    is on the screen while the trial flies (its clock reads mid-trial times, by the trial's own
    clock: no wall-clock claim), and the result line comes after it."""
    short_trial_study(protocol_with, monkeypatch, timeout_s=4.0)
    main, child = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hsastudy", "run", "S01", "--realtime"],
        stdin=child,
        stdout=child,
        stderr=child,
        env={**os.environ, "COLUMNS": "120", "TERM": "xterm"},
    )
    os.close(child)
    seen = b""
    while True:  # everything it writes, until it has exited and the terminal is drained
        ready, _, _ = select.select([main], [], [], 1.0)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        try:
            chunk = os.read(main, 65536)
        except OSError:  # the other side closed
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=60)
    os.close(main)
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", seen.decode(errors="replace"))  # no colours
    assert proc.returncode == 0, text
    assert "participant" in text and "targets" in text, text
    assert "S01" in text and "clock" in text and "/4" in text
    assert "of 300" not in text and "s of 4 s" in text  # the clock against this protocol's limit
    clocks = [float(c) for c in re.findall(r"(\d+\.\d) s of 4 s", text)]
    assert any(0.0 < c < 3.0 for c in clocks), clocks  # shown while the 4 s trial flew
    assert clocks == sorted(clocks)  # and it kept up with it
    assert text.index("participant") < text.index("S01 trial 1:")  # result after the panel


def test_snapshot_fields_are_the_boards_slots():
    from hsastudy.board import SLOTS

    assert [f.name for f in dataclasses.fields(Snapshot)] == list(SLOTS)
