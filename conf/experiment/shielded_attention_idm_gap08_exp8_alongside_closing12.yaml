# @package _global_
# Issue #21: `shielded_attention_idm_gap08_exp8_alongside` whose shield also counts, for the lanes
# beside its own, a car up to 12 m ahead of or behind the ego (centres along the road) that closes
# on it faster than the target lane's TTC checks allow (`shield.merge_closing`). Both crashes of
# the gap08 agents on selection seeds 2,000,100-499 were on 2,000,497: the ego changed right as a
# slower car 8.9 m ahead in the lane beyond (TTC 0.6 s) changed back into that lane in the same
# step, past merge_alongside's 8 m. A fixed merge_alongside of 12 m also blocks the cars that keep
# pace: post hoc it cost 0.05 m/s (23.48 against 23.53 m/s, selection 2,000,000-499).
defaults:
  - shielded_attention_idm_gap08_exp8_alongside

experiment_name: shielded_attention_idm_gap08_exp8_alongside_closing12
shield:
  merge_closing: 12.0
