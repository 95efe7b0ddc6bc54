# rl-agents' ego-attention network (safelane/networks/attention.py), its ego_attention.json sizes:
# a shared per-vehicle embedding MLP, multi-head attention with the ego as the only query over all
# present vehicles (absent rows masked out), an output MLP to one Q-value per action.
kind: ego_attention   # safelane.networks.EgoAttentionQNetwork (safelane.registry.NETWORKS)
embedding_sizes: [64, 64]  # the per-vehicle embedding's layers (ReLU after each); the last is feature_size
heads: 2                   # attention heads; feature_size must be divisible by it
feature_size: 64           # the attention's width (keys, values, query)
output_sizes: [64, 64]     # the output MLP's hidden layers, then a linear layer to the Q-values
dueling: false             # a value head beside the advantages: Q = V + A - mean(A) (Wang et al. 2016)
