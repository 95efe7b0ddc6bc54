# @package _global_
# Issue #21, a fifth candidate: `shielded_attention` with `shielded_speed`'s reward that pays for
# passing (the progress term saturating at 25 m/s, weighing twice as much).
defaults:
  - shielded_attention

experiment_name: shielded_attention_speed
reward:
  progress_weight: 2.0
  speed_range: [20.0, 25.0]
