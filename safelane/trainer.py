"""SafeLane's training loop: a TorchRL ``Collector`` feeding a replay buffer and a Double-DQN loss.

Read top to bottom: :func:`make_parts` builds the components, :func:`train` runs one loop over
collected batches that stores the batch, runs ``updates_per_batch`` optimisation steps, decays
epsilon, evaluates greedily now and then, logs, and checkpoints (:class:`~safelane.resume.RunState`). SIGINT and SIGTERM stop it at the
end of a batch, with a checkpoint there (:class:`StopRequests`). Resuming is :mod:`safelane.resume`,
logging :mod:`safelane.logs`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tqdm
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import ReplayBuffer
from torchrl.data.replay_buffers.scheduler import LinearScheduler
from torchrl.envs import EnvBase
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, TargetNetUpdater

from safelane import metrics as episode
from safelane.agent import (
    make_actor,
    make_exploration,
    make_loss,
    make_optimizer,
    make_target_updater,
)
from safelane.checkpoint import CheckpointManager
from safelane.env import action_mask_key, make_env, observation_shape, step_duration
from safelane.logs import RunLogs
from safelane.replay import (
    make_beta_schedule,
    make_replay_buffer,
    stored_keys,
    write_priorities,
)
from safelane.resume import Counters, RunState, checkpoint_to_resume, seed_everything
from safelane.rollout import greedy_episodes
from safelane.torchrl_access import samples_stored_rows, stored_steps
from safelane.validation import ConfigError


class NonFiniteError(RuntimeError):
    """Training produced a NaN or inf loss or Q-value."""


class Interrupted(Exception):
    """SIGINT or SIGTERM stopped training; ``exit_code`` is the shell's 128 + signal number."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.exit_code = 128 + signum


class _SignalAgain(BaseException):
    """A second stop signal: raised wherever the run is (a BaseException, as KeyboardInterrupt,
    so that no ``except Exception`` on the way takes it for an error of its own)."""

    def __init__(self, signum: int):
        self.signum = signum


