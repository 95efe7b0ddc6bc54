"""The paper's Q-network: an MLP over the flattened vehicle rows."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torchrl.modules import MLP


class MLPQNetwork(torch.nn.Sequential):
    """Flattens the observation rows, then hidden layers with ReLU (the paper: two of 256; none: a
    linear Q-function), one Q-value per action.

    Examples:
        >>> net = MLPQNetwork(observation_shape=(10, 5), num_actions=3, hidden_sizes=[64, 64])
        >>> net(torch.zeros(2, 10, 5)).shape
        torch.Size([2, 3])
    """

    def __init__(
        self, observation_shape: Sequence[int], num_actions: int, hidden_sizes: Sequence[int]
    ):
        hidden = list(hidden_sizes)
        if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(f"hidden_sizes={hidden!r} is out of range: must be integers >= 1")
        rows, features = (int(n) for n in observation_shape[-2:])
        super().__init__(
            torch.nn.Flatten(-2),
            MLP(
                in_features=rows * features,
                out_features=int(num_actions),
                num_cells=hidden,
                activation_class=torch.nn.ReLU,
            ),
        )
