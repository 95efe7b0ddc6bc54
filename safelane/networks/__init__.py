"""Q-networks: ``(*batch, vehicles, features)`` observation rows in, one Q-value per action out.

Each network is a module here, chosen by the config group ``conf/agent/network/`` whose ``kind``
names it in :data:`safelane.registry.NETWORKS`; it is built with ``observation_shape``,
``num_actions`` and the file's other keys (:func:`safelane.agent.make_q_network`). A new network is
one module here, one entry in that registry and one YAML file there.
"""

from safelane.networks.attention import EgoAttentionQNetwork
from safelane.networks.mlp import MLPQNetwork

__all__ = ["EgoAttentionQNetwork", "MLPQNetwork"]
