"""A study folder: init, its own protocol, the packaged defaults, and a wheel that works alone."""

import json
import os
import subprocess
import sys
import sysconfig
import tomllib
import venv
from pathlib import Path

import pytest

from hsastudy.study.folder import StudyFolder, init_study, packaged_protocol_text
from tests.helpers import PROTOCOL_PATH, ROOT, protocol_text_with, run_cli


def test_the_packaged_protocol_is_the_file_in_protocols():
    """One source: the wheel's protocol is protocols/hsa2021.toml itself (a symlink)."""
    assert packaged_protocol_text() == PROTOCOL_PATH.read_text(encoding="utf-8")
    assert (ROOT / "hsastudy" / "protocols").resolve() == (ROOT / "protocols").resolve()


def test_init_makes_a_study_folder_whose_gitignore_keeps_data_out(tmp_path):
    study = init_study(tmp_path / "s")
    root = study.root
    for name in ("study.json", "protocol.toml", ".gitignore", "README.md", "foxglove_layout.json"):
        assert (root / name).is_file(), name
    stamp, copy = (root / "protocol.toml").read_text().split("\n", 1)
    assert copy == PROTOCOL_PATH.read_text() and study.study_id in stamp and stamp[0] == "#"
    templates = sorted(p.name for p in (root / "templates").iterdir())
    assert templates == [f"survey_{k}_template.csv" for k in ("post", "rank", "tlx")]
    assert (
        (root / "templates" / "survey_rank_template.csv")
        .read_text()
        .startswith("participant,criterion,first,second,third,fourth")
    )
    # What git would commit: never a participant file or a result, whatever its name.
    subprocess.run(["git", "init", "-q", str(root)], check=True)
    for rel in ("participants/notes.txt", "participants/consent.pdf", "results/x.csv"):
        (root / rel).write_text("x")
    (root / "participants/P01").mkdir()
    (root / "participants/P01/schedule.json").write_text("{}")
    ignored = subprocess.run(
        ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=all"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "participants/notes.txt" not in ignored and "consent.pdf" not in ignored
    assert "P01" not in ignored and "results/x.csv" not in ignored
    assert "participants/README.md" in ignored and "protocol.toml" in ignored
    with pytest.raises(Exception, match="not empty"):
        init_study(root)


def test_commands_in_a_study_folder_use_its_protocol(tmp_path, monkeypatch):
    other = tmp_path / "other.toml"
    other.write_text(protocol_text_with(control__cbf_k1=36.0))
    assert run_cli("init", tmp_path / "s", "--protocol", other).exit_code == 0
    study = StudyFolder(tmp_path / "s")
    assert study.protocol().control.cbf_k1 == 36.0
    monkeypatch.chdir(study.participants)  # anywhere inside the folder
    res = run_cli("schedule", "--participants", "2", "--prefix", "S")
    assert res.exit_code == 0, res.stderr
    assert (study.participants / "S02" / "schedule.json").exists()
    res = run_cli("run", "S01")
    assert res.exit_code == 0, res.stderr
    res = run_cli("schedule", "--participants", "2", "--prefix", "S", "-p", PROTOCOL_PATH)
    assert res.exit_code == 2 and "refused once a schedule exists" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    monkeypatch.chdir(tmp_path)  # outside: --study names it
    res = run_cli("status", "--study", study.root)
    assert res.exit_code == 0 and "S01" in res.stdout
    res = run_cli("analyze", "--study", study.root)
    assert res.exit_code == 0, res.stderr
    assert (study.results / "trials.csv").exists()


def _wheel(tmp_path: Path) -> Path:
    out = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = out.glob("hsastudy-*.whl")
    return wheel


def test_the_wheel_alone_runs_init_schedule_a_trial_and_analyze(tmp_path):
    """Installed from its wheel in a fresh environment, in an empty folder outside the
    repository, with no -p anywhere. (The environment borrows this one's dependencies through a
    .pth file, so that the test needs no network: hsastudy itself comes from the wheel.)"""
    import zipfile

    wheel = _wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert "hsastudy/protocols/hsa2021.toml" in names
    assert not [n for n in names if n.startswith("benchmarks/") or "bench" in n.split("/")[-1]]
    env_dir = tmp_path / "env"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    site = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    deps = sysconfig.get_paths()["purelib"]
    Path(site, "deps.pth").write_text(deps + "\n")
    subprocess.run(
        [py, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheel)],
        check=True,
        capture_output=True,
    )
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    hsa = env_dir / "bin" / "hsastudy"

    def run(*args, cwd):
        res = subprocess.run([hsa, *args], cwd=cwd, capture_output=True, text=True, env=env)
        assert res.returncode == 0, (args, res.stdout, res.stderr)
        return res

    where = subprocess.run(
        [py, "-c", "import hsastudy; print(hsastudy.__file__)"],
        capture_output=True,
        text=True,
        cwd=work,
        env=env,
    ).stdout
    assert where.startswith(site), where  # the wheel's copy, not the repository's
    run("init", "lab", cwd=work)
    lab = work / "lab"
    shipped = json.loads((lab / "foxglove_layout.json").read_text())  # where the README says
    assert shipped == json.loads((ROOT / "hsastudy" / "foxglove_layout.json").read_text())
    run("schedule", "--participants", "3", "--prefix", "S", cwd=lab)
    run("run", "S01", cwd=lab)
    run("analyze", cwd=lab)
    assert (lab / "results" / "trials.csv").read_text().count("\n") == 2  # header + 1 trial
    assert tomllib.loads((lab / "protocol.toml").read_text())["protocol"]["name"] == "hsa2021"
