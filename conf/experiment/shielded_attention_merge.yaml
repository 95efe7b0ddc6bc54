# @package _global_
# Issue #21: `shielded_attention` with a shield that also counts a car moving into the target lane
# (within the next decision, 1 s, by its lateral speed): every crash of the shielded attention agents
# on the selection seeds was the ego and another car merging into one lane at once.
defaults:
  - shielded_attention

experiment_name: shielded_attention_merge
shield:
  merge_lookahead: 1.0
