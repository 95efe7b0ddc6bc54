"""The README's user example runs as written."""

import re

from conftest import REPO_ROOT


def test_readme_user_example_runs(capsys):
    readme = (REPO_ROOT / "README.md").read_text()
    match = re.search(r"<!-- readme-example -->\s*```python\n(.*?)```", readme, re.S)
    assert match, "README lost its tested example"
    namespace: dict = {}
    exec(compile(match.group(1), "README.md", "exec"), namespace)
    rollout = namespace["rollout"]
    assert ("next", "reward_safety") in rollout.keys(True)
    assert rollout["next", "observation"].shape[-2:] == (10, 5)  # one scaled row per vehicle
    assert "tensor" in capsys.readouterr().out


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
