"""Input sources for a scheduled trial, and the synthetic demo study (orchestration only)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import as_completed
from pathlib import Path

from hsastudy.errors import HsaStudyError
from hsastudy.inputs.pilot import SyntheticPilot, participant_skill
from hsastudy.inputs.recorded import RecordedInput, check_recording_file
from hsastudy.logs.mcaplog import read_trial
from hsastudy.runner import pending_trials, run_trial
from hsastudy.study import streams
from hsastudy.study.protocol import Protocol
from hsastudy.study.schedule import participant_ids, participant_number, participant_schedule
from hsastudy.study.workspace import Workspace, read_json, write_json
from hsastudy.vocab import Outcome
from hsastudy.workers import worker_pool

DEMO_SEED = 2021


def synthetic_source(protocol: Protocol, participant: str, study_seed: int):
    """A factory of pilots for one synthetic participant (skill seeded by the participant)."""
    if not participant.startswith("S"):
        raise HsaStudyError(f"{participant} is a person: synthetic input is only for S.. ids")
    skill = participant_skill(protocol, study_seed, participant)

    def make(layout, row):
        return SyntheticPilot(protocol, layout, skill.for_trial(row["index"]), row["layout_seed"])

    return make


def recorded_source(protocol: Protocol, recording: Path):
    """A factory of replays of one recording, read once; each trial replays it from its start."""
    dt = protocol.control.dt_s
    check_recording_file(recording)
    if recording.suffix.lower() == ".csv":
        first = RecordedInput.from_csv(
            recording, dt, protocol.stylus.workspace_m, protocol.live.device_timeout_s
        )
    else:
        first = RecordedInput.from_log(read_trial(recording), dt)
    return lambda layout, row: RecordedInput(first.times, first.samples, dt, first.origin)


def _run_participant(args) -> tuple[str, int]:
    protocol, root, participant, study_seed = args
    ws = Workspace(root)
    make = synthetic_source(protocol, participant, study_seed)
    todo = pending_trials(ws, participant)
    for index in todo:
        run_trial(protocol, ws, participant, index, make)
    return participant, len(todo)


def answer_synthetic_surveys(protocol: Protocol, root: Path, trials, study_seed: int) -> int:
    """Every S.. participant answers TLX, post-condition and rankings from its own trials.

    trials: the analysis's trials table. Returns the number of questionnaires written.
    """
    from hsastudy.inputs.pilot_surveys import answer_surveys
    from hsastudy.study.surveys import SurveyStore

    store = SurveyStore(Workspace(root))
    haptic = {c.name: c.haptic for c in protocol.conditions}
    used = trials[trials["used"]]
    written = 0
    for pid, mine in used.groupby("participant"):
        if not str(pid).startswith("S"):
            continue
        per = {}
        for c in protocol.condition_names:
            sub = mine[mine["condition"] == c]
            ok = sub[sub["outcome"] == Outcome.SUCCESS]
            per[c] = {
                "crash_rate": float((sub["outcome"] == Outcome.CRASH).mean()) if len(sub) else 0,
                "disagreement": float(sub["disagreement"].mean()) if len(sub) else 0.0,
                "t_collision": float(sub["t_collision_s"].mean()) if len(sub) else 0.0,
                "v_avg": float(ok["v_avg_mps"].mean()) if len(ok) else float("nan"),
            }
        rng = streams.ANSWERS.generator(study_seed, participant=participant_number(pid))
        answers = answer_surveys(per, haptic, rng)
        extra = {"source": "synthetic (hsastudy.inputs.pilot_surveys)"}
        for kind in ("tlx", "post"):
            for c, values in answers[kind].items():
                if store.save(pid, kind, c, values, protocol.hash, extra=extra) != "unchanged":
                    written += 1
        if (
            store.save(pid, "rank", None, answers["rank"], protocol.hash, extra=extra)
            != "unchanged"
        ):
            written += 1
    return written


def run_synthetic_study(
    protocol: Protocol,
    root: Path,
    participants: int = 12,
    seed: int = DEMO_SEED,
    workers: int | None = None,
    progress: Callable[[str, int], None] | None = None,
) -> int:
    """Schedule (if needed) and fly every pending trial of S01..Snn in parallel processes.

    Returns the number of trials flown. Resumes: trials already complete are not re-run.
    """
    ws = Workspace(root)
    ids = participant_ids(participants, "S")
    schedules = [participant_schedule(protocol, pid, i, seed) for i, pid in enumerate(ids)]
    ws.save_schedules(schedules, force=False)
    jobs = [(protocol, root, pid, seed) for pid in ids]
    flown = 0
    with worker_pool(workers) as pool:
        futures = [pool.submit(_run_participant, job) for job in jobs]
        for fut in as_completed(futures):
            pid, n = fut.result()
            flown += n
            if progress:
                progress(pid, n)
    return flown


DEMO_MARKER = "demo.json"


def _claim_demo_folder(out_dir: Path, protocol: Protocol, participants: int, seed: int) -> None:
    """A demo resumes only the study it started: the same protocol, pilot, size and seed.

    Otherwise its finished participants would be kept (a participant who has flown is never
    changed) and analysed as if flown under this protocol."""
    what = {"protocol_hash": protocol.hash, "pilot_hash": protocol.pilot_hash,
            "participants": participants, "seed": seed}  # fmt: skip
    marker = out_dir / DEMO_MARKER
    if marker.exists():
        before = read_json(marker)
        if before != what:
            changed = ", ".join(k.replace("_hash", "") for k in what if before.get(k) != what[k])
            raise HsaStudyError(
                f"{out_dir} holds a demo study flown with another {changed}; give another "
                "--out, or remove that folder to fly it again"
            )
        return
    if (out_dir / "participants").exists() and any((out_dir / "participants").iterdir()):
        raise HsaStudyError(
            f"{out_dir}/participants holds a study this demo did not start (no {DEMO_MARKER}); "
            "give another --out, or remove that folder"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(marker, what)


def run_demo(
    protocol: Protocol,
    out_dir: Path,
    participants: int = 12,
    seed: int = DEMO_SEED,
    workers: int | None = None,
    progress: Callable[[str, int], None] | None = None,
) -> dict:
    """The whole synthetic study in out_dir: fly (resuming), questionnaires, analysis, figures.

    Logs go to out_dir/participants/, tables to out_dir/, the paper's figures to
    out_dir/figures/ and the report to out_dir/report.html. Returns {"flown", "summary"}.
    """
    from hsastudy.analysis.analyze import analyse
    from hsastudy.analysis.paper import draw_paper_figures
    from hsastudy.analysis.report import write_report
    from hsastudy.analysis.trial_table import collect_trials
    from hsastudy.batch import predictive

    root = out_dir / "participants"
    _claim_demo_folder(out_dir, protocol, participants, seed)
    flown = run_synthetic_study(protocol, root, participants, seed, workers, progress)
    trials, _ = collect_trials(root, out_dir / ".cache" / "metrics.json")
    answer_synthetic_surveys(protocol, root, trials, seed)
    # (the shipped posterior predictive only where it was computed for this protocol, pilot
    # and engine: otherwise replication.csv's pp columns are empty and say why)
    applies = predictive.check(protocol)
    summary = analyse(root, out_dir, list(protocol.condition_names), predictive=applies)
    draw_paper_figures(out_dir, out_dir / "figures", "synthetic")
    write_report(summary, out_dir / "figures", out_dir / "report.html", "synthetic")
    return {"flown": flown, "summary": summary}
