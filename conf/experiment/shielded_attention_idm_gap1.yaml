# @package _global_
# Issue #21: `shielded_attention_merge` with an ego that follows at a 1 s IDM time gap instead of
# highway-env's 1.5 s (the traffic keeps 1.5 s): exact foresight with highway-env's gap reaches
# 22.98 m/s on the ceiling seeds, under the 23.5 m/s target; at 1 s its steady headway,
# (2 m + 1 s x v) / v, stays above the metrics' 1 s unsafe-headway threshold.
defaults:
  - shielded_attention_merge

experiment_name: shielded_attention_idm_gap1
env:
  idm_time_gap: 1.0
