import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import script_server  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from tensordict import TensorDict  # noqa: E402

if os.environ.get("PYTEST_XDIST_WORKER"):
    # one torch thread per test worker: two workers with torch's default threads on 2 cores
    # slow each other ~10x (the subprocess runs set their own, conf/config.yaml threads=1)
    torch.set_num_threads(1)

CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")
REPO_ROOT = Path(__file__).resolve().parents[1]


def run_script(
    script: str,
    *args: str,
    timeout: float = 300,
    cwd: Path = REPO_ROOT,
    env: dict | None = None,
) -> subprocess.CompletedProcess:
    """Run one of the repository's scripts (``train.py``, ``evaluate.py``; ``-m module``) as a user
    would, in a process of its own, forked from a server that has its imports done
    (:mod:`script_server`)."""
    target = ["-m", *args] if script == "-m" else [str(REPO_ROOT / script), *args]
    env = dict(os.environ, SDL_VIDEODRIVER="dummy") if env is None else env
    return script_server.run(target, cwd=cwd, env=env, timeout=timeout)


def train_smoke_run(run_dir: Path) -> subprocess.CompletedProcess:
    """A real ``train.py experiment=smoke`` run into ``run_dir`` (60 frames, checkpoints at 40
    and 60), asserted to succeed."""
    out = run_script(
        "train.py", "experiment=smoke", "progress_bar=false", f"hydra.run.dir={run_dir}"
    )
    assert out.returncode == 0, out.stderr
    return out


@pytest.fixture
def compose_config():
    """Compose the project's Hydra config with overrides, as ``train.py`` would."""

    def _compose(*overrides: str, config_name: str = "config"):
        with initialize_config_dir(CONF_DIR, version_base="1.3"):
            return compose(config_name, overrides=list(overrides))

    return _compose


def kinematics(ego, others=(), rows=10):
    """A Kinematics observation in physical units: ego (x, y, vx) absolute, others (dx, dy, dvx)
    relative; rows beyond the given vehicles are zero padding (presence 0)."""
    obs = torch.zeros(rows, 5)
    obs[0] = torch.tensor([1.0, ego[0], ego[1], ego[2], 0.0])
    for i, (dx, dy, dvx) in enumerate(others, start=1):
        obs[i] = torch.tensor([1.0, dx, dy, dvx, 0.0])
    return obs


def features_td(**values):
    """A one-step TensorDict holding SafetyFeatures' keys, defaults for a calm road."""
    defaults = dict(
        ego_speed=25.0,
        time_to_collision=10.0,
        time_to_collision_rear=10.0,
        time_headway=10.0,
        traffic_density=0.0,
        lane_boundary_violation=False,
        off_road_request=False,
        lane_change=False,
        speed_change=0.0,
        steps_since_lane_change=1000,
        crashed=False,
        reward=0.0,
    )
    defaults.update(values)
    out = {}
    for key, value in defaults.items():
        tensor = torch.as_tensor(value)
        out[key] = tensor.reshape(-1, 1) if tensor.ndim else tensor.reshape(1)
    batch = (
        () if all(v.ndim == 1 for v in out.values()) else (max(v.shape[0] for v in out.values()),)
    )
    if batch:
        out = {k: v.expand(batch[0], 1).clone() if v.ndim == 1 else v for k, v in out.items()}
    return TensorDict(out, batch_size=batch)
