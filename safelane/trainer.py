"""SafeLane's training loop: a TorchRL ``Collector`` feeding a replay buffer and a Double-DQN loss.

Read top to bottom: build the components, then one loop over collected batches that stores the
batch, runs ``updates_per_batch`` optimisation steps, decays epsilon, evaluates greedily now and
then, logs, and checkpoints.
"""

from __future__ import annotations

import random
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
import tqdm
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.record.loggers import Logger, get_logger

from safelane.agent import (
    make_actor,
    make_exploration,
    make_loss,
    make_optimizer,
    make_target_updater,
)
from safelane.checkpoint import CheckpointManager
from safelane.env import make_env
from safelane.replay import make_beta_schedule, make_replay_buffer, update_priorities
from safelane.transforms import REWARD_TERM_KEYS
from safelane.transforms.episode import threshold_key


class NonFiniteError(RuntimeError):
    """Training produced a NaN or inf loss or Q-value."""


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def episode_metric_keys(cfg: DictConfig) -> dict[str, str]:
    """Log name -> EpisodeStatistics key, for the metrics logged per finished episode."""
    keys = {
        "episode_return": "episode_reward",
        "episode_env_return": "episode_env_reward",
        "episode_length": "episode_length",
        "collision": "episode_crashed",
        "lane_changes": "episode_lane_change",
        "distance": "episode_distance",
        "min_ttc": "episode_min_ttc",
    }
    keys.update({f"episode_{term}": f"episode_{term}" for term in REWARD_TERM_KEYS})
    for t in cfg.metrics.ttc_thresholds:
        keys[f"ttc_violations_{t:g}s"] = threshold_key("ttc", t)
    for t in cfg.metrics.headway_thresholds:
        keys[f"unsafe_headway_{t:g}s"] = threshold_key("headway", t)
    return keys


def finished_episodes(data: TensorDictBase, metric_keys: dict[str, str]) -> dict[str, torch.Tensor]:
    """The statistics of the episodes that end in ``data`` (one value per episode)."""
    done = data["next", "done"].squeeze(-1)
    return {name: data["next", key].squeeze(-1)[done].float() for name, key in metric_keys.items()}


