# Uniform experience replay (TensorDictReplayBuffer).
kind: uniform
capacity: 50000
store: loss         # loss: only the keys the loss reads; all: every key the env writes (replay.py)
