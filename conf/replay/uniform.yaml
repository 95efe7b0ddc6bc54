# Uniform experience replay (TensorDictReplayBuffer).
kind: uniform
capacity: 50000
