"""Where a training run's time goes, per collected frame, and what one update costs.

    python benchmarks/profile_train.py                              # highway-fast-v0 and highway-v0
    python benchmarks/profile_train.py --envs highway_fast --frames 3000 replay=uniform
    python benchmarks/profile_train.py --only run --envs highway --frames 20000 env.num_envs=10

Part 1 runs :func:`safelane.trainer.train` unchanged, at the default budget settings (one update per
frame, a checkpoint and a greedy evaluation every 1,000 frames), with timers wrapped around the
library calls it makes, and prints each one's *exclusive* time (its callees' timers subtracted) per
collected frame, grouped by the top-level phase it ran in (collection, replay extend, updates, ...).

Part 2 times one Double-DQN update in isolation on a filled buffer: SafeLane's
(:func:`safelane.trainer.learn`: TorchRL's prioritized or uniform buffer, ``DQNLoss``, ``SoftUpdate``,
priority writes) beside CleanRL's plain-PyTorch loop (``cleanrl/dqn.py``: index a tensor buffer,
``torch.no_grad`` target, MSE, Adam, an in-place soft update) on the same network and batch,
interleaved so that load from other processes hits both alike. The ratios are to that loop with
SafeLane's gradient clipping added (the plain-PyTorch update of the same maths), and to CleanRL's
loop as it is; a row with Adam's fused kernel shows the plain loop with SafeLane's optimizer.
"""

from __future__ import annotations

