# A tiny grid for tests: seconds.
defaults:
  - default
  - _self_

scenarios:
  highway-v0:
    duration: 4
  highway-fast-v0:
    duration: 4
episodes_per_scenario: 2
densities: [1.0]
lanes: [3]
episodes_per_cell: 2
env_overrides:
  duration: 5
report:
  confidence: 0.95
  bootstrap_resamples: 200
  bootstrap_seed: 0
  block_episodes: 2
  curve_bins: 4
