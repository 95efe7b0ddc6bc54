"""benchmarks/study_keep.py keeps a finished run's small outputs (agent file, logs, config) and
nothing else, refuses an unfinished run or an existing destination, and what it keeps is an
evaluable sweep directory."""

from __future__ import annotations

import shutil

import pytest
from conftest import REPO_ROOT, run_script, train_smoke_run


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A real train.py run (experiment=smoke: 60 frames, checkpoints at 40 and 60)."""
    run_dir = tmp_path_factory.mktemp("train") / "run"
    out = train_smoke_run(run_dir)
    (run_dir.parent / "console.txt").write_text(out.stdout)
    return run_dir


def keep(*args: str):
    return run_script("benchmarks/study_keep.py", *args, cwd=REPO_ROOT)


def test_keeps_the_agent_file_logs_and_config_and_no_replay(finished_run, tmp_path):
    dest = tmp_path / "kept" / "smoke" / "seed0"
    out = keep(str(finished_run), str(dest), "--log", str(finished_run.parent / "console.txt"))
    assert out.returncode == 0, out.stderr
    kept = {str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file()}
    assert "checkpoints/checkpoint_60.pt" in kept  # the final agent file only
    assert {"episodes.csv", ".hydra/config.yaml", ".hydra/overrides.yaml", "console.log"} <= kept
    assert "logs/scalars/train/loss.csv" in kept
    assert not any("replay" in k or "resume" in k or k.endswith("checkpoint_40.pt") for k in kept)
    assert (dest / "episodes.csv").read_bytes() == (finished_run / "episodes.csv").read_bytes()
    assert "trained 60 frames" in (dest / "console.log").read_text()
    assert [p.name for p in dest.parent.iterdir()] == ["seed0"]  # no staging left behind


def test_an_unfinished_run_or_an_existing_destination_is_refused(finished_run, tmp_path):
    unfinished = tmp_path / "unfinished"
    shutil.copytree(finished_run, unfinished)
    (unfinished / "checkpoints" / "checkpoint_60.pt").unlink()
    out = keep(str(unfinished), str(tmp_path / "a"))
    assert out.returncode == 1
    assert "not finished (latest checkpoint at 40 of 60 frames)" in out.stderr
    assert not (tmp_path / "a").exists()

    existing = tmp_path / "b"
    existing.mkdir()
    out = keep(str(finished_run), str(existing))
    assert out.returncode == 1 and "exists" in out.stderr
    assert list(existing.iterdir()) == []


def test_the_kept_run_is_a_sweep_dir_evaluate_py_reads(finished_run, tmp_path):
    dest = tmp_path / "sweep" / "smoke" / "seed0"
    assert keep(str(finished_run), str(dest)).returncode == 0
    out = run_script(
        "evaluate.py",
        f"sweep_dir={tmp_path / 'sweep'}",
        "eval=smoke",
        "eval.episodes_per_scenario=1",
        "eval.episodes_per_cell=1",
        "include_rule_based=false",
        f"hydra.run.dir={tmp_path / 'report'}",
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "report" / "episodes.csv").is_file()