import argparse
import copy
import functools
import os
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import torch  # noqa: E402
from highway_env.envs.common.abstract import AbstractEnv  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import (  # noqa: E402
    PrioritizedSampler,
    RandomSampler,
    ReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.scheduler import LinearScheduler  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.gym_like import GymLikeEnv  # noqa: E402
from torchrl.objectives import DQNLoss  # noqa: E402
from torchrl.objectives.utils import TargetNetUpdater  # noqa: E402

import safelane.torchrl_access as torchrl_access  # noqa: E402
import safelane.trainer as trainer  # noqa: E402
from safelane import metrics as episode_metrics  # noqa: E402
from safelane.checkpoint import CheckpointManager  # noqa: E402
from safelane.cli import fail, positive_int  # noqa: E402
from safelane.logs import EpisodeLog, RunLogs  # noqa: E402
from safelane.replay import write_priorities  # noqa: E402
from safelane.resume import RunState  # noqa: E402
from safelane.validation import ConfigError, validate_train_config  # noqa: E402

MISSING = object()
#: the reference of the update target: CleanRL's loop with SafeLane's gradient clipping
PLAIN = "plain update (CleanRL loop + gradient clipping)"
CONF = str(Path(__file__).resolve().parents[1] / "conf")


class Timers:
    """Inclusive and exclusive wall time of nested calls, keyed by (top-level phase, name)."""

    def __init__(self) -> None:
        self.exclusive: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self.stack: list[list] = []  # [phase, name, start, time spent in timed callees]

    def wrap(self, function, name: str):
        @functools.wraps(function)
        def timed(*args, **kwargs):
            phase = self.stack[0][0] if self.stack else PHASES.get(name, "other")
            frame = [phase, name, time.perf_counter(), 0.0]
            self.stack.append(frame)
            try:
                return function(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - frame[2]
                self.stack.pop()
                self.exclusive[(phase, name)] += elapsed - frame[3]
                self.calls[(phase, name)] += 1
                if self.stack:
                    self.stack[-1][3] += elapsed

        return timed

    def patch(self, owner, attribute: str, name: str, undo: list) -> None:
        # a class attribute may be inherited: undo by deleting what was set, else by restoring
        original = vars(owner).get(attribute, MISSING)
        undo.append((owner, attribute, original))
        setattr(owner, attribute, self.wrap(getattr(owner, attribute), name))


# (owner, attribute, name): class attributes are patched for every instance; names give the table rows
PATCHES = [
    (Collector, "rollout", "collector (its own Python work)"),
    (AbstractEnv, "step", "simulation: highway-env step"),
    # env.num_envs > 1: the roads step together before each sub-env's step observes
    (torchrl_access, "simulate_together", "simulation: highway-env step"),
    (AbstractEnv, "reset", "simulation: highway-env reset"),
    (GymLikeEnv, "_step", "TorchRL GymWrapper (gym -> TensorDict)"),
    (GymLikeEnv, "_reset", "TorchRL GymWrapper (gym -> TensorDict)"),
    (TransformedEnv, "_step", "SafeLane transforms (features, reward, stats, obs)"),
    (TransformedEnv, "_reset", "SafeLane transforms (features, reward, stats, obs)"),
    (ReplayBuffer, "extend", "replay extend"),
    (TensorDictReplayBuffer, "extend", "replay extend"),
    (ReplayBuffer, "sample", "replay sample"),
    # the compiled update draws its indices from the sampler itself (trainer.make_update_step)
    (PrioritizedSampler, "sample", "replay sample"),
    (RandomSampler, "sample", "replay sample"),
    (trainer, "write_priorities", "priority update"),
    (DQNLoss, "forward", "loss forward (DQNLoss, double target)"),
    (torch.Tensor, "backward", "backward"),
    (torch.nn.utils, "clip_grad_norm_", "gradient clipping"),
    (torch.optim.Optimizer, "zero_grad", "optimizer"),
    (torch.optim.Adam, "step", "optimizer"),
    (TargetNetUpdater, "step", "target update (SoftUpdate)"),
    (LinearScheduler, "step", "beta schedule"),
    (trainer, "learn", "updates: learn() itself"),
    (trainer, "evaluate_greedy", "greedy evaluation"),
    (RunState, "save", "checkpoint: capture state"),  # exclusive of the write below
    (CheckpointManager, "save", "checkpoint: write files"),
    (RunLogs, "scalars", "logging"),
    (EpisodeLog, "write", "logging"),
    (episode_metrics, "compute", "episode metrics"),
]


#: the phase a top-level call starts
PHASES = {
    "collector (its own Python work)": "collection",
    "updates: learn() itself": "updates",
    "replay extend": "replay extend",
    "greedy evaluation": "greedy evaluation",
    "checkpoint: capture state": "checkpoint",
    "checkpoint: write files": "checkpoint",
    "logging": "logging",
    "episode metrics": "logging",
}


def profile_run(cfg) -> tuple[Timers, float, int]:
    """Runs ``train(cfg)`` with the timers in; returns them, the run's wall time and its frames."""
    timers, undo = Timers(), []
    original_make_parts = trainer.make_parts

    def make_parts(c):  # the collection policy is an instance: time it there
        parts = original_make_parts(c)
        parts.policy.forward = timers.wrap(parts.policy.forward, "policy (Q-network + epsilon)")
        return parts

    for owner, attribute, name in PATCHES:
        timers.patch(owner, attribute, name, undo)
    trainer.make_parts = make_parts
    try:
        with tempfile.TemporaryDirectory() as run_dir:
            start = time.perf_counter()
            trainer.train(cfg, Path(run_dir))
            wall = time.perf_counter() - start
    finally:
        trainer.make_parts = original_make_parts
        for owner, attribute, original in reversed(undo):
            if original is MISSING:
                delattr(owner, attribute)
            else:
                setattr(owner, attribute, original)
    return timers, wall, int(cfg.budget.total_frames)


def print_profile(env_id: str, timers: Timers, wall: float, frames: int) -> None:
    print(f"\n### {env_id}: {frames} frames in {wall:.1f} s ({frames / wall:.1f} frames/s overall)")
    print("| phase | what | ms per frame | % of run | calls |")
    print("|---|---|---:|---:|---:|")
    phases: dict[str, float] = defaultdict(float)
    for (phase, _), seconds in timers.exclusive.items():
        phases[phase] += seconds
    for phase in sorted(phases, key=phases.get, reverse=True):
        rows = [(k, s) for k, s in timers.exclusive.items() if k[0] == phase]
        for (_, name), seconds in sorted(rows, key=lambda r: -r[1]):
            calls = timers.calls[(phase, name)]
            print(
                f"| {phase} | {name} | {1e3 * seconds / frames:.3f} | "
                f"{100 * seconds / wall:.1f} | {calls} |"
            )
    untimed = wall - sum(phases.values())
    print(
        f"| loop | train() outside the timed calls | {1e3 * untimed / frames:.3f} | "
        f"{100 * untimed / wall:.1f} | |"
    )
    print(
        "\nby phase: "
        + ", ".join(
            f"{phase} {1e3 * phases[phase] / frames:.2f} ms/frame ({100 * phases[phase] / wall:.0f} %)"
            for phase in sorted(phases, key=phases.get, reverse=True)
        )
    )


# -- part 2: one update, SafeLane vs CleanRL -------------------------------------------------------
def safelane_update(cfg, steps: int):
    """A closure running ``steps`` SafeLane updates on a buffer of 10,000 stored env steps (random
    actions; the keys ``replay.store`` keeps), as the trainer stores them."""
    parts = trainer.make_parts(cfg)
    collected = parts.env.rollout(500, break_when_any_done=False)
    if parts.stored_keys is not None:
        collected = collected.select(*parts.stored_keys)
    for _ in range(20):
        parts.replay_buffer.extend(collected)
    if parts.beta_schedule is not None:  # many steps: keep beta inside its range
        parts.beta_schedule.num_steps = 10**9
    return lambda: trainer.learn(parts, steps, 0), parts


def cleanrl_update(parts, cfg, steps: int, clip: bool = False, fused: bool = False):
    """CleanRL's dqn.py update on the same Q-network (deep-copied), batch, lr, gamma and tau;
    ``clip``: with SafeLane's gradient clipping (``agent.max_grad_norm``) after the backward pass,
    the plain-PyTorch update of the same maths; ``fused``: with Adam's fused kernel, as SafeLane's
    optimizer."""
    q_network = copy.deepcopy(parts.actor.module[0].module)  # the bare nn.Module
    target_network = copy.deepcopy(q_network)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=float(cfg.agent.lr), fused=fused)
    max_grad_norm = float(cfg.agent.max_grad_norm)
    gamma, tau, batch = (
        float(cfg.agent.gamma),
        float(cfg.agent.target_updater.tau),
        int(cfg.agent.batch_size),
    )
    capacity, shape = 10_000, parts.observation_shape
    observations, next_observations = torch.randn(capacity, *shape), torch.randn(capacity, *shape)
    actions = torch.randint(int(parts.env.action_spec.space.n), (capacity,))
    rewards, dones = torch.randn(capacity), torch.zeros(capacity)

    def run():
        for _ in range(steps):
            index = torch.randint(capacity, (batch,))
            with torch.no_grad():
                next_actions = q_network(next_observations[index]).argmax(dim=1, keepdim=True)
                next_q = target_network(next_observations[index]).gather(1, next_actions).squeeze(1)
                td_target = rewards[index] + gamma * next_q * (1 - dones[index])
            q = q_network(observations[index]).gather(1, actions[index].unsqueeze(1)).squeeze(1)
            loss = torch.nn.functional.mse_loss(q, td_target)
            optimizer.zero_grad()
            loss.backward()
            if clip:
                torch.nn.utils.clip_grad_norm_(q_network.parameters(), max_grad_norm)
            optimizer.step()
            for target_param, param in zip(
                target_network.parameters(), q_network.parameters(), strict=True
            ):
                target_param.data.copy_(tau * param.data + (1.0 - tau) * target_param.data)

    return run


def print_update_costs(cfg, stored_all_cfg, steps: int, runs: int, compile_update: bool) -> None:
    """SafeLane's update as configured, with ``replay.store=all`` (every key stored, as before
    ``replay.store`` existed), optionally with ``agent.compile=true`` (the update step compiled),
    and CleanRL's loop, interleaved."""
    safelane_run, parts = safelane_update(cfg, steps)
    stored_all_run, _ = safelane_update(stored_all_cfg, steps)
    measures = {
        f"SafeLane learn(), replay.store={cfg.replay.store}": safelane_run,
        "SafeLane learn(), replay.store=all": stored_all_run,
    }
    if compile_update:
        compiled_cfg = copy.deepcopy(cfg)
        compiled_cfg.agent.compile = True
        compiled_run, _ = safelane_update(compiled_cfg, steps)
        start = time.perf_counter()
        compiled_run()  # the first call compiles
        print(
            f"agent.compile=true: the first {steps} updates (compiling) took "
            f"{time.perf_counter() - start:.1f} s"
        )
        measures["SafeLane learn(), agent.compile=true"] = compiled_run
    measures["CleanRL loop"] = cleanrl_update(parts, cfg, steps)
    measures[PLAIN] = cleanrl_update(parts, cfg, steps, clip=True)
    measures[f"{PLAIN}, fused Adam"] = cleanrl_update(parts, cfg, steps, clip=True, fused=True)
    times = {name: [] for name in measures}
    for _ in range(runs):
        for name, run in measures.items():
            start = time.perf_counter()
            run()
            times[name].append(1e6 * (time.perf_counter() - start) / steps)
    print(
        f"\n### One update: batch {cfg.agent.batch_size}, replay {cfg.replay.kind}, network "
        f"{cfg.agent.network.kind}, {torch.get_num_threads()} thread(s); "
        f"median of {runs} x {steps} updates"
    )
    print("| loop | µs per update | runs | ratio to the plain update | ratio to CleanRL |")
    print("|---|---:|---|---:|---:|")
    plain, clean = statistics.median(times[PLAIN]), statistics.median(times["CleanRL loop"])
    for name, values in times.items():
        median = statistics.median(values)
        runs_text = ", ".join(f"{v:.0f}" for v in values)
        print(
            f"| {name} | {median:.0f} | {runs_text} | {median / plain:.2f} | {median / clean:.2f} |"
        )
    print_update_parts(parts, float(cfg.agent.max_grad_norm), steps)


def print_update_parts(parts, max_grad_norm: float, steps: int) -> None:
    """The calls of one :func:`safelane.trainer.learn` update, timed one by one over ``steps``
    updates (the same calls in the same order; the finiteness checks are left out)."""
    loss_module, optimizer, buffer = parts.loss_module, parts.optimizer, parts.replay_buffer
    calls = {
        "replay sample": lambda state: state.update(sample=buffer.sample()),
        "DQNLoss forward": lambda state: state.update(loss=loss_module(state["sample"])["loss"]),
        "zero_grad": lambda state: optimizer.zero_grad(),
        "backward": lambda state: state["loss"].backward(),
        "gradient clipping": lambda state: torch.nn.utils.clip_grad_norm_(
            loss_module.parameters(), max_grad_norm
        ),
        "optimizer step": lambda state: optimizer.step(),
        "target update": lambda state: parts.target_updater.step(),
        "priority write": lambda state: write_priorities(
            buffer, state["sample"]["index"], state["sample"]["td_error"]
        ),
        "beta schedule": lambda state: parts.beta_schedule and parts.beta_schedule.step(),
    }
    totals = dict.fromkeys(calls, 0.0)
    for _ in range(steps):
        state = {}
        for name, call in calls.items():
            start = time.perf_counter()
            call(state)
            totals[name] += time.perf_counter() - start
    print(f"\n### One update, call by call (SafeLane learn(), {steps} updates)")
    print("| call | µs per update |")
    print("|---|---:|")
    for name, total in totals.items():
        print(f"| {name} | {1e6 * total / steps:.0f} |")
    print(f"| all | {1e6 * sum(totals.values()) / steps:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--envs", default="highway_fast,highway", help="conf/env entries")
    parser.add_argument(
        "--frames", type=positive_int, default=3000, help="frames of the profiled run"
    )
    parser.add_argument(
        "--updates", type=positive_int, default=300, help="updates per timing (part 2)"
    )
    parser.add_argument("--runs", type=positive_int, default=5, help="timings per loop (part 2)")
    parser.add_argument("--only", choices=("run", "update"), help="only part 1 or part 2")
    parser.add_argument(
        "--compile", action="store_true", help="part 2 also with agent.compile=true"
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. replay=uniform")
    args = parser.parse_args()
    base = [
        f"budget.total_frames={args.frames}",
        "logger=csv",
        "progress_bar=false",
        *args.overrides,
    ]
    envs = args.envs.split(",")
    with initialize_config_dir(CONF, version_base="1.3"):
        configs = {env: compose("config", overrides=[f"env={env}", *base]) for env in envs}
        stored_all = compose("config", overrides=[f"env={envs[0]}", *base, "replay.store=all"])
    try:  # as train.py would: train() itself assumes a checked config
        for cfg in [*configs.values(), stored_all]:
            validate_train_config(cfg)
    except ConfigError as error:
        fail(str(error))
    first = configs[envs[0]]
    if int(first.threads) > 0:
        torch.set_num_threads(int(first.threads))
    if args.only != "update":
        for cfg in configs.values():
            print_profile(cfg.env.id, *profile_run(cfg))
    if args.only != "run":
        print_update_costs(first, stored_all, args.updates, args.runs, args.compile)


if __name__ == "__main__":
    main()
