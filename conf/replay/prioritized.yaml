# Prioritized experience replay (TensorDictPrioritizedReplayBuffer), priority |TD error|^alpha.
kind: prioritized
capacity: 50000
store: loss         # loss: only the keys the loss reads; all: every key the env writes (replay.py)
alpha: 0.6
beta_start: 0.4     # importance-sampling exponent, annealed linearly ...
beta_end: 1.0       # ... to this over the training updates
priority_eps: 1.0e-6
