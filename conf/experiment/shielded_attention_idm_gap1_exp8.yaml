# @package _global_
# Issue #21: `shielded_attention_idm_gap1` with an ego that also speeds up more briskly: IDM's
# exponent 8 instead of highway-env's 4 (the traffic keeps 3.5-4.5), so after a lane change into a
# free gap it keeps accelerating near its comfort maximum (3 m/s², unchanged) until nearer its
# desired 30 m/s. Its steady gap behind a leader is shorter too: a centre distance of
# (10 m + 1 s x v) / sqrt(1 - (v / 30) ** 8), a headway of 1.31 s at 23 m/s (1.56 s at exponent 4),
# still above the metrics' 1 s threshold.
defaults:
  - shielded_attention_idm_gap1

experiment_name: shielded_attention_idm_gap1_exp8
env:
  idm_acceleration_exponent: 8.0
