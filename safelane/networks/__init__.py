"""Q-networks: ``(*batch, vehicles, features)`` observation rows in, one Q-value per action out.

Each network is a module here, chosen by the config group ``conf/agent/network/`` whose ``_target_``
names its class; Hydra builds it with ``observation_shape`` and ``num_actions`` (see
:func:`safelane.agent.make_q_network`). A new network is one module here plus one YAML file there.
"""

from safelane.networks.attention import EgoAttentionQNetwork
from safelane.networks.mlp import MLPQNetwork

__all__ = ["EgoAttentionQNetwork", "MLPQNetwork"]
