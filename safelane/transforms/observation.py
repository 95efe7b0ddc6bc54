"""The network's view of the Kinematics observation: ego-centric, scaled rows (one per vehicle)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from safelane.transforms._common import check_number
from safelane.transforms.keys import OBSERVATION
from safelane.transforms.safety_features import KINEMATICS_FEATURES


class NormalizeKinematics(Transform):
    """Scales the physical Kinematics observation to [-1, 1], one row per vehicle.

    Append it *after* the reward transforms: they need metres and m/s. The ego's absolute ``x``
    grows without bound along the road, so it is replaced by 0 (the other rows are already
    relative to the ego); the ego's ``y`` is its lateral position on the road. ``x`` is divided by
    ``x_scale``, ``y`` by ``y_scale``, speeds by ``speed_scale``; everything is clipped to
    [-1, 1], as highway-env's own normalisation does. The scales are fixed numbers, not derived
    from the road: the same scene gives the same input on any number of lanes, so an agent trained
    on 3 lanes sees a 4-lane road in the units it learnt (lateral positions beyond ``y_scale`` are
    clipped). (TorchRL's ``ObservationNorm`` applies one affine map to every row and cannot drop
    the ego's absolute position, hence this transform.) The output keeps the rows,
    ``(*batch, vehicles, features)``, so a network may read vehicles as a set (attention) or
    flatten them (an MLP); ``flatten=True`` writes the flat vector instead.

    Args:
        features: the observation's feature names, in order.
        in_key, out_key: the physical observation, and where the scaled one goes (default: in place).
        x_scale: metres of longitudinal offset that map to 1.
        y_scale: metres of lateral position or offset that map to 1 (default 16 m: four 4 m lanes,
            highway-v0's road).
        speed_scale: m/s of ``vx`` and ``vy`` that map to 1.
        flatten: write ``(*batch, vehicles * features)`` instead of the rows.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> observation = torch.tensor([[1.0, 1234.0, 4.0, 25.0, 0.0], [1.0, 30.0, -4.0, -5.0, 0.0]])
        >>> out = NormalizeKinematics()(TensorDict(observation=observation))
        >>> out["observation"]
        tensor([[ 1.0000,  0.0000,  0.2500,  0.6250,  0.0000],
                [ 1.0000,  0.3000, -0.2500, -0.1250,  0.0000]])
    """

    def __init__(
        self,
        features: Sequence[str] = KINEMATICS_FEATURES,
        in_key: str = OBSERVATION,
        out_key: str | None = None,
        x_scale: float = 100.0,
        y_scale: float = 16.0,
        speed_scale: float = 40.0,
        flatten: bool = False,
    ):
        for name, value in [
            ("x_scale", x_scale),
            ("y_scale", y_scale),
            ("speed_scale", speed_scale),
        ]:
            check_number(name, value, lambda v: v > 0, "> 0")
        super().__init__(in_keys=[in_key], out_keys=[out_key or in_key])
        features = list(features)
        scale = torch.ones(len(features))
        for name, value in {
            "x": x_scale,
            "y": y_scale,
            "vx": speed_scale,
            "vy": speed_scale,
        }.items():
            if name in features:
                scale[features.index(name)] = float(value)
        self.register_buffer("scale", scale)
        self.x_index = features.index("x") if "x" in features else None
        self.flatten = bool(flatten)

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        scaled = observation.float() / self.scale  # a new tensor: safe to edit in place
        if self.x_index is not None:
            scaled[..., 0, self.x_index] = 0  # the ego's row only; the others' x are offsets
        scaled = torch.nan_to_num(scaled, nan=0.0).clamp(-1, 1)
        return scaled.flatten(-2) if self.flatten else scaled

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        in_spec = observation_spec[self.in_keys[0]]
        *batch, vehicles, features = in_spec.shape
        rows = (vehicles * features,) if self.flatten else (vehicles, features)
        observation_spec[self.out_keys[0]] = Bounded(
            -1.0,
            1.0,
            shape=(*batch, *rows),
            dtype=torch.float32,
            device=in_spec.device,
        )
        return observation_spec