class StopRequests:
    """SIGINT (Ctrl-C) and SIGTERM while training, as a request: the loop finishes its batch,
    writes a checkpoint there (a resume from any batch's end is exact) and raises
    :class:`Interrupted`. A second signal stops at once; the last checkpoint is then the
    newest complete one (writes are atomic). Only the main thread can take signals."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def _request(self, signum, _frame) -> None:
        if self.signum is not None:
            raise _SignalAgain(signum)
        self.signum = signum

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._request) for s in self.SIGNALS}
        return self

    def __exit__(self, *_) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


#: One update as :func:`learn` runs it: the loss, the gradient norm before clipping, and the
#: sampled indices with their squared TD errors (``DQNLoss``'s ``td_error``: the new priorities).
Update = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


@dataclass
class Parts:
    """The components of one training run."""

    config: dict[str, Any]  # the resolved config, saved with every checkpoint
    env: EnvBase
    eval_env: EnvBase
    observation_shape: tuple[int, ...]
    actor: QValueActor
    policy: TensorDictSequential  # actor + epsilon-greedy
    egreedy: EGreedyModule
    loss_module: DQNLoss
    target_updater: TargetNetUpdater
    optimizer: torch.optim.Optimizer
    replay_buffer: ReplayBuffer  # TensorDict(Prioritized)ReplayBuffer
    stored_keys: list | None  # the keys of a collected step the buffer keeps (None: all)
    beta_schedule: LinearScheduler | None  # prioritized replay's beta annealing
    update_step: Callable[[], Update]  # samples a batch and updates on it


#: The most sub-envs the greedy evaluation's env batches (its memory grows with them).
GREEDY_EVAL_MAX_ENVS = 32


def greedy_eval_batch(episodes: int) -> int:
    """How many greedy-evaluation episodes run together: the largest divisor of ``episodes`` up
    to :data:`GREEDY_EVAL_MAX_ENVS` (every batch is full)."""
    return max(d for d in range(1, min(episodes, GREEDY_EVAL_MAX_ENVS) + 1) if episodes % d == 0)


def make_parts(cfg: DictConfig) -> Parts:
    env = make_env(
        cfg.env,
        cfg.reward,
        cfg.metrics,
        seed=int(cfg.seed),
        shield_cfg=cfg.shield,
        num_envs=int(cfg.env.num_envs),
    )
    # the greedy evaluation's episodes run together, a batch of sub-envs at a time
    # (rollout.greedy_episodes)
    eval_env = make_env(
        cfg.env,
        cfg.reward,
        cfg.metrics,
        shield_cfg=cfg.shield,
        num_envs=greedy_eval_batch(int(cfg.greedy_eval.episodes)),
    )
    shape, mask = observation_shape(env), action_mask_key(env)
    actor = make_actor(cfg.agent, shape, env.action_spec, action_mask_key=mask)
    policy, egreedy = make_exploration(cfg.agent, actor, env.action_spec, action_mask_key=mask)
    loss_module = make_loss(cfg.agent, actor, env.action_spec)
    replay_buffer = make_replay_buffer(cfg.replay, int(cfg.agent.batch_size))
    budget = cfg.budget
    total, per_batch = int(budget.total_frames), int(budget.frames_per_batch)
    # updates follow every batch that ends at or after the warm-up: frames = per_batch, 2 per_batch,
    # ..., total with frames >= init_random_frames; beta reaches beta_end at the very last update
    learning_batches = (total - max(int(budget.init_random_frames), per_batch)) // per_batch + 1
    num_updates = learning_batches * int(budget.updates_per_batch)
    target_updater = make_target_updater(cfg.agent, loss_module)
    optimizer = make_optimizer(cfg.agent, loss_module)
    return Parts(
        config=OmegaConf.to_container(cfg, resolve=True),
        env=env,
        eval_env=eval_env,
        observation_shape=shape,
        actor=actor,
        policy=policy,
        egreedy=egreedy,
        loss_module=loss_module,
        target_updater=target_updater,
        optimizer=optimizer,
        replay_buffer=replay_buffer,
        stored_keys=stored_keys(cfg.replay, loss_module),
        beta_schedule=make_beta_schedule(cfg.replay, replay_buffer, num_updates),
        update_step=make_update_step(
            loss_module,
            optimizer,
            target_updater,
            replay_buffer,
            int(cfg.agent.batch_size),
            float(cfg.agent.max_grad_norm),
            compiled=compiles(cfg.agent.compile, num_updates),
        ),
    )


#: ``agent.compile: auto`` compiles the update step for runs of at least this many updates: on
#: this project's 2-core CPU, compiling took 12-16 s and an update went from 6.3 to 4.4 ms
#: (``benchmarks/profile_train.py --only update --compile``; docs/throughput.md).
AUTO_COMPILE_MIN_UPDATES = 20_000
#: the global whose size Dynamo guards on (``tensordict.utils._TENSORCLASS_MEMO``)
MEMO_GUARD = "_TENSORCLASS_MEMO"
#: torch's loggers that note, while compiling on a CPU machine, that there is no CUDA runtime
#: and that a profiler range (TorchRL's) is ignored
COMPILE_NOTES_LOGGERS = ("torch.utils.cpp_extension", "torch._dynamo.variables.ctx_manager")


def compiles(setting: bool | str, num_updates: int) -> bool:
    """``agent.compile``: true, false, or ``auto`` (by the run's budget, not what is left of it,
    so a resumed run takes the path the original took; eager where torch.compile cannot run:
    on a CPU it needs a C++ compiler). ``ConfigError`` for ``true`` without one."""
    if setting == "auto":
        return num_updates >= AUTO_COMPILE_MIN_UPDATES and has_cpp_compiler()
    if setting and not has_cpp_compiler():
        raise ConfigError(
            "agent.compile=true needs a C++ compiler for torch.compile on a CPU (g++, or $CXX): "
            "install one or use agent.compile=false"
        )
    return bool(setting)


def has_cpp_compiler() -> bool:
    return any(shutil.which(c) for c in (os.environ.get("CXX"), "g++", "clang++") if c)


def make_update_step(
    loss_module: DQNLoss,
    optimizer: torch.optim.Optimizer,
    target_updater: TargetNetUpdater,
    replay_buffer: ReplayBuffer,
    batch_size: int,
    max_grad_norm: float,
    compiled: bool = False,
) -> Callable[[], Update]:
    """One update: a batch sampled from ``replay_buffer``, the gradient step, then the target
    update (:data:`Update`; :func:`learn` writes the priorities). A non-finite loss or gradient
    is never applied (:func:`learn` raises).

    Eager (the default): ``replay_buffer.sample()``, then :func:`optimisation_step`.
    ``compiled``: the buffer's own sampler draws the indices (the same draws ``sample()`` makes)
    and ``torch.compile`` runs three programs: the stored rows gathered
    (:func:`~safelane.torchrl_access.stored_steps`; outside a program ``sample()``'s TensorDict
    plumbing cost as much as the sampler) with TorchRL's ``DQNLoss`` before the eager backward
    pass, ``clip_grad_norm_`` before the eager (fused) Adam step, which Dynamo would run eager
    anyway, and the target updater after it. Each is one graph (``fullgraph``): a graph break
    makes Dynamo trace its frame twice and adds a resumed frame with guards of its own to every
    call (one program with breaks at ``zero_grad`` and ``backward`` took 12.0-13.1 s to compile
    against 9.3-10.7 s, ``profile_train.py --only update --compile``). The same maths; the
    floats differ from eager in the last bits (fused kernels), and each process compiles
    afresh, so a resumed run matches an uninterrupted compiled one.
    """
    if not compiled:

        def eager_step() -> Update:
            sample = replay_buffer.sample()
            loss, grad_norm = optimisation_step(loss_module, optimizer, sample, max_grad_norm)
            if torch.isfinite(loss) and torch.isfinite(grad_norm):
                target_updater.step()
            return loss, grad_norm, sample.get("index"), sample.get("td_error")

        return eager_step

    if not samples_stored_rows(replay_buffer):
        raise ValueError(
            "agent.compile: the compiled update samples a replay buffer's stored rows itself; this "
            "buffer has a transform, prefetch, a sample unit or a multi-dimensional storage"
        )
    parameters = list(loss_module.parameters())

    def batch_loss(stored: TensorDictBase, index: torch.Tensor, info: dict[str, torch.Tensor]):
        sample = stored[index]
        for key, value in info.items():  # prioritized replay's importance weights
            sample.set(key, value)
        return loss_module(sample)["loss"], sample.get("td_error").detach()

    def clip_gradients() -> torch.Tensor:
        return torch.nn.utils.clip_grad_norm_(parameters, max_grad_norm)

    def compile_graph(function):
        return torch.compile(
            function, fullgraph=True, options={"guard_filter_fn": _without_memo_guards}
        )

    compiled_loss, compiled_clip = compile_graph(batch_loss), compile_graph(clip_gradients)
    compiled_target_update = compile_graph(target_updater.step)
    for name in COMPILE_NOTES_LOGGERS:  # notes of no use to a user (no CUDA on a CPU machine...)
        logging.getLogger(name).setLevel(logging.ERROR)
    sampler, storage = replay_buffer.sampler, replay_buffer.storage

    def quiet_step() -> Update:
        index, info = sampler.sample(storage, batch_size)
        with warnings.catch_warnings():  # tensordict's notes while torch.compile traces
            warnings.filterwarnings("ignore", category=UserWarning, module="tensordict")
            warnings.filterwarnings("ignore", category=FutureWarning, module="tensordict")
            loss, td_error = compiled_loss(stored_steps(replay_buffer), index, info)
            optimizer.zero_grad()
            if not torch.isfinite(loss):  # never applied, as eager (learn() raises)
                return loss.detach(), torch.zeros(()), index, td_error
            loss.backward()
            grad_norm = compiled_clip()
            if torch.isfinite(grad_norm):
                optimizer.step()
                compiled_target_update()
        return loss.detach(), grad_norm, index, td_error

    return quiet_step


def _without_memo_guards(guards) -> list[bool]:
    """The compiled step's guards less those on the size of tensordict's tensorclass memo (a
    cache of ``is_tensorclass`` answers, grown by every new type a TensorDict meets anywhere:
    an evaluation, a checkpoint): each growth recompiled the step (as long as its first compile,
    11.0 s in ``profile_train.py --only update --compile`` at 99a87a7), and after
    ``torch._dynamo.config.recompile_limit`` of them it ran eager for the rest of the run."""
    return [MEMO_GUARD not in guard.name for guard in guards]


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
    env: EnvBase, actor, seeds: list[int], table, seconds_per_step: float
) -> dict[str, float]:
    """Mean episode metrics of the greedy policy, one full episode per seed."""
    values: dict[str, list[float]] = {m.name: [] for m in table}
    for last in greedy_episodes(env, actor, seeds):  # together on a batched eval env
        for name, value in episode.compute(table, last, seconds_per_step).items():
            values[name].append(float(value))
    return {name: float(np.mean(v)) for name, v in values.items()}


def learn(parts: Parts, num_updates: int, frames: int) -> dict[str, float]:
    """``num_updates`` Double-DQN steps on replayed batches, each followed by the target update,
    the new priorities and the beta schedule; the metrics of the last step.

    Raises :class:`NonFiniteError` before a non-finite step would be applied.
    """
    for _ in range(num_updates):
        loss, grad_norm, index, td_error = parts.update_step()
        if not torch.isfinite(torch.stack((loss, grad_norm))).all():  # one check, common path
            if not torch.isfinite(loss):
                raise NonFiniteError(f"non-finite loss ({loss.item()}) at frame {frames}")
            raise NonFiniteError(f"non-finite gradient at frame {frames}")
        write_priorities(parts.replay_buffer, index, td_error)
        if parts.beta_schedule is not None:
            parts.beta_schedule.step()
    last_batch = stored_steps(parts.replay_buffer).select(*parts.actor.in_keys)[index]
    with torch.no_grad():
        q_values = parts.actor(last_batch)["chosen_action_value"]
    if not torch.isfinite(q_values).all():
        raise NonFiniteError(f"non-finite Q-values at frame {frames}")
    return {
        "train/loss": loss.item(),
        "train/q_values": q_values.mean().item(),
        "train/grad_norm": float(grad_norm),
    }


def crossed(frames: int, batch: int, interval: int) -> bool:
    """Whether the last batch of ``batch`` frames, ending at ``frames``, crossed a multiple of
    ``interval`` (stateless, so a resumed run evaluates and checkpoints where the original would)."""
    return frames // interval > (frames - batch) // interval


def make_collector(parts: Parts, budget, frames: int) -> Collector:
    """TorchRL's collector for the rest of the budget from ``frames`` (0, or a resumed count)."""
    return Collector(
        parts.env,
        parts.policy,
        frames_per_batch=int(budget.frames_per_batch),
        total_frames=int(budget.total_frames) - frames,
        init_random_frames=max(int(budget.init_random_frames) - frames, 0),
        auto_register_policy_transforms=False,  # the Q-network needs no InitTracker
    )


