"""MP4 videos of evaluation episodes, recorded with gymnasium's ``RecordVideo`` (MoviePy writes the
file) from highway-env's ``rgb_array`` rendering (headless: ``SDL_VIDEODRIVER=dummy``).

highway-env's ``set_record_video_wrapper`` makes the recorder capture every simulation frame, not
only the agent's decisions; the video plays at ``render_fps`` = twice the simulation frequency
(highway-env's default, twice real time). highway-env's viewer draws nothing when
``SDL_VIDEODRIVER=dummy`` (it disables itself, and ``rgb_array`` frames come out black), although
it draws offscreen on plain pygame surfaces: :func:`headless_viewer` turns it back on.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.wrappers import RecordVideo
from highway_env.envs.common.graphics import EnvViewer
from torchrl.envs import TransformedEnv

from safelane.env import make_base_env, make_gym_env, make_transforms


class EpisodeVideo(RecordVideo):
    """``RecordVideo`` counting only the episodes that are played.

    TorchRL's ``env.set_seed(seed)`` resets the gymnasium env with the seed, and the rollout then
    resets it again, without one: the episode played starts at that second reset. A seeded reset
    goes straight to the env, so it neither starts, stops nor numbers a recording.
    """

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            return self.env.reset(seed=seed, options=options)
        out = super().reset(seed=seed, options=options)
        if not self.recording:
            # highway-env captures intermediate frames into its recorder from the last render()
            # on: not into one that has stopped recording
            self.env.unwrapped.enable_auto_render = False
        return out


def headless_viewer(highway: gym.Env) -> None:
    """Give ``highway`` (an ``rgb_array`` highway-env) a viewer that draws under
    ``SDL_VIDEODRIVER=dummy`` (highway-env's own disables drawing there; offscreen, it needs no
    display)."""
    base = highway.unwrapped
    if base.viewer is None:
        base.viewer = EnvViewer(base)
    base.viewer.enabled = True


def video_name(prefix: str, episode: int) -> str:
    """The file ``RecordVideo`` writes for episode ``episode`` (0-based) with ``name_prefix``."""
    return f"{prefix}-episode-{episode}.mp4"


def make_video_env(
    env_cfg: Mapping[str, Any],
    reward_cfg: Mapping[str, Any],
    metrics_cfg: Mapping[str, Any],
    folder: Path,
    episodes: int,
    prefix: str,
    shield_cfg: Mapping[str, Any] | None = None,
) -> TransformedEnv:
    """SafeLane's env (the same simulation and transforms as :func:`safelane.env.make_env`) whose
    first ``episodes`` episodes are recorded into ``folder/<prefix>-episode-<i>.mp4``."""
    highway = make_gym_env(env_cfg, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "overwriting existing videos" for an existing folder
        recorder = EpisodeVideo(
            highway,
            str(folder),
            episode_trigger=lambda episode: episode < episodes,
            name_prefix=prefix,
            disable_logger=True,
        )
    highway.unwrapped.set_record_video_wrapper(recorder)
    headless_viewer(highway)
    base = make_base_env(env_cfg, gym_env=recorder)
    return TransformedEnv(base, make_transforms(env_cfg, reward_cfg, metrics_cfg, shield_cfg))
