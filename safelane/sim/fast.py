"""Accelerated highway environments, bit-identical to highway-env's ``highway-v0``/``highway-fast-v0``.

Nothing in highway-env is patched. :class:`FastHighwayEnv` and :class:`FastHighwayEnvFast`
subclass the stock environments and let the stock code build the scene (so configuration handling
and random number consumption are untouched), the vehicles' placement by a transcription of the
stock code that draws the same numbers in the same order (:mod:`safelane.sim.scene`: linear
instead of quadratic in the vehicle count); then they swap the class of the objects they own for
an accelerated subclass that adds no state:

* ``Road`` -> :class:`~safelane.sim.road.FastRoad` (neighbour index, collision broad phase,
  vectorised ``close_objects_to``), ``RoadNetwork`` -> :class:`~safelane.sim.road.FastRoadNetwork`;
* ``IDMVehicle``/``MDPVehicle`` -> :class:`~safelane.sim.vehicles.FastIDMVehicle` /
  :class:`~safelane.sim.vehicles.FastMDPVehicle` (exact scalar paths);
* ``KinematicObservation`` -> :class:`~safelane.sim.observation.FastKinematicObservation` (no
  pandas).

With these classes, each simulation substep (``Road.act`` and ``Road.step``) runs vectorised across
vehicles (:mod:`safelane.sim.substep`), in the stock order of operations.

Objects of any other class (a custom ``other_vehicles_type``, another observation type, ...) are
left as they are and run the stock code. The exactness arguments are in each module's docstring;
they rely on highway-env's implementation, hence :data:`FAST_SIM_VERIFIED_VERSIONS`.
"""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import highway_env
import numpy as np
from highway_env.envs.common.action import DiscreteMetaAction
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.road.road import Road, RoadNetwork

from safelane.sim import scene, traffic
from safelane.sim.observation import FastKinematicObservation
from safelane.sim.road import FastRoad, FastRoadNetwork
from safelane.sim.vehicles import FAST_VEHICLE_CLASSES

__all__ = [
    "FAST_SIM_VERIFIED_VERSIONS",
    "FastHighwayEnv",
    "FastHighwayEnvFast",
    "fast_sim_exact",
    "make_highway",
    "simulate_together",
]

FAST_SIM_VERIFIED_VERSIONS: tuple[str, ...] = ("1.12.1",)
"""highway-env versions whose trajectories the fast backend was verified to reproduce exactly."""

_FAST_ENV_CLASSES: dict[str, str] = {
    "highway-v0": "safelane.sim.fast:FastHighwayEnv",
    "highway-fast-v0": "safelane.sim.fast:FastHighwayEnvFast",
}


def fast_sim_exact() -> bool:
    """True when the installed highway-env version is one the fast backend was verified on."""
    return getattr(highway_env, "__version__", None) in FAST_SIM_VERIFIED_VERSIONS