class FrameRate:
    """Frames per second of training alone: the time spent in :meth:`paused` (greedy
    evaluations, logs, checkpoints) is not counted."""

    def __init__(self, frames: int):
        self.start, self.start_frames, self.paused_s = time.perf_counter(), frames, 0.0

    def __call__(self, frames: int) -> float:
        return (frames - self.start_frames) / (time.perf_counter() - self.start - self.paused_s)

    @contextlib.contextmanager
    def paused(self):
        since = time.perf_counter()
        try:
            yield
        finally:
            self.paused_s += time.perf_counter() - since


def store_batch(parts: Parts, data: TensorDictBase, counters: Counters, logs, table, recent):
    """Counts and stores a collected batch; logs its finished episodes (``episodes.csv``, the
    ``recent`` progress-bar windows) and returns their mean metrics."""
    counters.frames += data.numel()
    steps = data.reshape(-1)
    parts.replay_buffer.extend(
        steps if parts.stored_keys is None else steps.select(*parts.stored_keys)
    )
    done = data["next", "done"].squeeze(-1)
    if not done.any():
        return {}
    finished = episode.compute(table, data["next"][done], step_duration(parts.config["env"]))
    logs.episodes.write(counters.episodes, counters.frames, finished)
    counters.episodes += int(done.sum())
    for name, values in recent.items():
        values.extend(finished[name].tolist())
    return {f"train/{name}": v.mean().item() for name, v in finished.items()}


