"""benchmarks/replay_episode.py: a saved agent's episode step by step, with its shield's mask, and
never an evaluation seed."""

from __future__ import annotations

import re

from conftest import REPO_ROOT, run_script

SHIPPED = REPO_ROOT / "agents" / "shielded_attention_idm_gap08_exp8_alongside_closing20.pt"


def replay(*args: str):
    return run_script("benchmarks/replay_episode.py", *args, cwd=REPO_ROOT)


def test_replays_a_selection_seed_with_the_files_shield():
    out = replay(str(SHIPPED), "2000000", "--range", "30")
    assert out.returncode == 0, out.stderr
    decisions = re.findall(
        r"^t=(\d+) ego .* mask=\[(\d), (\d), (\d)\] action=(\w+)$", out.stdout, re.M
    )
    assert [int(t) for t, *_ in decisions] == list(range(len(decisions)))
    assert len(decisions) > 1
    for _, *mask, action in decisions:  # the policy never takes what its shield masks
        assert mask[("LEFT", "IDLE", "RIGHT").index(action)] == "1"
    assert re.search(r"^end after \d+ decisions; ego crashed: (True|False)", out.stdout, re.M)


def test_refuses_an_evaluation_seed_and_a_missing_file(tmp_path):
    out = replay(str(SHIPPED), "1000097")
    assert out.returncode == 2
    assert (
        out.stderr.strip()
        == "error: seed 1000097 is an evaluation seed: replay selection seeds only"
    )
    assert "t=" not in out.stdout
    out = replay(str(tmp_path / "missing.pt"), "5")
    assert out.returncode == 2
    assert (
        out.stderr.startswith("error: checkpoint not found") and len(out.stderr.splitlines()) == 1
    )
