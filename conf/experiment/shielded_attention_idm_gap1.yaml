# @package _global_
# Issue #21: `shielded_attention_merge` with an ego that follows at a 1 s IDM time gap instead of
# highway-env's 1.5 s (the traffic keeps 1.5 s): exact foresight with highway-env's gap reaches
# 22.98 m/s on the ceiling seeds, under the 23.5 m/s target. At 1 s its steady headway behind a
# leader at 23 m/s is 1.56 s (2.17 s at 1.5 s): IDM keeps a centre distance of
# (10 m + 1 s x v) / sqrt(1 - (v / 30) ** 4), less the 5 m car, above the metrics' 1 s threshold.
defaults:
  - shielded_attention_merge

experiment_name: shielded_attention_idm_gap1
env:
  idm_time_gap: 1.0
