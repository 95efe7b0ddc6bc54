"""The ego-attention Q-network of rl-agents (Leurent & Mercat, *Social Attention for Autonomous
Decision-Making in Dense Traffic*): the vehicles read as a set, the ego attending to all of them."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torchrl.modules import MLP

from safelane.transforms import KINEMATICS_FEATURES

#: The observation column that says whether a row holds a vehicle (1) or is padding (0).
PRESENCE = KINEMATICS_FEATURES.index("presence")


def _sizes(name: str, sizes: Sequence[int], allow_empty: bool) -> list[int]:
    sizes = list(sizes)
    if (not sizes and not allow_empty) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in sizes
    ):
        need = "integers >= 1" if allow_empty else "one or more integers >= 1"
        raise ValueError(f"{name}={sizes!r} is out of range: must be {need}")
    return sizes


def _positive(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r} is out of range: must be an integer >= 1")
    return value


class EgoAttentionQNetwork(torch.nn.Module):
    """One Q-value per action from the vehicle rows, by multi-head attention with the ego as the
    only query.

    Every row (ego first, as ``NormalizeKinematics`` writes them) goes through the same embedding
    MLP (``embedding_sizes``, ReLU after every layer). The ego's embedding is the single query of a
    ``torch.nn.MultiheadAttention`` (``heads`` heads over ``feature_size`` features, no biases, as
    rl-agents' ``EgoAttention``) whose keys and values are the embeddings of all vehicles, the ego
    included; rows whose presence is below 0.5 (absent vehicles, zero padding) are masked out by
    the key padding mask (the ego is always attended, so the output stays finite on an empty
    road) and their embeddings are zeroed, so their content never reaches the output. The
    attention output is averaged with the ego's embedding (rl-agents' residual), then the output
    MLP (``output_sizes``, ReLU) and a linear layer give the Q-values. The result does not depend
    on the order of the other vehicles. Defaults: rl-agents' ``ego_attention.json``.

    With ``dueling`` (Wang et al., *Dueling Network Architectures*), that MLP gives the actions'
    advantages and a second one of the same sizes the state's value: ``Q = V + A - mean(A)``.

    Input ``(*batch, vehicles, features)``, any batch shape; output ``(*batch, num_actions)``.

    Examples:
        >>> net = EgoAttentionQNetwork(observation_shape=(10, 5), num_actions=3)
        >>> observation = torch.zeros(4, 10, 5)
        >>> observation[..., :3, 0] = 1.0  # the ego and two other vehicles present
        >>> net(observation).shape
        torch.Size([4, 3])
        >>> net.attention_weights(observation).shape  # (*batch, heads, vehicles)
        torch.Size([4, 2, 10])
        >>> bool((net.attention_weights(observation)[..., 3:] == 0).all())  # absent: no weight
        True
    """

    def __init__(
        self,
        observation_shape: Sequence[int],
        num_actions: int,
        embedding_sizes: Sequence[int] = (64, 64),
        heads: int = 2,
        feature_size: int = 64,
        output_sizes: Sequence[int] = (64, 64),
        dueling: bool = False,
    ):
        super().__init__()
        shape = tuple(observation_shape)
        if len(shape) != 2 or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in shape
        ):
            raise ValueError(
                f"observation_shape={shape!r} is out of range: must be (vehicles, features), "
                "integers >= 1"
            )
        vehicles, features = shape
        if features <= PRESENCE:
            raise ValueError(
                f"observation_shape={shape!r} has no presence column (feature {PRESENCE})"
            )
        num_actions = _positive("num_actions", num_actions)
        embedding = _sizes("embedding_sizes", embedding_sizes, allow_empty=False)
        output = _sizes("output_sizes", output_sizes, allow_empty=True)
        heads = _positive("heads", heads)
        feature_size = _positive("feature_size", feature_size)
        if feature_size % heads:
            raise ValueError(
                f"feature_size={feature_size} is out of range: must be divisible by heads={heads}"
            )
        if embedding[-1] != feature_size:
            raise ValueError(
                f"embedding_sizes={embedding!r} is out of range: its last size must be "
                f"feature_size={feature_size} (the attention reads the embeddings)"
            )
        self.observation_shape = shape
        self.embedding = MLP(
            in_features=features,
            out_features=embedding[-1],
            num_cells=embedding[:-1],
            activation_class=torch.nn.ReLU,
            activate_last_layer=True,
        )
        self.attention = torch.nn.MultiheadAttention(
            feature_size, heads, bias=False, batch_first=True
        )
        if not isinstance(dueling, bool):
            raise ValueError(f"dueling={dueling!r} is out of range: must be true or false")
        self.output = MLP(
            in_features=feature_size,
            out_features=num_actions,
            num_cells=output,
            activation_class=torch.nn.ReLU,
        )
        self.value = (
            MLP(
                in_features=feature_size,
                out_features=1,
                num_cells=output,
                activation_class=torch.nn.ReLU,
            )
            if dueling
            else None
        )

    def _attend(
        self, observation: torch.Tensor, need_weights: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The ego's attention output ``(*batch, feature_size)`` and, if asked, the weights
        ``(*batch, heads, vehicles)``."""
        *batch, vehicles, features = observation.shape
        rows = observation.reshape(math.prod(batch), vehicles, features)
        absent = rows[..., PRESENCE] < 0.5
        absent[:, 0] = False  # the ego is always a key: the softmax never runs over nothing
        embedded = self.embedding(rows).masked_fill(absent.unsqueeze(-1), 0.0)
        ego = embedded[:, :1]
        attended, weights = self.attention(
            ego,
            embedded,
            embedded,
            key_padding_mask=absent,
            need_weights=need_weights,
            average_attn_weights=False,
        )
        out = ((attended + ego) / 2).reshape(*batch, -1)
        if weights is not None:
            weights = weights.reshape(*batch, weights.shape[1], vehicles)
        return out, weights

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        features = self._attend(observation, need_weights=False)[0]
        q = self.output(features)
        if self.value is None:
            return q
        return self.value(features) + q - q.mean(dim=-1, keepdim=True)  # V + A - mean(A)

    @torch.no_grad()
    def attention_weights(self, observation: torch.Tensor) -> torch.Tensor:
        """Each head's attention of the ego over the vehicles, ``(*batch, heads, vehicles)``
        (each row sums to 1; absent vehicles get 0): what the agent looks at."""
        return self._attend(observation, need_weights=True)[1]