def optimise(parts: Parts, cfg: DictConfig, counters: Counters, batch_frames: int) -> dict:
    """The batch's updates once the warm-up is collected, then epsilon's decay (over the frames
    the policy collects, not the warm-up's)."""
    warmup, metrics = int(cfg.budget.init_random_frames), {}
    if counters.frames >= warmup:
        num_updates = int(cfg.budget.updates_per_batch)
        metrics = learn(parts, num_updates, counters.frames)
        counters.updates += num_updates
    if counters.frames > warmup:
        parts.egreedy.step(batch_frames)
    return metrics


def interrupted(signum: int, frames: int, checkpoint: Path) -> Interrupted:
    name = signal.Signals(signum).name
    return Interrupted(
        signum,
        f"interrupted by {name} at frame {frames} ({checkpoint.name} written): rerun the same "
        "command to resume",
    )


def interrupted_twice(signum: int, frames: int, checkpoints: CheckpointManager) -> Interrupted:
    latest = checkpoints.latest()
    again = f"resume from {latest.name}" if latest else "start again"
    return Interrupted(
        signum,
        f"interrupted by {signal.Signals(signum).name} (twice) at frame {frames}: rerun the same "
        f"command to {again}",
    )


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Trains one agent as configured; returns the final greedy evaluation metrics.

    With ``cfg.resume`` true and a checkpoint in ``run_dir/checkpoints``, continues from it, so
    the run ends as an uninterrupted one would (:mod:`safelane.resume`).
    """
    if int(cfg.threads) > 0:  # before any torch work
        torch.set_num_threads(int(cfg.threads))
    run_dir, total_frames, greedy = Path(run_dir), int(cfg.budget.total_frames), cfg.greedy_eval
    checkpoints = CheckpointManager(run_dir / "checkpoints", keep=int(cfg.checkpoint.keep))
    latest = checkpoint_to_resume(run_dir, OmegaConf.to_container(cfg, resolve=True), cfg.resume)
    seed_everything(int(cfg.seed))
    parts = make_parts(cfg)
    table, seconds_per_step = episode.episode_metrics(cfg.metrics), step_duration(cfg.env)
    eval_seeds = [int(cfg.seed) + int(greedy.seed_offset) + i for i in range(int(greedy.episodes))]

    def evaluate() -> dict[str, float]:
        return evaluate_greedy(parts.eval_env, parts.actor, eval_seeds, table, seconds_per_step)

    counters = Counters()
    run_state = RunState(parts, counters, checkpoints)
    point = run_state.load(latest) if latest else None
    if latest is not None:
        print(f"resuming {latest} at frame {counters.frames}")
        if counters.frames >= total_frames:
            print(
                f"{latest} already holds the whole budget ({counters.frames} frames); nothing to do"
            )
            return evaluate()
    collector = make_collector(parts, cfg.budget, counters.frames)
    run_state.track_collector(collector)
    if point is not None:
        run_state.load_collector(point)
    # only once the whole checkpoint is restored: a refused one leaves the logs as they were
    logs = RunLogs(cfg, run_dir, [m.name for m in table], counters.frames)

    recent = {name: deque(maxlen=20) for name in (episode.SHAPED_RETURN, episode.COLLISION)}
    fps = FrameRate(counters.frames)
    progress = tqdm.tqdm(
        total=total_frames, initial=counters.frames, unit="frame", disable=not cfg.progress_bar
    )
    with StopRequests() as stop:
        try:
            for data in collector:
                metrics = store_batch(parts, data, counters, logs, table, recent)
                metrics.update(optimise(parts, cfg, counters, data.numel()))
                collector.update_policy_weights_()
                frames, last = counters.frames, counters.frames >= total_frames
                metrics["train/epsilon"] = parts.egreedy.eps.item()
                metrics["time/fps"] = fps(frames)  # wall clock: the only value not deterministic
                if parts.beta_schedule is not None:
                    metrics["train/beta"] = float(parts.replay_buffer.sampler.beta)
                with fps.paused():
                    if crossed(frames, data.numel(), int(greedy.interval_frames)) or last:
                        final = evaluate()
                        metrics.update({f"greedy_eval/{k}": v for k, v in final.items()})
                    logs.scalars(metrics, frames)
                    interval = crossed(frames, data.numel(), int(cfg.checkpoint.interval_frames))
                    if interval or last or stop.signum is not None:
                        path = run_state.save(frames)
                    if stop.signum is not None and not last:
                        raise interrupted(stop.signum, frames, path)
                progress.update(data.numel())
                progress.set_postfix(
                    fps=f"{metrics['time/fps']:.0f}",
                    eps=f"{metrics['train/epsilon']:.2f}",
                    **{name: f"{np.mean(v):.2f}" if v else "-" for name, v in recent.items()},
                )
        except _SignalAgain as again:  # stopped mid-batch: its checkpoint is not written
            raise interrupted_twice(again.signum, counters.frames, checkpoints) from None
        finally:
            progress.close()
    collector.shutdown()
    final["fps"] = fps(counters.frames)
    for env in (parts.env, parts.eval_env):
        if not env.is_closed:  # the collector closes its env once the budget is collected
            env.close()
    print(
        f"trained {counters.frames} frames ({counters.episodes} episodes, {counters.updates} "
        f"updates) in {time.perf_counter() - fps.start:.0f} s; greedy eval: return "
        f"{final[episode.SHAPED_RETURN]:.2f}, env return {final[episode.ENV_RETURN]:.2f}, "
        f"collision rate {final[episode.COLLISION]:.2f}; checkpoint {path}"
    )
    return final
