# The paper's MLP (safelane/networks/mlp.py): the vehicle rows flattened, ReLU hidden layers.
kind: mlp   # safelane.networks.MLPQNetwork (safelane.registry.NETWORKS)
hidden_sizes: [256, 256]
