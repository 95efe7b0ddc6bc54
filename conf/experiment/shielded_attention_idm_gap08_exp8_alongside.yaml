# @package _global_
# Issue #21: `shielded_attention_idm_gap1_exp8_alongside` with the ego's IDM time gap at 0.8 s
# (the traffic keeps 1.5 s). Its steady gap behind a leader at 23 m/s is then a centre distance of
# (10 m + 0.8 s x v) / sqrt(1 - (v / 30) ** 8), a headway of 1.10 s (1.31 s at 1 s), still above
# the metrics' 1 s threshold. Screened post hoc first (the 1 s agents' weights, selection seeds
# 2,000,000-099): 23.53 m/s against 23.28 at 1 s, 1.49 steps an episode under a 1 s headway
# against 0.53; at 0.6 s 23.83 m/s but 16.2 such steps, so not that.
defaults:
  - shielded_attention_idm_gap1_exp8_alongside

experiment_name: shielded_attention_idm_gap08_exp8_alongside
env:
  idm_time_gap: 0.8