class _FastSimMixin:
    """Swap the classes of the road, vehicles and observation built by the stock environment."""

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        # AbstractEnv.__init__ ends with an unseeded reset() whose scene no use keeps: gymnasium
        # resets before the first step, and a seeded reset draws its scene afresh. Building it
        # (50 vehicles' create_random on highway-v0) was a third of an evaluation's resets.
        self._sl_constructing = True
        try:
            super().__init__(config, render_mode)
        finally:
            del self._sl_constructing

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if self.__dict__.get("_sl_constructing"):
            return None  # no scene until the first reset (a step before it raises, as stock)
        return super().reset(seed=seed, options=options)

    def _create_road(self) -> None:
        super()._create_road()
        road = self.road
        if type(road) is Road and type(road.network) is RoadNetwork:
            road.network.__class__ = FastRoadNetwork
            road.__class__ = FastRoad
            road._safelane_init()

    def _create_vehicles(self) -> None:
        if scene.transcribed(self, _FastSimMixin):
            scene.create_vehicles(self)  # the stock method, its placement linear (scene.py)
        else:
            super()._create_vehicles()
        for vehicle in self.road.vehicles:
            fast_cls = FAST_VEHICLE_CLASSES.get(type(vehicle))
            if fast_cls is not None:
                vehicle.__class__ = fast_cls

    def define_spaces(self) -> None:
        super().define_spaces()
        if type(self.observation_type) is KinematicObservation:
            self.observation_type.__class__ = FastKinematicObservation

    def _simulate(self, action=None) -> None:
        """Stock ``AbstractEnv._simulate``, its substeps on arrays (:mod:`safelane.sim.traffic`)
        while no viewer renders the intermediate frames. After :func:`simulate_together`, the
        step with the same action only observes: its simulation is done."""
        pending = self.__dict__.pop("_sl_simulated", _NOT_PENDING)
        if pending is not _NOT_PENDING:
            if not np.array_equal(pending, action):
                raise RuntimeError(
                    f"safelane.sim: simulated with action {pending!r}, stepped with {action!r}"
                )
            return
        frames = self._array_frames(action)
        if frames is None:
            return super()._simulate(action)
        self._start_simulation(action)
        (done,) = traffic.simulate([self.road], frames, 1 / self.config["simulation_frequency"])
        self._finish_simulation(done, frames)

    def _array_frames(self, action) -> int | None:
        """The substeps of a ``_simulate(action)`` that :mod:`safelane.sim.traffic` may run, or
        None (the stock loop runs: a viewer renders them, or the action is not due at frame 0)."""
        config = self.config
        frames = int(config["simulation_frequency"] // config["policy_frequency"])
        if (
            not traffic.ENABLED
            or self.viewer is not None
            or frames <= 0
            or (action is not None and not config["manual_control"] and self.steps % frames)
        ):
            return None
        return frames

    def _start_simulation(self, action) -> None:
        if action is not None and not self.config["manual_control"]:
            action_type = self.action_type
            if type(action_type) is DiscreteMetaAction:
                ego = action_type.controlled_vehicle
                if type(ego) in traffic.LANE_DECIDER_TYPES:
                    # the frame's road.act() runs the rest of ego.act(action) (see the registry)
                    ego.decide(action_type.actions[int(action)])
                    return
            # the stock loop's frame 0 (steps % frames == 0); the ego only decides here, so its
            # neighbour queries may use the road's lane index
            road = self.road
            if isinstance(road, FastRoad) and road.index_safe():
                with road.neighbour_index():
                    self.action_type.act(action)
            else:
                self.action_type.act(action)

    def _finish_simulation(self, done: int, frames: int) -> None:
        dt = 1 / self.config["simulation_frequency"]
        for _ in range(done, frames):  # what the arrays left to the stock loop
            self.road.act()
            self.road.step(dt)
        self.steps += frames
        self.enable_auto_render = False


_NOT_PENDING = object()


def simulate_together(envs, actions) -> None:
    """The simulation part of ``env.step(action)`` of several fast envs, their roads stepped as
    one array program (:func:`safelane.sim.traffic.simulate`); each env's next ``step`` with the
    same action then only observes (rewards, flags, infos). Each env's results are those of its
    own ``step``: the roads do not interact. Envs that are not fast envs, or whose step the
    arrays cannot run, simulate in their own ``step`` as usual."""
    groups: dict[tuple[int, float], list] = {}  # (frames, dt) -> [(env, action)]
    for env, action in zip(envs, actions, strict=True):
        u = env.unwrapped
        if not isinstance(u, _FastSimMixin) or "_sl_simulated" in u.__dict__:
            continue
        frames = u._array_frames(action)
        if frames is None:
            continue
        u._start_simulation(action)
        key = (frames, 1 / u.config["simulation_frequency"])
        groups.setdefault(key, []).append((u, action))
    for (frames, dt), members in groups.items():
        done = traffic.simulate([u.road for u, _ in members], frames, dt)
        for (u, action), n in zip(members, done, strict=True):
            u._finish_simulation(n, frames)
            u._sl_simulated = action


class FastHighwayEnv(_FastSimMixin, HighwayEnv):
    """``highway-v0`` with the accelerated, bit-identical simulation backend."""


class FastHighwayEnvFast(_FastSimMixin, HighwayEnvFast):
    """``highway-fast-v0`` with the accelerated, bit-identical simulation backend."""


def make_highway(
    env_id: str,
    config: dict | None = None,
    fast_sim: bool = True,
    render_mode: str | None = None,
    idm_target_speed: float | None = None,
    idm_time_gap: float | None = None,
    idm_acceleration_exponent: float | None = None,
) -> gym.Env:
    """Create ``highway-v0`` or ``highway-fast-v0``, optionally with the fast simulation backend.

    :param env_id: ``"highway-v0"`` or ``"highway-fast-v0"``.
    :param config: configuration overrides, applied on top of the id's default config (as
        ``gymnasium.make(env_id, config=config)`` does).
    :param fast_sim: use the accelerated backend. Its trajectories (observations, rewards, flags,
        infos, vehicle states) are bit-identical to the stock environment's. If the installed
        highway-env version is not in :data:`FAST_SIM_VERIFIED_VERSIONS`, a warning is emitted and
        the stock environment is returned.
    :param render_mode: forwarded to the environment.
    :param idm_target_speed: if given, the ego drives its speed with IDM towards this desired
        speed while the (lateral) actions decide its lanes (:class:`~safelane.sim.idm_ego.IDMLongitudinal`).
    :param idm_time_gap: with ``idm_target_speed``, the IDM ego's time gap (``TIME_WANTED``) in
        seconds; ``None``: highway-env's (1.5 s, as the traffic's).
    :param idm_acceleration_exponent: with ``idm_target_speed``, the IDM ego's exponent
        (``DELTA``); ``None``: highway-env's 4.
    :return: a gymnasium environment (wrapped by ``gymnasium.make`` like the stock one).
    """
    env = _make_highway(env_id, config, fast_sim, render_mode)
    if idm_target_speed is not None:
        from safelane.sim.idm_ego import IDMLongitudinal

        env = IDMLongitudinal(
            env,
            idm_target_speed,
            time_gap=idm_time_gap,
            acceleration_exponent=idm_acceleration_exponent,
        )
    elif idm_time_gap is not None or idm_acceleration_exponent is not None:
        name = "idm_time_gap" if idm_time_gap is not None else "idm_acceleration_exponent"
        raise ValueError(f"make_highway: {name} needs idm_target_speed (an IDM ego)")
    return env


def _make_highway(env_id: str, config, fast_sim: bool, render_mode) -> gym.Env:
    if env_id not in _FAST_ENV_CLASSES:
        raise ValueError(
            f"make_highway: unsupported env id {env_id!r}; expected one of {sorted(_FAST_ENV_CLASSES)}"
        )
    if not fast_sim:
        return gym.make(env_id, config=config, render_mode=render_mode)
    if not fast_sim_exact():
        warnings.warn(
            f"safelane.sim: fast_sim=True ignored for {env_id!r}: highway-env "
            f"{getattr(highway_env, '__version__', '?')} is not a verified version "
            f"{FAST_SIM_VERIFIED_VERSIONS}; using the stock highway-env simulation.",
            stacklevel=2,
        )
        return gym.make(env_id, config=config, render_mode=render_mode)
    stock_spec = gym.spec(env_id)
    spec = dataclasses.replace(
        stock_spec,
        id=f"safelane/{env_id}",
        entry_point=_FAST_ENV_CLASSES[env_id],
        kwargs={},
    )
    return gym.make(spec, config=config, render_mode=render_mode)
