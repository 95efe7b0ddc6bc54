# The paper's MLP (safelane/networks/mlp.py): the vehicle rows flattened, ReLU hidden layers.
_target_: safelane.networks.MLPQNetwork
hidden_sizes: [256, 256]
