"""EnvPool's highway-v0 beside SafeLane's fast simulation and stock highway-env, measured in one run.

Not part of SafeLane's dependencies: run it in a separate venv that has envpool, torch, torchrl,
tensordict, highway-env (hydra-core for the SafeLane TorchRL env row; tqdm, scipy and pandas for
``train_envpool.py``), with SafeLane on the path::

    python -m venv ../venv-envpool
    ../venv-envpool/bin/pip install envpool==1.2.5 torch==2.14.1 torchrl==0.14.1 \
        tensordict==0.14.3 highway-env==1.12.1 hydra-core==1.3.8 treevalue tqdm scipy pandas
    PYTHONPATH=. ../venv-envpool/bin/python benchmarks/bench_envpool.py [--runs 3] [--steps 40]

Prints, as Markdown:

1. envpool's highway API as found (observation layout and scales, checked against its own vehicle
   states; which vehicles behind the ego it shows; actions; info; auto-reset; seeding), and whether
   TorchRL's ``MultiThreadedEnv`` takes it;
2. steps/s, random actions, runs interleaved, medians: envpool (1 env on 1 thread, 8 envs on 1 and
   2 threads, through TorchRL's ``MultiThreadedEnv``, and with SafeLane's transforms on its
   de-normalised observation) vs SafeLane's fast simulation and stock highway-env, same env id;
3. whether envpool's traffic is highway-env's: crash rate, episode length and speed under the same
   fixed policies, envpool vs the exact simulation (SafeLane's fast backend, bit-identical to stock);
4. what envpool's observation loses for SafeLane: on the exact simulation, SafeLane's shield and
   rear TTC from the full observation (followers visible) vs from the rows envpool would show
   (highway-env's ``see_behind=False``: nothing more than 2 vehicle lengths behind).
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import envpool  # noqa: E402
import highway_env  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torchrl  # noqa: E402
from torchrl.data import Categorical, Composite, OneHot, Unbounded  # noqa: E402
from torchrl.envs import Compose, EnvBase, MultiThreadedEnv, Transform, TransformedEnv  # noqa: E402
from torchrl.envs.libs.gym import set_gym_backend  # noqa: E402

from safelane.sim import make_highway  # noqa: E402
from safelane.transforms import (  # noqa: E402
    KINEMATICS_OBSERVATION,
    AdaptiveSafetyReward,
    NormalizeKinematics,
    SafetyFeatures,
    SafetyShield,
)
from safelane.transforms.keys import CRASHED, OBSERVATION  # noqa: E402
from safelane.transforms.safety_features import _REAR_ANY_STEP  # noqa: E402

CONF = str(Path(__file__).resolve().parents[1] / "conf")
MAX_SPEED = 40.0  # highway-env's Vehicle.MAX_SPEED: envpool normalises with highway-env's ranges
LANE_WIDTH = 4.0
VEHICLE_LENGTH = 5.0


def ep_make(env_id: str, num_envs: int = 1, threads: int = 1, seed: int = 0, **kwargs):
    return envpool.make(
        env_id,
        env_type="gymnasium",
        num_envs=num_envs,
        batch_size=num_envs,
        num_threads=threads,
        seed=seed,
        **kwargs,
    )


def denormalise(obs: np.ndarray, lanes_count: int) -> np.ndarray:
    """envpool's Kinematics rows (presence, x, y, vx, vy in [-1, 1]) in metres and m/s: highway-env's
    default ranges x +-5 MAX_SPEED, y +-lanes*width, v +-2 MAX_SPEED (ego row absolute, x clipped)."""
    scale = np.array([1.0, 5 * MAX_SPEED, LANE_WIDTH * lanes_count, 2 * MAX_SPEED, 2 * MAX_SPEED])
    return obs * scale


class SpecsMultiThreadedEnv(MultiThreadedEnv):
    """TorchRL's ``MultiThreadedEnv`` with its specs read through gymnasium: torchrl 0.14.1
    converts them under ``set_gym_backend("gym")``, but envpool 1.2.5 has gymnasium spaces only."""

    def _make_specs(self, env) -> None:
        with set_gym_backend("gymnasium"):
            self.action_spec = self._get_action_spec()
            output_spec = self._get_output_spec()
            self.observation_spec = output_spec["full_observation_spec"]
            self.reward_spec = output_spec["full_reward_spec"]
            self.done_spec = output_spec["full_done_spec"]


class GymnasiumMultiThreadedEnv(SpecsMultiThreadedEnv):
    """:class:`SpecsMultiThreadedEnv` that resets finished envs explicitly (EnvBase's
    ``step_and_maybe_reset``: envpool's ``reset(env_ids)``), so no transition is envpool's
    auto-reset step (whose action is ignored); ``one_hot``: a one-hot action spec, as SafeLane's
    agent takes (``GymWrapper``'s default)."""

    step_and_maybe_reset = EnvBase.step_and_maybe_reset

    def __init__(self, *args, one_hot: bool = False, **kwargs):
        self._one_hot = one_hot
        super().__init__(*args, **kwargs)

    def _make_specs(self, env) -> None:
        super()._make_specs(env)
        if self._one_hot:
            n = int(self._env.spec.action_space.n)
            self.action_spec = OneHot(
                n, shape=(self.num_workers, n), device=self.device, dtype=torch.int64
            )

    def _get_reward_spec(self):  # (*batch, 1), as GymWrapper's and SafeLane's reward
        return Unbounded(device=self.device, shape=(*self.batch_size, 1))

    def _get_done_spec(self):
        flag = Categorical(2, device=self.device, shape=(*self.batch_size, 1), dtype=torch.bool)
        return Composite(
            done=flag,
            truncated=flag.clone(),
            terminated=flag.clone(),
            shape=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict):
        if tensordict is not None and "_reset" in tensordict:  # (*batch, 1) -> (*batch,)
            reset = tensordict.get("_reset").reshape(self.batch_size)
            tensordict = tensordict.empty().set("_reset", reset)
        return super()._reset(tensordict)

    @torch.no_grad()
    def _step(self, tensordict):
        action = tensordict.get(self.action_key).to(torch.device("cpu"))
        if self._one_hot:
            action = action.argmax(-1)
        out = self._transform_step_output(self._env.step(action.numpy()))
        for key in ("reward", "done", "terminated", "truncated"):
            out.set(key, torch.as_tensor(out.get(key)).reshape(*self.batch_size, 1))
        return out


class EnvPoolToSafeLane(Transform):
    """envpool's observation de-normalised into SafeLane's units, ``crashed`` from ``terminated``
    (highway-v0 terminates on a crash only; ``MultiThreadedEnv`` drops envpool's info)."""

    def __init__(self, lanes_count: int):
        super().__init__(in_keys=[OBSERVATION], out_keys=[OBSERVATION])
        scale = denormalise(np.ones(5), lanes_count)
        self.scale = torch.tensor(scale, dtype=torch.float32)

    def _convert(self, td):
        td.set(OBSERVATION, td.get(OBSERVATION) * self.scale)
        done = td.get("terminated", None)
        crashed = torch.zeros(td.batch_size, dtype=torch.bool) if done is None else done.bool()
        td.set(CRASHED, crashed.reshape(*td.batch_size, 1))
        return td

    def _call(self, next_tensordict):
        return self._convert(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._convert(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[CRASHED] = Categorical(
            2, shape=(*observation_spec.shape, 1), dtype=torch.bool
        )
        return observation_spec


# -- 1. the API ------------------------------------------------------------------------------------
def api_facts() -> None:
    print("## 1. envpool's highway API\n")
    ids = [e for e in envpool.list_all_envs() if "ighway" in e]
    print(f"- env ids: {ids}")
    spec = envpool.make_spec("highway-v0")
    cfg = spec.config._asdict()
    knobs = {k: cfg[k] for k in ("lanes_count", "vehicles_count", "vehicles_density")}
    knobs["observation_vehicles_count"] = cfg["observation_vehicles_count"]
    print(
        f"- observation {spec.observation_space}, action {spec.action_space}; config knobs {knobs}"
    )
    for bad in ("see_behind", "normalize", "absolute", "features", "action"):
        try:
            envpool.make("highway-v0", env_type="gymnasium", num_envs=1, **{bad: None})
            print(f"  - `{bad}` accepted")
        except TypeError:
            print(f"  - no `{bad}` knob (TypeError)")

    errors, worst_rear, hidden_steps, steps = [], 0.0, 0, 0
    for lanes in (3, 4):
        env = ep_make("highway-v0", seed=5, lanes_count=lanes, observation_vehicles_count=10)
        obs, info = env.reset()
        rng = np.random.default_rng(1)
        for _ in range(150):
            obs, _, term, trunc, info = env.step(rng.choice([0, 1, 2, 3, 3, 3], size=1))
            state = env.debug_states()[0]
            ego, others = state.vehicles[0], state.vehicles[1:]
            rows = denormalise(obs[0], lanes)
            # the nearest rows against envpool's own vehicle states (relative x, y; vx)
            truth = {
                (round(v.x - ego.x, 1), round(v.y - ego.y, 1)): v.speed * np.cos(v.heading)
                - ego.speed * np.cos(ego.heading)
                for v in others
            }
            for row in rows[1:]:
                if row[0] > 0 and abs(row[1]) < 199:
                    key = (round(float(row[1]), 1), round(float(row[2]), 1))
                    if key in truth:
                        errors.append(abs(truth[key] - row[3]))
            errors.append(abs(rows[0, 2] - ego.y))
            errors.append(abs(rows[0, 3] - ego.speed * np.cos(ego.heading)))
            shown = rows[1:][rows[1:, 0] > 0]
            if len(shown):
                worst_rear = min(worst_rear, float(shown[:, 1].min()))
            behind = [v for v in others if -100 < v.x - ego.x < -2 * VEHICLE_LENGTH]
            hidden_steps += bool(behind)
            steps += 1
            if term[0] or trunc[0]:
                env.reset()
    print(
        "- observation: (presence, x, y, vx, vy), normalised to [-1, 1] by highway-env's default "
        "ranges (x +-200 m, y +-4 m x lanes_count, vx/vy +-80 m/s), ego row absolute (its x clipped "
        "to 1), others relative; de-normalised rows match envpool's vehicle states to "
        f"{max(errors):.1e} (max abs error, m or m/s, {len(errors)} values)"
    )
    print(
        f"- vehicles behind the ego: the most negative relative x shown is {worst_rear:.1f} m "
        f"(highway-env's see_behind=False: > -2 vehicle lengths); on {hidden_steps}/{steps} steps a "
        "vehicle 10-100 m behind the ego existed and was not shown"
    )
    print(f"- info keys: {sorted(k for k in info if k != 'players')} (no on_road, no reward terms)")
    print("- actions: highway-env's 5 meta-actions, MDPVehicle ego (target speeds 20/25/30 m/s);")
    print("  no lateral-only action set, no IDM-driven ego (SafeLane's env.longitudinal=idm)")

    env = ep_make("highway-v0", seed=1)
    env.reset()
    for t in range(60):
        _, reward, term, trunc, info = env.step(np.array([3]))
        if term[0] or trunc[0]:
            _, reward, term, trunc, info = env.step(np.array([0]))
            print(
                f"- auto-reset: the step after an episode's end (step {t + 1}) ignores its action "
                f"and returns the new episode's first observation (elapsed_step "
                f"{int(info['elapsed_step'][0])}, reward {float(reward[0])})"
            )
            break

    def trajectory(seed):
        env = ep_make("highway-v0", seed=seed)
        out = [env.reset()[0]]
        for a in np.random.default_rng(0).integers(5, size=15):
            out.append(env.step(np.array([a]))[0])
        return np.concatenate(out)

    same = np.array_equal(trajectory(3), trajectory(3))
    other = not np.array_equal(trajectory(3), trajectory(4))
    hw = make_highway("highway-v0", {}, fast_sim=True)
    hw_obs, _ = hw.reset(seed=3)
    ep_obs = ep_make("highway-v0", seed=3).reset()[0][0]
    print(
        f"- seeding: same seed, same trajectory: {same}; another seed differs: {other}; "
        f"highway-env's first observation for seed 3 equals envpool's: "
        f"{np.allclose(hw_obs, ep_obs, atol=1e-4)}"
    )

    try:
        MultiThreadedEnv(2, "highway-v0", create_env_kwargs={"num_threads": 1})
        print(f"- TorchRL {torchrl.__version__} MultiThreadedEnv: works as shipped")
    except Exception as exc:  # noqa: BLE001  (report whatever it raises)
        print(
            f"- TorchRL {torchrl.__version__} MultiThreadedEnv as shipped: fails "
            f"({type(exc).__name__}: {str(exc).splitlines()[0][:110]})"
        )
    env = SpecsMultiThreadedEnv(2, "highway-v0", create_env_kwargs={"num_threads": 1})
    td = env.rollout(80, break_when_any_done=False)
    done = td["next", "done"]
    after = torch.zeros_like(done)
    after[:, 1:] = done[:, :-1]  # the transitions right after an episode's end
    rewards = td["next", "reward"][after]
    print(
        "  - with its specs read through gymnasium (SpecsMultiThreadedEnv here): works; "
        f"keys {sorted(td['next'].keys())} (envpool's info is dropped: no crashed, no "
        f"speed); of {int(after.sum())} transitions right after an episode's end, "
        f"{int((rewards == 0).sum())} have reward 0 and {int(td['next', 'done'][after].sum())} "
        "are done: the rollout records envpool's reset step as a transition (terminal "
        "observation -> first observation, action ignored); GymnasiumMultiThreadedEnv here "
        "resets finished envs explicitly instead (used below)"
    )
    print()


# -- 2. speed --------------------------------------------------------------------------------------
def sps_envpool(env_id, num_envs, threads, steps, seed):
    env = ep_make(env_id, num_envs, threads, seed)
    env.reset()
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.integers(5, size=num_envs))
    return steps * num_envs / (time.perf_counter() - start)


def sps_torchrl_envpool(env_id, num_envs, steps, seed, transforms=False):
    base = GymnasiumMultiThreadedEnv(
        num_envs,
        env_id,
        create_env_kwargs={"num_threads": 1, "seed": seed, "observation_vehicles_count": 10},
    )
    env = base
    if transforms:
        lanes = int(envpool.make_spec(env_id).config.lanes_count)
        env = TransformedEnv(
            base,
            Compose(
                EnvPoolToSafeLane(lanes),
                SafetyFeatures(lanes_count=lanes),
                AdaptiveSafetyReward(),
                NormalizeKinematics(),
            ),
        )
    env.rollout(2, break_when_any_done=False)
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return steps * num_envs / (time.perf_counter() - start)


def sps_highway(env_id, fast, steps, seed):
    env = make_highway(env_id, {}, fast_sim=fast)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    elapsed = 0.0
    for _ in range(steps):
        action = int(rng.integers(5))
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            env.reset(seed=int(rng.integers(2**31)))
    return steps / elapsed


def sps_safelane_torchrl(env_name, steps, seed):
    from hydra import compose, initialize_config_dir

    from safelane.env import make_env

    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("config", overrides=[f"env={env_name}"])
    env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=seed)
    env.rollout(2, break_when_any_done=False)
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)
    return steps / (time.perf_counter() - start)


def speed(runs: int, steps: int) -> None:
    print(f"## 2. steps/s, random actions (medians of {runs} interleaved runs)\n")
    print("| env id | what | steps/s | / stock highway-env | / SafeLane fast sim |")
    print("|---|---|---:|---:|---:|")
    for env_id, mult, safelane_conf in (("highway-v0", 1, "highway"), ("highway-fast-v0", 6, None)):
        n = steps * mult
        measures = {
            "stock highway-env, gym step": lambda s, n=n, e=env_id: sps_highway(e, False, n, s),
            "SafeLane fast sim, gym step": lambda s, n=n, e=env_id: sps_highway(e, True, n, s),
            "envpool, 1 env, 1 thread": lambda s, n=n, e=env_id: sps_envpool(e, 1, 1, 10 * n, s),
            "envpool, 8 envs, 1 thread": lambda s, n=n, e=env_id: sps_envpool(e, 8, 1, 2 * n, s),
            "envpool, 8 envs, 2 threads": lambda s, n=n, e=env_id: sps_envpool(e, 8, 2, 2 * n, s),
            "envpool via TorchRL MultiThreadedEnv, 8 envs": lambda s, n=n, e=env_id: (
                sps_torchrl_envpool(e, 8, 2 * n, s)
            ),
            "envpool via MultiThreadedEnv, 8 envs + SafeLane transforms": lambda s, n=n, e=env_id: (
                sps_torchrl_envpool(e, 8, 2 * n, s, transforms=True)
            ),
        }
        if safelane_conf is not None:  # the SafeLane TorchRL env of the same env id (conf/env)
            measures["SafeLane TorchRL env (fast sim, lateral+IDM, transforms)"] = (
                lambda s, n=n, c=safelane_conf: sps_safelane_torchrl(c, n, s)
            )
        results = {name: [] for name in measures}
        for run in range(runs):
            for name, measure in measures.items():
                results[name].append(measure(run))
        stock = statistics.median(results["stock highway-env, gym step"])
        fast = statistics.median(results["SafeLane fast sim, gym step"])
        for name, values in results.items():
            m = statistics.median(values)
            print(f"| {env_id} | {name} | {m:.1f} | {m / stock:.1f}x | {m / fast:.1f}x |")
        print(f"  done: {env_id}", file=sys.stderr, flush=True)
    print()


# -- 3. same traffic model? ------------------------------------------------------------------------
POLICIES = {"always keep lane (IDLE)": (1,), "random lateral (left/keep/right)": (0, 1, 2)}


def episodes_envpool(env_id, actions, episodes, seed):
    env = ep_make(env_id, 8, 1, seed)
    env.reset()
    rng = np.random.default_rng(seed)
    crashes, lengths, speeds = [], [], []
    length = np.zeros(8, dtype=int)
    while len(lengths) < episodes:
        _, _, term, trunc, info = env.step(rng.choice(actions, size=8))
        length += 1
        speeds.extend(info["speed"].tolist())
        for i in np.flatnonzero(term | trunc):
            crashes.append(bool(info["crashed"][i]))
            lengths.append(int(length[i]))
            length[i] = -1  # envpool's next step is the reset step: not counted
    return crashes[:episodes], lengths[:episodes], speeds


def episodes_highway(env_id, actions, episodes, seed):
    env = make_highway(env_id, {}, fast_sim=True)
    rng = np.random.default_rng(seed)
    crashes, lengths, speeds = [], [], []
    for ep in range(episodes):
        env.reset(seed=seed * 10_000 + ep)
        for t in range(1, 10_000):
            _, _, term, trunc, info = env.step(int(rng.choice(actions)))
            speeds.append(info["speed"])
            if term or trunc:
                crashes.append(bool(info["crashed"]))
                lengths.append(t)
                break
    return crashes, lengths, speeds


def traffic(episodes: int) -> None:
    print(
        f"## 3. same traffic? fixed policies, {episodes} episodes (exact) / {8 * episodes} (envpool)\n"
    )
    print(
        "| env id | policy | simulation | crash rate (95% CI) | mean length [steps] | mean speed [m/s] |"
    )
    print("|---|---|---|---:|---:|---:|")
    for env_id in ("highway-v0", "highway-fast-v0"):
        for policy, actions in POLICIES.items():
            for name, fn, n in (
                ("highway-env (SafeLane fast sim, exact)", episodes_highway, episodes),
                ("envpool", episodes_envpool, 8 * episodes),
            ):
                crashes, lengths, speeds = fn(env_id, actions, n, seed=1)
                p = float(np.mean(crashes))
                half = 1.96 * np.sqrt(max(p * (1 - p), 1e-9) / len(crashes))
                print(
                    f"| {env_id} | {policy} | {name} | {p:.2f} +- {half:.2f} | "
                    f"{np.mean(lengths):.1f} | {np.mean(speeds):.2f} |"
                )
        print(f"  done: {env_id}", file=sys.stderr, flush=True)
    print()


# -- 4. what the observation loses -----------------------------------------------------------------
def lost(steps: int) -> None:
    print(
        f"## 4. what envpool's observation loses for SafeLane ({steps} steps, exact simulation)\n"
    )
    print(
        "SafeLane's env (highway-v0, 3 lateral actions, random actions); each step's features "
        "from the full observation (followers visible) vs from the rows envpool would show "
        "(nothing more than 10 m behind):\n"
    )
    print(
        "| ego speed | steps with rear TTC < 3 s | of them missed | shield allows a change it "
        "forbids with followers | traffic density with / without followers [veh/km/lane] |"
    )
    print("|---|---:|---:|---:|---:|")
    for label, idm_speed in (
        ("IDM to 30 m/s (SafeLane's default)", 30.0),
        ("fixed 25 m/s (envpool's)", None),
    ):
        counts = lost_counts(steps, idm_speed)
        print(
            f"| {label} | {int(counts['rear_ttc_lt3'])} | {int(counts['rear_ttc_lt3_missed'])} | "
            f"{int(counts['mask_stricter'])} | {counts['density_full']:.1f} / "
            f"{counts['density_ep']:.1f} |"
        )
    print()


def lost_counts(steps: int, idm_speed: float | None) -> dict[str, float]:
    lanes, rows = 4, 10
    config = {
        "observation": dict(KINEMATICS_OBSERVATION, vehicles_count=3 * rows),
        "action": {"type": "DiscreteMetaAction", "longitudinal": False, "lateral": True},
    }
    env = make_highway("highway-v0", config, fast_sim=True, idm_target_speed=idm_speed)
    features = SafetyFeatures(lanes_count=lanes)
    shield = SafetyShield(lanes_count=lanes)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    counts = dict.fromkeys(
        ("rear_ttc_lt3", "rear_ttc_lt3_missed", "mask_stricter", "density_full", "density_ep"), 0.0
    )
    for _ in range(steps):
        full = torch.as_tensor(obs[:rows], dtype=torch.float32)
        keep = np.concatenate([[True], obs[1:, 1] > -2 * VEHICLE_LENGTH]) & (obs[:, 0] > 0)
        shown = obs[keep][:rows]
        ep = torch.zeros_like(full)
        ep[: len(shown)] = torch.as_tensor(shown, dtype=torch.float32)
        f_full, f_ep = features.observation_features(full), features.observation_features(ep)
        rear_full, rear_ep = float(f_full[_REAR_ANY_STEP]), float(f_ep[_REAR_ANY_STEP])
        counts["rear_ttc_lt3"] += rear_full < 3
        counts["rear_ttc_lt3_missed"] += rear_full < 3 and rear_ep >= 3
        m_full, m_ep = shield.action_mask(full), shield.action_mask(ep)
        counts["mask_stricter"] += bool((m_ep & ~m_full).any())
        counts["density_full"] += float(f_full["traffic_density"]) / steps
        counts["density_ep"] += float(f_ep["traffic_density"]) / steps
        obs, _, term, trunc, _ = env.step(int(rng.integers(3)))
        if term or trunc:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=40, help="stock highway-v0 steps per run")
    parser.add_argument("--episodes", type=int, default=40, help="exact-simulation episodes (3.)")
    parser.add_argument("--lost-steps", type=int, default=600, help="steps of section 4")
    parser.add_argument("--sections", default="1,2,3,4")
    args = parser.parse_args(argv)
    sections = set(args.sections.split(","))
    print(
        f"envpool {envpool.__version__}, highway-env {highway_env.__version__}, torch "
        f"{torch.__version__}, torchrl {torchrl.__version__}, numpy {np.__version__}, Python "
        f"{platform.python_version()}, {os.cpu_count()} CPUs\n"
    )
    torch.set_num_threads(1)
    if "1" in sections:
        api_facts()
    if "2" in sections:
        speed(args.runs, args.steps)
    if "3" in sections:
        traffic(args.episodes)
    if "4" in sections:
        lost(args.lost_steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
