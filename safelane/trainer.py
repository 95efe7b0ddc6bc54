"""SafeLane's training loop: a TorchRL ``Collector`` feeding a replay buffer and a Double-DQN loss.

Read top to bottom: build the components, then one loop over collected batches that stores the
batch, runs ``updates_per_batch`` optimisation steps, decays epsilon, evaluates greedily now and
then, logs, and checkpoints.
"""

from __future__ import annotations

import os
import pickle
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
from safelane.checkpoint import CheckpointError, CheckpointManager, load_checkpoint
from safelane.env import make_env
from safelane.replay import make_beta_schedule, make_replay_buffer, update_priorities
from safelane.transforms import REWARD_TERM_KEYS
from safelane.transforms.episode import threshold_key
from safelane.validation import config_differences


class NonFiniteError(RuntimeError):
    """Training produced a NaN or inf loss or Q-value."""


class ResumeError(RuntimeError):
    """The run directory's checkpoint cannot be resumed with this config."""


def rng_states() -> dict:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_states(states: dict) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])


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
    (prioritized replay's importance-sampling weights) when it is there, as the weighted mean
    ``sum(w * l) / sum(w)`` (self-normalised, rather than PER's ``mean(w / max(w) * l)``).
    """
    loss = loss_module(sample)["loss"]
    optimizer.zero_grad()
    if torch.isfinite(loss):
        loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
    if torch.isfinite(loss) and torch.isfinite(grad_norm):  # never apply a non-finite step
        optimizer.step()
    return loss.detach(), grad_norm


def evaluate_greedy(
    env: EnvBase, actor, seeds: list[int], metric_keys: dict[str, str]
) -> dict[str, float]:
    """Mean episode metrics of the greedy policy, one full episode per seed.

    Each episode starts from ``env.set_seed(seed)``, so an evaluation is a pure function of the
    weights and the seeds: the same at every call, and after a resume.
    """
    values: dict[str, list[float]] = {name: [] for name in metric_keys}
    max_steps = 10_000  # highway-env truncates at its duration long before
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for seed in seeds:
            env.set_seed(int(seed))
            rollout = env.rollout(max_steps, actor, break_when_any_done=True)
            for name, key in metric_keys.items():
                values[name].append(float(rollout["next", key][-1]))
    return {name: float(np.mean(v)) for name, v in values.items()}


def write_atomically(path: Path, text: str) -> None:
    """Replace ``path``'s contents so that a kill leaves either the old or the new file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class EpisodeLog:
    """``episodes.csv``: one row per finished training episode (``episode``, ``frame``, metrics).

    torchrl's loggers record scalar streams against a step; learning curves per block of
    episodes (the paper's Table 1) need the episodes themselves, hence this small table.
    """

    def __init__(self, path: Path, metric_names: list[str]):
        self.path = path
        self.columns = ["episode", "frame", *metric_names]
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(",".join(self.columns) + "\n")

    def truncate(self, frame: int) -> None:
        """Drop the rows written after ``frame`` (by a run killed after its last checkpoint);
        ``frame=0`` starts the table afresh, header included."""
        rows = self.path.read_text().splitlines()[1:] if frame > 0 else []
        kept = [row for row in rows if int(row.split(",")[1]) <= frame]
        write_atomically(self.path, "".join(f"{row}\n" for row in [",".join(self.columns), *kept]))

    def write(self, first_episode: int, frame: int, finished: dict[str, torch.Tensor]) -> None:
        names = self.columns[2:]
        values = torch.stack([finished[name] for name in names], dim=-1).tolist()
        with open(self.path, "a") as f:
            for i, row in enumerate(values):
                f.write(",".join([str(first_episode + i), str(frame), *(f"{v:.6g}" for v in row)]))
                f.write("\n")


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


def crossed(frames: int, batch: int, interval: int) -> bool:
    """Whether the last batch of ``batch`` frames, ending at ``frames``, crossed a multiple of
    ``interval`` (stateless, so a resumed run evaluates and checkpoints where the original would)."""
    return frames // interval > (frames - batch) // interval


def truncate_scalar_logs(run_dir: Path, frame: int) -> None:
    """Drop CSV scalar rows logged after ``frame``, so a resumed run neither repeats nor skips."""
    for path in (run_dir / "logs" / "scalars").rglob("*.csv"):
        rows = path.read_text().splitlines()
        kept = [row for row in rows if int(row.split(",")[0]) <= frame]
        write_atomically(path, "".join(row + "\n" for row in kept))


def log(logger: Logger | None, metrics: dict[str, float], step: int) -> None:
    if logger is None:
        return
    for name, value in metrics.items():
        logger.log_scalar(name, float(value), step=step)


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Trains one agent as configured; returns the final greedy evaluation metrics.

    With ``cfg.resume`` true and a checkpoint in ``run_dir/checkpoints``, continues from it: the
    networks, optimizer, replay buffer and priorities, schedules, counters, RNG states, the
    simulator and the collector's current step, so the run ends as an uninterrupted one would.
    """
    run_dir = Path(run_dir)
    budget, agent_cfg = cfg.budget, cfg.agent
    total_frames, init_random_frames = int(budget.total_frames), int(budget.init_random_frames)
    checkpoints = CheckpointManager(run_dir / "checkpoints", keep=int(cfg.checkpoint.keep))
    resume_from = checkpoints.latest()
    if resume_from is not None and not cfg.resume:
        raise ResumeError(
            f"{run_dir} already holds checkpoints; pass resume=true to continue it or use a new run directory"
        )
    config = OmegaConf.to_container(cfg, resolve=True)
    seed_everything(int(cfg.seed))

    # -- components --------------------------------------------------------------------------
    env = make_env(cfg.env, cfg.reward, seed=int(cfg.seed), metrics_cfg=cfg.metrics)
    eval_env = make_env(cfg.env, cfg.reward, metrics_cfg=cfg.metrics)
    eval_seeds = [
        int(cfg.seed) + int(cfg.eval.seed_offset) + i for i in range(int(cfg.eval.episodes))
    ]
    observation_size = env.observation_spec["observation"].shape[-1]
    actor = make_actor(agent_cfg, observation_size, env.action_spec)
    policy, egreedy = make_exploration(agent_cfg, actor, env.action_spec)
    loss_module = make_loss(agent_cfg, actor, env.action_spec)
    target_updater = make_target_updater(agent_cfg, loss_module)
    optimizer = make_optimizer(agent_cfg, loss_module)
    replay_buffer = make_replay_buffer(cfg.replay, int(agent_cfg.batch_size))
    learning_batches = max((total_frames - init_random_frames) // int(budget.frames_per_batch), 1)
    beta_schedule = make_beta_schedule(
        cfg.replay, replay_buffer, learning_batches * int(budget.updates_per_batch)
    )
    metric_keys = episode_metric_keys(cfg)
    episode_log = EpisodeLog(run_dir / "episodes.csv", list(metric_keys))

    frames = episodes = updates = 0
    resumed = None
    if resume_from is None:  # a run killed before its first checkpoint starts over
        episode_log.truncate(0)
        truncate_scalar_logs(run_dir, 0)
    else:
        resumed = load_checkpoint(resume_from)
        changed = config_differences(resumed["config"], config)
        if changed:
            raise ResumeError(
                f"cannot resume {resume_from}: the config differs ({'; '.join(changed[:3])})"
            )
        actor.load_state_dict(resumed["actor"])
        loss_module.load_state_dict(resumed["loss_module"])
        optimizer.load_state_dict(resumed["optimizer"])
        egreedy.load_state_dict(resumed["egreedy"])
        if hasattr(target_updater, "counter"):
            target_updater.counter = resumed["target_updater_counter"]
        frames, episodes, updates = (
            resumed["counters"][k] for k in ("frames", "episodes", "updates")
        )
        try:
            replay_buffer.loads(checkpoints.replay_path(frames))
        except Exception as error:  # missing or damaged replay_<frames>/ directory
            raise CheckpointError(
                f"replay buffer {checkpoints.replay_path(frames)} of {resume_from} cannot be "
                f"loaded ({type(error).__name__})"
            ) from None
        if beta_schedule is not None:
            beta_schedule.load_state_dict(resumed["beta_schedule"])
            replay_buffer.sampler.beta = resumed["beta"]
        episode_log.truncate(frames)
        truncate_scalar_logs(run_dir, frames)
        print(f"resuming {resume_from} at frame {frames}")
        if frames >= total_frames:
            final = evaluate_greedy(eval_env, actor, eval_seeds, metric_keys)
            print(f"{resume_from} already holds the whole budget ({frames} frames); nothing to do")
            return final

    collector = Collector(
        env,
        policy,
        frames_per_batch=int(budget.frames_per_batch),
        total_frames=total_frames - frames,
        init_random_frames=max(init_random_frames - frames, 0),
        auto_register_policy_transforms=False,  # the Q-network needs no InitTracker
    )
    if resumed is not None:
        # the simulator mid-episode and the collector's current step (transform state included)
        env.base_env._env = pickle.loads(resumed["simulator"])
        collector._carrier.update(resumed["carrier"])
        set_rng_states(resumed["rng"])
    logger = make_logger(cfg, run_dir)

    def save_checkpoint() -> Path:
        state = {
            "config": config,
            "observation_size": observation_size,
            "num_actions": env.action_spec.shape[-1],
            "actor": actor.state_dict(),
            "loss_module": loss_module.state_dict(),  # online and target networks
            "optimizer": optimizer.state_dict(),
            "egreedy": egreedy.state_dict(),
            "target_updater_counter": getattr(target_updater, "counter", None),
            "beta_schedule": beta_schedule.state_dict() if beta_schedule else None,
            "beta": float(replay_buffer.sampler.beta) if beta_schedule else None,
            "counters": {"frames": frames, "episodes": episodes, "updates": updates},
            "rng": rng_states(),
            "simulator": pickle.dumps(env.base_env._env),
            "carrier": collector._carrier.clone(),
        }
        return checkpoints.save(state, frames, replay_buffer)

    # -- the loop ----------------------------------------------------------------------------
    interval_eval, interval_checkpoint = (
        int(cfg.eval.interval_frames),
        int(cfg.checkpoint.interval_frames),
    )
    recent_returns: deque[float] = deque(maxlen=20)
    recent_collisions: deque[float] = deque(maxlen=20)
    start, start_frames, paused = time.perf_counter(), frames, 0.0
    progress = tqdm.tqdm(
        total=total_frames, initial=frames, unit="frame", disable=not cfg.progress_bar
    )
    for data in collector:
        frames += data.numel()
        replay_buffer.extend(data.reshape(-1))
        metrics: dict[str, float] = {}

        finished = finished_episodes(data, metric_keys)
        if finished["episode_return"].numel():
            episode_log.write(episodes, frames, finished)
            episodes += finished["episode_return"].numel()
            recent_returns.extend(finished["episode_return"].tolist())
            recent_collisions.extend(finished["collision"].tolist())
            metrics.update({f"train/{name}": v.mean().item() for name, v in finished.items()})

        if frames >= init_random_frames:
            for _ in range(int(budget.updates_per_batch)):
                sample = replay_buffer.sample()
                loss, grad_norm = optimisation_step(
                    loss_module, optimizer, sample, float(agent_cfg.max_grad_norm)
                )
                if not torch.isfinite(loss):
                    raise NonFiniteError(f"non-finite loss ({loss.item()}) at frame {frames}")
                if not torch.isfinite(grad_norm):
                    raise NonFiniteError(f"non-finite gradient at frame {frames}")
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

        fps = (frames - start_frames) / (time.perf_counter() - start - paused)
        metrics["train/epsilon"] = egreedy.eps.item()
        metrics["time/fps"] = fps  # wall clock: the only logged value that is not deterministic
        if beta_schedule is not None:
            metrics["train/beta"] = float(replay_buffer.sampler.beta)
        paused_from = time.perf_counter()  # evaluation and checkpoints are not counted in fps
        if crossed(frames, data.numel(), interval_eval) or frames == total_frames:
            final = evaluate_greedy(eval_env, actor, eval_seeds, metric_keys)
            metrics.update({f"eval/{name}": value for name, value in final.items()})
        log(logger, metrics, frames)
        if crossed(frames, data.numel(), interval_checkpoint) or frames == total_frames:
            path = save_checkpoint()
        paused += time.perf_counter() - paused_from

        progress.update(data.numel())
        progress.set_postfix(
            fps=f"{fps:.0f}",
            ret=f"{np.mean(recent_returns):.2f}" if recent_returns else "-",
            collisions=f"{np.mean(recent_collisions):.2f}" if recent_collisions else "-",
            eps=f"{egreedy.eps.item():.2f}",
        )
    progress.close()
    collector.shutdown()
    loop_fps = (frames - start_frames) / (time.perf_counter() - start - paused)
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
