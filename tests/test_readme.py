"""The README's user example runs as written, and the transforms page's block that continues it."""

import re

import torch
from conftest import REPO_ROOT


def readme_block(marker, page="README.md"):
    text = (REPO_ROOT / page).read_text()
    match = re.search(rf"<!-- {marker} -->\s*```python\n(.*?)```", text, re.S)
    assert match, f"{page} lost its tested example {marker}"
    return compile(match.group(1), page, "exec")


def test_readme_user_example_runs(capsys):
    namespace: dict = {}
    exec(readme_block("readme-example"), namespace)
    rollout = namespace["rollout"]
    assert ("next", "reward_safety") in rollout.keys(True)
    assert rollout["next", "observation"].shape[-2:] == (10, 5)  # one scaled row per vehicle
    assert "tensor" in capsys.readouterr().out

    # the second block continues the first: a replay buffer re-scored with another preset
    exec(readme_block("readme-example-rescoring", "docs/transforms.md"), namespace)
    steps = namespace["steps"]
    adaptive, static = namespace["adaptive"][steps], namespace["static"][steps]
    torch.testing.assert_close(static["next", "env_reward"], adaptive["next", "env_reward"])
    assert not torch.equal(static["next", "reward"], adaptive["next", "reward"])
    assert not torch.equal(static["next", "reward"], static["next", "env_reward"])
    assert namespace["batch"]["next", "reward"].shape == (64, 1)
    out = capsys.readouterr().out
    assert "adaptive tensor" in out and "static tensor" in out


def test_transforms_import_after_install():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "from safelane.transforms import AdaptiveSafetyReward"],
        capture_output=True,
        text=True,
        cwd="/",
    )
    assert out.returncode == 0, out.stderr
