"""`hsastudy export`: a valid Frictionless package whose tick table holds every logged tick and
whose trial table gives analyze's statistics again; nothing personal leaves."""

import json
import shutil

import pandas as pd
import pyarrow.parquet as pq
import pytest

from hsastudy.analysis.analyze import analyse
from hsastudy.analysis.export import export_package, reproduce
from hsastudy.demo import synthetic_source
from hsastudy.errors import HsaStudyError
from hsastudy.logs.mcaplog import read_trial
from hsastudy.runner import run_trial
from hsastudy.study import protocol as protocol_mod
from hsastudy.study.schedule import participant_ids, participant_schedule
from hsastudy.study.workspace import Workspace
from tests.helpers import protocol_text_with, run_cli


@pytest.fixture(scope="module")
def protocol():
    """The shipped protocol where no contact crashes (crash speed 100 m/s): every synthetic trial
    succeeds, so the task metrics are testable whatever the calibrated population does (the
    export is under test here, not the population)."""
    return protocol_mod.loads(protocol_text_with(trial__crash_speed_mps=100.0))


@pytest.fixture(scope="module")
def study(protocol, tmp_path_factory):
    """4 synthetic participants, one trial per condition (none crashes: the task metrics are
    testable), S01 with demographics; a damaged copy
    of one log beside the others. Analysed into results/."""
    base = tmp_path_factory.mktemp("export")
    root = base / "participants"
    ws = Workspace(root)
    ids = participant_ids(4, "S")
    ws.save_schedules([participant_schedule(protocol, p, i, 1) for i, p in enumerate(ids)],
                      force=False)  # fmt: skip
    ws.add_participant("S01", 31, "F", "left")
    for pid in ids:
        make = synthetic_source(protocol, pid, 1)
        for index in (1, 5, 9, 13):
            run_trial(protocol, ws, pid, index, make)
    trials = root / "S02" / "trials"
    first = sorted(trials.glob("t05_*_a1.mcap"))[0]
    damaged = trials / first.name.replace("_a1", "_a2")
    damaged.write_bytes(first.read_bytes()[: first.stat().st_size // 2])
    analyse(root, base / "results", list(protocol.condition_names))
    return base


def test_the_package_validates_and_reproduces_analyze(protocol, study, tmp_path):
    from frictionless import validate

    pkg = tmp_path / "pkg"
    d = export_package(pkg, study / "participants", study / "results", protocol, "synthetic",
                       with_logs=True, workers=1)  # fmt: skip
    assert validate(pkg / "datapackage.json").valid
    # every logged tick, one row each, with who, which trial and which attempt
    logs = sorted((study / "participants").glob("*/trials/*.mcap"))
    readable = []
    for p in logs:
        try:
            readable.append(read_trial(p).n_ticks)
        except HsaStudyError:
            pass
    ticks = pq.read_table(pkg / "data" / "ticks.parquet")
    assert ticks.num_rows == sum(readable) == d["hsastudy"]["ticks"] and len(readable) >= 16
    assert ticks.column_names[:6] == ["participant", "condition", "block", "trial", "attempt",
                                      "used"]  # fmt: skip
    per_attempt = ticks.group_by(["participant", "trial", "attempt"]).aggregate([]).num_rows
    assert per_attempt == len(readable)
    # the task-metric rANOVA from the package's trial table is analyze's
    stats = json.loads((study / "results" / "stats.json").read_text())
    again = reproduce(pkg)
    tested = [m for m, r in stats["measures"].items() if "anova" in r]
    assert tested
    for m in tested:
        assert again[m]["anova"]["F"] == pytest.approx(stats["measures"][m]["anova"]["F"],
                                                       rel=1e-9, abs=1e-9)  # fmt: skip
        assert again[m]["significant"] == stats["measures"][m]["significant"]
    # a codebook row for every column; every file's sha256 in SHA256SUMS; the protocol's hash
    codebook = pd.read_csv(pkg / "data" / "codebook.csv", keep_default_na=False)
    for res in d["resources"]:
        for f in res.get("schema", {}).get("fields", []):
            assert f["description"] and f["source"] and "unit" in f, (res["name"], f["name"])
    assert set(codebook.loc[codebook["table"] == "ticks", "column"]) == set(ticks.column_names)
    sums = dict(line.split("  ")[::-1] for line in (pkg / "SHA256SUMS").read_text().splitlines())
    files = {p.relative_to(pkg).as_posix() for p in pkg.rglob("*") if p.is_file()}
    assert set(sums) == files - {"SHA256SUMS"} and any(f.startswith("logs/") for f in files)
    from hsastudy.study.protocol import from_dict

    assert from_dict(json.loads((pkg / "protocol" / "protocol.json").read_text())).hash == (
        d["hsastudy"]["protocol_hash"] == protocol.hash and protocol.hash
    )
    demo = pd.read_csv(pkg / "data" / "demographics.csv")
    assert list(demo.columns) == ["participant", "age", "sex", "handedness"]
    assert demo.set_index("participant").loc["S01", "age"] == 31
    # a changed byte is caught
    (pkg / "data" / "means.csv").write_text("tampered\n")
    with pytest.raises(HsaStudyError, match="means.csv does not match its sha256"):
        reproduce(pkg)


def test_anything_personal_is_refused_naming_the_place_not_the_value(protocol, study, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    results = copy / "results"
    trials = pd.read_csv(results / "trials.csv", keep_default_na=False, na_values=[""])
    trials.loc[3, "reason"] = "asked jane.doe@example.org to repeat"
    trials.to_csv(results / "trials.csv", index=False)
    with pytest.raises(HsaStudyError) as exc:
        export_package(tmp_path / "a", copy / "participants", results, protocol, "synthetic")
    assert "e-mail" in str(exc.value) and "row 5" in str(exc.value) and "jane" not in str(exc.value)
    shutil.copy(study / "results" / "trials.csv", results / "trials.csv")
    info = copy / "participants" / "S01" / "participant.json"
    info.write_text(json.dumps({**json.loads(info.read_text()), "full_name": "Jane Doe"}))
    with pytest.raises(HsaStudyError, match="full_name") as exc:
        export_package(tmp_path / "b", copy / "participants", results, protocol, "synthetic")
    assert "Jane" not in str(exc.value)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_export_command(study, tmp_path):
    res = run_cli("export", tmp_path / "pkg", "--root", study / "participants", "--results",
                  study / "results", "--workers", "1")  # fmt: skip
    assert res.exit_code == 0, res.stderr
    assert "valid Frictionless Data Package" in res.stdout and "synthetic data" in res.stdout
    again = run_cli("export", tmp_path / "pkg", "--root", study / "participants", "--results",
                    study / "results")  # fmt: skip
    assert again.exit_code == 2 and "not empty" in again.stderr and "Traceback" not in again.stderr