def optimisation_step(
    loss_module, optimizer: torch.optim.Optimizer, sample: TensorDictBase, max_grad_norm: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """One gradient step on ``sample``; the gradient norm is clipped to ``max_grad_norm``.

    Returns the loss and the gradient norm before clipping. ``DQNLoss`` writes the squared TD
    error into ``sample["td_error"]`` and weights the loss by ``sample["priority_weight"]``
    (prioritized replay's importance-sampling weights) when it is there.
    """
    loss = loss_module(sample)["loss"]
    optimizer.zero_grad()
    if torch.isfinite(loss):
        loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
    if torch.isfinite(loss):
        optimizer.step()
    return loss.detach(), grad_norm


def evaluate_greedy(env: EnvBase, actor, episodes: int, metric_keys: dict[str, str]) -> dict:
    """Mean episode metrics of the greedy policy over ``episodes`` full episodes."""
    values: dict[str, list[float]] = {name: [] for name in metric_keys}
    max_steps = 10_000  # highway-env truncates at its duration long before
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for _ in range(episodes):
            rollout = env.rollout(max_steps, actor, break_when_any_done=True)
            for name, key in metric_keys.items():
                values[name].append(float(rollout["next", key][-1]))
    return {name: float(np.mean(v)) for name, v in values.items()}


def make_logger(cfg: DictConfig, run_dir: Path) -> Logger | None:
    kind = cfg.logger.kind
    if kind in (None, "", "none"):
        return None
    kwargs = {}
    if kind == "wandb":
        kwargs["wandb_kwargs"] = {
            "project": cfg.logger.project,
            "config": OmegaConf.to_container(cfg),
        }
    return get_logger(kind, logger_name=str(run_dir), experiment_name="logs", **kwargs)


def log(logger: Logger | None, metrics: dict[str, float], step: int) -> None:
    if logger is None:
        return
    for name, value in metrics.items():
        logger.log_scalar(name, float(value), step=step)


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Trains one agent as configured; returns the final greedy evaluation metrics."""
    run_dir = Path(run_dir)
    budget, agent_cfg = cfg.budget, cfg.agent
    seed_everything(int(cfg.seed))

    # -- components --------------------------------------------------------------------------
    env = make_env(cfg.env, cfg.reward, seed=int(cfg.seed), metrics_cfg=cfg.metrics)
    eval_env = make_env(
        cfg.env, cfg.reward, seed=int(cfg.seed) + int(cfg.eval.seed_offset), metrics_cfg=cfg.metrics
    )
    observation_size = env.observation_spec["observation"].shape[-1]
    actor = make_actor(agent_cfg, observation_size, env.action_spec)
    policy, egreedy = make_exploration(agent_cfg, actor, env.action_spec)
    loss_module = make_loss(agent_cfg, actor, env.action_spec)
    target_updater = make_target_updater(agent_cfg, loss_module)
    optimizer = make_optimizer(agent_cfg, loss_module)
    replay_buffer = make_replay_buffer(cfg.replay, int(agent_cfg.batch_size))
    learning_batches = max(
        (int(budget.total_frames) - int(budget.init_random_frames)) // int(budget.frames_per_batch),
        1,
    )
    beta_schedule = make_beta_schedule(
        cfg.replay, replay_buffer, learning_batches * int(budget.updates_per_batch)
    )
    collector = Collector(
        env,
        policy,
        frames_per_batch=int(budget.frames_per_batch),
        total_frames=int(budget.total_frames),
        init_random_frames=int(budget.init_random_frames),
        auto_register_policy_transforms=False,  # the Q-network needs no InitTracker
    )
    logger = make_logger(cfg, run_dir)
    checkpoints = CheckpointManager(run_dir / "checkpoints", keep=int(cfg.checkpoint.keep))
    metric_keys = episode_metric_keys(cfg)

    def save_checkpoint(frames: int, episodes: int, updates: int) -> Path:
        return checkpoints.save(
            {
                "config": OmegaConf.to_container(cfg, resolve=True),
                "observation_size": observation_size,
                "num_actions": env.action_spec.shape[-1],
                "actor": actor.state_dict(),
                "loss_module": loss_module.state_dict(),  # online and target networks
                "optimizer": optimizer.state_dict(),
                "egreedy": egreedy.state_dict(),
                "beta_schedule": beta_schedule.state_dict() if beta_schedule else None,
                "counters": {"frames": frames, "episodes": episodes, "updates": updates},
            },
            frames,
        )

    # -- the loop ----------------------------------------------------------------------------
    frames = episodes = updates = 0
    recent_returns: deque[float] = deque(maxlen=20)
    recent_collisions: deque[float] = deque(maxlen=20)
    next_eval = int(cfg.eval.interval_frames)
    next_checkpoint = int(cfg.checkpoint.interval_frames)
    start = time.perf_counter()
    progress = tqdm.tqdm(total=int(budget.total_frames), unit="frame", disable=not cfg.progress_bar)
    for data in collector:
        frames += data.numel()
        replay_buffer.extend(data.reshape(-1))
        metrics: dict[str, float] = {}

        finished = finished_episodes(data, metric_keys)
        if finished["episode_return"].numel():
            episodes += finished["episode_return"].numel()
            recent_returns.extend(finished["episode_return"].tolist())
            recent_collisions.extend(finished["collision"].tolist())
            metrics.update({f"train/{name}": v.mean().item() for name, v in finished.items()})

        if frames >= int(budget.init_random_frames):
            for _ in range(int(budget.updates_per_batch)):
                sample = replay_buffer.sample()
                loss, grad_norm = optimisation_step(
                    loss_module, optimizer, sample, float(agent_cfg.max_grad_norm)
                )
                if not torch.isfinite(loss):
                    raise NonFiniteError(f"non-finite loss {loss.item()} at frame {frames}")
                target_updater.step()
                update_priorities(replay_buffer, sample)
                if beta_schedule is not None:
                    beta_schedule.step()
                updates += 1
            with torch.no_grad():
                q_values = actor(sample.select("observation"))["chosen_action_value"]
            if not torch.isfinite(q_values).all():
                raise NonFiniteError(f"non-finite Q-values at frame {frames}")
            metrics.update(
                {
                    "train/loss": loss.item(),
                    "train/q_values": q_values.mean().item(),
                    "train/grad_norm": float(grad_norm),
                }
            )
        egreedy.step(data.numel())
        collector.update_policy_weights_()

        fps = frames / (time.perf_counter() - start)
        metrics["train/epsilon"] = egreedy.eps.item()
        metrics["time/fps"] = fps
        if beta_schedule is not None:
            metrics["train/beta"] = float(replay_buffer.sampler.beta)
        if frames >= next_eval:
            next_eval += int(cfg.eval.interval_frames)
            evaluation = evaluate_greedy(eval_env, actor, int(cfg.eval.episodes), metric_keys)
            metrics.update({f"eval/{name}": value for name, value in evaluation.items()})
        log(logger, metrics, frames)
        if frames >= next_checkpoint:
            next_checkpoint += int(cfg.checkpoint.interval_frames)
            save_checkpoint(frames, episodes, updates)

        progress.update(data.numel())
        progress.set_postfix(
            fps=f"{fps:.0f}",
            ret=f"{np.mean(recent_returns):.2f}" if recent_returns else "-",
            collisions=f"{np.mean(recent_collisions):.2f}" if recent_collisions else "-",
            eps=f"{egreedy.eps.item():.2f}",
        )
    progress.close()
    collector.shutdown()
    loop_fps = frames / (time.perf_counter() - start)

    final = evaluate_greedy(eval_env, actor, int(cfg.eval.episodes), metric_keys)
    log(logger, {f"eval/{name}": value for name, value in final.items()}, frames)
    path = save_checkpoint(frames, episodes, updates)
    env.close()
    eval_env.close()
    final["fps"] = loop_fps
    print(
        f"trained {frames} frames ({episodes} episodes, {updates} updates) in "
        f"{time.perf_counter() - start:.0f} s; greedy eval: return {final['episode_return']:.2f}, "
        f"env return {final['episode_env_return']:.2f}, collision rate {final['collision']:.2f}; "
        f"checkpoint {path}"
    )
    return final
