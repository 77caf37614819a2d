"""Power by simulation: the metrics-only study is the logged study, Wilson intervals, and
the same numbers on a local cluster, on a scheduler and workers on loopback, and after a worker
is killed mid-run."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from hsastudy.analysis.analyze import participant_means, task_statistics
from hsastudy.analysis.trial_table import collect_trials
from hsastudy.batch.power import batch_findings, effects, run_power, wilson
from hsastudy.batch.simulate import fly_study
from hsastudy.demo import run_synthetic_study
from tests.helpers import free_port


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (8, 10), (20, 20), (61, 100)])
def test_wilson_matches_statsmodels(k, n):
    from statsmodels.stats.proportion import proportion_confint

    assert wilson(k, n) == pytest.approx(proportion_confint(k, n, method="wilson"), abs=1e-12)


def test_a_study_flown_without_logs_is_the_logged_study(protocol, tmp_path):
    """fly_study(seed) is what `hsastudy demo --seed` flies and logs, trial for trial."""
    seed = 77
    unlogged = fly_study(protocol, 1, seed)
    run_synthetic_study(protocol, tmp_path / "participants", 1, seed, workers=1)
    logged, _ = collect_trials(tmp_path / "participants")
    on = ["participant", "trial"]
    both = unlogged.merge(logged, on=on, suffixes=("", "_log")).sort_values(on)
    assert len(both) == 16 and (both["outcome"] == both["outcome_log"]).all()
    for m in ("v_avg_mps", "t_collision_s", "disagreement", "path_length_m", "duration_s"):
        np.testing.assert_allclose(both[m], both[f"{m}_log"], rtol=1e-9, atol=1e-12)


SIZES = [3, 4]


def _power(protocol, out, **kw):
    return run_power(protocol, SIZES, 2, out, seed=3, **kw)


def _findings_one_study_at_a_time(protocol, n, seed, alpha=0.05) -> dict:
    """A study analysed as `analyze` analyses one: its trials table, participant means and
    stats (pingouin) per measure, Tukey pairs where the corrected omnibus is significant."""
    trials = fly_study(protocol, n, seed)
    conditions = list(protocol.condition_names)
    results = task_statistics(participant_means(trials), trials, conditions, alpha)
    found, n_subjects = {}, {}
    for measure, r in results.items():
        n_subjects[measure] = r["anova"]["n_subjects"] if "anova" in r else None
        if "anova" not in r:
            found[measure] = None
            continue
        omnibus = r["anova"]["p_omnibus"] < alpha  # the corrected omnibus
        pairs = {f"{t['a']}-{t['b']}": t["significant"] for t in r["posthoc"]}
        hits = [omnibus] + [omnibus and pairs.get(e, False) for e in effects(conditions)[1:]]
        found[measure] = "".join("1" if hit else "0" for hit in hits)
    crashes = [int(((trials["condition"] == c) & (trials["outcome"] == "crash")).sum())
               for c in conditions]  # fmt: skip
    return {"found": found, "n_subjects": n_subjects, "crashes": crashes}


def test_studies_in_bulk_find_what_each_study_analysed_alone_finds(protocol):
    seeds = [11, 12, 13, 14]
    bulk = batch_findings(protocol, 4, seeds, 0.05)
    for seed, ours in zip(seeds, bulk, strict=True):
        alone = _findings_one_study_at_a_time(protocol, 4, seed)
        assert ours["found"] == alone["found"] and ours["crashes"] == alone["crashes"]
        for m, n in alone["n_subjects"].items():
            assert n is None or ours["n_subjects"][m] == n
    assert any(f and "1" in f for r in bulk for f in r["found"].values())


@pytest.fixture(scope="module")
def reference_table(protocol, tmp_path_factory):
    """The numbers, computed one study at a time in this process (no Dask, no bulk)."""
    from hsastudy.batch.power import power_table
    from hsastudy.batch.simulate import study_seeds

    records = []
    for n in SIZES:
        for s in study_seeds(3, n, 2):
            records.append({"n_participants": n, **_findings_one_study_at_a_time(protocol, n, s)})
    return power_table(records, list(protocol.condition_names))


def test_power_on_a_local_cluster_equals_the_numbers(protocol, tmp_path, reference_table):
    table = _power(protocol, tmp_path, workers=2)
    pd.testing.assert_frame_equal(table, reference_table)
    written = pd.read_csv(tmp_path / "power.csv", keep_default_na=False)
    assert list(written.columns) == [
        "n_participants", "measure", "effect", "power", "ci_low", "ci_high", "studies",
    ]  # fmt: skip
    assert (tmp_path / "power.md").exists() and (tmp_path / "power.png").exists()
    lines = (tmp_path / "power_studies.jsonl").read_text().splitlines()
    assert len(lines) == 4
    # the same command again runs nothing: every study is kept
    seen = []
    again = _power(protocol, tmp_path, workers=1, progress=lambda i, n: seen.append((i, n)))
    assert seen == [(4, 4)] and again.equals(table)  # all four kept, nothing submitted
    assert len((tmp_path / "power_studies.jsonl").read_text().splitlines()) == 4


def _start(args):
    return subprocess.Popen(
        [sys.executable, "-m", *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


@pytest.mark.slow  # a scheduler and three worker processes: 80 s on a loaded 2-core machine
def test_power_on_a_loopback_scheduler_survives_a_killed_worker(protocol, tmp_path,
                                                                reference_table):  # fmt: skip
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = _start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                        str(port), "--no-dashboard"])  # fmt: skip
    workers = [
        _start(
            [
                "distributed.cli.dask_worker",
                address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
            ]
        )  # fmt: skip
        for _ in range(2)
    ]
    try:
        from distributed import Client

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with Client(address, timeout="2s") as c:
                    if len(c.scheduler_info()["workers"]) == 2:
                        break
            except OSError:
                pass
            time.sleep(0.5)
        # a third worker that dies in the middle of the run: its task runs again elsewhere
        doomed = _start(["distributed.cli.dask_worker", address, "--nthreads", "1",
                         "--no-nanny", "--no-dashboard"])  # fmt: skip
        time.sleep(3)

        def kill_soon():
            time.sleep(2)
            doomed.send_signal(signal.SIGKILL)

        import threading

        threading.Thread(target=kill_soon, daemon=True).start()
        table = _power(protocol, tmp_path, scheduler=address)
        doomed.wait(timeout=10)
        assert doomed.returncode == -signal.SIGKILL
        pd.testing.assert_frame_equal(table, reference_table)
        kept = [json.loads(x) for x in (tmp_path / "power_studies.jsonl").read_text().split("\n")
                if x]  # fmt: skip
        assert sorted((r["n_participants"], r["study"]) for r in kept) == [
            (3, 0), (3, 1), (4, 0), (4, 1),
        ]  # fmt: skip
    finally:
        for p in (*workers, scheduler):
            p.send_signal(signal.SIGTERM)
        for p in (*workers, scheduler):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)


def test_an_interrupted_run_keeps_its_studies_and_resumes(protocol, tmp_path):
    """Ctrl-C in the middle (here: raised by the progress callback after the first study)."""

    def interrupt(i, n):
        if i >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_power(protocol, [3], 4, tmp_path, seed=5, workers=1, progress=interrupt)
    cache = tmp_path / "power_studies.jsonl"
    kept = cache.read_text().splitlines()
    assert 1 <= len(kept) < 4
    ran = []
    run_power(protocol, [3], 4, tmp_path, seed=5, workers=1, progress=lambda i, n: ran.append(i))
    lines = cache.read_text().splitlines()
    assert len(lines) == 4 and lines[: len(kept)] == kept  # nothing kept was flown again
    assert ran[0] == len(kept) and ran[-1] == 4


@pytest.mark.slow
def test_ctrl_c_keeps_the_studies_done_and_the_same_command_resumes(tmp_path):
    args = [sys.executable, "-m", "hsastudy", "power", "--participants", "3", "--studies", "6",
            "--workers", "1", "--out", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cache = tmp_path / "power_studies.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cache.exists() and cache.read_text().strip()):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "resumes" in stderr and "Traceback" not in stderr
    kept = len(cache.read_text().splitlines())
    assert 1 <= kept < 6
    res = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert len(cache.read_text().splitlines()) == 6  # only the missing studies were flown
    assert (tmp_path / "power.csv").exists()
