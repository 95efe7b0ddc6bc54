# Prioritized experience replay (TensorDictPrioritizedReplayBuffer), priority |TD error|^alpha.
kind: prioritized
capacity: 50000
alpha: 0.6
beta_start: 0.4     # importance-sampling exponent, annealed linearly ...
beta_end: 1.0       # ... to this over the training updates
priority_eps: 1.0e-6
